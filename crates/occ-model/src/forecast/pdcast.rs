//! **PDCast (reconstructed)**: the paper's second baseline forecaster, rebuilt from
//! `shared/spec/pdcast-reconstructed.md` because PDcast's own method section could not be read.
//! Every design choice below is that spec's, with its assumption ids (A1-A12):
//! 1. temporal pre-aggregation, once for all horizons (§3.3 step 1, A1/A2): per camera and
//!    pixel the four frames `[t-3 | t-2 | t-1 | t]` concatenated along channels, LayerNorm over
//!    the `4c` values, a bias-free Linear to the stack width;
//! 2. per horizon a stack of Swin blocks with its own weights (step 2, A3-A8): W-MSA in even
//!    blocks, SW-MSA (cyclic shift by `w / 2`, region mask of -100) in odd ones, windows of
//!    `w x w` tokens over each camera's map zero-padded at the bottom and right to multiples of
//!    `w` (padded tokens are not masked), a learnt relative position bias table `((2w-1)^2,
//!    heads)`, pre-norm residual attention and a GELU MLP (ratio 4, exact erf GELU), no dropout
//!    or drop-path;
//! 3. per horizon an output head, LayerNorm + Linear to the interface width, with no residual
//!    (step 3, A9); deep supervision on the final output only (A10).
//!
//! Cameras never share a window: each camera's map is its own batch item (§5 question 7).
//! At the defaults (width 256, 8 heads, 6 blocks, window 7) the module has 14,703,120
//! parameters (§4.1). Initialisation (A12): burn's default Linear init (PyTorch's), LayerNorm
//! 1 / 0, the bias table from a normal of std 0.02 (the spec's truncated normal at 2 std cuts
//! 5 % of the draws; not reproduced).
//!
//! Spec: pdcast-reconstructed.md §3.3 (module), §3.4 (assumptions), §4.1 (parameter count);
//! official-spec.md §1.7 (the forecaster interface).

use burn::module::Param;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::{gelu, softmax};

use super::ForecastOutput;

/// The name tables, reports and `--help` use for this baseline.
pub const PDCAST_NAME: &str = "PDCast (reconstructed)";

/// Added to attention logits of token pairs from different regions of a shifted window.
const SHIFT_MASK_VALUE: f64 = -100.0;

/// Configuration of [`PdcastForecaster`] (defaults: pdcast-reconstructed.md §3.3).
#[derive(Config, Debug)]
pub struct PdcastConfig {
    /// Interface width `c` (the neck's channels).
    #[config(default = 256)]
    pub embed_dims: usize,
    /// Width of the Swin stacks (A5; 256 = the interface width).
    #[config(default = 256)]
    pub width: usize,
    /// Attention heads (A5).
    #[config(default = 8)]
    pub num_heads: usize,
    /// Swin blocks per horizon (A6).
    #[config(default = 6)]
    pub depth: usize,
    /// Window side `w` (A4).
    #[config(default = 7)]
    pub window: usize,
    /// MLP hidden width / stack width.
    #[config(default = 4)]
    pub mlp_ratio: usize,
    /// Context frames (past + current) aggregated.
    #[config(default = 4)]
    pub num_context: usize,
    /// Forecast horizons (one stack each).
    #[config(default = 3)]
    pub num_future_frames: usize,
    /// LayerNorm epsilon.
    #[config(default = 1e-5)]
    pub ln_eps: f64,
}

/// Window multi-head self-attention with a relative position bias.
#[derive(Module, Debug)]
pub struct WindowAttention {
    /// `[Q | K | V]` projection, with bias.
    pub qkv: Linear,
    /// Output projection, with bias.
    pub proj: Linear,
    /// `[(2w - 1)^2, heads]`.
    pub relative_position_bias_table: Param<Tensor<2>>,
    /// Heads.
    pub num_heads: usize,
    /// Window side.
    pub window: usize,
}

/// The GELU MLP of a Swin block.
#[derive(Module, Debug)]
pub struct SwinMlp {
    /// `width -> ratio * width`.
    pub fc1: Linear,
    /// `ratio * width -> width`.
    pub fc2: Linear,
}

