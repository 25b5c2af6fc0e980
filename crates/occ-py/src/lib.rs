//! Python bindings (`forecastocc._native`, wrapped by the pure-Python package under
//! `python/forecastocc`): models, the official inference inputs, the real data formats, the
//! official metrics and the synthetic world, with numpy arrays in and out. Every error is a
//! Python exception carrying the Rust message (which names the file and the problem).
//!
//! Layouts follow the official pipeline (official-spec.md §8.3, §1.3): a window's inputs are
//! `imgs` camera-major `[6·F, 3, h, w]` float32 (normalised, the official BGR quirk), and
//! `sensor2egos`, `ego2globals` `[F·6, 4, 4]`, `intrins`, `post_rots` `[F·6, 3, 3]`,
//! `post_trans` `[F·6, 3]` frame-major, cameras in `CAMS_FORECASTOCC` order. Occupancy is
//! uint8 `[x, y, z]` = 200x200x16 on the Occ3D grid (data-formats.md §2.2).

use std::path::PathBuf;

use numpy::ndarray::{Array, ArrayD, IxDyn};
use numpy::{IntoPyArray, PyArrayDyn, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use occ_data::camera_input::{AugMode, FrameSelection, NUM_CAMS, WindowInputs, load_window_inputs};
use occ_data::nuscenes::{CAMS_FORECASTOCC, NuScenes as NuScenesDb, Split, Version};
use occ_data::window::Window;
use occ_eval::evaluate::{Metric, MetricResult};
use occ_eval::metrics::{Confusion, add_forecastocc, add_occ3d};
use occ_model::{Engine, KernelMode};
use occ_train::weights::{Architecture, LoadedWeights, load_weights_cpu};
use occ_train::{PredictMethod, forecast_inputs};
use pyo3::exceptions::{PyIndexError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The Occ3D grid's shape.
const OCC3D_SHAPE: [usize; 3] = [200, 200, 16];

/// A `RuntimeError` with the error and its causes (`outer: cause: ...`).
fn err(e: impl std::error::Error) -> PyErr {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(cause) = source {
        let c = cause.to_string();
        if !text.contains(&c) {
            text.push_str(": ");
            text.push_str(&c);
        }
        source = cause.source();
    }
    PyRuntimeError::new_err(text)
}

fn value_err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn split_of(name: &str) -> PyResult<Split> {
    match name {
        "train" => Ok(Split::Train),
        "val" => Ok(Split::Val),
        "test" => Ok(Split::Test),
        other => Err(value_err(format!(
            "split {other:?}: expected \"train\", \"val\" or \"test\""
        ))),
    }
}

/// A model with its weights, on the CPU.
#[pyclass(module = "forecastocc._native", name = "Model", unsendable)]
struct Model {
    loaded: LoadedWeights,
    /// The loaded model with the CPU engine compiled once ([`occ_model::engine`]).
    engine: Engine,
}

#[pymethods]
impl Model {
    /// Loads weights, recognised by content: a training checkpoint (or run folder), a
    /// burnpack file from `forecastocc import`, or a PyTorch `.pth` such as the official one.
    /// Burnpack and PyTorch files need `preset` or `config` (a TOML model file).
    #[staticmethod]
    #[pyo3(signature = (path, preset=None, config=None, device="cpu", use_ema=true))]
    fn load(
        path: PathBuf,
        preset: Option<String>,
        config: Option<PathBuf>,
        device: &str,
        use_ema: bool,
    ) -> PyResult<Self> {
        if device != "cpu" {
            return Err(value_err(format!(
                "device {device:?}: this build runs on the CPU only (\"cpu\")"
            )));
        }
        let arch = match (preset, config) {
            (Some(_), Some(_)) => {
                return Err(value_err("give preset or config, not both"));
            }
            (Some(p), None) => Some(Architecture::Preset(p)),
            (None, Some(f)) => Some(Architecture::ModelFile(f)),
            (None, None) => None,
        };
        let cfg = arch
            .as_ref()
            .map(Architecture::resolve)
            .transpose()
            .map_err(value_err)?;
        let loaded = load_weights_cpu(&path, cfg.as_ref(), use_ema).map_err(err)?;
        let engine = Engine::new(loaded.model.clone(), KernelMode::Fast);
        Ok(Self { loaded, engine })
    }

    /// The network input size `(h, w)`.
    #[getter]
    fn image_size(&self) -> (usize, usize) {
        let [h, w] = self.loaded.model_config.img_view_transformer.image_size;
        (h, w)
    }

    /// Context frames the model takes (4 for every preset).
    #[getter]
    fn num_context(&self) -> usize {
        self.loaded.model_config.num_context()
    }

    /// The official camera indices (into `CAMS_FORECASTOCC`) the model sees.
    #[getter]
    fn cams(&self) -> Vec<usize> {
        self.cams_used()
    }

    /// Whether the EMA weights were loaded.
    #[getter]
    fn used_ema(&self) -> bool {
        self.loaded.used_ema
    }

    /// The weights' format: `checkpoint`, `burnpack` or `pth`.
    #[getter]
    fn weights_format(&self) -> &'static str {
        match self.loaded.format {
            occ_train::WeightsFormat::Checkpoint => "checkpoint",
            occ_train::WeightsFormat::Burnpack => "burnpack",
            occ_train::WeightsFormat::Pth => "pth",
        }
    }

    /// Forecasts one window: uint8 `(3, 200, 200, 16)` classes for +1/+2/+3 s on the Occ3D
    /// grid (`copy_current=True`: the current-frame prediction repeated). Inputs as
    /// `NuScenes.window_inputs` returns them (see the module docs for the layouts).
    #[pyo3(signature = (imgs, sensor2egos, ego2globals, intrins, post_rots, post_trans, copy_current=false, compat=false))]
    #[allow(clippy::too_many_arguments)]
    fn forecast<'py>(
        &mut self,
        py: Python<'py>,
        imgs: PyReadonlyArrayDyn<'py, f32>,
        sensor2egos: PyReadonlyArrayDyn<'py, f32>,
        ego2globals: PyReadonlyArrayDyn<'py, f32>,
        intrins: PyReadonlyArrayDyn<'py, f32>,
        post_rots: PyReadonlyArrayDyn<'py, f32>,
        post_trans: PyReadonlyArrayDyn<'py, f32>,
        copy_current: bool,
        compat: bool,
    ) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
        let shape = imgs.shape().to_vec();
        let [n_imgs, 3, h, w] = shape[..] else {
            return Err(value_err(format!(
                "imgs has shape {shape:?}, expected (6*F, 3, h, w)"
            )));
        };
        if n_imgs % NUM_CAMS != 0 {
            return Err(value_err(format!(
                "imgs holds {n_imgs} images, not a multiple of the 6 cameras"
            )));
        }
        let frames = n_imgs / NUM_CAMS;
        let mats4 = matrices::<4, 4>("sensor2egos", &sensor2egos, n_imgs)?;
        let egos = matrices::<4, 4>("ego2globals", &ego2globals, n_imgs)?;
        let ks = matrices::<3, 3>("intrins", &intrins, n_imgs)?;
        let rots = matrices::<3, 3>("post_rots", &post_rots, n_imgs)?;
        let trans = vectors::<3>("post_trans", &post_trans, n_imgs)?;
        let inputs = WindowInputs {
            num_frames: frames,
            height: h,
            width: w,
            imgs: imgs.as_array().iter().copied().collect(),
            sensor2egos: mats4,
            ego2globals: egos,
            intrins: ks,
            post_rots: rots,
            post_trans: trans,
            // the augmentation record is not read by the forward (post_rot/post_tran are)
            augs: std::array::from_fn(|_| {
                occ_data::camera_input::ImageAugConfig::default().test_aug(w as u32, h as u32)
            }),
        };
        let method = if copy_current {
            PredictMethod::CopyCurrent
        } else {
            PredictMethod::Forecast
        };
        let cams = self.cams_used();
        let mut cfg = self.loaded.model_config.clone();
        cfg.lift_all_horizons = !compat && self.loaded.model_config.lift_all_horizons;
        // set on every call (not restored afterwards), so no call inherits another's mode
        self.engine.set_lift_all_horizons(cfg.lift_all_horizons);
        let horizons = py
            .detach(|| forecast_inputs(&self.engine, &cfg, &inputs, &cams, method))
            .map_err(err)?;
        let data: Vec<u8> = horizons.concat();
        let array = Array::from_shape_vec(IxDyn(&[3, 200, 200, 16]), data).map_err(err)?;
        Ok(array.into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        let [h, w] = self.loaded.model_config.img_view_transformer.image_size;
        format!(
            "Model({}, {} cameras at {h}x{w}, {} weights)",
            self.loaded.path.display(),
            self.loaded.model_config.num_cams,
            if self.loaded.used_ema { "EMA" } else { "raw" }
        )
    }
}

