//! A 3D voxel viewer in one self-contained HTML file (`forecastocc view`, and the demo report):
//! an orbitable view of the ground truth and of each forecast, one panel each under one shared
//! camera, with a horizon slider (+1/+2/+3 s, keys 1/2/3 and arrows), a class legend with
//! toggles, the camera-mask toggle for the ground truth, and an ego-car marker.
//!
//! Grids and classes as in data-formats.md §0 (ego frame: x forward, y left, z up), §2.2
//! (Occ3D-nuScenes, 200x200x16, 17 = free, `mask_camera`) and §3.3 (SemanticKITTI SSC,
//! 256x256x32, 0 = empty, 255 = ignore); horizons as in official-spec.md §9.
//!
//! The page works offline: three.js (npm `three`, MIT; vendored by `tools/vendor_three.sh` into
//! `assets/three.bundle.min.js`, see `assets/README.md`) and the viewer script
//! (`assets/viewer.js`) are inlined, and each grid travels zlib-compressed and base64-encoded
//! in a JSON block, one byte per voxel (class, `| 0x80` where unobserved). The page inflates
//! them with the browser's `DecompressionStream`. A 200x200x16 panel costs tens of kilobytes.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use base64::Engine as _;
use occ_core::VoxelGridSpec;
use occ_data::kitti::{KittiLayout, KittiSample, kitti_sequence_samples};
use occ_data::nuscenes::{NuScenes, Split};
use occ_data::occ3d::Occ3dLabels;
use occ_data::window::{Window, build_windows};
use occ_data::{OccDataError, Result};
use serde_json::json;

use crate::evaluate::{EvalError, load_nuscenes};
use crate::predictions::{ForecastGrid, HORIZON_LABELS, NUM_HORIZONS, read_forecast_any};
use crate::report::escape;
use crate::viz::{ClassTable, KITTI_CLASSES, OCC3D_CLASSES};

/// three.js, bundled (see `assets/README.md`).
const THREE_JS: &str = include_str!("../assets/three.bundle.min.js");
/// The viewer's own script.
const VIEWER_JS: &str = include_str!("../assets/viewer.js");

/// The byte flag of an unobserved voxel in the page's grids.
const UNOBSERVED: u8 = 0x80;

/// One panel of the viewer: a name and one grid per horizon.
#[derive(Debug, Clone)]
pub struct ViewerPanel {
    /// Shown over the panel (e.g. `ground truth`, `ForecastOcc`).
    pub name: String,
    /// Class per voxel at +1 s, +2 s, +3 s, `[x][y][z]` C order.
    pub horizons: [Vec<u8>; NUM_HORIZONS],
    /// Per horizon, 1 where the voxel is observed (the ground truth's camera mask); `None`
    /// when every voxel counts. The page can hide unobserved voxels.
    pub observed: Option<[Vec<u8>; NUM_HORIZONS]>,
}

/// A viewer page: title, subtitle, grid and panels.
#[derive(Debug, Clone)]
pub struct ViewerPage {
    /// Page title.
    pub title: String,
    /// One line under the title (e.g. the scene and the sample).
    pub subtitle: String,
    /// Which grid and class set the panels use.
    pub grid: ForecastGrid,
    /// The panels, drawn left to right, top to bottom.
    pub panels: Vec<ViewerPanel>,
}

fn class_table(grid: ForecastGrid) -> &'static ClassTable {
    match grid {
        ForecastGrid::Occ3d => &OCC3D_CLASSES,
        ForecastGrid::Kitti => &KITTI_CLASSES,
    }
}

/// The ego-car marker: centre and size (metres, ego frame). nuScenes' ego frame sits on the
/// ground under the rear axle of a Renault Zoe; KITTI's grid is in the Velodyne frame, 1.73 m
/// above the ground. Approximate: it marks where the car is, not its exact outline.
fn ego_box(grid: ForecastGrid) -> ([f64; 3], [f64; 3]) {
    match grid {
        ForecastGrid::Occ3d => ([1.3, 0.0, 0.78], [4.08, 1.73, 1.56]),
        ForecastGrid::Kitti => ([-0.8, 0.0, -0.98], [4.2, 1.6, 1.5]),
    }
}

