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

fn fold_opt(
    m: &Option<crate::common::ConvModule3d>,
    winograd: bool,
) -> Option<Option<FoldedConv3d>> {
    match m {
        Some(m) => FoldedConv3d::fold(m, winograd).map(Some),
        None => Some(None),
    }
}

impl FoldedBlock {
    /// Output channels.
    fn out_channels(&self) -> usize {
        match self {
            Self::Basic { conv2, .. } => conv2.cout,
            Self::Bottleneck { conv3, .. } => conv3.cout,
        }
    }

    /// Output dims for input dims (through the main path's convolutions).
    fn out_dims(&self, dims: [usize; 3]) -> [usize; 3] {
        let convs: &[&FoldedConv3d] = match self {
            Self::Basic { conv1, conv2, .. } => &[conv1, conv2],
            Self::Bottleneck {
                conv1,
                conv2,
                conv3,
                ..
            } => &[conv1, conv2, conv3],
        };
        convs.iter().fold(dims, |d, c| c.out_dims(d))
    }

    fn fold(b: &Block3d, winograd: bool) -> Option<Self> {
        Some(match b {
            Block3d::Basic(b) => Self::Basic {
                conv1: FoldedConv3d::fold(&b.conv1, winograd)?,
                conv2: FoldedConv3d::fold(&b.conv2, winograd)?,
                downsample: fold_opt(&b.downsample, winograd)?,
            },
            Block3d::Bottleneck(b) => Self::Bottleneck {
                conv1: FoldedConv3d::fold(&b.conv1, winograd)?,
                conv2: FoldedConv3d::fold(&b.conv2, winograd)?,
                conv3: FoldedConv3d::fold(&b.conv3, winograd)?,
                downsample: fold_opt(&b.downsample, winograd)?,
            },
        })
    }

    fn forward(&self, x: &ClVolume) -> ClVolume {
        let (first, rest, last, downsample) = match self {
            Self::Basic {
                conv1,
                conv2,
                downsample,
            } => (conv1, &[][..], conv2, downsample),
            Self::Bottleneck {
                conv1,
                conv2,
                conv3,
                downsample,
            } => (conv1, std::slice::from_ref(conv2), conv3, downsample),
        };
        // the first conv and the downsample read the same input: with Winograd they share its
        // input transform
        let (mut y, identity) = match downsample {
            Some(ds) => {
                let (y, identity) = FoldedConv3d::forward_pair(first, ds, x);
                (y, Some(identity))
            }
            None => (first.forward(x, Epilogue::act(first.relu)), None),
        };
        for conv in rest {
            y = conv.forward(&y, Epilogue::act(conv.relu));
        }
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

/// `CustomResNet3D` folded once for inference on [`ClVolume`]s.
pub struct FoldedResNet3d {
    stages: Vec<Vec<FoldedBlock>>,
}

impl FoldedResNet3d {
    /// Folds every block; `None` when some module cannot be folded (the caller then takes the
    /// stock path). `winograd`: see [`FoldedConv3d::fold`].
    pub fn fold(net: &CustomResNet3d, winograd: bool) -> Option<Self> {
        let stages = net
            .layers
            .iter()
            .map(|s| {
                s.iter()
                    .map(|b| FoldedBlock::fold(b, winograd))
                    .collect::<Option<Vec<_>>>()
            })
            .collect::<Option<_>>()?;
        Some(Self { stages })
    }

    /// Number of stages.
    pub fn num_stages(&self) -> usize {
        self.stages.len()
    }

    /// Output channels of every stage.
    pub fn stage_channels(&self) -> Vec<usize> {
        self.stages
            .iter()
            .map(|blocks| blocks.last().map_or(0, FoldedBlock::out_channels))
            .collect()
    }

    /// Output dims of every stage for input dims `dims`.
    pub fn stage_dims(&self, dims: [usize; 3]) -> Vec<[usize; 3]> {
        let mut d = dims;
        self.stages
            .iter()
            .map(|blocks| {
                for b in blocks {
                    d = b.out_dims(d);
                }
                d
            })
            .collect()
    }

    /// Runs the network; `keep(s)` says whether stage `s`'s output is returned (the last stage's
    /// always is), so intermediates nobody reads are dropped as soon as the next stage ran.
    pub fn forward_stages(&self, x: ClVolume, keep: impl Fn(usize) -> bool) -> Vec<ClVolume> {
        let last = self.stages.len() - 1;
        let mut out = Vec::new();
        let mut cur = x;
        for (s, blocks) in self.stages.iter().enumerate() {
            for block in blocks {
                cur = block.forward(&cur);
            }
            if s == last {
                out.push(cur);
                break;
            }
            if keep(s) {
                out.push(cur.clone());
            }
        }
        out
    }

    /// The last stage's output only (`pre_process_net`).
    pub fn forward_last(&self, x: ClVolume) -> ClVolume {
        self.forward_stages(x, |_| false)
            .pop()
            .expect("a network has a stage")
    }
}

/// Runs the network on `x` (`[n, c, z, y, x]`); `None` when some module cannot be folded.
pub fn forward(net: &CustomResNet3d, x: Tensor<5>, winograd: bool) -> Option<StageFeatures> {
    let folded = FoldedResNet3d::fold(net, winograd)?;
    let device = x.device();
    let items = volumes_from_tensor(x);
    let n = items.len();
    // per stage: the `[n, c, z, y, x]` output, filled item by item as each item finishes
    let mut outputs: Vec<Option<(Vec<f32>, [usize; 4])>> =
        (0..folded.num_stages()).map(|_| None).collect();
    for (b, item) in items.into_iter().enumerate() {
        for (s, v) in folded.forward_stages(item, |_| true).iter().enumerate() {
            let [d, h, w] = v.dims;
            let item_len = v.channels * d * h * w;
            let (data, _) =
                outputs[s].get_or_insert_with(|| (vec![0.0; n * item_len], [v.channels, d, h, w]));
            v.write_czyx(&mut data[b * item_len..(b + 1) * item_len]);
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