impl Model {
    fn cams_used(&self) -> Vec<usize> {
        self.loaded
            .data
            .cams_or_first(self.loaded.model_config.num_cams)
    }
}

fn matrices<const R: usize, const C: usize>(
    name: &str,
    a: &PyReadonlyArrayDyn<'_, f32>,
    n: usize,
) -> PyResult<Vec<[[f32; C]; R]>> {
    if a.shape() != [n, R, C] {
        return Err(value_err(format!(
            "{name} has shape {:?}, expected ({n}, {R}, {C}) (frame-major: frame * 6 + camera)",
            a.shape()
        )));
    }
    let v = a.as_array();
    Ok((0..n)
        .map(|i| std::array::from_fn(|r| std::array::from_fn(|c| v[[i, r, c]])))
        .collect())
}

fn vectors<const C: usize>(
    name: &str,
    a: &PyReadonlyArrayDyn<'_, f32>,
    n: usize,
) -> PyResult<Vec<[f32; C]>> {
    if a.shape() != [n, C] {
        return Err(value_err(format!(
            "{name} has shape {:?}, expected ({n}, {C})",
            a.shape()
        )));
    }
    let v = a.as_array();
    Ok((0..n).map(|i| std::array::from_fn(|c| v[[i, c]])).collect())
}

