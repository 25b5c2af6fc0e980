//! The CPU kernels against burn's stock ops, for every shape class the models use.

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::Distribution;

use burn::nn::PaddingConfig2d;

use super::conv2d::FoldedConv2d;
use super::conv3d::{Epilogue, FoldedConv3d};
use super::efficientnet::FoldedEfficientNet;
use super::fold::{fold_batch_norm, values_f32, values_f64};
use super::volume::{ClVolume, volumes_from_tensor, volumes_to_tensor};
use super::winograd::TARGET_TILES;
use crate::backbone::efficientnet::EfficientNetConfig;
use crate::common::{Act, ConvModule2dSpec, ConvModule3d};
use crate::tolerance::ErrorBudget;
use crate::voxel::resnet3d::{Block3dKind, CustomResNet3dConfig};

/// Replaces every float parameter by random values; running variances and BN gammas positive.
/// With `seed`, the values come from a generator of its own (the same model on every run,
/// whatever other tests draw from burn's shared one).
struct Randomize {
    path: Vec<String>,
    seed: Option<u64>,
}

/// `n` uniform values in `[lo, hi)` from a splitmix64 stream.
pub(crate) fn seeded_uniform(state: &mut u64, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n)
        .map(|_| {
            *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = *state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            lo + (hi - lo) * ((z >> 40) as f32 / (1u64 << 24) as f32)
        })
        .collect()
}

impl ModuleMapper for Randomize {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let last = self.path.last().map_or("", |s| s.as_str());
        let (id, t, mapper) = param.consume();
        let (lo, hi) = match last {
            "running_var" | "gamma" => (0.5, 1.5),
            _ => (-0.5, 0.5),
        };
        let r = match &mut self.seed {
            Some(state) => {
                let dims = t.dims();
                let v = seeded_uniform(state, dims.iter().product(), lo, hi);
                Tensor::from_data(TensorData::new(v, dims), &t.device())
            }
            None => Tensor::random(
                t.dims(),
                Distribution::Uniform(lo as f64, hi as f64),
                &t.device(),
            ),
        };
        Param::from_mapped_value(id, r, mapper)
    }
}

pub(crate) fn randomized<M: Module>(m: M) -> M {
    m.map(&mut Randomize {
        path: Vec::new(),
        seed: None,
    })
}

pub(crate) fn seeded_randomized<M: Module>(m: M, seed: u64) -> M {
    m.map(&mut Randomize {
        path: Vec::new(),
        seed: Some(seed),
    })
}

/// The kernel output `fast` against the stock output (`crate::tolerance`).
pub(crate) fn assert_agree<const D: usize>(
    label: &str,
    fast: Tensor<D>,
    stock: Tensor<D>,
    budget: &ErrorBudget,
) -> f64 {
    crate::tolerance::assert_two_f32_paths_agree(label, fast, stock, budget)
}

#[allow(clippy::too_many_arguments)] // a test helper: one argument per shape parameter
fn check_module(
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
    bias: bool,
    bn: bool,
    act: Act,
    dims: [usize; 3],
) {
    let d = Device::flex();
    let m = randomized(ConvModule3d::new(
        [cin, cout],
        k,
        s,
        bias,
        bn.then_some(1e-5),
        act,
        &d,
    ));
    let x = Tensor::<5>::random(
        [2, cin, dims[0], dims[1], dims[2]],
        Distribution::Uniform(-1.0, 1.0),
        &d,
    );
    let stock = m.forward(x.clone());
    let folded = FoldedConv3d::fold(&m, true).expect("foldable");
    let vols: Vec<ClVolume> = volumes_from_tensor(x)
        .iter()
        .map(|v| folded.forward(v, Epilogue::act(folded.relu)))
        .collect();
    vols.iter().for_each(assert_zero_border);
    let fast = volumes_to_tensor(&vols, &d);
    let label = format!("k{k} s{s} cin{cin} cout{cout} {dims:?}");
    assert_agree(&label, fast, stock, &ErrorBudget::of_module(&m));
}

