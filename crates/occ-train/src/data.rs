//! Training data: host samples, the [`SampleSource`] trait, a deterministic epoch order, a
//! prefetching [`Loader`] (worker threads, one bounded `sync_channel` per worker, consumed
//! round-robin so the batch order is fixed), and [`WindowSource`] over occ-data windows.
//!
//! Spec: official-spec.md §1.2-1.5 (frame roles, input layouts, key ego, `curr2adj`), §4.2-4.3
//! (targets), §8 (pipeline); burn-notes.md §5 (own loader).
//!
//! The order of epoch `e` is a Fisher-Yates shuffle driven by splitmix64 of `(seed, e)`, and the
//! augmentation seed of a sample is a hash of `(seed, e, index)`: a resumed run that restarts
//! epoch `e` at batch `k` sees exactly the batches an uninterrupted run saw.

pub use crate::grid_map::{
    for_each_contained, grid_axes, occ3d_to_grid_axes, resample_labels, upsample_by_containment,
};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use glam::DMat4;
use occ_core::geometry::{mat4_from_rows, mat4_rows, torch_inverse};
use occ_core::grid::VoxelGridSpec;
use occ_data::camera_input::{
    AugMode, CameraInputConfig, FrameSelection, ImageAugConfig, NUM_CAMS, WindowInputs,
    load_window_inputs, semantic_targets, window_depth_targets,
};
use occ_data::nuscenes::{CAMS_FORECASTOCC, NuScenes, Split};
use occ_data::occ3d::read_semantics;
use occ_data::window::Window;
use occ_model::{CameraGeometry, ForecastOccConfig, SampleGeometry};

use crate::data_config::{DataConfig, resolve_version};
use crate::{OccTrainError, Result};

/// One training sample on the host, in the model's layouts.
#[derive(Debug, Clone)]
pub struct Sample {
    /// Context images `[f, n, 3, h, w]`, frames `[t, t-1, t-2, t-3]`.
    pub images: Vec<f32>,
    /// Future images `[horizons, n, 3, h, w]` (stage 2 alignment targets).
    pub future_images: Option<Vec<f32>>,
    /// Geometry.
    pub geometry: SampleGeometry,
    /// Labels `[x, y, z]` in model grid order: `[current, +1 s, +2 s, +3 s]` (stage 1 needs
    /// only the current one).
    pub labels: Vec<Vec<u8>>,
    /// LiDAR depth maps `[n, h, w]` (0 = empty), same frames as `labels`; empty = no depth loss.
    pub depth: Vec<Vec<f32>>,
    /// Per-pixel classes of the current frame's LiDAR points `[n, h, w]`
    /// ([`occ_data::camera_input::semantic_targets`], 255 = none); empty = no image semantic
    /// loss.
    pub semantics: Vec<u8>,
}

/// A host batch.
#[derive(Debug, Clone)]
pub struct HostBatch {
    /// Source indices.
    pub indices: Vec<usize>,
    /// Samples.
    pub samples: Vec<Sample>,
}

/// Anything that can produce training samples.
pub trait SampleSource: Send + Sync {
    /// Number of samples per epoch.
    fn len(&self) -> usize;
    /// True if there are no samples.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Sample `index` with augmentation seed `aug_seed`.
    ///
    /// # Errors
    /// Unreadable or malformed sample files.
    fn get(&self, index: usize, aug_seed: u64) -> Result<Sample>;
    /// The current frame's labels of sample `index` on the model grid (`[x][y][z]`), for the
    /// class statistics of [`crate::class_weights`]. The default loads the whole sample;
    /// sources that can read the labels alone override it.
    ///
    /// # Errors
    /// As [`Self::get`].
    fn current_labels(&self, index: usize) -> Result<Vec<u8>> {
        let sample = self.get(index, 0)?;
        sample
            .labels
            .into_iter()
            .next()
            .ok_or_else(|| OccTrainError::Sample {
                index,
                reason: "the sample has no labels".into(),
            })
    }
}