/// One Swin block (pre-norm attention and MLP, both residual).
#[derive(Module, Debug)]
pub struct SwinBlock {
    /// Before the attention.
    pub norm1: LayerNorm,
    /// (S)W-MSA.
    pub attn: WindowAttention,
    /// Before the MLP.
    pub norm2: LayerNorm,
    /// The MLP.
    pub mlp: SwinMlp,
    /// Cyclic shift of the windows (odd blocks).
    pub shifted: bool,
}

/// One horizon's blocks.
#[derive(Module, Debug)]
pub struct SwinStack {
    /// `depth` blocks, W-MSA and SW-MSA alternating.
    pub blocks: Vec<SwinBlock>,
}

/// One horizon's output head.
#[derive(Module, Debug)]
pub struct OutputHead {
    /// LayerNorm over the stack width.
    pub norm: LayerNorm,
    /// `width -> embed_dims`, with bias.
    pub proj: Linear,
}

/// The reconstructed PDCast forecaster (see the module docs).
#[derive(Module, Debug)]
pub struct PdcastForecaster {
    /// LayerNorm over the `num_context * embed_dims` concatenation.
    pub merge_norm: LayerNorm,
    /// Bias-free `num_context * embed_dims -> width`.
    pub merge: Linear,
    /// One stack per horizon.
    pub stacks: Vec<SwinStack>,
    /// One output head per horizon.
    pub heads: Vec<OutputHead>,
    /// Context frames.
    pub num_context: usize,
}

impl PdcastConfig {
    /// Builds the module.
    ///
    /// # Panics
    /// If the width is not a multiple of the heads, or a count is zero (a programmer error;
    /// model files are checked before, `ForecastOccConfig::validate`).
    pub fn init(&self, device: &Device) -> PdcastForecaster {
        let (c, w) = (self.width, self.window);
        assert!(
            self.num_heads > 0 && c.is_multiple_of(self.num_heads),
            "PdcastConfig: width {c} must be a multiple of num_heads {}",
            self.num_heads
        );
        assert!(
            w > 0 && self.num_context > 0,
            "PdcastConfig: window and num_context must be positive"
        );
        let ln = |d: usize| {
            LayerNormConfig::new(d)
                .with_epsilon(self.ln_eps)
                .init(device)
        };
        let block = |i: usize| SwinBlock {
            norm1: ln(c),
            attn: WindowAttention {
                qkv: LinearConfig::new(c, 3 * c).init(device),
                proj: LinearConfig::new(c, c).init(device),
                relative_position_bias_table: Param::from_tensor(Tensor::random(
                    [(2 * w - 1) * (2 * w - 1), self.num_heads],
                    Distribution::Normal(0.0, 0.02),
                    device,
                )),
                num_heads: self.num_heads,
                window: w,
            },
            norm2: ln(c),
            mlp: SwinMlp {
                fc1: LinearConfig::new(c, self.mlp_ratio * c).init(device),
                fc2: LinearConfig::new(self.mlp_ratio * c, c).init(device),
            },
            shifted: i % 2 == 1,
        };
        let cat = self.num_context * self.embed_dims;
        PdcastForecaster {
            merge_norm: ln(cat),
            merge: LinearConfig::new(cat, c).with_bias(false).init(device),
            stacks: (0..self.num_future_frames)
                .map(|_| SwinStack {
                    blocks: (0..self.depth).map(block).collect(),
                })
                .collect(),
            heads: (0..self.num_future_frames)
                .map(|_| OutputHead {
                    norm: ln(c),
                    proj: LinearConfig::new(c, self.embed_dims).init(device),
                })
                .collect(),
            num_context: self.num_context,
        }
    }
}

/// `roll(x, shift, dim)` as `torch.roll`: `out[i] = x[(i - shift) mod n]`.
fn roll<const D: usize>(x: Tensor<D>, shift: isize, dim: usize) -> Tensor<D> {
    let n = x.dims()[dim];
    let s = shift.rem_euclid(n as isize) as usize;
    if s == 0 {
        return x;
    }
    Tensor::cat(
        vec![x.clone().narrow(dim, n - s, s), x.narrow(dim, 0, n - s)],
        dim,
    )
}