impl ViewerPage {
    /// The page's bytes per voxel grid: class, `| 0x80` where unobserved; KITTI's ignore (255)
    /// becomes an unobserved empty voxel.
    fn encode(&self, panel: &ViewerPanel, h: usize) -> std::result::Result<Vec<u8>, String> {
        let table = class_table(self.grid);
        let n = self.grid.num_voxels();
        let grid = &panel.horizons[h];
        if grid.len() != n {
            return Err(format!(
                "panel {:?}, {}: {} voxels, expected {n} ({:?})",
                panel.name,
                HORIZON_LABELS[h],
                grid.len(),
                self.grid.spec().dims
            ));
        }
        let observed = match &panel.observed {
            Some(masks) if masks[h].len() != n => {
                return Err(format!(
                    "panel {:?}, {}: mask of {} voxels, expected {n}",
                    panel.name,
                    HORIZON_LABELS[h],
                    masks[h].len()
                ));
            }
            Some(masks) => Some(&masks[h]),
            None => None,
        };
        let classes = self.grid.num_classes();
        let mut out = Vec::with_capacity(n);
        for (i, &c) in grid.iter().enumerate() {
            let seen = observed.is_none_or(|m| m[i] != 0);
            let byte = if table.ignore == Some(c) {
                table.empty | UNOBSERVED
            } else if usize::from(c) < classes {
                c | if seen { 0 } else { UNOBSERVED }
            } else {
                return Err(format!(
                    "panel {:?}, {}: voxel {i} holds class {c}, valid are 0..={}",
                    panel.name,
                    HORIZON_LABELS[h],
                    classes - 1
                ));
            };
            out.push(byte);
        }
        Ok(out)
    }

    /// The data block the page's script reads.
    fn data_json(&self) -> std::result::Result<serde_json::Value, String> {
        let table = class_table(self.grid);
        let spec: VoxelGridSpec = self.grid.spec();
        let classes: Vec<_> = (0..self.grid.num_classes())
            .filter(|&c| c != usize::from(table.empty))
            .map(|c| json!({"id": c, "name": table.names[c], "rgb": table.palette[c]}))
            .collect();
        let mut panels = Vec::new();
        for panel in &self.panels {
            let mut frames = Vec::new();
            for h in 0..NUM_HORIZONS {
                let bytes = self.encode(panel, h)?;
                frames.push(base64::engine::general_purpose::STANDARD.encode(zlib(&bytes)));
            }
            panels.push(json!({
                "name": panel.name,
                "masked": panel.observed.is_some(),
                "frames": frames,
            }));
        }
        let (centre, size) = ego_box(self.grid);
        Ok(json!({
            "title": self.title,
            "subtitle": self.subtitle,
            "dims": spec.dims,
            "voxel": spec.voxel_size_m,
            "lower": spec.lower_m,
            "empty": table.empty,
            "classes": classes,
            "horizons": ["+1 s", "+2 s", "+3 s"],
            "ego": {"centre": centre, "size": size},
            "panels": panels,
        }))
    }

