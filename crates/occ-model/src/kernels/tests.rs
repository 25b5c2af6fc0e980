//! The CPU kernels against burn's stock ops, for every shape class the models use.

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::Distribution;

use super::conv3d::{Epilogue, FoldedConv3d};
use super::volume::{ClVolume, volumes_from_tensor, volumes_to_tensor};
use super::with_kernels;
use crate::common::{Act, ConvModule3d};
use crate::voxel::resnet3d::{Block3dKind, CustomResNet3dConfig};

/// Replaces every float parameter by random values; running variances and BN gammas positive.
struct Randomize {
    path: Vec<String>,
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
        let dist = match last {
            "running_var" | "gamma" => Distribution::Uniform(0.5, 1.5),
            _ => Distribution::Uniform(-0.5, 0.5),
        };
        let r = Tensor::random(t.dims(), dist, &t.device());
        Param::from_mapped_value(id, r, mapper)
    }
}

fn randomized<M: Module>(m: M) -> M {
    m.map(&mut Randomize { path: Vec::new() })
}

fn max_rel_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
    let scale = b.clone().abs().max().into_scalar::<f32>().max(1e-6);
    (a - b).abs().max().into_scalar::<f32>() / scale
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
    let stock = with_kernels(false, || m.forward(x.clone()));
    let folded = FoldedConv3d::fold(&m).expect("foldable");
    let vols: Vec<ClVolume> = volumes_from_tensor(x)
        .iter()
        .map(|v| folded.forward(v, Epilogue::act(folded.relu)))
        .collect();
    for v in &vols {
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
        assert!(v.data[..v.margin * v.channels].iter().all(|&e| e == 0.0));
    }
    let fast = volumes_to_tensor(&vols, &d);
    assert_eq!(fast.dims(), stock.dims(), "k{k} s{s} {dims:?}");
    let e = max_rel_diff(fast, stock);
    assert!(
        e < 1e-5,
        "k{k} s{s} cin{cin} cout{cout} {dims:?}: rel diff {e}"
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
    assert!(FoldedConv3d::fold(&m).is_none(), "5x5x5");
    let m = ConvModule3d::new([2, 2], 3, 1, false, Some(1e-5), Act::Swish, &d);
    assert!(FoldedConv3d::fold(&m).is_none(), "swish");
}

#[test]
fn volume_round_trip_is_exact() {
    let d = Device::flex();
    let x = Tensor::<5>::random([3, 21, 2, 3, 4], Distribution::Uniform(-1.0, 1.0), &d);
    let back = volumes_to_tensor(&volumes_from_tensor(x.clone()), &d);
    assert_eq!(max_rel_diff(back, x), 0.0);
}

fn check_network(cfg: CustomResNet3dConfig, cin: usize, dims: [usize; 3]) {
    let d = Device::flex();
    let net = randomized(cfg.init(&d));
    let x = Tensor::<5>::random(
        [2, cin, dims[0], dims[1], dims[2]],
        Distribution::Uniform(-1.0, 1.0),
        &d,
    );
    let stock = with_kernels(false, || net.forward(x.clone())).stages;
    let fast = with_kernels(true, || net.forward(x.clone())).stages;
    assert_eq!(stock.len(), fast.len());
    for (i, (s, f)) in stock.into_iter().zip(fast).enumerate() {
        assert_eq!(s.dims(), f.dims());
        let e = max_rel_diff(f, s);
        assert!(e < 1e-4, "stage {i}: rel diff {e}");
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
fn bottleneck_encoder_matches_stock() {
    let mut cfg = CustomResNet3dConfig::new(8, vec![8, 16], vec![2, 1], vec![1, 2]);
    cfg.block = Block3dKind::Bottleneck;
    check_network(cfg, 8, [4, 6, 6]);
}