/// Zero-pads `[b, h, w, c]` at the bottom and right to `[b, hp, wp, c]`.
fn pad_bottom_right(x: Tensor<4>, hp: usize, wp: usize) -> Tensor<4> {
    let [b, h, w, c] = x.dims();
    let device = x.device();
    let x = if hp > h {
        let z = crate::common::in_dtype_of(Tensor::zeros([b, hp - h, w, c], &device), &x);
        Tensor::cat(vec![x, z], 1)
    } else {
        x
    };
    if wp > w {
        let z = crate::common::in_dtype_of(Tensor::zeros([b, hp, wp - w, c], &device), &x);
        Tensor::cat(vec![x, z], 2)
    } else {
        x
    }
}

/// `index[i * n + j]` into the bias table for tokens `i`, `j` of a `w x w` window (row-major):
/// `(dr + w - 1) * (2w - 1) + (dc + w - 1)` with `d = coord_i - coord_j`.
fn relative_position_index(w: usize) -> Vec<i64> {
    let n = w * w;
    let span = 2 * w as i64 - 1;
    let mut idx = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            let dr = (i / w) as i64 - (j / w) as i64 + w as i64 - 1;
            let dc = (i % w) as i64 - (j % w) as i64 + w as i64 - 1;
            idx.push(dr * span + dc);
        }
    }
    idx
}

/// The shifted-window mask `[windows, n, n]` (0 or [`SHIFT_MASK_VALUE`]) on a padded
/// `hp x wp` grid: regions `[0, p - w)`, `[p - w, p - s)`, `[p - s, p)` per axis.
fn shift_mask(hp: usize, wp: usize, w: usize, s: usize) -> Vec<f32> {
    let region = |v: usize, p: usize| -> usize {
        if v < p - w {
            0
        } else if v < p - s {
            1
        } else {
            2
        }
    };
    let (nh, nw, n) = (hp / w, wp / w, w * w);
    let mut mask = Vec::with_capacity(nh * nw * n * n);
    for wr in 0..nh {
        for wc in 0..nw {
            let label = |t: usize| {
                let (r, c) = (wr * w + t / w, wc * w + t % w);
                region(r, hp) * 3 + region(c, wp)
            };
            for i in 0..n {
                for j in 0..n {
                    let same = label(i) == label(j);
                    mask.push(if same { 0.0 } else { SHIFT_MASK_VALUE as f32 });
                }
            }
        }
    }
    mask
}

impl WindowAttention {
    /// # Shapes
    /// - `x`: `[b, hp, wp, c]` (padded, already shifted) -> `[b, hp, wp, c]`
    fn forward(&self, x: Tensor<4>, g: &WindowGeometry, shifted: bool) -> Tensor<4> {
        let [b, hp, wp, c] = x.dims();
        let (w, heads) = (self.window, self.num_heads);
        let (nh, nw, n, d) = (hp / w, wp / w, w * w, c / heads);
        // windows: [b, nh, w, nw, w, c] -> [b * nh * nw, w * w, c]
        let win = x
            .reshape([b, nh, w, nw, w, c])
            .permute([0, 1, 3, 2, 4, 5])
            .reshape([b * nh * nw, n, c]);
        let bw = b * nh * nw;
        let qkv = self
            .qkv
            .forward(win)
            .reshape([bw, n, 3, heads, d])
            .permute([2, 0, 3, 1, 4]); // [3, bw, heads, n, d]
        let part = |k: usize| qkv.clone().narrow(0, k, 1).reshape([bw, heads, n, d]);
        let (q, k, v) = (part(0), part(1), part(2));
        let scale = 1.0 / (d as f64).sqrt();
        let mut logits = q.mul_scalar(scale).matmul(k.swap_dims(2, 3)); // [bw, heads, n, n]
        let bias = self
            .relative_position_bias_table
            .val()
            .select(0, g.index.clone())
            .reshape([n, n, heads])
            .permute([2, 0, 1])
            .unsqueeze_dim::<4>(0);
        logits = logits + bias;
        if let Some(mask) = g.mask.as_ref().filter(|_| shifted) {
            let m =
                crate::common::in_dtype_of(mask.clone(), &logits).reshape([1, nh * nw, 1, n, n]);
            logits = (logits.reshape([b, nh * nw, heads, n, n]) + m).reshape([bw, heads, n, n]);
        }
        let out = softmax(logits, 3)
            .matmul(v)
            .swap_dims(1, 2)
            .reshape([bw, n, c]);
        self.proj
            .forward(out)
            .reshape([b, nh, nw, w, w, c])
            .permute([0, 1, 3, 2, 4, 5])
            .reshape([b, hp, wp, c])
    }
}