/// splitmix64.
pub fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A stream id from several words.
pub fn mix(words: &[u64]) -> u64 {
    words
        .iter()
        .fold(0x5EED_u64, |acc, &w| splitmix64(acc ^ splitmix64(w)))
}

/// Sample order of `epoch`: a permutation of `0..len` from `(seed, epoch)`, or `0..len`.
pub fn epoch_order(len: usize, seed: u64, epoch: u64, shuffle: bool) -> Vec<usize> {
    let mut order: Vec<usize> = (0..len).collect();
    if shuffle {
        let mut state = mix(&[seed, epoch, 0x0_5B_u64]);
        for i in (1..len).rev() {
            state = splitmix64(state);
            let j = (state % (i as u64 + 1)) as usize;
            order.swap(i, j);
        }
    }
    order
}

/// Augmentation seed of a sample.
pub fn aug_seed(seed: u64, epoch: u64, index: usize) -> u64 {
    mix(&[seed, epoch, index as u64, 0xA06])
}

/// Batches of an epoch: `ceil(len / batch_size)` (the last one may be short).
pub fn batches_per_epoch(len: usize, batch_size: usize) -> usize {
    len.div_ceil(batch_size.max(1))
}

fn load_batch(
    source: &dyn SampleSource,
    order: &[usize],
    batch: usize,
    batch_size: usize,
    seed: u64,
    epoch: u64,
) -> Result<HostBatch> {
    let start = batch * batch_size;
    let end = (start + batch_size).min(order.len());
    let indices = order[start..end].to_vec();
    let samples = indices
        .iter()
        .map(|&i| source.get(i, aug_seed(seed, epoch, i)))
        .collect::<Result<Vec<_>>>()?;
    Ok(HostBatch { indices, samples })
}

/// Loader settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoaderConfig {
    /// Samples per batch.
    pub batch_size: usize,
    /// Worker threads (0 = load on the calling thread).
    pub workers: usize,
    /// Batches buffered ahead in total.
    pub prefetch: usize,
    /// Shuffle each epoch.
    pub shuffle: bool,
}

/// Loads the batches of one epoch, from batch `start_batch` on, in a fixed order.
pub struct Loader {
    source: Arc<dyn SampleSource>,
    order: Vec<usize>,
    cfg: LoaderConfig,
    seed: u64,
    epoch: u64,
    start_batch: usize,
    next_batch: usize,
    num_batches: usize,
    receivers: Vec<Receiver<Result<HostBatch>>>,
    stop: Arc<AtomicBool>,
    handles: Vec<JoinHandle<()>>,
}

impl Loader {
    /// Starts the workers of `epoch`.
    pub fn new(
        source: Arc<dyn SampleSource>,
        cfg: LoaderConfig,
        seed: u64,
        epoch: u64,
        start_batch: usize,
    ) -> Self {
        let order = epoch_order(source.len(), seed, epoch, cfg.shuffle);
        let num_batches = batches_per_epoch(order.len(), cfg.batch_size);
        let stop = Arc::new(AtomicBool::new(false));
        let mut receivers = Vec::new();
        let mut handles = Vec::new();
        // no more threads than batches left: a large `workers` setting (a flag or a stored
        // config) must not spawn thousands of idle threads; the order does not depend on it
        let workers = cfg.workers.min(num_batches.saturating_sub(start_batch));
        let cap = (cfg.prefetch / workers.max(1)).max(1);
        for w in 0..workers {
            let (tx, rx): (SyncSender<Result<HostBatch>>, _) = sync_channel(cap);
            let source = Arc::clone(&source);
            let order = order.clone();
            let stop = Arc::clone(&stop);
            let handle = std::thread::Builder::new()
                .name(format!("occ-loader-{w}"))
                .spawn(move || {
                    let mut b = start_batch + w;
                    while b < num_batches && !stop.load(Ordering::Relaxed) {
                        let r = load_batch(&*source, &order, b, cfg.batch_size, seed, epoch);
                        if tx.send(r).is_err() {
                            break;
                        }
                        b += workers;
                    }
                });
            match handle {
                Ok(h) => {
                    handles.push(h);
                    receivers.push(rx);
                }
                Err(e) => {
                    log::warn!("could not spawn a loader thread ({e}); loading inline");
                    break;
                }
            }
        }
        Self {
            source,
            order,
            cfg: LoaderConfig { workers, ..cfg },
            seed,
            epoch,
            start_batch,
            next_batch: start_batch,
            num_batches,
            receivers,
            stop,
            handles,
        }
    }