    /// The HTML page.
    ///
    /// # Errors
    /// A panel whose grid has the wrong number of voxels or a value outside the class range
    /// (the message names the panel, the horizon and the voxel).
    pub fn to_html(&self) -> std::result::Result<String, String> {
        if self.panels.is_empty() {
            return Err("a viewer page needs at least one panel".into());
        }
        // `</` cannot end the JSON block early once written as `<\/` (still valid JSON)
        let data = self.data_json()?.to_string().replace("</", "<\\/");
        let title = escape(&self.title);
        Ok(format!(
            "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n\
             <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
             <title>{title}</title>\n\
             <script>window.__occErrors=[];\
             addEventListener('error',e=>__occErrors.push(String(e.message||e)));\
             addEventListener('unhandledrejection',e=>__occErrors.push('unhandled rejection: '+String(e.reason)));\
             (()=>{{const f=console.error;console.error=(...a)=>{{__occErrors.push(a.map(String).join(' '));f.apply(console,a);}};}})();\
             </script>\n<style>{STYLE}</style>\n</head><body>\n\
             <header><h1 id=\"title\">{title}</h1><span id=\"subtitle\"></span></header>\n\
             <main><div id=\"view\"></div><aside>\n\
             <label class=\"row\">Horizon <input id=\"horizon\" type=\"range\" min=\"0\" max=\"2\" step=\"1\" value=\"0\"> \
             <b id=\"hlabel\">+1 s</b></label>\n\
             <p class=\"hint\">Keys 1 / 2 / 3 or &larr; / &rarr; change the horizon. Drag to orbit, \
             right-drag to pan, wheel to zoom, R resets the view. The white box with the red \
             arrow is the ego car, facing forward (+x).</p>\n\
             <label class=\"row\"><input id=\"mask\" type=\"checkbox\" checked> hide ground-truth \
             voxels the cameras do not see</label>\n\
             <h2>Classes</h2><div class=\"row\"><button id=\"all\">all</button> \
             <button id=\"none\">none</button></div>\n<div id=\"legend\"></div>\n\
             <p id=\"stats\" class=\"hint\"></p>\n</aside></main>\n\
             <script type=\"application/json\" id=\"occ-data\">{data}</script>\n\
             <script>{THREE_JS}</script>\n<script>{VIEWER_JS}</script>\n</body></html>\n"
        ))
    }

    /// Writes the page to `path` atomically.
    ///
    /// # Errors
    /// [`OccDataError::Invalid`] for a bad panel (see [`ViewerPage::to_html`]), or an I/O
    /// error naming the file.
    pub fn write(&self, path: &Path) -> Result<()> {
        let html = self
            .to_html()
            .map_err(|reason| OccDataError::invalid(path, reason))?;
        occ_data::atomic::write_atomic(path, html.as_bytes())
    }
}

const STYLE: &str = "html,body{height:100%;margin:0}\
body{display:flex;flex-direction:column;background:#16171c;color:#ddd;font:14px sans-serif}\
header{padding:6px 12px;border-bottom:1px solid #333}header h1{display:inline;font-size:17px;margin-right:1em}\
#subtitle{color:#aaa}main{flex:1;display:flex;min-height:0}\
#view{flex:1;position:relative;min-width:0}#view canvas{display:block;width:100%;height:100%}\
.plabel{position:absolute;background:rgba(0,0,0,.55);padding:2px 6px;border-radius:3px;pointer-events:none}\
aside{width:250px;padding:10px;overflow:auto;border-left:1px solid #333}\
aside h2{font-size:14px;margin:12px 0 4px}.row{display:block;margin:6px 0}\
.hint{color:#999;font-size:12px}#horizon{width:120px;vertical-align:middle}\
.cls{display:flex;align-items:center;gap:6px;margin:2px 0}\
.sw{display:inline-block;width:14px;height:14px;border:1px solid #555}";

fn zlib(bytes: &[u8]) -> Vec<u8> {
    let mut enc = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::new(6));
    // writing into a Vec cannot fail
    enc.write_all(bytes).expect("zlib into memory");
    enc.finish().expect("zlib into memory")
}

/// The ground-truth panel of a nuScenes window: the Occ3D labels of its +1/+2/+3 s keyframes,
/// with their camera masks.
///
/// # Errors
/// A missing or corrupt `labels.npz` (named in the error).
pub fn occ3d_gt_panel(occ_root: &Path, window: &Window) -> Result<ViewerPanel> {
    let [_, f1, f2, f3] = window.gt_paths(occ_root);
    let labels = [f1, f2, f3]
        .iter()
        .map(Occ3dLabels::read)
        .collect::<Result<Vec<_>>>()?;
    let [a, b, c]: [Occ3dLabels; 3] = labels.try_into().expect("three horizons");
    Ok(ViewerPanel {
        name: "ground truth".into(),
        horizons: [a.semantics, b.semantics, c.semantics],
        observed: Some([a.mask_camera, b.mask_camera, c.mask_camera]),
    })
}

