//! The 3D half of the forward on the CPU engine: pooling, `pre_process_net`, the slot pairs and
//! their decoding, channels-last from the pooling to the logits ([`crate::kernels::occ3d`]).
//! The slots are the stock forward's ([`Lifted`]): the current-time pair `[t-1, t]`, then
//! `[t, horizon]` per distinct horizon.
//!
//! Spec: official-spec.md §5.5 (BEVPool v2), §1.7 (lifting, the official-compat quirk), §1.8
//! (3D fusion and encoder), §7 (head).

use burn::prelude::*;

use crate::common::StageClock;
use crate::forecastocc::{ForecastOcc, Lifted, StageTimes};
use crate::kernels::fold::values_f32;
use crate::kernels::occ3d::{EncodeTimes, Occ3dKernels, pool_volumes};
use crate::kernels::volume::{ClVolume, channels_last};
use crate::view::DepthNetOutput;
use crate::view::voxel_pool::PoolIndexHost;

/// [`ForecastOcc::fuse_and_encode`] on the folded 3D networks `k`.
pub(super) fn fuse_and_encode(
    model: &ForecastOcc,
    k: &Occ3dKernels,
    l: &Lifted<'_>,
    times: &mut StageTimes,
) -> Tensor<5> {
    let mut clock = StageClock::start();
    let (b, nh) = (l.batch, model.num_horizons);
    // pooled volumes, then pre_process_net on each; items the index does not cover are zero
    // volumes with identical outputs, computed once
    let mut lift = |out: &DepthNetOutput, index: &PoolIndexHost, out_batch: usize| {
        let vols = pool_volumes(
            &values_f32(out.depth.clone()),
            &channels_last(out.context.clone()),
            out.context.dims()[1],
            index,
            out_batch,
        );
        clock.lap(&mut times.pooling_s);
        let mut zero: Option<ClVolume> = None;
        let pre: Vec<ClVolume> = vols
            .into_iter()
            .enumerate()
            .map(|(i, v)| {
                if i < index.batch {
                    k.pre_process.forward_last(v)
                } else {
                    zero.get_or_insert_with(|| k.pre_process.forward_last(v))
                        .clone()
                }
            })
            .collect();
        clock.lap(&mut times.pre_process_s);
        pre
    };
    let prev = l.prev.map(|(out, idx)| lift(out, idx, b));
    let cur = lift(l.cur.0, l.cur.1, b);
    let fut = l.fut.map(|fut| {
        let (index, out_batch) = l.fut_index(model);
        lift(fut, index.as_ref().unwrap_or(l.cur.1), out_batch)
    });
    let mut pairs: Vec<(&ClVolume, &ClVolume)> = Vec::new();
    if let Some(prev) = &prev {
        pairs.extend(prev.iter().zip(&cur));
    }
    if let Some(fut) = &fut {
        for h in 0..l.distinct_horizons(nh) {
            pairs.extend(cur.iter().zip(&fut[h * b..(h + 1) * b]));
        }
    }
    let mut t = EncodeTimes::default();
    let logits = k.encode(&pairs, &l.cur.0.depth.device(), &mut t);
    times.encoder_3d_backbone_s += t.encoder_s;
    times.encoder_3d_neck_s += t.fpn_s;
    times.head_s += t.head_s;
    logits
}