    /// Batches in this epoch.
    pub fn num_batches(&self) -> usize {
        self.num_batches
    }

    /// The next batch, `None` at the end of the epoch.
    pub fn next_batch(&mut self) -> Option<Result<HostBatch>> {
        if self.next_batch >= self.num_batches {
            return None;
        }
        let b = self.next_batch;
        self.next_batch += 1;
        if self.receivers.len() < self.cfg.workers.max(1) {
            // inline (workers = 0 or spawning failed)
            return Some(load_batch(
                &*self.source,
                &self.order,
                b,
                self.cfg.batch_size,
                self.seed,
                self.epoch,
            ));
        }
        let k = self.receivers.len();
        let idx = (b - self.start_batch) % k;
        Some(
            self.receivers[idx]
                .recv()
                .unwrap_or_else(|_| Err(OccTrainError::Loader("worker exited early".into()))),
        )
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // dropping the receivers unblocks workers waiting on a full channel
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

/// A source that returns clones of fixed samples (tests, smoke runs).
#[derive(Debug, Clone)]
pub struct InMemorySource {
    /// The samples.
    pub samples: Vec<Sample>,
}

impl SampleSource for InMemorySource {
    fn len(&self) -> usize {
        self.samples.len()
    }
    fn get(&self, index: usize, _aug_seed: u64) -> Result<Sample> {
        self.samples
            .get(index)
            .cloned()
            .ok_or_else(|| OccTrainError::Sample {
                index,
                reason: "index out of range".into(),
            })
    }
}

// ------------------------------------------------------------------------------------------
// Geometry (official-spec.md §1.5)

/// A row-major `f32` 4x4 matrix of the camera inputs, in f64.
fn m4(rows: &[[f32; 4]; 4]) -> DMat4 {
    mat4_from_rows(&rows.map(|r| r.map(f64::from)))
}

/// The two transforms of `prepare_inputs` (official-spec.md §1.5) in float64, as the official
/// code evaluates them: `sensor2keyego = (inv(keyego2global) · ego2global) · sensor2ego` and
/// `curr2adj = (inv(ego2global_adj · sensor2ego_adj) · ego2global) · sensor2ego`, each `·` a
/// sequential 4-term sum (`bmm`'s small-matrix kernel, as glam's products are), each `inv`
/// `torch.inverse` ([`torch_inverse`]), never a transposition.
#[derive(Debug, Clone, Copy)]
pub struct OfficialTransforms {
    /// `inv(keyego2global)`.
    global2keyego: DMat4,
}

impl OfficialTransforms {
    /// For the key ego pose (frame 0, camera 0).
    pub fn new(keyego2global: &DMat4) -> Self {
        Self {
            global2keyego: torch_inverse(keyego2global),
        }
    }

    /// `sensor2keyego` of a camera with these poses.
    pub fn sensor2keyego(&self, ego2global: &DMat4, sensor2ego: &DMat4) -> DMat4 {
        self.global2keyego * *ego2global * *sensor2ego
    }

    /// `curr2adjsensor`: from camera `(ego2global, sensor2ego)` to the same camera of the
    /// adjacent (older) frame.
    pub fn curr2adj(
        (ego2global, sensor2ego): (&DMat4, &DMat4),
        (ego2global_adj, sensor2ego_adj): (&DMat4, &DMat4),
    ) -> DMat4 {
        torch_inverse(&(*ego2global_adj * *sensor2ego_adj)) * *ego2global * *sensor2ego
    }
}

/// Model geometry of a window: `sensor2keyego[f][n]` and `curr2adj[f][n]` as
/// [`OfficialTransforms`] computes them, with the key ego = frame 0, official camera 0
/// (CAM_FRONT_LEFT), from the float32 poses of the camera inputs (the official loader's
/// `torch.Tensor`s) taken to float64; `curr2adj` is the identity for the last frame. `cams`
/// selects official camera indices.
pub fn window_geometry(
    inputs: &WindowInputs,
    cams: &[usize],
    num_context: usize,
) -> SampleGeometry {
    let transforms = OfficialTransforms::new(&m4(&inputs.ego2globals[inputs.geometry_index(0, 0)]));
    let poses = |f: usize, c: usize| {
        let i = inputs.geometry_index(f, c);
        (m4(&inputs.ego2globals[i]), m4(&inputs.sensor2egos[i]))
    };
    let cam_geom = |f: usize, c: usize| {
        let i = inputs.geometry_index(f, c);
        let (e2g, s2e) = poses(f, c);
        CameraGeometry {
            intrins: inputs.intrins[i].map(|r| r.map(f64::from)),
            post_rot: inputs.post_rots[i].map(|r| r.map(f64::from)),
            post_tran: inputs.post_trans[i].map(f64::from),
            sensor2keyego: mat4_rows(&transforms.sensor2keyego(&e2g, &s2e)),
        }
    };
    SampleGeometry {
        cams: (0..num_context)
            .map(|f| cams.iter().map(|&c| cam_geom(f, c)).collect())
            .collect(),
        curr2adj: (0..num_context)
            .map(|f| {
                cams.iter()
                    .map(|&c| {
                        let adj = if f + 1 < num_context {
                            let (e, s) = poses(f, c);
                            let (ea, sa) = poses(f + 1, c);
                            OfficialTransforms::curr2adj((&e, &s), (&ea, &sa))
                        } else {
                            DMat4::IDENTITY
                        };
                        mat4_rows(&adj)
                    })
                    .collect()
            })
            .collect(),
        bda: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    }
}

/// Samples from occ-data windows: camera inputs ([`load_window_inputs`]), Occ3D semantics of
/// the current and future frames and LiDAR depth targets ([`window_depth_targets`]).
pub struct WindowSource {
    /// The dataset.
    pub nusc: NuScenes,
    /// Windows of the split.
    pub windows: Vec<Window>,
    /// Occ3D root (holding `gts/`).
    pub occ_root: PathBuf,
    /// Camera preprocessing (its `final_dim` must be the model's image size).
    pub camera: CameraInputConfig,
    /// Official camera indices fed to the model (all 6 for the official presets).
    pub cams: Vec<usize>,
    /// The model's voxel grid.
    pub grid: VoxelGridSpec,
    /// Context frames of the model.
    pub num_context: usize,
    /// Load future images, future labels and future depth (stage 2).
    pub with_future: bool,
    /// Random train-time augmentation (else the test transform).
    pub augment: bool,
    /// Compute LiDAR depth targets.
    pub with_depth: bool,
    /// Read the Occ3D labels (the current frame's, and the futures' with `with_future`). Off
    /// for inference, which then needs no `gts/` folder (the nuScenes test split, a
    /// camera-only deployment); [`Sample::labels`] is empty then.
    pub with_labels: bool,
    /// Compute the current frame's per-pixel semantic targets ([`Sample::semantics`]).
    pub with_semantics: bool,
}

/// What a [`WindowSource`] loads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SourceMode {
    /// Future images, labels and depth (stage 2).
    pub with_future: bool,
    /// Random train-time augmentation (else the deterministic test transform).
    pub augment: bool,
    /// LiDAR depth targets.
    pub with_depth: bool,
    /// Occ3D labels ([`WindowSource::with_labels`]; SemanticKITTI sources always read theirs).
    pub with_labels: bool,
    /// Per-pixel semantic targets of the current frame ([`Sample::semantics`]; nuScenes +
    /// Occ3D only).
    pub with_semantics: bool,
}

impl SourceMode {
    /// Inference: the four context frames with the test transform, no labels, no depth (so
    /// neither `gts/` nor the LiDAR files are read).
    pub const INFERENCE: Self = Self {
        with_future: false,
        augment: false,
        with_depth: false,
        with_labels: false,
        with_semantics: false,
    };
}

/// The official input size `(h, w)` = (256, 704) and source width 1600 that the official
/// augmentation ranges were chosen for.
const OFFICIAL_FINAL_W: f64 = 704.0;
const OFFICIAL_SRC_W: f64 = 1600.0;

/// The camera preprocessing of a model with input `image_size = [h, w]` on source images
/// `src_w` pixels wide: [`ImageAugConfig`] with `final_dim = (h, w)` (test transform: scale
/// `w / src_w`, crop the bottom `h` rows, centred in x; `post_rot`/`post_tran` follow from the
/// chosen [`occ_data::camera_input::ImageAug`]) and the official train ranges with the
/// resize offsets scaled by `(w / src_w) / (704 / 1600)`, so the relative zoom range is the
/// official one (for 400x225 -> 64x128: base scale 0.32, offsets (−0.044, 0.080)).
pub fn camera_config(image_size: [usize; 2], src_w: u32) -> CameraInputConfig {
    let [h, w] = image_size;
    let official = ImageAugConfig::default();
    let k = (w as f64 / f64::from(src_w.max(1))) / (OFFICIAL_FINAL_W / OFFICIAL_SRC_W);
    CameraInputConfig {
        aug: ImageAugConfig {
            final_dim: (h as u32, w as u32),
            resize_lim: (official.resize_lim.0 * k, official.resize_lim.1 * k),
            ..official
        },
        norm: Default::default(),
    }
}

impl WindowSource {
    /// The source over the official windows of `split` of the nuScenes + Occ3D set at
    /// `data_root` for a model: its cameras (`data.cams` or the first `num_cams`), image size
    /// ([`camera_config`], source width from the first window's first camera), grid and
    /// context length.
    ///
    /// # Errors
    /// A dataset that does not load, camera indices that do not fit the model.
    pub fn open(
        model_cfg: &ForecastOccConfig,
        data: &DataConfig,
        data_root: &Path,
        split: Split,
        mode: SourceMode,
    ) -> Result<Self> {
        let version = resolve_version(data_root, &data.version)?;
        let (nusc, windows) = open_windows(data_root, &version, split)?;
        let cams = data.cams_or_first(model_cfg.num_cams);
        let repeated = cams.iter().enumerate().any(|(i, c)| cams[..i].contains(c));
        if cams.len() != model_cfg.num_cams || cams.iter().any(|&c| c >= NUM_CAMS) || repeated {
            return Err(OccTrainError::Config(format!(
                "data.cams {cams:?} must hold {} distinct camera indices < {NUM_CAMS}",
                model_cfg.num_cams
            )));
        }
        let src_w = match windows.first() {
            Some(w) => nusc.keyframe(&w.current, CAMS_FORECASTOCC[cams[0]])?.width,
            None => OFFICIAL_SRC_W as u32,
        };
        Ok(Self {
            nusc,
            windows,
            occ_root: data_root.join(&data.occ_dir),
            camera: camera_config(model_cfg.img_view_transformer.image_size, src_w),
            cams,
            grid: model_cfg.img_view_transformer.grid(),
            num_context: model_cfg.num_context(),
            with_future: mode.with_future,
            augment: mode.augment,
            with_depth: mode.with_depth,
            with_labels: mode.with_labels,
            with_semantics: mode.with_semantics,
        })
    }