/// The ground-truth panel of a SemanticKITTI sample: the SSC targets of its three target frames
/// (invalid voxels are unobserved).
///
/// # Errors
/// A missing or corrupt voxel file (named in the error).
pub fn kitti_gt_panel(layout: &KittiLayout, sample: &KittiSample) -> Result<ViewerPanel> {
    let [a, b, c] = sample.target_frames;
    Ok(ViewerPanel {
        name: "ground truth".into(),
        horizons: [
            layout.read_ssc_target(sample.sequence, a)?,
            layout.read_ssc_target(sample.sequence, b)?,
            layout.read_ssc_target(sample.sequence, c)?,
        ],
        observed: None,
    })
}

/// One forecast file to show, and its panel name.
#[derive(Debug, Clone)]
pub struct ForecastSource {
    /// The panel's name (e.g. the method).
    pub name: String,
    /// A prediction file as `predict` writes it (`semantics`, uint8 `(3, X, Y, Z)`).
    pub path: PathBuf,
}

/// The sample key a prediction file stands for: its stem (a nuScenes sample token), or
/// `SS/FFFFFF` (its folder and stem) on the KITTI grid.
fn key_of_path(path: &Path, grid: ForecastGrid) -> Option<String> {
    let stem = path.file_stem()?.to_str()?.to_owned();
    match grid {
        ForecastGrid::Occ3d => Some(stem),
        ForecastGrid::Kitti => {
            let seq = path.parent()?.file_name()?.to_str()?;
            Some(format!("{seq}/{stem}"))
        }
    }
}

/// The viewer page of one sample: the ground truth from `gt_root` (a nuScenes + Occ3D root,
/// or a SemanticKITTI root) when given, then one panel per forecast file. `sample` is the
/// window's current keyframe token (nuScenes) or `SS/FFFFFF` (KITTI); by default the first
/// file's name gives it, as `predict` names its files.
///
/// # Errors
/// Unreadable or malformed forecast files (named), files of different grids, a sample that
/// starts no forecasting window of the dataset, or missing ground truth.
pub fn forecast_page(
    forecasts: &[ForecastSource],
    gt_root: Option<&Path>,
    sample: Option<&str>,
) -> std::result::Result<ViewerPage, EvalError> {
    let (grid, panels) = forecast_panels(forecasts)?;
    let key = match sample {
        Some(s) => s.to_owned(),
        None => key_of_path(&forecasts[0].path, grid).ok_or_else(|| {
            OccDataError::invalid(
                &forecasts[0].path,
                "cannot tell the sample from this file name",
            )
        })?,
    };
    let Some(root) = gt_root else {
        return Ok(page(forecasts, grid, panels, format!("sample {key}")));
    };
    match grid {
        ForecastGrid::Occ3d => {
            let nusc = load_nuscenes(root)?;
            let window = find_window(&nusc, &key).ok_or_else(|| EvalError::NoSamples {
                reason: format!(
                    "sample {key} is not the current keyframe of a forecasting window \
                     (one with three future keyframes in its scene)"
                ),
                path: root.to_path_buf(),
            })?;
            with_gt(forecasts, root, &window, panels)
        }
        ForecastGrid::Kitti => {
            let bad = || EvalError::NoSamples {
                reason: format!(
                    "sample {key:?} is not SS/FFFFFF with a labelled frame and labelled \
                     targets +10, +20, +30 frames on"
                ),
                path: root.to_path_buf(),
            };
            let (seq, frame) = key.split_once('/').ok_or_else(bad)?;
            let (Ok(seq), Ok(frame)) = (seq.parse::<u32>(), frame.parse::<u32>()) else {
                return Err(bad());
            };
            let layout = KittiLayout::discover(root)?;
            let found = kitti_sequence_samples(&layout, seq)?
                .into_iter()
                .find(|s| s.frame == frame)
                .ok_or_else(bad)?;
            let mut panels = panels;
            panels.insert(0, kitti_gt_panel(&layout, &found)?);
            let subtitle = format!(
                "sequence {seq:02} · sample {key} · ground truth from {}",
                root.display()
            );
            Ok(page(forecasts, grid, panels, subtitle))
        }
    }
}