/// The [`ClVolume`] invariant: border rows and margins hold zeros.
fn assert_zero_border(v: &ClVolume) {
    let [pz, py, px] = v.padded();
    for z in 0..pz {
        for y in 0..py {
            for xx in 0..px {
                let border =
                    z == 0 || y == 0 || xx == 0 || z == pz - 1 || y == py - 1 || xx == px - 1;
                if border {
                    let r = (z * py + y) * px + xx;
                    let row = &v.data[v.row_offset(r)..][..v.channels];
                    assert!(row.iter().all(|&e| e == 0.0), "border row {r} not zero");
                }
            }
        }
    }
    let c = v.channels;
    assert!(v.data[..v.margin * c].iter().all(|&e| e == 0.0));
    assert!(
        v.data[v.data.len() - v.margin * c..]
            .iter()
            .all(|&e| e == 0.0)
    );
}

#[test]
fn conv3x3x3_stride1_bn_relu_matches_stock() {
    check_module(5, 7, 3, 1, false, true, Act::Relu, [3, 5, 6]);
    check_module(16, 8, 3, 1, false, true, Act::Identity, [4, 9, 7]);
}

#[test]
fn conv3x3x3_stride2_matches_stock_on_even_and_odd_sizes() {
    check_module(6, 9, 3, 2, false, true, Act::Relu, [4, 8, 6]);
    check_module(4, 5, 3, 2, false, true, Act::Identity, [3, 7, 5]);
}

#[test]
fn conv1x1x1_stride1_and_2_match_stock() {
    check_module(12, 4, 1, 1, false, true, Act::Relu, [2, 5, 3]);
    check_module(3, 6, 1, 2, false, true, Act::Identity, [5, 4, 7]);
}

#[test]
fn conv_with_bias_and_no_norm_matches_stock() {
    check_module(4, 3, 3, 1, true, false, Act::Identity, [3, 4, 5]);
}

#[test]
fn unsupported_modules_are_not_folded() {
    let d = Device::flex();
    let m = ConvModule3d::new([2, 2], 5, 1, false, Some(1e-5), Act::Relu, &d);
    assert!(FoldedConv3d::fold(&m, true).is_none(), "5x5x5");
    let m = ConvModule3d::new([2, 2], 3, 1, false, Some(1e-5), Act::Swish, &d);
    assert!(FoldedConv3d::fold(&m, true).is_none(), "swish");
}

/// `relu(relu(bn(conv(x))) + res)` (a BasicBlock's second half) through the stock ops and
/// through the folded module in `mode`; returns the max relative difference and whether the
/// folded module took the Winograd path.
fn check_residual_block(winograd: bool, cin: usize, cout: usize, dims: [usize; 3]) -> bool {
    let d = Device::flex();
    let m = randomized(ConvModule3d::new(
        [cin, cout],
        3,
        1,
        false,
        Some(1e-5),
        Act::Relu,
        &d,
    ));
    let shape = [2, cin, dims[0], dims[1], dims[2]];
    let x = Tensor::<5>::random(shape, Distribution::Uniform(-1.0, 1.0), &d);
    let res_shape = [2, cout, dims[0], dims[1], dims[2]];
    let res = Tensor::<5>::random(res_shape, Distribution::Uniform(-1.0, 1.0), &d);
    let stock = burn::tensor::activation::relu(m.forward(x.clone()) + res.clone());
    let folded = FoldedConv3d::fold(&m, winograd).expect("foldable");
    let res_vols = volumes_from_tensor(res);
    let vols: Vec<ClVolume> = volumes_from_tensor(x)
        .iter()
        .zip(&res_vols)
        .map(|(v, r)| {
            folded.forward(
                v,
                Epilogue {
                    relu: folded.relu,
                    residual: Some(r),
                    relu_after_residual: true,
                },
            )
        })
        .collect();
    vols.iter().for_each(assert_zero_border);
    let fast = volumes_to_tensor(&vols, &d);
    let budget = ErrorBudget::of_module(&m).elementwise("residual and ReLU", 2);
    let label = format!("winograd {winograd} {cin}->{cout} {dims:?}");
    assert_agree(&label, fast, stock, &budget);
    folded.uses_winograd(dims)
}

#[test]
fn winograd_conv_with_residual_matches_stock() {
    // even dims: Winograd; tasks are bands of whole tile rows, the last one partial when the
    // tile rows do not divide evenly (16 wide: 8 tiles a row, 12 rows a band, 13 rows)
    assert_eq!(TARGET_TILES.div_ceil(8), 12, "band size this test assumes");
    for (cin, cout, dims) in [(5, 7, [2, 26, 16]), (16, 8, [4, 6, 8]), (3, 4, [2, 2, 2])] {
        let wino = check_residual_block(true, cin, cout, dims);
        assert!(wino, "{dims:?}: Winograd path expected");
    }
    // odd dims and the direct mode take the implicit GEMM
    let wino = check_residual_block(true, 6, 5, [3, 4, 6]);
    assert!(!wino, "odd dims: Winograd not expected");
    let wino = check_residual_block(false, 6, 5, [4, 4, 6]);
    assert!(!wino, "direct mode: Winograd not expected");
}

