//! Building blocks shared by several modules: mmcv `ConvModule` (conv, optional BatchNorm,
//! optional activation) in 2D and 3D, the activation enum and a parameter counter that tells
//! learnable parameters from BatchNorm running statistics; a stage clock for per-stage timings.
//!
//! Spec: official-spec.md §2.1 (ConvModule with norm has no conv bias), §6.1 (3D ConvModule names
//! `conv`, `bn`), §12 (state-dict layout; running stats are buffers, not parameters).

use burn::module::{ModuleVisitor, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig, Conv3d, Conv3dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d, PaddingConfig3d};
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid, silu};

/// Wall-clock time per stage: each [`Self::lap`] adds the time since the previous one (or since
/// [`Self::start`]) to a stage's slot.
#[derive(Debug, Clone, Copy)]
pub struct StageClock(std::time::Instant);

impl StageClock {
    /// Starts the clock.
    pub fn start() -> Self {
        Self(std::time::Instant::now())
    }

    /// Adds the seconds since the last lap to `slot` and starts the next lap.
    pub fn lap(&mut self, slot: &mut f64) {
        let now = std::time::Instant::now();
        *slot += (now - self.0).as_secs_f64();
        self.0 = now;
    }
}

/// BatchNorm with PyTorch's training semantics (the official model trains with `nn.BatchNorm*`
/// / SyncBN, official-spec.md §10). Inference (a device without autodiff, or a frozen layer) is
/// burn's own [`BatchNorm::forward`]. In training it differs from burn's in two places:
/// - the running variance moves towards the **unbiased** batch variance (`n / (n - 1)` times the
///   biased one), as PyTorch's does; burn's uses the biased one;
/// - the batch statistics are taken of the input minus a detached per-channel mean. BatchNorm is
///   shift-invariant, so output and gradients are unchanged mathematically; numerically a
///   channel that is constant over the batch (the cost-volume branch of the future lifting sees
///   an all-zero input, §1.7 and §5.4) then normalises to zero, not to the rounding error of its
///   mean divided by `sqrt(eps)`, which made the forecast depth differ from PyTorch's by 1e-4
///   and the 3D gradients by a few per cent (crates/occ-train/tests/training_parity.rs).
pub fn batch_norm<const D: usize>(bn: &BatchNorm, x: Tensor<D>) -> Tensor<D> {
    if !(x.device().is_autodiff() && bn.training.is_enabled()) {
        return bn.forward(x);
    }
    let [c] = bn.gamma.shape().dims();
    let n = x.shape().num_elements() / c.max(1);
    let mut per_channel = [1usize; D];
    per_channel[1] = c;
    let shift = x
        .clone()
        .detach()
        .swap_dims(0, 1)
        .reshape([c, n])
        .mean_dim(1)
        .reshape(per_channel);
    let result = burn::tensor::module::batch_norm_train(
        x - shift.clone(),
        bn.gamma.val(),
        bn.beta.val(),
        bn.epsilon,
    );
    let device = result.mean.device();
    let m = bn.momentum;
    let unbiased = if n > 1 {
        n as f64 / (n - 1) as f64
    } else {
        1.0
    };
    let mean = result.mean.detach() + shift.reshape([c]);
    let running_mean = bn
        .running_mean
        .value_sync()
        .to_device(&device)
        .mul_scalar(1.0 - m)
        .add(mean.mul_scalar(m));
    let running_var = bn
        .running_var
        .value_sync()
        .to_device(&device)
        .mul_scalar(1.0 - m)
        .add(result.variance.detach().mul_scalar(unbiased * m));
    bn.running_mean.update(running_mean.detach());
    bn.running_var.update(running_var.detach());
    result.output
}

/// Activation applied after a conv/BN pair.
#[derive(Config, Debug, Copy, PartialEq)]
pub enum Act {
    /// No activation.
    Identity,
    /// `max(x, 0)`.
    Relu,
    /// Swish / SiLU `x * sigmoid(x)` (mmcv `Swish`).
    Swish,
    /// Logistic sigmoid.
    Sigmoid,
}

