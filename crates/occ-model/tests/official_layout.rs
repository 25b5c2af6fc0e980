//! Every key of the full-size official detector state dict (official-spec.md §12: 1317 keys,
//! 60,289,723 learnable parameters) lands on `ForecastOccConfig::official_nuscenes()` with the
//! right shape, and nothing is missing or left over, checked without initialising the 60 M
//! parameters. The key list comes from the reference modules at full size.
//! Regenerate: `.venv/bin/python tools/parity/export_fixtures.py official_keys`
//! (after `TORCH=1 bash tools/setup_venv.sh`; fixtures/official_keys/README.md).

use std::collections::BTreeMap;

use burn::prelude::*;
use occ_model::ForecastOccConfig;
use occ_model::import::check_official_layout;

fn official_shapes() -> BTreeMap<String, Vec<usize>> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/official_keys/keys.txt");
    let text = std::fs::read_to_string(&path).expect("read keys.txt");
    text.lines()
        .map(|line| {
            let (key, dims) = line.split_once(' ').expect("`key dims` line");
            let shape = dims
                .split(',')
                .filter(|d| !d.is_empty())
                .map(|d| d.parse().expect("dim"))
                .collect();
            (key.to_string(), shape)
        })
        .collect()
}

#[test]
fn official_state_dict_layout_fits_official_nuscenes() {
    let shapes = official_shapes();
    assert_eq!(shapes.len(), 1317);
    let model = ForecastOccConfig::official_nuscenes().init(&Device::flex());
    let checked = check_official_layout(&model, &shapes)
        .unwrap_or_else(|e| panic!("official layout does not fit:\n{e}"));
    // every entry but the BN step counters, with the 48 packed in_proj tensors split in three
    let bn_counters = shapes
        .keys()
        .filter(|k| k.ends_with("num_batches_tracked"))
        .count();
    let packed = shapes.keys().filter(|k| k.contains(".in_proj_")).count();
    assert_eq!(checked, shapes.len() - bn_counters + 2 * packed);
}
