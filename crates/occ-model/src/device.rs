//! Where the model runs: the one place that parses `--device` and builds the burn [`Device`].
//!
//! - `cpu` (the default): burn's flex backend, with this crate's CPU engine at inference
//!   ([`crate::Engine`]).
//! - `gpu`: burn's wgpu backend on the adapter wgpu prefers (a high-power GPU first;
//!   `CUBECL_WGPU_DEFAULT_DEVICE` overrides it); `gpu:N`: the N-th discrete GPU.
//! - `gpu-cpu`: wgpu on a software adapter (Mesa's lavapipe), the way CI and a machine without
//!   a GPU run the GPU code path.
//!
//! The GPU kinds need the cargo feature `gpu` (burn `wgpu`, WGSL shaders through Vulkan, Metal or
//! DX12); `gpu-spirv` adds burn's SPIR-V compiler, the faster path on real Vulkan GPUs. A binary
//! built without it answers a GPU kind with [`DeviceError::NotBuilt`], which names the feature and
//! the build command. burn-notes.md §1 (backends); burn 0.22's CUDA backend cannot be built
//! offline (its LLVM bundle is downloaded at build time), so there is no `cuda` kind.

use std::fmt;
use std::str::FromStr;

use burn::prelude::*;

/// The build command of a GPU-enabled CLI.
pub const GPU_BUILD_COMMAND: &str = "cargo build --release -p occ-cli --features gpu";

/// A `--device` value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum DeviceChoice {
    /// burn's flex CPU backend.
    #[default]
    Cpu,
    /// wgpu: the preferred adapter (`None`) or the N-th discrete GPU.
    Gpu(Option<usize>),
    /// wgpu on a software (CPU) adapter such as lavapipe.
    GpuCpu,
}

/// Why a device could not be built.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// A `--device` value that is none of the kinds.
    #[error("unknown device {0:?}: expected cpu, gpu, gpu:N (N = 0, 1, ...) or gpu-cpu")]
    Parse(String),
    /// A GPU kind in a binary built without the `gpu` feature.
    #[error(
        "--device {0} needs a binary built with the cargo feature `gpu` (burn's wgpu backend): \
         {GPU_BUILD_COMMAND}"
    )]
    NotBuilt(DeviceChoice),
    /// A `--precision` the device cannot run (`Precision::check_device` of `crate::precision`).
    #[error("--precision {precision} on --device {choice}: {reason}")]
    Precision {
        /// The device.
        choice: DeviceChoice,
        /// The precision asked for (its `--precision` name: the type lives in
        /// `crate::precision`, which depends on this module, not the other way round).
        precision: String,
        /// Why not.
        reason: String,
    },
    /// wgpu found no such adapter, or could not start it.
    #[error("--device {choice}: {reason}")]
    Unavailable {
        /// The requested device.
        choice: DeviceChoice,
        /// What the backend said.
        reason: String,
    },
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cpu => f.write_str("cpu"),
            Self::Gpu(None) => f.write_str("gpu"),
            Self::Gpu(Some(n)) => write!(f, "gpu:{n}"),
            Self::GpuCpu => f.write_str("gpu-cpu"),
        }
    }
}

impl FromStr for DeviceChoice {
    type Err = DeviceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || DeviceError::Parse(s.to_owned());
        match s.trim() {
            "cpu" => Ok(Self::Cpu),
            "gpu" => Ok(Self::Gpu(None)),
            "gpu-cpu" => Ok(Self::GpuCpu),
            other => other
                .strip_prefix("gpu:")
                .and_then(|n| n.parse::<usize>().ok())
                .map(|n| Self::Gpu(Some(n)))
                .ok_or_else(bad),
        }
    }
}

impl From<DeviceChoice> for String {
    fn from(d: DeviceChoice) -> Self {
        d.to_string()
    }
}