impl Act {
    /// Applies the activation element-wise.
    pub fn apply<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Act::Identity => x,
            Act::Relu => relu(x),
            Act::Swish => silu(x),
            Act::Sigmoid => sigmoid(x),
        }
    }
}

/// mmcv `ConvModule` in 2D: `conv` -> optional `bn` -> activation.
#[derive(Module, Debug)]
pub struct ConvModule2d {
    /// The convolution (no bias when followed by a norm, mmcv default).
    pub conv: Conv2d,
    /// Optional BatchNorm2d.
    pub bn: Option<BatchNorm>,
    /// Activation after the norm.
    #[module(skip)]
    pub act: Act,
}

/// Plain settings for [`ConvModule2d`] (derived, not user-facing).
#[derive(Debug, Clone)]
pub struct ConvModule2dSpec {
    /// `[in, out]` channels.
    pub channels: [usize; 2],
    /// Square kernel size.
    pub kernel: usize,
    /// Stride (both axes).
    pub stride: usize,
    /// Dilation (both axes).
    pub dilation: usize,
    /// Groups (`in` for depthwise).
    pub groups: usize,
    /// Padding rule.
    pub padding: PaddingConfig2d,
    /// BatchNorm epsilon, `None` = no norm.
    pub bn_eps: Option<f64>,
    /// Conv bias (mmcv `bias='auto'` = no bias iff a norm follows).
    pub bias: bool,
    /// Activation.
    pub act: Act,
}

impl ConvModule2dSpec {
    /// A conv with mmcv defaults: no bias iff `bn_eps` is set.
    pub fn new(channels: [usize; 2], kernel: usize, bn_eps: Option<f64>, act: Act) -> Self {
        Self {
            channels,
            kernel,
            stride: 1,
            dilation: 1,
            groups: 1,
            padding: PaddingConfig2d::Valid,
            bn_eps,
            bias: bn_eps.is_none(),
            act,
        }
    }
    /// Sets the stride.
    pub fn stride(mut self, s: usize) -> Self {
        self.stride = s;
        self
    }
    /// Sets the groups.
    pub fn groups(mut self, g: usize) -> Self {
        self.groups = g;
        self
    }
    /// Sets the padding rule.
    pub fn padding(mut self, p: PaddingConfig2d) -> Self {
        self.padding = p;
        self
    }
    /// Sets the dilation.
    pub fn dilation(mut self, d: usize) -> Self {
        self.dilation = d;
        self
    }
    /// Forces the conv bias on or off.
    pub fn bias(mut self, b: bool) -> Self {
        self.bias = b;
        self
    }
    /// Builds the module.
    pub fn init(&self, device: &Device) -> ConvModule2d {
        let conv = Conv2dConfig::new(self.channels, [self.kernel, self.kernel])
            .with_stride([self.stride, self.stride])
            .with_dilation([self.dilation, self.dilation])
            .with_groups(self.groups)
            .with_padding(self.padding.clone())
            .with_bias(self.bias)
            .init(device);
        let bn = self.bn_eps.map(|eps| {
            BatchNormConfig::new(self.channels[1])
                .with_epsilon(eps)
                .init(device)
        });
        ConvModule2d {
            conv,
            bn,
            act: self.act,
        }
    }
}

impl ConvModule2d {
    /// # Shapes
    /// - `x`: `[n, in, h, w]` -> `[n, out, h', w']`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.forward_with(&crate::ops::Stock, x)
    }

    /// [`Self::forward`] on `ops` ([`crate::ops`]).
    pub fn forward_with(&self, ops: &impl crate::ops::Ops, x: Tensor<4>) -> Tensor<4> {
        ops.conv2d(&self.conv, self.bn.as_ref(), self.act, x, None)
    }
}

/// mmcv `ConvModule` in 3D: `conv` (k3, symmetric padding) -> optional `bn` -> activation.
#[derive(Module, Debug)]
pub struct ConvModule3d {
    /// The 3D convolution.
    pub conv: Conv3d,
    /// Optional BatchNorm3d.
    pub bn: Option<BatchNorm>,
    /// Activation after the norm.
    #[module(skip)]
    pub act: Act,
}