#[test]
fn winograd_error_stays_near_the_direct_sum() {
    // against an f64 reference: each path's own error inside the budget of the direct sum,
    // which covers the Winograd transforms too (`crate::tolerance`)
    let d = Device::flex();
    let (cin, cout, dims) = (32usize, 8usize, [4usize, 6usize, 8usize]);
    let m = randomized(ConvModule3d::new(
        [cin, cout],
        3,
        1,
        false,
        Some(1e-5),
        Act::Identity,
        &d,
    ));
    let x = Tensor::<5>::random(
        [1, cin, dims[0], dims[1], dims[2]],
        Distribution::Uniform(-1.0, 1.0),
        &d,
    );
    let vol = volumes_from_tensor(x.clone()).remove(0);
    let fast = FoldedConv3d::fold(&m, true).expect("foldable");
    let direct = FoldedConv3d::fold(&m, false).expect("foldable");
    assert!(fast.uses_winograd(dims) && !direct.uses_winograd(dims));
    // f64 reference: BN(conv(x)) summed in f64
    let reference: Vec<f64> = {
        let w = values_f64(m.conv.weight.val());
        let (scale, shift) = fold_batch_norm(m.bn.as_ref(), None, cout);
        let xs = values_f64(x);
        let [dz, dy, dx] = dims;
        let mut out = vec![0.0f64; cout * dz * dy * dx];
        for o in 0..cout {
            for z in 0..dz {
                for y in 0..dy {
                    for xx in 0..dx {
                        let mut acc = 0.0f64;
                        for i in 0..cin {
                            for a in 0..3 {
                                for bb in 0..3 {
                                    for e in 0..3 {
                                        let (iz, iy, ix) = (z + a, y + bb, xx + e);
                                        if iz < 1
                                            || iy < 1
                                            || ix < 1
                                            || iz > dz
                                            || iy > dy
                                            || ix > dx
                                        {
                                            continue;
                                        }
                                        let xv =
                                            xs[((i * dz + iz - 1) * dy + iy - 1) * dx + ix - 1];
                                        acc += xv * w[(((o * cin + i) * 3 + a) * 3 + bb) * 3 + e];
                                    }
                                }
                            }
                        }
                        out[((o * dz + z) * dy + y) * dx + xx] = acc * scale[o] + shift[o];
                    }
                }
            }
        }
        out
    };
    let err = |f: &FoldedConv3d| -> f64 {
        let t = volumes_to_tensor(&[f.forward(&vol, Epilogue::act(false))], &d);
        let got: Vec<f32> = t.into_data().try_to_vec().expect("f32");
        let scale = reference.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        got.iter()
            .zip(&reference)
            .fold(0.0f64, |m, (&g, &r)| m.max((g as f64 - r).abs()))
            / scale
    };
    let (ew, ed) = (err(&fast), err(&direct));
    eprintln!("max rel error vs f64: winograd {ew:.3e}, direct {ed:.3e}");
    let own = ErrorBudget::of_module(&m).relative();
    assert!(ed <= own, "direct path error {ed:.3e} > {own:.3e}");
    assert!(ew <= own, "winograd error {ew:.3e} > {own:.3e}");
    assert!(ew > 0.0 && ed > 0.0, "an f32 path should round somewhere");
}

#[test]
fn volume_round_trip_is_exact() {
    let d = Device::flex();
    let x = Tensor::<5>::random([3, 21, 2, 3, 4], Distribution::Uniform(-1.0, 1.0), &d);
    let back = volumes_to_tensor(&volumes_from_tensor(x.clone()), &d);
    assert_eq!(crate::tolerance::relative_deviation(back, x), 0.0);
}