    fn window(&self, index: usize) -> Result<&Window> {
        self.windows
            .get(index)
            .ok_or_else(|| OccTrainError::Sample {
                index,
                reason: "index out of range".into(),
            })
    }

    fn sample(&self, index: usize, aug_seed: u64) -> Result<Sample> {
        let window = self.window(index)?;
        let mode = if self.augment {
            AugMode::Train { seed: aug_seed }
        } else {
            AugMode::Test
        };
        // the four context frames suffice unless the future images are needed
        let selection = if self.with_future || self.num_context > 4 {
            FrameSelection::Train
        } else {
            FrameSelection::Test
        };
        let inputs = load_window_inputs(&self.nusc, window, selection, mode, &self.camera)?;
        if self.cams.iter().any(|&c| c >= NUM_CAMS) {
            return Err(OccTrainError::Sample {
                index,
                reason: format!("camera index >= {NUM_CAMS} in {:?}", self.cams),
            });
        }
        let (h, w) = (inputs.height, inputs.width);
        let images = frame_images(&inputs, &self.cams, 0..self.num_context);
        let future_images = self
            .with_future
            .then(|| frame_images(&inputs, &self.cams, 4..7));
        let geometry = window_geometry(&inputs, &self.cams, self.num_context);
        let gts = window.gt_paths(&self.occ_root);
        let used = if self.with_future { 4 } else { 1 };
        let labelled = if self.with_labels { used } else { 0 };
        let occ3d = gts[..labelled.max(usize::from(self.with_semantics))]
            .iter()
            .map(read_semantics)
            .collect::<occ_data::Result<Vec<_>>>()?;
        let labels = occ3d[..labelled]
            .iter()
            .map(|s| resample_labels(s, &self.grid))
            .collect();
        let semantics = match (self.with_semantics, occ3d.first()) {
            (true, Some(current)) => {
                let maps = semantic_targets(&self.nusc, &window.current, &inputs, current)?;
                select_cams(&maps, &self.cams, h * w)
            }
            _ => Vec::new(),
        };
        let depth = if self.with_depth {
            let maps = window_depth_targets(&self.nusc, window, &inputs)?;
            maps[..used]
                .iter()
                .map(|m| select_cams(m, &self.cams, h * w))
                .collect()
        } else {
            Vec::new()
        };
        Ok(Sample {
            images,
            future_images,
            geometry,
            labels,
            depth,
            semantics,
        })
    }
}

/// The images of `frames` (window order) for the official camera indices `cams`, `[f, n, 3,
/// h, w]` (the model's layout).
///
/// # Panics
/// If a frame or camera index is out of range of `inputs` (programmer error).
pub fn frame_images(
    inputs: &WindowInputs,
    cams: &[usize],
    frames: std::ops::Range<usize>,
) -> Vec<f32> {
    let plane = 3 * inputs.height * inputs.width;
    let mut out = Vec::with_capacity(frames.len() * cams.len() * plane);
    for f in frames {
        for &c in cams {
            out.extend_from_slice(inputs.image(c, f));
        }
    }
    out
}

/// The inference sample of a window's camera inputs (the official `img_inputs`): the first
/// `num_context` frames' images of the official camera indices `cams` and their geometry
/// ([`window_geometry`]); no labels, no depth.
///
/// # Panics
/// As [`frame_images`].
pub fn sample_from_inputs(inputs: &WindowInputs, cams: &[usize], num_context: usize) -> Sample {
    Sample {
        images: frame_images(inputs, cams, 0..num_context),
        future_images: None,
        geometry: window_geometry(inputs, cams, num_context),
        labels: Vec::new(),
        depth: Vec::new(),
        semantics: Vec::new(),
    }
}

fn select_cams<T: Copy>(maps: &[T], cams: &[usize], plane: usize) -> Vec<T> {
    cams.iter()
        .flat_map(|&c| maps[c * plane..(c + 1) * plane].iter().copied())
        .collect()
}

impl SampleSource for WindowSource {
    fn len(&self) -> usize {
        self.windows.len()
    }
    fn get(&self, index: usize, aug_seed: u64) -> Result<Sample> {
        self.sample(index, aug_seed)
    }
    fn current_labels(&self, index: usize) -> Result<Vec<u8>> {
        let window = self.window(index)?;
        let semantics = read_semantics(self.occ_root.join(&window.current_gt))?;
        Ok(resample_labels(&semantics, &self.grid))
    }
}

/// Opens a nuScenes-layout dataset (`version` folder under `data_root`) and builds the windows
/// of `split`.
///
/// # Errors
/// As [`NuScenes::load`] and [`occ_data::window::build_windows`].
pub fn open_windows(
    data_root: &Path,
    version: &str,
    split: occ_data::nuscenes::Split,
) -> Result<(NuScenes, Vec<Window>)> {
    let nusc = NuScenes::load(data_root, version)?;
    let windows = occ_data::window::build_windows(&nusc, split)?;
    Ok((nusc, windows))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epoch_order_is_a_seeded_permutation() {
        let a = epoch_order(50, 3, 1, true);
        let mut s = a.clone();
        s.sort_unstable();
        assert_eq!(s, (0..50).collect::<Vec<_>>());
        assert_eq!(a, epoch_order(50, 3, 1, true));
        assert_ne!(a, epoch_order(50, 3, 2, true));
        assert_ne!(a, epoch_order(50, 4, 1, true));
        assert_eq!(epoch_order(4, 3, 1, false), vec![0, 1, 2, 3]);
    }

    struct Slow;
    impl SampleSource for Slow {
        fn len(&self) -> usize {
            23
        }
        fn get(&self, index: usize, aug_seed: u64) -> Result<Sample> {
            std::thread::sleep(std::time::Duration::from_millis((index % 3) as u64));
            Ok(Sample {
                images: vec![index as f32, aug_seed as f32],
                future_images: None,
                geometry: SampleGeometry {
                    cams: vec![],
                    curr2adj: vec![],
                    bda: [[0.0; 3]; 3],
                },
                labels: vec![],
                depth: vec![],
                semantics: vec![],
            })
        }
    }

    fn drain(workers: usize, start: usize) -> Vec<Vec<usize>> {
        let cfg = LoaderConfig {
            batch_size: 4,
            workers,
            prefetch: 3,
            shuffle: true,
        };
        let mut l = Loader::new(Arc::new(Slow), cfg, 9, 2, start);
        assert_eq!(l.num_batches(), 6);
        let mut out = Vec::new();
        while let Some(b) = l.next_batch() {
            let b = b.expect("batch");
            assert!(
                b.samples
                    .iter()
                    .zip(&b.indices)
                    .all(|(s, &i)| s.images[0] == i as f32)
            );
            out.push(b.indices);
        }
        out
    }

    #[test]
    fn parallel_loader_keeps_the_order_and_resumes_mid_epoch() {
        let inline = drain(0, 0);
        assert_eq!(inline.len(), 6);
        assert_eq!(inline.iter().map(Vec::len).sum::<usize>(), 23);
        assert_eq!(drain(3, 0), inline);
        assert_eq!(drain(2, 4), inline[4..].to_vec());
        // more workers than batches: one thread per batch, same order
        assert_eq!(drain(100_000, 0), inline);
        assert_eq!(drain(100_000, 5), inline[5..].to_vec());
        // dropping a loader mid-epoch joins its workers
        let cfg = LoaderConfig {
            batch_size: 1,
            workers: 2,
            prefetch: 2,
            shuffle: false,
        };
        let mut l = Loader::new(Arc::new(Slow), cfg, 0, 0, 0);
        assert!(l.next_batch().is_some());
        drop(l);
    }
}