impl ConvModule3d {
    /// Builds a cubic-kernel 3D ConvModule with symmetric padding `kernel / 2`.
    ///
    /// `bias`: conv bias; `bn_eps`: BatchNorm3d epsilon or no norm.
    pub fn new(
        channels: [usize; 2],
        kernel: usize,
        stride: usize,
        bias: bool,
        bn_eps: Option<f64>,
        act: Act,
        device: &Device,
    ) -> Self {
        assert!(
            kernel % 2 == 1,
            "ConvModule3d: kernel must be odd (got {kernel})"
        );
        let p = kernel / 2;
        let conv = Conv3dConfig::new(channels, [kernel; 3])
            .with_stride([stride; 3])
            .with_padding(PaddingConfig3d::Explicit(p, p, p))
            .with_bias(bias)
            .init(device);
        let bn = bn_eps.map(|eps| {
            BatchNormConfig::new(channels[1])
                .with_epsilon(eps)
                .init(device)
        });
        Self { conv, bn, act }
    }

    /// # Shapes
    /// - `x`: `[n, in, z, y, x]` -> `[n, out, z', y', x']`
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let x = self.conv.forward(x);
        let x = match &self.bn {
            Some(bn) => batch_norm(bn, x),
            None => x,
        };
        self.act.apply(x)
    }
}

/// Parameter tally of a module tree.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ParamCount {
    /// Learnable scalars (weights, biases, BN gamma/beta, embeddings).
    pub learnable: usize,
    /// Non-learnable float buffers (BN `running_mean` / `running_var`).
    pub buffers: usize,
}

/// Names under which burn stores BatchNorm running statistics (last path components).
pub const RUNNING_STAT_NAMES: [&str; 2] = ["running_mean", "running_var"];

#[derive(Default)]
struct Counter {
    path: Vec<String>,
    count: ParamCount,
}

impl ModuleVisitor for Counter {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let n = param.lazy_shape().num_elements();
        let is_buffer = self
            .path
            .last()
            .is_some_and(|p| RUNNING_STAT_NAMES.contains(&p.as_str()));
        if is_buffer {
            self.count.buffers += n;
        } else {
            self.count.learnable += n;
        }
    }
}

/// Counts learnable parameters and BN buffers without initialising lazy parameters.
pub fn count_params<M: Module>(module: &M) -> ParamCount {
    let mut counter = Counter::default();
    module.visit(&mut counter);
    counter.count
}

/// True when `path` (dot-joined module path) names a BatchNorm running statistic.
pub fn is_running_stat(path: &[String]) -> bool {
    path.last()
        .is_some_and(|p| RUNNING_STAT_NAMES.contains(&p.as_str()))
}

/// `t` in the float dtype of `like` (a no-op when they agree). Tensors the model builds from
/// host data (camera geometry for the DepthNet MLP, the stereo sampling grid, positional
/// encodings, zero cost volumes) follow the dtype of the activations they meet, so the same
/// forward runs in f32 or in f64 (the f64 reference of the kernel tests, `crate::tolerance`).
pub fn in_dtype_of<const D: usize, const E: usize>(t: Tensor<D>, like: &Tensor<E>) -> Tensor<D> {
    let dtype = like.dtype();
    if t.dtype() == dtype {
        t
    } else {
        t.cast(burn::tensor::FloatDType::from(dtype))
    }
}

/// Global average pooling `[n, c, h, w] -> [n, c, 1, 1]` (the SE layers of EfficientNet and
/// the ASPP image pooling of the DepthNet, official-spec.md §2.1 and §5.3), as one mean over
/// the flattened `h * w`.
///
/// Not `mean_dim(2).mean_dim(3)`: on burn 0.22.1's wgpu backend (cubecl-wgpu 0.11.3) a sum or
/// mean over a dimension of size 1 of a `conv2d` output (channels-last strides) returns wrong
/// values, rel. error > 1 (crates/occ-train/tests/backend_parity.rs), which an `h = 1` map at
/// the deepest EfficientNet stage of a small input (the `tiny` preset's 32x64 images) hits.
pub fn spatial_mean(x: Tensor<4>) -> Tensor<4> {
    let [n, c, h, w] = x.dims();
    x.reshape([n, c, h * w]).mean_dim(2).reshape([n, c, 1, 1])
}
