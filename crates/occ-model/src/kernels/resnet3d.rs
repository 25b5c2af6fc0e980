//! `CustomResNet3D` at inference on [`ClVolume`]s: every block's convolutions folded with their
//! BatchNorm, bias/residual/ReLU fused into the GEMM tiles, one conversion from burn's layout at
//! the input and one back per stage output.
//!
//! Spec: official-spec.md §6.1 (BasicBlock3D: conv3x3x3(stride)-BN-ReLU, conv3x3x3-BN, +
//! identity or downsample, ReLU), §11 (paper Bottleneck3D).

use burn::prelude::*;

use super::conv3d::{Epilogue, FoldedConv3d};
use super::volume::{ClVolume, volumes_from_tensor};
use crate::voxel::resnet3d::{Block3d, CustomResNet3d, StageFeatures};

enum FoldedBlock {
    Basic {
        conv1: FoldedConv3d,
        conv2: FoldedConv3d,
        downsample: Option<FoldedConv3d>,
    },
    Bottleneck {
        conv1: FoldedConv3d,
        conv2: FoldedConv3d,
        conv3: FoldedConv3d,
        downsample: Option<FoldedConv3d>,
    },
}

fn fold_opt(m: &Option<crate::common::ConvModule3d>) -> Option<Option<FoldedConv3d>> {
    match m {
        Some(m) => FoldedConv3d::fold(m).map(Some),
        None => Some(None),
    }
}

impl FoldedBlock {
    fn fold(b: &Block3d) -> Option<Self> {
        Some(match b {
            Block3d::Basic(b) => Self::Basic {
                conv1: FoldedConv3d::fold(&b.conv1)?,
                conv2: FoldedConv3d::fold(&b.conv2)?,
                downsample: fold_opt(&b.downsample)?,
            },
            Block3d::Bottleneck(b) => Self::Bottleneck {
                conv1: FoldedConv3d::fold(&b.conv1)?,
                conv2: FoldedConv3d::fold(&b.conv2)?,
                conv3: FoldedConv3d::fold(&b.conv3)?,
                downsample: fold_opt(&b.downsample)?,
            },
        })
    }

    fn forward(&self, x: &ClVolume) -> ClVolume {
        let (last, body, downsample) = match self {
            Self::Basic {
                conv1,
                conv2,
                downsample,
            } => (conv2, vec![conv1], downsample),
            Self::Bottleneck {
                conv1,
                conv2,
                conv3,
                downsample,
            } => (conv3, vec![conv1, conv2], downsample),
        };
        let identity = downsample
            .as_ref()
            .map(|ds| ds.forward(x, Epilogue::act(ds.relu)));
        let mut y: Option<ClVolume> = None;
        for conv in body {
            let input = y.as_ref().unwrap_or(x);
            y = Some(conv.forward(input, Epilogue::act(conv.relu)));
        }
        let y = y.expect("a block has at least one conv before the last");
        last.forward(
            &y,
            Epilogue {
                relu: last.relu,
                residual: Some(identity.as_ref().unwrap_or(x)),
                relu_after_residual: true,
            },
        )
    }
}

/// Runs the network on `x` (`[n, c, z, y, x]`); `None` when some module cannot be folded (the
/// caller then takes the stock path).
pub fn forward(net: &CustomResNet3d, x: Tensor<5>) -> Option<StageFeatures> {
    let stages: Vec<Vec<FoldedBlock>> = net
        .layers
        .iter()
        .map(|s| s.iter().map(FoldedBlock::fold).collect::<Option<Vec<_>>>())
        .collect::<Option<_>>()?;
    let device = x.device();
    let items = volumes_from_tensor(x);
    let n = items.len();
    // per stage: the `[n, c, z, y, x]` output, filled item by item as each stage finishes
    let mut outputs: Vec<Option<(Vec<f32>, [usize; 4])>> =
        (0..stages.len()).map(|_| None).collect();
    for (b, item) in items.into_iter().enumerate() {
        let mut cur = item;
        for (s, blocks) in stages.iter().enumerate() {
            for block in blocks {
                cur = block.forward(&cur);
            }
            let [d, h, w] = cur.dims;
            let item_len = cur.channels * d * h * w;
            let (data, _) = outputs[s]
                .get_or_insert_with(|| (vec![0.0; n * item_len], [cur.channels, d, h, w]));
            cur.write_czyx(&mut data[b * item_len..(b + 1) * item_len]);
        }
    }
    Some(StageFeatures {
        stages: outputs
            .into_iter()
            .map(|o| {
                let (data, [c, d, h, w]) = o.expect("every stage ran");
                Tensor::from_data(TensorData::new(data, [n, c, d, h, w]), &device)
            })
            .collect(),
    })
}
