//! The official sample windows of `NuScenesForecastOccDataset` (official-spec.md §8.2).
//!
//! Reproduced exactly, quirks included:
//! 1. The split's samples (file order of `sample.json`, filtered with
//!    [`split_of`], as the mmdet3d info converter does) are sorted by
//!    timestamp (stable). Call this the *raw* list.
//! 2. Raw index `r` is kept only if `r+2`, `r+4` and `r+6` exist and have `r`'s scene, so the
//!    last 6 keyframes of every scene are dropped. The kept entries form the *filtered* list.
//! 3. Futures (+1 s, +2 s, +3 s) are raw `r+2`, `r+4`, `r+6`.
//! 4. Past frame `k` (k = 1, 2, 3 = t−0.5 s, t−1 s, t−1.5 s) of filtered index `i` is filtered
//!    index `max(i−k, 0)` — an index into the *filtered* list, so within a scene it is the
//!    sample k keyframes back — and if that sample belongs to another scene the **current sample
//!    is substituted**. Quirk: the clamp at 0 means the very first scene's early frames repeat
//!    its first sample (`max(1−2, 0) = 0` is in the same scene), whereas every later scene's
//!    early frames repeat the *current* sample, and the two rules can mix in one window
//!    (second keyframe of a later scene: past = [first, current, current]).
//!
//! The Occ3D ground truth of each frame is `gts/<scene name>/<sample token>/labels.npz`
//! (data-formats.md §2.1); windows only carry those paths, reading is `crate::occ3d`'s job.

use std::path::{Path, PathBuf};

use crate::Result;
use crate::nuscenes::{NuScenes, Split, split_of};

/// Keyframe offsets of the three forecast horizons (+1 s, +2 s, +3 s at 2 Hz).
pub const FUTURE_OFFSETS: [usize; 3] = [2, 4, 6];

/// Number of past frames (t−1, t−2, t−3).
pub const NUM_PAST: usize = 3;

/// Total frames of a training window: current, 3 past, 3 future (official-spec.md §1.2).
pub const NUM_WINDOW_FRAMES: usize = 1 + NUM_PAST + FUTURE_OFFSETS.len();

/// The Occ3D-nuScenes GT path of a sample relative to the Occ3D root:
/// `gts/<scene_name>/<sample_token>/labels.npz`.
pub fn occ3d_gt_relpath(scene_name: &str, sample_token: &str) -> PathBuf {
    Path::new("gts")
        .join(scene_name)
        .join(sample_token)
        .join("labels.npz")
}

/// One dataset item: sample tokens of the frames the model sees plus the GT paths.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Window {
    /// The scene's name (e.g. `scene-0061`).
    pub scene_name: String,
    /// The scene's token.
    pub scene_token: String,
    /// Current keyframe `t` (model frame 0).
    pub current: String,
    /// Past keyframes `[t−1, t−2, t−3]` (model frames 1..3), scene-start substitution applied.
    pub past: [String; NUM_PAST],
    /// Future keyframes `[+1 s, +2 s, +3 s]` = raw `r+2, r+4, r+6` (model frames 4..6).
    pub future: [String; 3],
    /// GT of the current frame, relative to the Occ3D root.
    pub current_gt: PathBuf,
    /// GT of the three futures, relative to the Occ3D root.
    pub future_gt: [PathBuf; 3],
}

impl Window {
    /// All 7 sample tokens in model frame order: `[t, t−1, t−2, t−3, +1 s, +2 s, +3 s]`.
    pub fn frames(&self) -> [&str; NUM_WINDOW_FRAMES] {
        let [p1, p2, p3] = &self.past;
        let [f1, f2, f3] = &self.future;
        [&self.current, p1, p2, p3, f1, f2, f3]
    }

    /// The 4 frames the model reads at test time: `[t, t−1, t−2, t−3]`.
    pub fn test_frames(&self) -> [&str; 1 + NUM_PAST] {
        let [p1, p2, p3] = &self.past;
        [&self.current, p1, p2, p3]
    }

    /// Absolute GT paths `[t, +1 s, +2 s, +3 s]` under `occ_root`.
    pub fn gt_paths(&self, occ_root: &Path) -> [PathBuf; 4] {
        let [f1, f2, f3] = &self.future_gt;
        [&self.current_gt, f1, f2, f3].map(|p| occ_root.join(p))
    }
}

/// A keyframe as the window rule sees it.
#[derive(Debug, Clone, Copy)]
struct Info<'a> {
    token: &'a str,
    scene_token: &'a str,
    scene_name: &'a str,
}