fn check_network(cfg: CustomResNet3dConfig, cin: usize, dims: [usize; 3]) {
    let d = Device::flex();
    let net = randomized(cfg.init(&d));
    let x = Tensor::<5>::random(
        [2, cin, dims[0], dims[1], dims[2]],
        Distribution::Uniform(-1.0, 1.0),
        &d,
    );
    let stock = net.forward(x.clone()).stages;
    let fast = super::resnet3d::forward(&net, x, true)
        .expect("foldable")
        .stages;
    assert_eq!(stock.len(), fast.len());
    for (i, (s, f)) in stock.into_iter().zip(fast).enumerate() {
        assert_agree(&format!("stage {i}"), f, s, &ErrorBudget::of_module(&net));
    }
}

#[test]
fn basic_block_encoder_matches_stock() {
    // official layout: BasicBlock3D stages with stride-2 3x3x3 downsamples, odd sizes included
    check_network(
        CustomResNet3dConfig::new(6, vec![4, 8, 16], vec![1, 2, 2], vec![1, 2, 2]),
        6,
        [4, 10, 9],
    );
}

#[test]
fn basic_block_encoder_on_even_dims_matches_stock() {
    // even dims: the stride-1 convolutions of the first two stages take the Winograd path
    check_network(
        CustomResNet3dConfig::new(6, vec![4, 8, 16], vec![1, 2, 2], vec![1, 2, 2]),
        6,
        [4, 8, 8],
    );
}

#[test]
fn bottleneck_encoder_matches_stock() {
    let mut cfg = CustomResNet3dConfig::new(8, vec![8, 16], vec![2, 1], vec![1, 2]);
    cfg.block = Block3dKind::Bottleneck;
    check_network(cfg, 8, [4, 6, 6]);
}

fn check_conv2d(spec: ConvModule2dSpec, dims: [usize; 2]) {
    let d = Device::flex();
    let label = format!("{spec:?} {dims:?}");
    let m = randomized(spec.init(&d));
    let cin = m.conv.weight.dims()[1] * m.conv.groups;
    let x = Tensor::<4>::random(
        [2, cin, dims[0], dims[1]],
        Distribution::Uniform(-1.0, 1.0),
        &d,
    );
    let stock = m.forward(x.clone());
    let fast = FoldedConv2d::fold(&m)
        .expect("foldable")
        .forward_batch(x, None);
    assert_agree(&label, fast, stock, &ErrorBudget::of_module(&m));
}

#[test]
fn conv2d_1x1_and_stem_match_stock() {
    let same = PaddingConfig2d::Same;
    // expansion / projection / final 1x1 ConvModules (BN, Swish or none)
    check_conv2d(
        ConvModule2dSpec::new([6, 10], 1, Some(1e-3), Act::Swish).padding(same.clone()),
        [5, 7],
    );
    check_conv2d(
        ConvModule2dSpec::new([10, 4], 1, Some(1e-3), Act::Identity).padding(same.clone()),
        [4, 4],
    );
    // squeeze-excitation convs: bias, no norm
    check_conv2d(ConvModule2dSpec::new([8, 3], 1, None, Act::Sigmoid), [1, 1]);
    // the 3x3 stride-2 stem, even and odd sizes (asymmetric SAME padding)
    for dims in [[8, 12], [7, 9]] {
        check_conv2d(
            ConvModule2dSpec::new([3, 8], 3, Some(1e-3), Act::Swish)
                .stride(2)
                .padding(same.clone()),
            dims,
        );
    }
    // explicit and valid padding, ReLU
    check_conv2d(
        ConvModule2dSpec::new([4, 5], 3, Some(1e-5), Act::Relu)
            .padding(PaddingConfig2d::Explicit(1, 0, 2, 1)),
        [6, 5],
    );
    check_conv2d(ConvModule2dSpec::new([4, 5], 3, None, Act::Relu), [6, 5]);
    // stride 2 with explicit padding on odd sizes (the cost-volume convs), dense and depthwise
    check_conv2d(
        ConvModule2dSpec::new([3, 4], 3, None, Act::Identity)
            .stride(2)
            .padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .bias(true),
        [9, 7],
    );
    check_conv2d(
        ConvModule2dSpec::new([4, 4], 5, Some(1e-3), Act::Swish)
            .stride(2)
            .groups(4)
            .padding(PaddingConfig2d::Explicit(2, 1, 2, 3)),
        [7, 10],
    );
    // dilated (the DepthNet's ASPP branches), dense and depthwise, asymmetric padding
    check_conv2d(
        ConvModule2dSpec::new([4, 6], 3, Some(1e-5), Act::Relu)
            .dilation(2)
            .padding(PaddingConfig2d::Explicit(2, 1, 3, 2)),
        [9, 11],
    );
    check_conv2d(
        ConvModule2dSpec::new([5, 5], 3, Some(1e-5), Act::Identity)
            .dilation(3)
            .groups(5)
            .padding(PaddingConfig2d::Explicit(3, 3, 3, 3)),
        [8, 7],
    );
}