/// A nuScenes-layout dataset root (`v1.0-*` tables, `samples/`, optionally `gts/`).
#[pyclass(module = "forecastocc._native", name = "NuScenes", unsendable)]
struct NuScenes {
    root: PathBuf,
    db: NuScenesDb,
}

fn window_dict<'py>(py: Python<'py>, w: &Window) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("scene", &w.scene_name)?;
    d.set_item("current", &w.current)?;
    d.set_item("past", w.past.to_vec())?;
    d.set_item("future", w.future.to_vec())?;
    d.set_item("current_gt", w.current_gt.to_string_lossy())?;
    d.set_item(
        "future_gt",
        w.future_gt
            .iter()
            .map(|p| p.to_string_lossy().into_owned())
            .collect::<Vec<_>>(),
    )?;
    Ok(d)
}

#[pymethods]
impl NuScenes {
    /// Opens the first version folder found (trainval, mini, test), or `version`.
    #[new]
    #[pyo3(signature = (root, version=None))]
    fn new(root: PathBuf, version: Option<String>) -> PyResult<Self> {
        let version = match version {
            Some(v) => v,
            None => Version::find(&root)
                .map(|v| v.as_str().to_string())
                .ok_or_else(|| {
                    value_err(format!(
                        "no nuScenes version folder ({}) under {}",
                        Version::all_names(),
                        root.display()
                    ))
                })?,
        };
        let db = NuScenesDb::load(&root, &version).map_err(err)?;
        Ok(Self { root, db })
    }

