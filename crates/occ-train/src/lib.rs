//! Training of ForecastOcc (official-spec.md §4 losses, §10 recipe, §11 paper-vs-code):
//!
//! - [`losses`]: Future State Alignment (official smooth-L1 + cosine, paper Huber-on-norm +
//!   cosine), the occupancy cross-entropy and the LiDAR depth BCE;
//! - [`class_weights`]: optional class weights of the occupancy CE (none officially);
//! - [`optim`]: AdamW with PyTorch semantics, the `forecast_head` x100 parameter group, global
//!   L2-norm gradient clipping and the mmcv warmup + step schedule;
//! - [`ema`]: MEGVII EMA of every float state entry (weights and BatchNorm statistics);
//! - [`checkpoint`]: atomic checkpoints keyed by parameter path, with the resolved config beside
//!   them, and resume from the latest one;
//! - [`grid_map`]: labels onto a model grid and predictions back onto the dataset's grid;
//! - [`data`]: batches, the [`data::BatchSource`] trait, a prefetching loader with worker threads
//!   and the source over occ-data windows;
//! - [`trainer`]: the custom loop for the two official stages and the public [`train`] entry,
//!   with its parts in their own files: `trainer/config.rs` (the training configuration,
//!   [`TrainConfig`]), `batch.rs` (collation of a host batch into the model's input and
//!   targets), `progress.rs` (the progress hooks, [`TrainProgress`], and the step and run
//!   reports), `resume.rs` (a resumed run's settings against the stored run) and `trained.rs`
//!   (loading a trained model from a checkpoint or a run folder);
//! - [`predict`]: inference of a checkpoint over a split into the `eval` prediction layout
//!   (forecasts, or the copy-current baseline), with timings;
//! - [`demo`]: the demo's three training runs (stage 1, ForecastOcc, Naive) in a time budget.
//!
//! burn-notes.md §3 explains why the optimizer, clipping and EMA are our own: burn's clipping
//! is per parameter, it has no EMA, and its optimizer records are keyed by `ParamId`, which a
//! freshly built model does not share; everything here is keyed by the dotted parameter path.

pub mod bench_train;
pub mod checkpoint;
pub mod class_weights;
pub mod data;
pub mod data_config;
pub mod demo;
pub mod ema;
pub mod error;
pub mod grid_map;
pub mod interrupt;
pub mod kitti_data;
pub mod losses;
pub mod optim;
pub mod plot;
pub mod predict;
pub mod state;
pub mod trainer;
pub mod weights;

pub use demo::{DemoKittiTraining, DemoRun, DemoTraining, demo_kitti_training, demo_training};
pub use error::{OccTrainError, Result};
pub use predict::{
    PredictMethod, PredictOptions, PredictSummary, forecast_inputs, predict, predict_copy_current,
    predict_with,
};
pub use trainer::{
    ForecasterChoice, Stage, StopReason, TrainConfig, TrainProgress, TrainSummary, load_trained,
    train,
};
pub use weights::{Architecture, LoadedWeights, WeightsFormat, load_weights};