#[test]
fn unsupported_conv2d_modules_are_not_folded() {
    let d = Device::flex();
    let fold = |spec: ConvModule2dSpec| FoldedConv2d::fold(&spec.init(&d));
    assert!(
        fold(
            ConvModule2dSpec::new([4, 4], 3, None, Act::Relu)
                .dilation(2)
                .padding(PaddingConfig2d::Same)
        )
        .is_none(),
        "dilated Same"
    );
    assert!(
        fold(ConvModule2dSpec::new([4, 4], 3, None, Act::Relu).groups(2)).is_none(),
        "two groups"
    );
    assert!(
        fold(ConvModule2dSpec::new([4, 8], 3, None, Act::Relu).groups(4)).is_none(),
        "depthwise with a channel multiplier"
    );
    assert!(fold(ConvModule2dSpec::new([4, 4], 3, None, Act::Relu).groups(4)).is_some());
}

#[test]
fn depthwise_conv2d_matches_stock() {
    for (k, s) in [(3, 1), (5, 1), (3, 2), (5, 2)] {
        for dims in [[8, 10], [7, 9], [2, 3]] {
            check_conv2d(
                ConvModule2dSpec::new([6, 6], k, Some(1e-3), Act::Swish)
                    .stride(s)
                    .groups(6)
                    .padding(PaddingConfig2d::Same),
                dims,
            );
        }
    }
}

#[test]
fn one_image_splits_channels_over_threads_with_the_same_result() {
    // n = 1 < threads: output channels spread over the pool; n = 4 on a 2-thread pool: one
    // image per task; both must equal the stock op
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .expect("pool");
    pool.install(|| {
        for dims in [[1usize, 6, 9], [4, 6, 9]] {
            let d = Device::flex();
            let m = randomized(
                ConvModule2dSpec::new([5, 11], 3, Some(1e-3), Act::Swish)
                    .padding(PaddingConfig2d::Same)
                    .init(&d),
            );
            let x = Tensor::<4>::random(
                [dims[0], 5, dims[1], dims[2]],
                Distribution::Uniform(-1.0, 1.0),
                &d,
            );
            let stock = m.forward(x.clone());
            let fast = FoldedConv2d::fold(&m)
                .expect("foldable")
                .forward_batch(x, None);
            assert_agree(
                &format!("{dims:?}"),
                fast,
                stock,
                &ErrorBudget::of_module(&m),
            );
        }
    });
}

#[test]
fn efficientnet_matches_stock() {
    // a narrow, shallow B-series net: every block kind (no expansion, expansion with and
    // without residual, k3 / k5, stride 1 / 2) and all seven layers
    let d = Device::flex();
    let cfg = EfficientNetConfig::new()
        .with_width_mult(0.25)
        .with_depth_mult(0.5)
        .with_out_indices(vec![2, 3, 4, 6]);
    let net = randomized(cfg.init(&d));
    assert!(
        FoldedEfficientNet::fold(&net).is_some(),
        "every module folds"
    );
    let x = Tensor::<4>::random([3, 3, 40, 56], Distribution::Uniform(-1.0, 1.0), &d);
    let stock = net.forward(x.clone()).features;
    let fast = FoldedEfficientNet::fold(&net).expect("foldable").forward(x);
    assert_eq!(stock.len(), 4);
    for (i, (s, f)) in stock.into_iter().zip(fast).enumerate() {
        assert_agree(&format!("output {i}"), f, s, &ErrorBudget::of_module(&net));
    }
}

