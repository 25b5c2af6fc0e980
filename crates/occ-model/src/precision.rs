//! The float precision the model computes in: float32 (the default, and what the official code
//! does: official-spec.md §1 has no half precision anywhere), or float16 / bfloat16 at inference
//! on a GPU (`--precision`).
//!
//! Reduced precision is the stock forward with every float parameter cast
//! ([`Precision::cast_model`]). The rest follows: [`crate::ForecastOcc::encode_images`] casts the
//! images to the weights' dtype, and every tensor the model builds from host data (the camera
//! geometry of the DepthNet MLP, the stereo sampling grid, positional encodings, zero cost
//! volumes) takes the dtype of the activations it meets ([`crate::common::in_dtype_of`]). So no
//! device default is changed, and f32 and f16 models can share a device. The host geometry
//! (frusta, pooling index, `view::geometry_f32`) stays float32 or better; what is reduced is the
//! network's arithmetic and its weights, each op rounding to the narrow type as burn's kernels
//! do on that backend (wgpu: f16 arithmetic in the shader where the adapter has it).
//!
//! The CPU engine's kernels compute in float32 only ([`crate::engine::runs_cpu_kernels`] checks
//! the weights' dtype), so the CLI takes a reduced precision on the GPU kinds only
//! ([`Precision::check_device`]). Training stays float32: casting the weights would train them
//! in f16, without the float32 master copy and loss scaling that mixed-precision training needs.

use std::fmt;
use std::str::FromStr;

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::FloatDType;

use crate::device::{DeviceChoice, DeviceError};

/// A `--precision` value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum Precision {
    /// IEEE float32 throughout (the official arithmetic).
    #[default]
    F32,
    /// IEEE float16 weights and arithmetic.
    F16,
    /// bfloat16 weights and arithmetic (float32's range, 8 bits of mantissa).
    Bf16,
}

impl Precision {
    /// Every value, in the order `--help` lists them.
    pub const ALL: [Self; 3] = [Self::F32, Self::F16, Self::Bf16];

    /// burn's float dtype.
    pub fn dtype(self) -> FloatDType {
        match self {
            Self::F32 => FloatDType::F32,
            Self::F16 => FloatDType::F16,
            Self::Bf16 => FloatDType::BF16,
        }
    }

    /// Whether this is the default float32.
    pub fn is_full(self) -> bool {
        self == Self::F32
    }

    /// `module` with every float parameter (and BatchNorm running statistic) cast to this
    /// precision; float32 returns it as it is.
    ///
    /// Maps the module in place of its running statistics, which burn shares between clones:
    /// cast a freshly loaded model, not a clone of one still in use.
    pub fn cast_model<M: Module>(self, module: M) -> M {
        if self.is_full() {
            return module;
        }
        cast_floats(module, self.dtype())
    }

    /// Whether `device` (`choice`) can run this precision: float32 anywhere; f16 / bf16 on a
    /// GPU kind whose adapter has the type's arithmetic (burn's `supports_dtype`: storage,
    /// conversion and arithmetic).
    ///
    /// # Errors
    /// [`DeviceError::Precision`] naming the device and why.
    pub fn check_device(self, choice: DeviceChoice, device: &Device) -> Result<(), DeviceError> {
        if self.is_full() {
            return Ok(());
        }
        let refuse = |reason: &str| {
            Err(DeviceError::Precision {
                choice,
                precision: self.to_string(),
                reason: reason.to_owned(),
            })
        };
        if choice == DeviceChoice::Cpu {
            return refuse(
                "the CPU engine computes in float32; reduced precision runs on the GPU kinds \
                 (--device gpu, gpu:N or gpu-cpu)",
            );
        }
        if !device.supports_dtype(self.dtype()) {
            return refuse(
                "the adapter has no arithmetic in this type (for f16 Vulkan needs \
                 shaderFloat16; most adapters have no bf16 arithmetic); use f32 or f16",
            );
        }
        Ok(())
    }
}

/// `module` with its float parameters cast to `dtype` (also the f64 reference of the kernel
/// tests, [`crate::tolerance::to_f64`]).
pub fn cast_floats<M: Module>(module: M, dtype: FloatDType) -> M {
    struct Cast(FloatDType);
    impl ModuleMapper for Cast {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let (id, t, mapper) = param.consume();
            Param::from_mapped_value(id, t.cast(self.0), mapper)
        }
    }
    module.map(&mut Cast(dtype))
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::F32 => "f32",
            Self::F16 => "f16",
            Self::Bf16 => "bf16",
        })
    }
}

/// A `--precision` value that is none of the kinds.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown precision {0:?}: expected f32, f16 or bf16")]
pub struct PrecisionParseError(pub String);

impl FromStr for Precision {
    type Err = PrecisionParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "f32" | "fp32" | "float32" => Ok(Self::F32),
            "f16" | "fp16" | "float16" | "half" => Ok(Self::F16),
            "bf16" | "bfloat16" => Ok(Self::Bf16),
            other => Err(PrecisionParseError(other.to_owned())),
        }
    }
}

impl From<Precision> for String {
    fn from(p: Precision) -> Self {
        p.to_string()
    }
}

impl TryFrom<String> for Precision {
    type Error = PrecisionParseError;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_parse_and_print_back() {
        for p in Precision::ALL {
            let text = p.to_string();
            assert_eq!(text.parse::<Precision>().expect(&text), p);
            assert_eq!(Precision::try_from(String::from(p)).expect("back"), p);
        }
        assert_eq!("fp16".parse::<Precision>(), Ok(Precision::F16));
        for bad in ["f8", "", "int8", "f64"] {
            let e = bad.parse::<Precision>().expect_err(bad);
            assert!(e.to_string().contains("expected f32, f16 or bf16"), "{e}");
        }
    }

    #[test]
    fn the_cpu_refuses_reduced_precision_and_takes_f32() {
        let d = Device::flex();
        Precision::F32
            .check_device(DeviceChoice::Cpu, &d)
            .expect("f32 on the CPU");
        for p in [Precision::F16, Precision::Bf16] {
            let e = p
                .check_device(DeviceChoice::Cpu, &d)
                .expect_err("reduced precision on the CPU");
            let text = e.to_string();
            assert!(text.contains(&format!("--precision {p}")), "{text}");
            assert!(text.contains("GPU kinds"), "{text}");
        }
    }

    #[test]
    fn cast_model_casts_every_parameter_and_f32_is_the_identity() {
        let d = Device::flex();
        let cfg = crate::ForecastOccConfig::tiny();
        let model = Precision::F16.cast_model(cfg.init(&d));
        let mut seen = 0usize;
        struct Dtypes<'a>(&'a mut usize);
        impl burn::module::ModuleVisitor for Dtypes<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                assert_eq!(param.val().dtype(), burn::tensor::DType::F16);
                *self.0 += 1;
            }
        }
        model.visit(&mut Dtypes(&mut seen));
        assert!(seen > 100, "only {seen} float parameters visited");
        let same = Precision::F32.cast_model(cfg.init(&d));
        assert_eq!(
            same.final_conv.conv.weight.val().dtype(),
            burn::tensor::DType::F32
        );
    }
}