/// [`forecast_page`] for a nuScenes window the caller already has (the demo report): its
/// ground truth under `occ_root`, then one panel per forecast file (on the Occ3D grid).
///
/// # Errors
/// As [`forecast_page`]; forecasts on the KITTI grid are an error naming the first file.
pub fn window_page(
    forecasts: &[ForecastSource],
    occ_root: &Path,
    window: &Window,
) -> std::result::Result<ViewerPage, EvalError> {
    let (grid, panels) = forecast_panels(forecasts)?;
    if grid != ForecastGrid::Occ3d {
        return Err(OccDataError::invalid(
            &forecasts[0].path,
            "a nuScenes window needs forecasts on the Occ3D grid",
        )
        .into());
    }
    with_gt(forecasts, occ_root, window, panels)
}

/// The Occ3D page of `window`: its ground-truth panel first, then `panels`.
fn with_gt(
    forecasts: &[ForecastSource],
    occ_root: &Path,
    window: &Window,
    mut panels: Vec<ViewerPanel>,
) -> std::result::Result<ViewerPage, EvalError> {
    panels.insert(0, occ3d_gt_panel(occ_root, window)?);
    let subtitle = format!(
        "{} · sample {} · ground truth from {}",
        window.scene_name,
        window.current,
        occ_root.display()
    );
    Ok(page(forecasts, ForecastGrid::Occ3d, panels, subtitle))
}

/// One panel per forecast file, all on one grid.
fn forecast_panels(
    forecasts: &[ForecastSource],
) -> std::result::Result<(ForecastGrid, Vec<ViewerPanel>), EvalError> {
    let Some(first) = forecasts.first() else {
        return Err(EvalError::NoSamples {
            reason: "no forecast file to show".into(),
            path: PathBuf::new(),
        });
    };
    let mut grid = None;
    let mut panels = Vec::new();
    for source in forecasts {
        let (g, horizons) = read_forecast_any(&source.path)?;
        if grid.is_some_and(|prev| prev != g) {
            return Err(OccDataError::invalid(
                &source.path,
                format!(
                    "this forecast is on the {g:?} grid, {} on the {:?} grid",
                    first.path.display(),
                    grid.unwrap_or(g)
                ),
            )
            .into());
        }
        grid = Some(g);
        panels.push(ViewerPanel {
            name: source.name.clone(),
            horizons,
            observed: None,
        });
    }
    Ok((grid.unwrap_or(ForecastGrid::Occ3d), panels))
}

fn page(
    forecasts: &[ForecastSource],
    grid: ForecastGrid,
    panels: Vec<ViewerPanel>,
    subtitle: String,
) -> ViewerPage {
    let names: Vec<&str> = forecasts.iter().map(|f| f.name.as_str()).collect();
    ViewerPage {
        title: format!("forecastocc view: {}", names.join(", ")),
        subtitle,
        grid,
        panels,
    }
}

