//! The SemanticKITTI forecasting sample window (defined in [`super`]'s module doc; analogous to
//! the nuScenes window of official-spec.md §8.2).

use super::layout::KittiLayout;
use crate::Result;

/// Frames between labelled keyframes (SemanticKITTI labels every 5th scan, 0.5 s at 10 Hz).
pub const KITTI_KEYFRAME_STRIDE: u32 = 5;
/// How far back each context frame lies, current first: 0, 0.5, 1.0, 1.5 s.
pub const KITTI_CONTEXT_OFFSETS: [u32; 4] = [0, 5, 10, 15];
/// How far ahead each target lies: +1, +2, +3 s.
pub const KITTI_TARGET_OFFSETS: [u32; 3] = [10, 20, 30];

/// One forecasting sample of a sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct KittiSample {
    /// Sequence number (00..21).
    pub sequence: u32,
    /// The current (labelled) frame `f`.
    pub frame: u32,
    /// Context frames `[f, f-5, f-10, f-15]`; one before frame 0 is replaced by `f`.
    pub context_frames: [u32; 4],
    /// Target frames `[f+10, f+20, f+30]`, all labelled.
    pub target_frames: [u32; 3],
}

/// The samples of one sequence, given its labelled frames (any order, duplicates allowed):
/// one per labelled frame `f` that is a multiple of 5 and whose three targets are labelled.
pub fn kitti_samples(sequence: u32, labelled_frames: &[u32]) -> Vec<KittiSample> {
    let mut labelled = labelled_frames.to_vec();
    labelled.sort_unstable();
    labelled.dedup();
    let is_labelled = |f: u32| labelled.binary_search(&f).is_ok();
    labelled
        .iter()
        .filter(|&&f| f % KITTI_KEYFRAME_STRIDE == 0)
        .filter_map(|&f| {
            let mut target_frames = [0u32; 3];
            for (t, offset) in target_frames.iter_mut().zip(KITTI_TARGET_OFFSETS) {
                *t = f.checked_add(offset).filter(|&t| is_labelled(t))?;
            }
            let context_frames = KITTI_CONTEXT_OFFSETS.map(|back| f.checked_sub(back).unwrap_or(f));
            Some(KittiSample {
                sequence,
                frame: f,
                context_frames,
                target_frames,
            })
        })
        .collect()
}

/// Lists the labelled frames of `sequence` under `layout` and builds its samples.
pub fn kitti_sequence_samples(layout: &KittiLayout, sequence: u32) -> Result<Vec<KittiSample>> {
    Ok(kitti_samples(sequence, &layout.labelled_frames(sequence)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_frames_and_substitution() {
        let labelled: Vec<u32> = (0..=60).step_by(5).collect();
        let samples = kitti_samples(8, &labelled);
        // Targets need f + 30 <= 60.
        assert_eq!(
            samples.iter().map(|s| s.frame).collect::<Vec<_>>(),
            [0, 5, 10, 15, 20, 25, 30]
        );
        assert_eq!(samples[0].context_frames, [0, 0, 0, 0]);
        assert_eq!(samples[2].context_frames, [10, 5, 0, 10]);
        assert_eq!(samples[4].context_frames, [20, 15, 10, 5]);
        assert_eq!(samples[4].target_frames, [30, 40, 50]);
        assert!(samples.iter().all(|s| s.sequence == 8));
    }

    #[test]
    fn gaps_and_non_keyframes_drop_samples() {
        // 40 missing: samples whose targets include 40 are dropped; 7 is not a keyframe.
        let labelled = [0, 5, 7, 10, 15, 20, 25, 30, 35, 45, 50, 55, 60, 65];
        let frames: Vec<u32> = kitti_samples(0, &labelled)
            .iter()
            .map(|s| s.frame)
            .collect();
        assert_eq!(frames, [0, 5, 15, 25, 35]);
        assert!(kitti_samples(0, &[]).is_empty());
        assert!(kitti_samples(0, &[u32::MAX - 4]).is_empty());
    }
}