#[test]
fn fused_stereo_cost_volume_matches_stock() {
    // sampling positions inside, across the border and invalid (-2, -2), for 2 cameras
    let d = Device::flex();
    let (n, c, dd, h, w) = (2usize, 12usize, 5usize, 6usize, 9usize);
    let curr = Tensor::<4>::random([n, c, h, w], Distribution::Uniform(-1.0, 1.0), &d);
    let prev = Tensor::<4>::random([n, c, h, w], Distribution::Uniform(-1.0, 1.0), &d);
    let mut grid = Vec::with_capacity(n * dd * h * w * 2);
    for i in 0..n * dd * h * w {
        let t = i as f32;
        if i % 7 == 3 {
            grid.extend_from_slice(&[-2.0, -2.0]);
        } else {
            grid.push(((t * 0.618_034).fract() * 2.4 - 1.2).clamp(-1.3, 1.3));
            grid.push((t * 0.414_214).fract() * 2.4 - 1.2);
        }
    }
    // exact corners: x = +1 (the last column) and y = -1 (the first row)
    grid[0] = 1.0;
    grid[1] = -1.0;
    let grid_t = Tensor::<4>::from_data(TensorData::new(grid.clone(), [n, dd * h, w, 2]), &d);
    let stock = crate::view::stereo::cost_volume(curr.clone(), prev.clone(), grid_t, dd, 4, 5.0);
    let fused = super::stereo::cost_volume(curr, prev, &grid, dd, 4, 5.0);
    // bilinear weights over 4 pixels, |curr - warped| summed over the channels, the invalid
    // bias, the softmax over depth
    let budget = ErrorBudget::new()
        .reduction("bilinear warp", 4)
        .reduction("channel sum", c)
        .elementwise("difference and bias", 3)
        .reduction("depth softmax", dd);
    assert_agree("cost volume", fused, stock, &budget);
}

#[test]
fn fused_pooling_matches_the_stock_scatter_add() {
    use crate::view::voxel_pool::{PoolIndexHost, scattered_points, voxel_pool};
    let g = occ_core::VoxelGridSpec {
        lower_m: [-2.0, -2.0, -1.0],
        voxel_size_m: 0.5,
        dims: [8, 6, 4],
    };
    let (b, n, fd, c) = (2usize, 2usize, [3usize, 4, 5], 7usize);
    let np = b * n * fd[0] * fd[1] * fd[2];
    // pseudo-random points in and around the grid, several per voxel
    let pts = scattered_points(np, [-2.3, -1.8, -1.2], [4.6, 3.6, 2.4]);
    let d = Device::flex();
    let depth = Tensor::<4>::random([b * n, fd[0], fd[1], fd[2]], Distribution::Default, &d);
    let ctx = Tensor::<4>::random([b * n, c, fd[1], fd[2]], Distribution::Default, &d);
    let idx = PoolIndexHost::from_points(&pts, b, n, fd, &g);
    // one block more than the index covers: it must stay zero
    let out_batch = b + 1;
    let stock = voxel_pool(depth.clone(), ctx.clone(), &idx.to_device(&d), out_batch);
    let vols = super::occ3d::pool_volumes(
        &values_f32(depth),
        &super::volume::channels_last(ctx),
        c,
        &idx,
        out_batch,
    );
    assert_eq!(vols.len(), out_batch);
    vols.iter().for_each(assert_zero_border);
    let fused = volumes_to_tensor(&vols, &d);
    // the same products summed in the same order
    assert_eq!(
        crate::tolerance::relative_deviation(fused, stock.clone()),
        0.0
    );
    assert!(stock.abs().sum().into_scalar::<f32>() > 0.0);
}

#[test]
fn channel_concatenation_keeps_both_volumes() {
    let d = Device::flex();
    let a = Tensor::<5>::random([1, 3, 2, 3, 4], Distribution::Default, &d);
    let b = Tensor::<5>::random([1, 5, 2, 3, 4], Distribution::Default, &d);
    let va = volumes_from_tensor(a.clone()).remove(0);
    let vb = volumes_from_tensor(b.clone()).remove(0);
    let cat = ClVolume::concat_channels(&va, &vb);
    assert_zero_border(&cat);
    let got = volumes_to_tensor(&[cat], &d);
    assert_eq!(
        crate::tolerance::relative_deviation(got, Tensor::cat(vec![a, b], 1)),
        0.0
    );
}