/// The forecasting window (any split) whose current keyframe is `token`.
fn find_window(nusc: &NuScenes, token: &str) -> Option<Window> {
    [Split::Train, Split::Val, Split::Test]
        .into_iter()
        .find_map(|split| {
            build_windows(nusc, split)
                .ok()?
                .into_iter()
                .find(|w| w.current == token)
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use occ_core::classes::{KITTI_IGNORE, OCC3D_FREE};

    fn data_of(html: &str) -> serde_json::Value {
        let start = html.find("id=\"occ-data\">").expect("data block") + 14;
        let end = start + html[start..].find("</script>").expect("end of data");
        serde_json::from_str(&html[start..end].replace("<\\/", "</")).expect("json")
    }

    fn inflate(b64: &str) -> Vec<u8> {
        use std::io::Read as _;
        let z = base64::engine::general_purpose::STANDARD
            .decode(b64)
            .expect("base64");
        let mut out = Vec::new();
        flate2::read::ZlibDecoder::new(&z[..])
            .read_to_end(&mut out)
            .expect("zlib");
        out
    }

    #[test]
    fn page_is_self_contained_and_round_trips_grids_and_masks() {
        let n = ForecastGrid::Occ3d.num_voxels();
        let mut gt = vec![OCC3D_FREE; n];
        gt[5] = 3;
        gt[6] = 4;
        let mut mask = vec![1u8; n];
        mask[6] = 0;
        let pred = vec![OCC3D_FREE; n];
        let page = ViewerPage {
            title: "t </script><b>".into(),
            subtitle: "s".into(),
            grid: ForecastGrid::Occ3d,
            panels: vec![
                ViewerPanel {
                    name: "ground truth".into(),
                    horizons: [gt.clone(), gt.clone(), gt.clone()],
                    observed: Some([mask.clone(), mask.clone(), mask.clone()]),
                },
                ViewerPanel {
                    name: "pred".into(),
                    horizons: [pred.clone(), gt.clone(), pred],
                    observed: None,
                },
            ],
        };
        let html = page.to_html().expect("html");
        // offline: no external script, style or module is referenced
        assert!(!html.contains("src=\"http") && !html.contains("import "));
        assert!(html.contains("<title>t &lt;/script&gt;&lt;b&gt;</title>"));
        assert!(html.contains("three.js 0.182.0"));
        // the title inside the data block cannot close it early
        assert_eq!(html.matches("</script>").count(), 4);
        let data = data_of(&html);
        assert_eq!(data["title"], "t </script><b>");
        assert_eq!(data["dims"], json!([200, 200, 16]));
        assert_eq!(data["classes"].as_array().expect("classes").len(), 17);
        let g = inflate(data["panels"][0]["frames"][1].as_str().expect("frame"));
        assert_eq!(g.len(), n);
        assert_eq!((g[5], g[6], g[7]), (3, 4 | UNOBSERVED, OCC3D_FREE));
        assert_eq!(data["panels"][0]["masked"], true);
        let p = inflate(data["panels"][1]["frames"][1].as_str().expect("frame"));
        assert_eq!(p, gt);
        // a mostly free grid compresses to almost nothing
        assert!(data["panels"][1]["frames"][0].as_str().expect("f").len() < 4_000);
    }

    #[test]
    fn a_known_window_gives_the_page_of_its_sample() {
        let (data, pred, _) = crate::baselines::oracle_on_a_small_set();
        let nusc = load_nuscenes(data.path()).expect("tables");
        let window = build_windows(&nusc, Split::Val).expect("windows")[0].clone();
        let sources = [ForecastSource {
            name: "future GT".into(),
            path: crate::predictions::prediction_path(pred.path(), &window.current),
        }];
        let known = window_page(&sources, data.path(), &window).expect("window page");
        let found = forecast_page(&sources, Some(data.path()), None).expect("page");
        assert_eq!(known.to_html(), found.to_html());
        assert_eq!(known.panels.len(), 2);
        assert!(known.subtitle.contains(&window.scene_name));
    }

    #[test]
    fn bad_panels_are_refused_with_the_panel_named() {
        let n = ForecastGrid::Kitti.num_voxels();
        let mut grid = vec![0u8; n];
        grid[9] = KITTI_IGNORE;
        let mut page = ViewerPage {
            title: "k".into(),
            subtitle: String::new(),
            grid: ForecastGrid::Kitti,
            panels: vec![ViewerPanel {
                name: "gt".into(),
                horizons: [grid.clone(), grid.clone(), grid.clone()],
                observed: None,
            }],
        };
        let data = data_of(&page.to_html().expect("ignore is fine"));
        let g = inflate(data["panels"][0]["frames"][0].as_str().expect("frame"));
        assert_eq!(g[9], UNOBSERVED, "KITTI ignore = unobserved empty");
        grid[10] = 20;
        page.panels[0].horizons[2] = grid;
        let err = page.to_html().expect_err("class 20");
        assert!(
            err.contains("\"gt\", +3s: voxel 10 holds class 20"),
            "{err}"
        );
        page.panels[0].horizons[1] = vec![0; 5];
        let err = page.to_html().expect_err("short");
        assert!(err.contains("+2s: 5 voxels"), "{err}");
        page.panels.clear();
        assert!(page.to_html().is_err());
    }
}