/// What every block of one forward shares: the map and its padding, the shift, the bias-table
/// index of a window and the shifted windows' region mask (built once per forward).
struct WindowGeometry {
    /// The map `[h, w]`.
    hw: [usize; 2],
    /// The map padded to multiples of the window.
    padded: [usize; 2],
    /// Window side.
    window: usize,
    /// The cyclic shift of the shifted blocks; `None` while the map is not larger than a
    /// window (pdcast-reconstructed §3.3), and then no block shifts.
    shift: Option<usize>,
    /// [`relative_position_index`], `[n * n]`.
    index: Tensor<1, Int>,
    /// [`shift_mask`], `[windows, n, n]`, when `shift` is set.
    mask: Option<Tensor<3>>,
}

impl WindowGeometry {
    fn new(hw: [usize; 2], window: usize, device: &Device) -> Self {
        let [h, w] = hw;
        let padded = [h.div_ceil(window) * window, w.div_ceil(window) * window];
        let shift = (h.min(w) > window).then_some(window / 2);
        let n = window * window;
        let index = Tensor::<1, Int>::from_data(
            TensorData::new(relative_position_index(window), [n * n]),
            device,
        );
        let mask = shift.map(|s| {
            let [hp, wp] = padded;
            Tensor::<3>::from_data(
                TensorData::new(
                    shift_mask(hp, wp, window, s),
                    [(hp / window) * (wp / window), n, n],
                ),
                device,
            )
        });
        Self {
            hw,
            padded,
            window,
            shift,
            index,
            mask,
        }
    }
}

impl SwinBlock {
    /// # Shapes
    /// - `x`: `[b, h * w, c]` tokens of the `[h, w]` maps of `g` -> the same
    fn forward(&self, x: Tensor<3>, g: &WindowGeometry) -> Tensor<3> {
        let [b, l, c] = x.dims();
        let ([h, w], [hp, wp]) = (g.hw, g.padded);
        debug_assert_eq!(self.attn.window, g.window, "one window side per forecaster");
        let shift = g.shift.filter(|_| self.shifted);
        let u = pad_bottom_right(self.norm1.forward(x.clone()).reshape([b, h, w, c]), hp, wp);
        let u = match shift {
            Some(s) => roll(roll(u, -(s as isize), 1), -(s as isize), 2),
            None => u,
        };
        let mut y = self.attn.forward(u, g, shift.is_some());
        if let Some(s) = shift {
            y = roll(roll(y, s as isize, 1), s as isize, 2);
        }
        let y = y.narrow(1, 0, h).narrow(2, 0, w).reshape([b, l, c]);
        let x = x + y;
        let m = &self.mlp;
        let z = m
            .fc2
            .forward(gelu(m.fc1.forward(self.norm2.forward(x.clone()))));
        x + z
    }
}