    /// The official forecasting windows of a split (data-formats.md §2.6), each a dict with
    /// `scene`, `current`, `past`, `future` (sample tokens) and the GT paths.
    #[pyo3(signature = (split="val"))]
    fn windows<'py>(&self, py: Python<'py>, split: &str) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let ws = occ_data::window::build_windows(&self.db, split_of(split)?).map_err(err)?;
        ws.iter().map(|w| window_dict(py, w)).collect()
    }

    /// The camera inputs of window `index` of `split` as the official test pipeline prepares
    /// them for a network input of `image_size = (h, w)` (resize, bottom crop, mmcv
    /// normalisation with the BGR quirk): a dict of numpy arrays `imgs`, `sensor2egos`,
    /// `ego2globals`, `intrins`, `post_rots`, `post_trans` (the four context frames), the
    /// keyword arguments of `Model.forecast`.
    #[pyo3(signature = (index, split="val", image_size=(256, 704)))]
    fn window_inputs<'py>(
        &self,
        py: Python<'py>,
        index: usize,
        split: &str,
        image_size: (usize, usize),
    ) -> PyResult<Bound<'py, PyDict>> {
        let ws = occ_data::window::build_windows(&self.db, split_of(split)?).map_err(err)?;
        let window = ws.get(index).ok_or_else(|| {
            PyIndexError::new_err(format!(
                "window {index} of split {split}: it has {} windows",
                ws.len()
            ))
        })?;
        let src_w = self
            .db
            .keyframe(&window.current, CAMS_FORECASTOCC[0])
            .map_err(err)?
            .width;
        let camera = occ_train::data::camera_config([image_size.0, image_size.1], src_w);
        let inputs = py
            .detach(|| {
                load_window_inputs(
                    &self.db,
                    window,
                    FrameSelection::Test,
                    AugMode::Test,
                    &camera,
                )
            })
            .map_err(err)?;
        let n = inputs.num_frames * NUM_CAMS;
        let d = PyDict::new(py);
        let arr = |shape: &[usize], data: Vec<f32>| -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
            Ok(ArrayD::from_shape_vec(IxDyn(shape), data)
                .map_err(err)?
                .into_pyarray(py))
        };
        let flat4 = |m: &[[[f32; 4]; 4]]| m.iter().flatten().flatten().copied().collect();
        let flat3 = |m: &[[[f32; 3]; 3]]| m.iter().flatten().flatten().copied().collect();
        d.set_item(
            "imgs",
            arr(&[n, 3, inputs.height, inputs.width], inputs.imgs.clone())?,
        )?;
        d.set_item("sensor2egos", arr(&[n, 4, 4], flat4(&inputs.sensor2egos))?)?;
        d.set_item("ego2globals", arr(&[n, 4, 4], flat4(&inputs.ego2globals))?)?;
        d.set_item("intrins", arr(&[n, 3, 3], flat3(&inputs.intrins))?)?;
        d.set_item("post_rots", arr(&[n, 3, 3], flat3(&inputs.post_rots))?)?;
        d.set_item(
            "post_trans",
            arr(
                &[n, 3],
                inputs.post_trans.iter().flatten().copied().collect(),
            )?,
        )?;
        Ok(d)
    }

    /// The dataset root.
    #[getter]
    fn root(&self) -> PathBuf {
        self.root.clone()
    }
}

fn occ_array<'py>(py: Python<'py>, data: Vec<u8>) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
    Ok(ArrayD::from_shape_vec(IxDyn(&OCC3D_SHAPE), data)
        .map_err(err)?
        .into_pyarray(py))
}

/// Reads an Occ3D `labels.npz`: a dict of uint8 `(200, 200, 16)` arrays `semantics`,
/// `mask_lidar`, `mask_camera`.
#[pyfunction]
fn read_occ3d<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let labels = occ_data::occ3d::Occ3dLabels::read(&path).map_err(err)?;
    let d = PyDict::new(py);
    d.set_item("semantics", occ_array(py, labels.semantics)?)?;
    d.set_item("mask_lidar", occ_array(py, labels.mask_lidar)?)?;
    d.set_item("mask_camera", occ_array(py, labels.mask_camera)?)?;
    Ok(d)
}