#[test]
fn fused_fpn3d_matches_stock() {
    use super::occ3d::FoldedFpn3d;
    use crate::voxel::fpn3d::LssFpn3dConfig;
    let d = Device::flex();
    let neck = randomized(LssFpn3dConfig::new(4 + 8 + 16, 8).init(&d));
    let dims = [[4, 8, 6], [2, 4, 3], [1, 2, 2]];
    // the last stage is 1x2x2 -> 4x8x8 misses 4x8x6: only the first two stages are a single resize
    assert!(FoldedFpn3d::fold(&neck, &[4, 8, 16], &dims, true).is_none());
    let dims = [[4, 8, 12], [2, 4, 6], [1, 2, 3]];
    let stages: Vec<Tensor<5>> = [4usize, 8, 16]
        .iter()
        .zip(dims)
        .map(|(&c, [z, y, x])| {
            Tensor::random([2, c, z, y, x], Distribution::Uniform(-1.0, 1.0), &d)
        })
        .collect();
    let stock = neck.forward(stages.clone());
    let fpn = FoldedFpn3d::fold(&neck, &[4, 8, 16], &dims, true).expect("foldable");
    let per_stage: Vec<Vec<ClVolume>> = stages.into_iter().map(volumes_from_tensor).collect();
    let items: Vec<ClVolume> = (0..2)
        .map(|i| {
            let s: Vec<ClVolume> = per_stage.iter().map(|v| v[i].clone()).collect();
            fpn.forward(&s)
        })
        .collect();
    items.iter().for_each(assert_zero_border);
    let fused = volumes_to_tensor(&items, &d);
    let budget = ErrorBudget::of_module(&neck).reduction("trilinear upsampling", 8);
    assert_agree("fpn", fused, stock, &budget);
}

#[test]
fn fused_head_matches_stock_on_even_and_odd_dims() {
    use super::occ3d::FoldedHead;
    use crate::head::{OccHeadConfig, occ_head_forward};
    let d = Device::flex();
    let cfg = OccHeadConfig::new()
        .with_in_channels(8)
        .with_conv_channels(8)
        .with_hidden_channels(16);
    let conv = randomized(cfg.init_final_conv(&d));
    // weights large enough that some pre-activations pass the Softplus threshold of 20
    let predicter: Vec<_> = cfg
        .init_predicter(&d)
        .into_iter()
        .map(|l| randomized(l).map(&mut Scale(12.0)))
        .collect();
    let head = FoldedHead::fold(&conv, &predicter, true).expect("foldable");
    for dims in [[4, 6, 8], [3, 5, 7]] {
        let [z, y, x] = dims;
        let input = Tensor::<5>::random([2, 8, z, y, x], Distribution::Uniform(-1.0, 1.0), &d);
        let stock = occ_head_forward(&conv, &predicter, input.clone());
        let item = x * y * z * 18;
        let mut out = vec![0.0f32; 2 * item];
        for (v, o) in volumes_from_tensor(input).iter().zip(out.chunks_mut(item)) {
            head.forward(v, o);
        }
        let fused = Tensor::<5>::from_data(TensorData::new(out, [2, x, y, z, 18]), &d);
        let budget = predicter
            .iter()
            .fold(ErrorBudget::of_module(&conv), |b, l| {
                b.then(ErrorBudget::of_module(l)).elementwise("softplus", 4)
            });
        assert_agree(&format!("{dims:?}"), fused, stock, &budget);
    }
}

/// Multiplies every float parameter by a constant.
struct Scale(f32);

impl ModuleMapper for Scale {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, t, mapper) = param.consume();
        Param::from_mapped_value(id, t.mul_scalar(self.0), mapper)
    }
}

#[test]
fn shared_input_transform_gives_the_outputs_of_two_separate_convolutions() {
    let d = Device::flex();
    let conv = |cout, act| {
        let m = ConvModule3d::new([6, cout], 3, 1, false, Some(1e-5), act, &d);
        FoldedConv3d::fold(&randomized(m), true).expect("foldable")
    };
    let (a, b) = (conv(5, Act::Relu), conv(9, Act::Identity));
    // 16 wide, 26 high: several bands with a partial last one; and one without Winograd
    for dims in [[2, 26, 16], [3, 4, 6]] {
        let x = Tensor::<5>::random([1, 6, dims[0], dims[1], dims[2]], Distribution::Default, &d);
        let x = volumes_from_tensor(x).remove(0);
        let (ya, yb) = FoldedConv3d::forward_pair(&a, &b, &x);
        assert_zero_border(&ya);
        assert_zero_border(&yb);
        // the same arithmetic in the same order: equal to the last bit
        assert_eq!(ya.data, a.forward(&x, Epilogue::act(true)).data, "{dims:?}");
        assert_eq!(
            yb.data,
            b.forward(&x, Epilogue::act(false)).data,
            "{dims:?}"
        );
        assert!(ya.data.iter().any(|&v| v > 0.0) && yb.data.iter().any(|&v| v < 0.0));
    }
}