impl PdcastForecaster {
    /// # Shapes
    /// - `past`: `[b, (num_context - 1) * n_cam, c, h, w]`, frames oldest first, camera-minor
    /// - `current`: `[b, n_cam, c, h, w]`
    /// - output: [`ForecastOutput`] with one entry (the final forecasts, A10)
    pub fn forward(&self, past: Tensor<5>, current: Tensor<5>) -> ForecastOutput {
        let [b, n, c, h, w] = current.dims();
        let f = self.num_context;
        assert_eq!(
            past.dims()[1],
            (f - 1) * n,
            "PdcastForecaster: past must hold {} frames x {n} cameras",
            f - 1
        );
        // [b, f, n, c, h, w] frames oldest first -> per camera and pixel [F_t-3 | ... | F_t]
        let frames = Tensor::cat(
            vec![
                past.reshape([b, f - 1, n, c, h, w]),
                current.unsqueeze_dim::<6>(1),
            ],
            1,
        );
        let tokens = frames
            .permute([0, 2, 4, 5, 1, 3])
            .reshape([b * n, h * w, f * c]);
        let z = self.merge.forward(self.merge_norm.forward(tokens));
        let window = self
            .stacks
            .iter()
            .flat_map(|st| st.blocks.first())
            .map(|blk| blk.attn.window)
            .next()
            .unwrap_or(1);
        let geometry = WindowGeometry::new([h, w], window, &z.device());
        let forecasts: Vec<Tensor<5>> = self
            .stacks
            .iter()
            .zip(&self.heads)
            .map(|(stack, head)| {
                let x = stack
                    .blocks
                    .iter()
                    .fold(z.clone(), |x, blk| blk.forward(x, &geometry));
                head.proj
                    .forward(head.norm.forward(x))
                    .reshape([b, n, h, w, c])
                    .permute([0, 1, 4, 2, 3])
            })
            .collect();
        let futures = Tensor::cat(forecasts, 0);
        ForecastOutput {
            per_layer: vec![futures.clone()],
            futures,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::count_params;

    #[test]
    fn default_parameter_count_is_the_specs() {
        // pdcast-reconstructed.md §4.1: 264,192 + 3 x (6 x 791,112 + 66,304)
        let m = PdcastConfig::new().init(&Device::flex());
        assert_eq!(count_params(&m).learnable, 14_703_120);
    }

    #[test]
    fn roll_matches_torch_roll() {
        let d = Device::flex();
        let x = Tensor::<1>::from_floats([0.0, 1.0, 2.0, 3.0, 4.0], &d);
        let v = |t: Tensor<1>| crate::kernels::fold::values_f32(t);
        assert_eq!(v(roll(x.clone(), -2, 0)), [2.0, 3.0, 4.0, 0.0, 1.0]);
        assert_eq!(v(roll(x.clone(), 2, 0)), [3.0, 4.0, 0.0, 1.0, 2.0]);
        assert_eq!(v(roll(x, 5, 0)), [0.0, 1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn shift_mask_separates_the_wrapped_regions() {
        // a 14 x 14 grid of 7 x 7 windows shifted by 3: the last window mixes 4 regions
        let m = shift_mask(14, 14, 7, 3);
        let n = 49;
        assert_eq!(m.len(), 4 * n * n);
        assert!(
            m[..n * n].iter().all(|&v| v == 0.0),
            "window 0 is one region"
        );
        let last = &m[3 * n * n..];
        // token 0 (row 0, col 0) and token 48 (row 6, col 6) are in different regions
        assert_eq!(last[48], SHIFT_MASK_VALUE as f32);
        assert_eq!(last[0], 0.0);
        // a relative index stays inside the table
        let idx = relative_position_index(7);
        assert_eq!(idx.iter().copied().max(), Some(168));
        assert_eq!(idx[0], 6 * 13 + 6, "a token with itself: the centre entry");
    }

    #[test]
    fn forecasts_have_the_interface_shapes() {
        let d = Device::flex();
        let cfg = PdcastConfig::new()
            .with_embed_dims(8)
            .with_width(16)
            .with_num_heads(2)
            .with_depth(2)
            .with_window(3);
        let m = cfg.init(&d);
        let past = Tensor::random([2, 3 * 2, 8, 4, 5], Distribution::Default, &d);
        let cur = Tensor::random([2, 2, 8, 4, 5], Distribution::Default, &d);
        let out = m.forward(past, cur);
        assert_eq!(out.futures.dims(), [3 * 2, 2, 8, 4, 5]);
        assert_eq!(out.per_layer.len(), 1);
    }
}
