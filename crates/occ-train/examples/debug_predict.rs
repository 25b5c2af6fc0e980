//! Debug: class histograms of a checkpoint's current-frame prediction in eval and train BN mode.
use std::path::PathBuf;
use std::sync::Arc;

use burn::prelude::*;
use occ_data::nuscenes::Split;
use occ_train::data::{HostBatch, SampleSource, SourceMode, WindowSource};
use occ_train::trainer::{Stage, collate, forward_current, load_trained};

fn hist(v: &[i64]) -> Vec<(i64, usize)> {
    let mut h = std::collections::BTreeMap::new();
    for &c in v {
        *h.entry(c).or_insert(0) += 1;
    }
    h.into_iter().collect()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let ckpt = PathBuf::from(&args[0]);
    let data = PathBuf::from(&args[1]);
    let use_ema = args.get(2).is_some_and(|s| s == "ema");
    for (name, device) in [("eval", Device::flex()), ("train", Device::flex().autodiff())] {
        let t = load_trained(&ckpt, use_ema, &device).expect("load");
        let cfg = t.config.model_config().expect("cfg");
        let mode = SourceMode { with_future: false, augment: false, with_depth: false };
        let mut mode = mode;
        mode.with_future = false;
        let src = WindowSource::open(&cfg, &t.config.data, &data, Split::Train, mode).expect("src");
        let src: Arc<dyn SampleSource> = Arc::new(src);
        for i in [0usize, 50] {
            let s = src.get(i, 0).expect("sample");
            let labels: Vec<i64> = s.labels[0].iter().map(|&c| i64::from(c)).collect();
            let batch = HostBatch { indices: vec![i], samples: vec![s] };
            let bt = collate(&cfg, &batch, Stage::Current, &device).expect("collate");
            let (logits, _) = forward_current(&t.model, &cfg, &bt.input);
            let [b, x, y, z, _] = logits.dims();
            let pred: Vec<i64> = logits.argmax(4).reshape([b, x, y, z]).try_into_vec_as::<i64>().expect("vec");
            let agree = pred.iter().zip(&labels).filter(|(a, b)| a == b).count();
            println!("{name} sample {i}: pred {:?}\n   labels {:?} agree {agree}/{}", hist(&pred), hist(&labels), labels.len());
        }
    }
}