/// Builds the windows of `split`, in the dataset's order (timestamp order of the current
/// frames).
///
/// # Errors
/// [`crate::OccDataError::Invalid`] naming `sample.json` when a scene of the split has
/// repeated timestamps or timestamps out of its `prev`/`next` order (see `check_timeline`);
/// otherwise only if a sample's scene cannot be found, which a validated [`NuScenes`] rules
/// out.
pub fn build_windows(nusc: &NuScenes, split: Split) -> Result<Vec<Window>> {
    for scene in nusc.scenes() {
        if split_of(nusc.version(), &scene.name) == split {
            check_timeline(nusc, scene)?;
        }
    }
    build_windows_unchecked(nusc, split)
}

/// [`build_windows`] without its timeline check: for `inspect`, which reports such scenes
/// among its inconsistencies instead of stopping at the first.
pub(crate) fn build_windows_unchecked(nusc: &NuScenes, split: Split) -> Result<Vec<Window>> {
    let mut raw = Vec::new();
    for sample in nusc.samples() {
        let scene = nusc.scene_of_sample(&sample.token)?;
        if split_of(nusc.version(), &scene.name) == split {
            raw.push((
                sample.timestamp,
                Info {
                    token: &sample.token,
                    scene_token: &scene.token,
                    scene_name: &scene.name,
                },
            ));
        }
    }
    raw.sort_by_key(|&(timestamp, _)| timestamp); // stable, like Python's `sorted`
    let raw: Vec<Info> = raw.into_iter().map(|(_, info)| info).collect();
    Ok(windows_from_sorted(&raw))
}

/// The window rule orders samples by timestamp, as the official infos are; a scene whose
/// timestamps repeat, or whose time order is not its `prev`/`next` chain (timestamps that run
/// backwards), has no defined past and future, so it is refused, as `inspect` refuses it.
fn check_timeline(nusc: &NuScenes, scene: &crate::nuscenes::Scene) -> Result<()> {
    let samples = nusc.scene_samples(&scene.token)?;
    for pair in samples.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let problem = if a.timestamp == b.timestamp {
            Some(format!(
                "samples {:?} and {:?} share timestamp {}",
                a.token, b.token, a.timestamp
            ))
        } else if a.next != b.token {
            Some(format!(
                "in timestamp order sample {:?} ({}) comes before {:?} ({}), but its `next` is                  {:?}: the timestamps disagree with the prev/next chain (do they run backwards?)",
                a.token, a.timestamp, b.token, b.timestamp, a.next
            ))
        } else {
            None
        };
        if let Some(problem) = problem {
            return Err(crate::OccDataError::invalid(
                crate::nuscenes::table_path(nusc.dataroot(), nusc.version(), "sample"),
                format!("scene `{}`: {problem}", scene.name),
            ));
        }
    }
    Ok(())
}

