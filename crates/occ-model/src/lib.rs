//! The ForecastOcc network on burn 0.22: EfficientNet-B3 + SECONDFPN image encoder, the
//! forecasting module (or the Naive baseline), the BEVStereo view transformer with precomputed-
//! index voxel pooling, CustomResNet3D + LSSFPN3D and the semantic occupancy head.
//!
//! Field names are the official state-dict names (official-spec.md §12, STYLE.md §2.3) so that the
//! official checkpoint imports with a short remap table. Spec: `shared/spec/official-spec.md`
//! §1-7, §11-12.

pub mod backbone {
    //! Image backbones (official-spec.md §2.1).
    pub mod efficientnet;
}
pub mod bench;
pub mod common;
pub mod config;
pub mod config_file;
pub mod current;
pub mod device;
pub mod engine;
pub mod flops;
pub mod forecast;
pub mod forecastocc;
pub mod head;
pub mod import;
pub mod kernels;
pub mod neck {
    //! Image necks (official-spec.md §2.2).
    pub mod second_fpn;
}
pub mod ops;
pub mod precision;
pub mod streaming;
pub mod summary;
pub mod tolerance;
pub mod view;
pub mod voxel {
    //! 3D blocks (official-spec.md §6).
    pub mod fpn3d;
    pub mod resnet3d;
}

pub use common::{ParamCount, count_params};
pub use config::{ForecastOccConfig, PRESET_NAMES};
pub use config_file::ConfigError;
pub use current::CurrentOutput;
pub use device::{DeviceChoice, DeviceError};
pub use engine::{CpuForecastOcc, Engine, KernelMode};
pub use forecastocc::{
    EncodedFrames, EncodedImages, ForecastOcc, ForecastOccInput, ForecastOccOutput, ForwardMode,
    SampleGeometry, StageTimes, synthetic_input,
};
pub use precision::Precision;
pub use streaming::{StreamError, StreamingForecaster};
pub use summary::{ModelSummaryError, model_summary};
pub use view::CameraGeometry;