/// Reads one SemanticKITTI voxel frame (SSC layout, 256 x 256 x 32, C order): `path` is a
/// `voxels/` folder with `frame`, or one of the frame's files (`000005.bin`, `.label`, ...)
/// with `frame=None`. Returns a dict with `occupancy` (uint8 0/1, the `.bin` input) and, when
/// the files exist, `labels` (uint16 raw SemanticKITTI ids), `invalid`, `occluded` (uint8 0/1)
/// and `ssc` (uint8 classes 0..=19 with 255 where invalid: the evaluation target).
#[pyfunction]
#[pyo3(signature = (path, frame=None))]
fn read_semantickitti_voxels<'py>(
    py: Python<'py>,
    path: PathBuf,
    frame: Option<u32>,
) -> PyResult<Bound<'py, PyDict>> {
    let (dir, frame) = match frame {
        Some(f) => (path, f),
        None => {
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            let f = stem.parse::<u32>().map_err(|_| {
                value_err(format!(
                    "{}: pass a voxels/ folder with frame=N, or a frame file such as 000005.bin",
                    path.display()
                ))
            })?;
            (path.parent().map(PathBuf::from).unwrap_or_default(), f)
        }
    };
    let voxels = occ_data::kitti::VoxelFrame::read(&dir, frame).map_err(err)?;
    let shape = occ_core::VoxelGridSpec::KITTI.dims;
    let bits = |b: &[bool]| -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
        Ok(
            ArrayD::from_shape_vec(IxDyn(&shape), b.iter().map(|&x| u8::from(x)).collect())
                .map_err(err)?
                .into_pyarray(py),
        )
    };
    let d = PyDict::new(py);
    d.set_item("occupancy", bits(&voxels.occupancy)?)?;
    if let Some(labels) = &voxels.labels {
        let a = ArrayD::from_shape_vec(IxDyn(&shape), labels.clone()).map_err(err)?;
        d.set_item("labels", a.into_pyarray(py))?;
    }
    if let Some(invalid) = &voxels.invalid {
        d.set_item("invalid", bits(invalid)?)?;
    }
    if let Some(occluded) = &voxels.occluded {
        d.set_item("occluded", bits(occluded)?)?;
    }
    if let Some(ssc) = voxels.ssc_target() {
        let a = ArrayD::from_shape_vec(IxDyn(&shape), ssc).map_err(err)?;
        d.set_item("ssc", a.into_pyarray(py))?;
    }
    Ok(d)
}

/// Accumulates the dataset-level confusion of one convention over samples, like the official
/// metric code (scores come from the summed confusion, not a mean over samples).
#[pyclass(module = "forecastocc._native", name = "Evaluator")]
struct Evaluator {
    metric: Metric,
    confusions: [Confusion; 3],
    samples: usize,
    /// Horizons per sample (3, or 1 for `(200, 200, 16)` samples), fixed by the first `add`.
    horizons: Option<usize>,
}

fn metric_of(convention: &str) -> PyResult<Metric> {
    match convention {
        "official" => Ok(Metric::Official),
        "occ3d" => Ok(Metric::Occ3d),
        other => Err(value_err(format!(
            "convention {other:?}: expected \"official\" (ForecastOcc: full volume, absent classes \
             count 0) or \"occ3d\" (mask_camera voxels, nanmean)"
        ))),
    }
}

fn flat_u8(name: &str, a: &PyReadonlyArrayDyn<'_, u8>) -> PyResult<(Vec<usize>, Vec<u8>)> {
    let shape = a.shape().to_vec();
    let ok = match shape.len() {
        3 => shape[..] == OCC3D_SHAPE,
        4 => shape[0] == 3 && shape[1..] == OCC3D_SHAPE,
        _ => false,
    };
    if !ok {
        return Err(value_err(format!(
            "{name} has shape {shape:?}, expected (3, 200, 200, 16) for +1/+2/+3 s or \
             (200, 200, 16)"
        )));
    }
    Ok((shape, a.as_array().iter().copied().collect()))
}

#[pymethods]
impl Evaluator {
    #[new]
    #[pyo3(signature = (convention="official"))]
    fn new(convention: &str) -> PyResult<Self> {
        let metric = metric_of(convention)?;
        Ok(Self {
            metric,
            confusions: std::array::from_fn(|_| Confusion::new(18)),
            samples: 0,
            horizons: None,
        })
    }