impl TryFrom<String> for DeviceChoice {
    type Error = DeviceError;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl DeviceChoice {
    /// The inference device (add `.autodiff()` for training). A GPU adapter is started here
    /// and checked with one small upload and read-back, so that a missing adapter is this
    /// error and not a panic deep inside the backend later.
    ///
    /// # Errors
    /// [`DeviceError::NotBuilt`] for a GPU kind without the `gpu` feature,
    /// [`DeviceError::Unavailable`] when wgpu cannot start the adapter.
    pub fn device(self) -> Result<Device, DeviceError> {
        match self {
            Self::Cpu => Ok(Device::flex()),
            _ => gpu_device(self),
        }
    }
}

#[cfg(not(feature = "gpu"))]
fn gpu_device(choice: DeviceChoice) -> Result<Device, DeviceError> {
    Err(DeviceError::NotBuilt(choice))
}

#[cfg(feature = "gpu")]
fn gpu_device(choice: DeviceChoice) -> Result<Device, DeviceError> {
    use burn::tensor::DeviceKind;
    let kind = match choice {
        DeviceChoice::Gpu(None) => DeviceKind::DefaultDevice,
        DeviceChoice::Gpu(Some(n)) => DeviceKind::DiscreteGpu(n),
        DeviceChoice::GpuCpu | DeviceChoice::Cpu => DeviceKind::Cpu,
    };
    // wgpu starts lazily and panics on the first operation when it finds no adapter, on its
    // device thread (which says why) and then on this one; the panics are caught and their
    // messages kept for the error instead of printed
    let messages = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
    let sink = std::sync::Arc::clone(&messages);
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let text = payload
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| payload.downcast_ref::<&str>().map(|s| (*s).to_owned()))
            .unwrap_or_else(|| "the wgpu backend panicked".into());
        if let Ok(mut m) = sink.lock() {
            m.push(text);
        }
    }));
    let probe = std::panic::catch_unwind(move || {
        let device = Device::wgpu(kind);
        let x = Tensor::<1>::from_floats([1.0, 2.0, 3.0], &device);
        let back = (x * 2.0).into_data().convert::<f32>().try_into_vec::<f32>();
        (device, back)
    });
    std::panic::set_hook(previous);
    match probe {
        Ok((device, Ok(v))) if v == [2.0, 4.0, 6.0] => Ok(device),
        Ok((_, v)) => Err(DeviceError::Unavailable {
            choice,
            reason: format!("the adapter computed {v:?} for [1, 2, 3] x 2"),
        }),
        Err(_) => {
            let messages = messages.lock().map(|m| m.clone()).unwrap_or_default();
            // the device thread's message names the adapters wgpu found
            let reason = messages
                .iter()
                .find(|m| m.contains("adapter") || m.contains("Adapter"))
                .or_else(|| messages.first())
                .cloned()
                .unwrap_or_else(|| "the wgpu backend panicked".into());
            Err(DeviceError::Unavailable {
                choice,
                reason: format!(
                    "no such GPU adapter, or it could not start ({reason}); `vulkaninfo \
                     --summary` lists the adapters Vulkan sees (gpu-cpu needs Mesa's lavapipe, \
                     Debian package mesa-vulkan-drivers)"
                ),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_parse_and_print_back() {
        for (text, kind) in [
            ("cpu", DeviceChoice::Cpu),
            ("gpu", DeviceChoice::Gpu(None)),
            ("gpu:1", DeviceChoice::Gpu(Some(1))),
            ("gpu-cpu", DeviceChoice::GpuCpu),
        ] {
            assert_eq!(text.parse::<DeviceChoice>().expect(text), kind);
            assert_eq!(kind.to_string(), text);
            // what serde goes through (`into` / `try_from` a string)
            assert_eq!(String::from(kind), text);
            assert_eq!(DeviceChoice::try_from(text.to_owned()).expect("back"), kind);
        }
        for bad in ["cuda", "gpu:", "gpu:x", "gpu:-1", ""] {
            let e = bad.parse::<DeviceChoice>().expect_err(bad);
            assert!(e.to_string().contains("expected cpu, gpu"), "{e}");
        }
        assert_eq!(DeviceChoice::default(), DeviceChoice::Cpu);
        assert!(DeviceChoice::Cpu.device().expect("cpu") == Device::flex());
    }

    #[cfg(not(feature = "gpu"))]
    #[test]
    fn a_gpu_kind_without_the_feature_names_the_build_command() {
        for kind in [DeviceChoice::Gpu(None), DeviceChoice::GpuCpu] {
            let e = kind.device().expect_err("no gpu feature");
            let text = e.to_string();
            assert!(
                text.contains("feature `gpu`") && text.contains(GPU_BUILD_COMMAND),
                "{text}"
            );
        }
    }
}