fn windows_from_sorted(raw: &[Info]) -> Vec<Window> {
    let kept: Vec<usize> = (0..raw.len())
        .filter(|&r| {
            FUTURE_OFFSETS.iter().all(|&o| {
                raw.get(r + o)
                    .is_some_and(|f| f.scene_token == raw[r].scene_token)
            })
        })
        .collect();
    kept.iter()
        .enumerate()
        .map(|(i, &r)| {
            let cur = raw[r];
            let past = [1, 2, 3].map(|k| {
                let adj = raw[kept[i.saturating_sub(k)]];
                if adj.scene_token == cur.scene_token {
                    adj.token
                } else {
                    cur.token
                }
                .to_owned()
            });
            let future = FUTURE_OFFSETS.map(|o| raw[r + o].token.to_owned());
            Window {
                scene_name: cur.scene_name.to_owned(),
                scene_token: cur.scene_token.to_owned(),
                current: cur.token.to_owned(),
                current_gt: occ3d_gt_relpath(cur.scene_name, cur.token),
                future_gt: future.clone().map(|t| occ3d_gt_relpath(cur.scene_name, &t)),
                past,
                future,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nuscenes::NuScenesTables;
    use crate::nuscenes::testdata::{SceneSpec, tiny_tables};

    fn nusc(scenes: &[SceneSpec]) -> NuScenes {
        let mut tables = tiny_tables(scenes);
        tables.sample.reverse(); // file order must not matter
        NuScenes::from_tables("/data", "v1.0-mini", tables).expect("valid")
    }

    fn strs<const N: usize>(a: [&str; N]) -> [String; N] {
        a.map(str::to_owned)
    }

    #[test]
    fn official_window_rule_with_scene_start_substitution() {
        // mini: scene-0061 and scene-0553 are mini_train, scene-0103 is mini_val.
        let nusc = nusc(&[
            SceneSpec {
                name: "scene-0061",
                num_samples: 10,
            },
            SceneSpec {
                name: "scene-0103",
                num_samples: 9,
            },
            SceneSpec {
                name: "scene-0553",
                num_samples: 8,
            },
        ]);
        let train = build_windows(&nusc, Split::Train).expect("train");
        // Last 6 keyframes of each scene dropped: 10 -> 4, 8 -> 2.
        let current: Vec<_> = train.iter().map(|w| w.current.as_str()).collect();
        assert_eq!(current, ["s0_0", "s0_1", "s0_2", "s0_3", "s2_0", "s2_1"]);
        // First scene: the clamp at filtered index 0 stays in the scene.
        assert_eq!(train[0].past, strs(["s0_0", "s0_0", "s0_0"]));
        assert_eq!(train[1].past, strs(["s0_0", "s0_0", "s0_0"]));
        assert_eq!(train[2].past, strs(["s0_1", "s0_0", "s0_0"]));
        assert_eq!(train[3].past, strs(["s0_2", "s0_1", "s0_0"]));
        // Later scene: indices reaching into the previous scene substitute the current frame.
        assert_eq!(train[4].past, strs(["s2_0", "s2_0", "s2_0"]));
        assert_eq!(train[5].past, strs(["s2_0", "s2_1", "s2_1"]));
        assert_eq!(train[5].future, strs(["s2_3", "s2_5", "s2_7"]));
        assert_eq!(train[0].future, strs(["s0_2", "s0_4", "s0_6"]));
        assert_eq!(train[5].scene_name, "scene-0553");
        assert_eq!(
            train[0].current_gt,
            PathBuf::from("gts/scene-0061/s0_0/labels.npz")
        );
        assert_eq!(
            train[5].future_gt[2],
            PathBuf::from("gts/scene-0553/s2_7/labels.npz")
        );
        assert_eq!(
            train[3].frames(),
            ["s0_3", "s0_2", "s0_1", "s0_0", "s0_5", "s0_7", "s0_9"]
        );
        assert_eq!(
            train[0].gt_paths(Path::new("/occ"))[1],
            PathBuf::from("/occ/gts/scene-0061/s0_2/labels.npz")
        );

        let val = build_windows(&nusc, Split::Val).expect("val");
        let current: Vec<_> = val.iter().map(|w| w.current.as_str()).collect();
        assert_eq!(current, ["s1_0", "s1_1", "s1_2"]);
        assert!(build_windows(&nusc, Split::Test).expect("test").is_empty());
    }

    #[test]
    fn timestamps_that_run_backwards_or_repeat_are_refused() {
        let spec = [SceneSpec {
            name: "scene-0103",
            num_samples: 9,
        }];
        let with = |edit: &dyn Fn(&mut NuScenesTables)| {
            let mut tables = tiny_tables(&spec);
            edit(&mut tables);
            let nusc = NuScenes::from_tables("/data", "v1.0-mini", tables).expect("valid");
            build_windows(&nusc, Split::Val)
                .expect_err("refused")
                .to_string()
        };
        // the chain runs s1_0 -> s1_8; the timestamps run the other way
        let backwards = with(&|t| {
            let n = t.sample.len() as i64;
            for (i, s) in t.sample.iter_mut().enumerate() {
                s.timestamp = 1_500_000_000_000_000 + (n - i as i64) * 500_000;
            }
        });
        assert!(backwards.contains("run backwards"), "{backwards}");
        assert!(backwards.contains("sample.json"), "{backwards}");
        let repeated = with(&|t| {
            t.sample[4].timestamp = t.sample[3].timestamp;
        });
        assert!(repeated.contains("share timestamp"), "{repeated}");
        // a train split without that scene is not affected
        let nusc = NuScenes::from_tables("/data", "v1.0-mini", {
            let mut t = tiny_tables(&spec);
            t.sample[4].timestamp = t.sample[3].timestamp;
            t
        })
        .expect("valid");
        assert!(
            build_windows(&nusc, Split::Train)
                .expect("train")
                .is_empty()
        );
    }

    #[test]
    fn a_scene_shorter_than_seven_keyframes_gives_no_window() {
        let nusc = nusc(&[
            SceneSpec {
                name: "scene-0061",
                num_samples: 6,
            },
            SceneSpec {
                name: "scene-0553",
                num_samples: 7,
            },
        ]);
        let train = build_windows(&nusc, Split::Train).expect("train");
        assert_eq!(train.len(), 1);
        assert_eq!(train[0].current, "s1_0");
        // Filtered index 0 is in its own scene: the clamp repeats it.
        assert_eq!(train[0].past, strs(["s1_0", "s1_0", "s1_0"]));
        assert_eq!(train[0].future, strs(["s1_2", "s1_4", "s1_6"]));
    }
}
