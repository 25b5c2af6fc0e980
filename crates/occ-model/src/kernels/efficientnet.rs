//! EfficientNet (the image backbone) at inference on the CPU: every `ConvModule2d` folded with
//! its eval-mode BatchNorm ([`super::conv2d`]), one image per task (rayon), each image's maps
//! kept in its own buffers from the stem to the last returned layer. Squeeze-excitation: channel
//! means (f64 sums), the two 1x1 convs as matrix-vector products, the gate applied in place.
//! Spec: official-spec.md §2.1 (EfficientNet-B3 as mmcls builds it, eval mode).

use burn::prelude::*;

use super::conv2d::{FoldedConv2d, Map, maps_to_tensor, per_image, split_maps};
use crate::backbone::efficientnet::{EffLayer, EfficientNet, InvertedResidual};
use crate::common::Act;

/// A folded MBConv block.
#[derive(Debug, Clone)]
struct FoldedBlock {
    expand: Option<FoldedConv2d>,
    depthwise: FoldedConv2d,
    se: [FoldedConv2d; 2],
    linear: FoldedConv2d,
    residual: bool,
}

impl FoldedBlock {
    fn fold(b: &InvertedResidual) -> Option<Self> {
        let expand = match &b.expand_conv {
            Some(e) => Some(FoldedConv2d::fold(e)?),
            None => None,
        };
        let se = [
            FoldedConv2d::fold(&b.se.conv1)?,
            FoldedConv2d::fold(&b.se.conv2)?,
        ];
        // the gate convs run as matrix-vector products on the pooled vector
        if se.iter().any(|c| !c.is_plain_pointwise()) {
            return None;
        }
        // the kernel adds the residual before the projection's activation; the stock block
        // after it: the same only without one
        if b.with_residual && b.linear_conv.act != Act::Identity {
            return None;
        }
        Some(Self {
            expand,
            depthwise: FoldedConv2d::fold(&b.depthwise_conv)?,
            se,
            linear: FoldedConv2d::fold(&b.linear_conv)?,
            residual: b.with_residual,
        })
    }

    fn forward(&self, x: Map, split: bool) -> Map {
        let expanded = self.expand.as_ref().map(|e| e.forward(&x, None, split));
        let mut mid = self
            .depthwise
            .forward(expanded.as_ref().unwrap_or(&x), None, split);
        let plane = mid.h * mid.w;
        let pooled: Vec<f32> = mid
            .data
            .chunks_exact(plane)
            .map(|p| (p.iter().map(|&v| f64::from(v)).sum::<f64>() / plane as f64) as f32)
            .collect();
        let gate = self.se[1].matvec(&self.se[0].matvec(&pooled));
        for (p, g) in mid.data.chunks_exact_mut(plane).zip(&gate) {
            p.iter_mut().for_each(|v| *v *= g);
        }
        let residual = self.residual.then_some(&x);
        self.linear.forward(&mid, residual, split)
    }
}

#[derive(Debug, Clone)]
enum FoldedLayer {
    Conv(FoldedConv2d),
    Blocks(Vec<FoldedBlock>),
}

/// [`EfficientNet`] with every module folded (see the module docs).
#[derive(Debug, Clone)]
pub struct FoldedEfficientNet {
    layers: Vec<FoldedLayer>,
    out_indices: Vec<usize>,
}

impl FoldedEfficientNet {
    /// Folds the backbone; `None` when a module is outside what the kernels cover.
    pub fn fold(net: &EfficientNet) -> Option<Self> {
        let layers = net
            .layers
            .iter()
            .map(|l| match l {
                EffLayer::Conv(c) => FoldedConv2d::fold(c).map(FoldedLayer::Conv),
                EffLayer::Blocks(bs) => bs
                    .iter()
                    .map(FoldedBlock::fold)
                    .collect::<Option<Vec<_>>>()
                    .map(FoldedLayer::Blocks),
            })
            .collect::<Option<Vec<_>>>()?;
        Some(Self {
            layers,
            out_indices: net.out_indices.clone(),
        })
    }

    /// The maps of one image at the returned layers (`split`: see [`FoldedConv2d::forward_batch`]).
    fn forward_image(&self, mut x: Map, split: bool) -> Vec<Map> {
        let last = self.out_indices.iter().copied().max().unwrap_or(0);
        let mut outs = Vec::with_capacity(self.out_indices.len());
        for (i, layer) in self.layers.iter().enumerate().take(last + 1) {
            x = match layer {
                FoldedLayer::Conv(c) => c.forward(&x, None, split),
                FoldedLayer::Blocks(bs) => bs.iter().fold(x, |x, b| b.forward(x, split)),
            };
            if self.out_indices.contains(&i) {
                outs.push(x.clone());
            }
        }
        outs
    }

    /// # Shapes
    /// - `images`: `[n, c, h, w]`
    /// - output: one `[n, c_i, h_i, w_i]` map per `out_indices` entry, as
    ///   [`EfficientNet::forward`]
    pub fn forward(&self, images: Tensor<4>) -> Vec<Tensor<4>> {
        let device = images.device();
        let n = images.dims()[0];
        let mut outs: Vec<Vec<Map>> = per_image(split_maps(images), |_, img, split| {
            self.forward_image(img, split)
        });
        (0..self.out_indices.len())
            .map(|j| {
                let maps: Vec<Map> = outs.iter_mut().map(|m| std::mem::take(&mut m[j])).collect();
                let dims = maps.first().map_or([0; 4], |m| [n, m.c, m.h, m.w]);
                maps_to_tensor(&maps, dims, &device)
            })
            .collect()
    }
}