    /// Adds one sample: `pred` and `gt` uint8 `(3, 200, 200, 16)` (+1/+2/+3 s) or
    /// `(200, 200, 16)` (scored as +1 s only; one evaluator takes one kind); `mask` (the
    /// targets' `mask_camera`, same shape)
    /// is required by the occ3d convention and ignored by the official one. A refused sample
    /// changes nothing.
    #[pyo3(signature = (pred, gt, mask=None))]
    fn add(
        &mut self,
        pred: PyReadonlyArrayDyn<'_, u8>,
        gt: PyReadonlyArrayDyn<'_, u8>,
        mask: Option<PyReadonlyArrayDyn<'_, u8>>,
    ) -> PyResult<()> {
        let (ps, p) = flat_u8("pred", &pred)?;
        let (gs, g) = flat_u8("gt", &gt)?;
        if ps != gs {
            return Err(value_err(format!(
                "pred {ps:?} and gt {gs:?} differ in shape"
            )));
        }
        let m = match (&mask, self.metric) {
            (Some(m), _) => {
                let (ms, m) = flat_u8("mask", m)?;
                if ms != gs {
                    return Err(value_err(format!(
                        "mask {ms:?} and gt {gs:?} differ in shape"
                    )));
                }
                Some(m)
            }
            (None, Metric::Occ3d) => {
                return Err(value_err("the occ3d convention needs mask (mask_camera)"));
            }
            (None, _) => None,
        };
        let n = OCC3D_SHAPE.iter().product::<usize>();
        let horizons = p.len() / n;
        if let Some(seen) = self.horizons
            && seen != horizons
        {
            return Err(value_err(format!(
                "this evaluator holds samples of {seen} horizon(s); got {horizons}"
            )));
        }
        // checked before anything is counted, so a refused sample leaves the totals as they were
        let classes = u8::try_from(self.confusions[0].num_classes).unwrap_or(u8::MAX);
        if let Some(bad) = p.iter().chain(&g).find(|&&c| c >= classes) {
            return Err(value_err(format!(
                "class {bad} outside 0..{classes} (17 = free)"
            )));
        }
        self.horizons = Some(horizons);
        for h in 0..horizons {
            let r = h * n..(h + 1) * n;
            match (&m, self.metric) {
                (Some(m), Metric::Occ3d) => {
                    add_occ3d(&mut self.confusions[h], &g[r.clone()], &p[r.clone()], &m[r])
                }
                _ => add_forecastocc(&mut self.confusions[h], &g[r.clone()], &p[r]),
            }
            .map_err(value_err)?;
        }
        self.samples += 1;
        Ok(())
    }

    /// The scores so far: a dict with the keys of `forecastocc eval`'s metrics.json
    /// (`+1s_miou`, `+1s_iou`, `+1s_precision`, `+1s_recall`, `+1s_iou_<class>`, ... in %).
    fn result<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let result = MetricResult::from_confusions(self.metric, self.confusions.clone());
        let d = PyDict::new(py);
        // only the horizons the samples held (`+1s_` alone for (200, 200, 16) samples)
        let shown: Vec<String> = (1..=self.horizons.unwrap_or(3))
            .map(|h| format!("+{h}s_"))
            .collect();
        for (k, v) in result.flat() {
            if shown.iter().any(|p| k.starts_with(p.as_str())) {
                d.set_item(k, v)?;
            }
        }
        d.set_item("samples", self.samples)?;
        Ok(d)
    }
}

/// Writes a synthetic nuScenes v1.0 + Occ3D set (the real formats) under `out`; returns the
/// number of scenes written.
#[pyfunction]
#[pyo3(signature = (out, scenes=2, keyframes=12, seed=0, image_size=(400, 225)))]
fn write_nuscenes(
    py: Python<'_>,
    out: PathBuf,
    scenes: usize,
    keyframes: usize,
    seed: u64,
    image_size: (u32, u32),
) -> PyResult<usize> {
    let cfg = occ_synth::NuScenesSynthConfig {
        seed,
        num_scenes: scenes,
        keyframes_per_scene: keyframes,
        image_size,
        ..Default::default()
    };
    py.detach(|| occ_synth::write_nuscenes(&cfg, &out, &indicatif::ProgressBar::hidden()))
        .map_err(err)?;
    Ok(scenes)
}

/// The model presets `Model.load(..., preset=...)` accepts.
#[pyfunction]
fn presets() -> Vec<&'static str> {
    occ_model::PRESET_NAMES.to_vec()
}

/// The Occ3D class names, index = class id (17 = free).
#[pyfunction]
fn class_names() -> Vec<&'static str> {
    occ_core::classes::OCC3D_CLASS_NAMES.to_vec()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Model>()?;
    m.add_class::<NuScenes>()?;
    m.add_class::<Evaluator>()?;
    m.add_function(wrap_pyfunction!(read_occ3d, m)?)?;
    m.add_function(wrap_pyfunction!(read_semantickitti_voxels, m)?)?;
    m.add_function(wrap_pyfunction!(write_nuscenes, m)?)?;
    m.add_function(wrap_pyfunction!(presets, m)?)?;
    m.add_function(wrap_pyfunction!(class_names, m)?)?;
    m.add("CAMS", CAMS_FORECASTOCC.to_vec())?;
    Ok(())
}
