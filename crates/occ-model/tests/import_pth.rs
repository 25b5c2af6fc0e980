//! `forecastocc import` on real `torch.save` containers: the mmcv checkpoint (`meta` with numpy
//! values, `optimizer`), an EMA hook file and a bare `module.`-prefixed state dict import strictly
//! and reproduce the committed npz weights exactly (and the head still matches its PyTorch
//! output); a container with a key removed or an extra key fails naming it; the burnpack record
//! round-trips; the timm `tf_efficientnet_b3` table maps every timm key onto the mmcls key that
//! the numerically verified positional pairing gives, and onto `EfficientNetConfig::b3()`.
//! Regenerate: `.venv/bin/python tools/parity/export_fixtures.py import`
//! (after `TORCH=1 bash tools/setup_venv.sh`; fixtures/import/README.md).

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::common::{Io, assert_close, fixture_dir, load, weights};
use burn::nn::Linear;
use burn::prelude::*;
use occ_model::backbone::efficientnet::EfficientNetConfig;
use occ_model::common::ConvModule3d;
use occ_model::head::{OccHeadConfig, occ_head_forward};
use occ_model::import::head::HEAD_KEYS;
use occ_model::import::neck::SECOND_FPN_KEYS;
use occ_model::import::pth::{
    CheckpointError, CheckpointKind, Container, import_official, load_bpk, read_pth, save_bpk,
};
use occ_model::import::timm::{TIMM_DROPPED_PREFIXES, timm_b3_key};
use occ_model::import::{TensorMap, check_layout};
use occ_model::neck::second_fpn::{SecondFpn, SecondFpnConfig};
use occ_model::tolerance::ErrorBudget;

/// Official-prefixed parts: the neck and the head of the detector.
#[derive(Module, Debug)]
struct NeckHead {
    img_neck: SecondFpn,
    final_conv: ConvModule3d,
    predicter: Vec<Linear>,
}

/// The head alone, under its official names.
#[derive(Module, Debug)]
struct Head {
    final_conv: ConvModule3d,
    predicter: Vec<Linear>,
}

fn head_cfg() -> OccHeadConfig {
    OccHeadConfig::new()
        .with_in_channels(8)
        .with_conv_channels(6)
        .with_hidden_channels(12)
}

fn neck(d: &Device) -> SecondFpn {
    SecondFpnConfig::forecastocc(vec![8, 12, 20, 40], vec![4, 6, 8, 14]).init(d)
}

fn head(d: &Device) -> Head {
    Head {
        final_conv: head_cfg().init_final_conv(d),
        predicter: head_cfg().init_predicter(d),
    }
}

fn pth(name: &str) -> PathBuf {
    fixture_dir("import").join(name)
}

/// Every float parameter of a module by burn path, as values.
fn values<M: Module>(m: &M) -> BTreeMap<String, Vec<f32>> {
    struct V(Vec<String>, BTreeMap<String, Vec<f32>>);
    impl burn::module::ModuleVisitor for V {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.0.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.0.pop();
        }
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
            let v = p.val().into_data().try_into_vec::<f32>().expect("f32");
            self.1.insert(self.0.join("."), v);
        }
    }
    let mut v = V(Vec::new(), BTreeMap::new());
    m.visit(&mut v);
    v.1
}

fn assert_same_values(a: &BTreeMap<String, Vec<f32>>, b: &BTreeMap<String, Vec<f32>>) {
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "parameter paths"
    );
    for (k, va) in a {
        // bit-exact: both come from the same f32 values
        let same = va
            .iter()
            .zip(&b[k])
            .all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same && va.len() == b[k].len(), "{k} differs");
    }
}

#[test]
fn mmcv_container_imports_and_equals_the_npz_weights() {
    let d = Device::flex();
    let ckpt = read_pth(&pth("mmcv_neck_head.pth")).expect("reads");
    let Container::Wrapped {
        top_keys, updates, ..
    } = &ckpt.container
    else {
        panic!("mmcv container expected, got {}", ckpt.container);
    };
    assert_eq!(top_keys, &["meta", "optimizer", "state_dict"]);
    assert_eq!(*updates, None);
    assert!(!ckpt.container.is_ema());
    // 24 neck keys (4 int64 num_batches_tracked) + 6 head keys; nothing from meta / optimizer
    assert_eq!(ckpt.tensors.len(), 30);
    let model = NeckHead {
        img_neck: neck(&d),
        final_conv: head_cfg().init_final_conv(&d),
        predicter: head_cfg().init_predicter(&d),
    };
    let (model, summary) =
        import_official(model, &ckpt, CheckpointKind::Official).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(summary.report.ignored, 4, "num_batches_tracked");
    assert_eq!(summary.report.applied, 26);
    let prefixes: Vec<(&str, usize)> = summary
        .per_prefix
        .iter()
        .map(|p| (p.prefix.as_str(), p.keys))
        .collect();
    assert_eq!(
        prefixes,
        [("img_neck", 24), ("final_conv", 2), ("predicter", 4)]
    );
    let text = summary.to_string();
    assert!(text.contains("26 tensors applied"), "{text}");

    // the same tensors via the npz fixtures and the parity loader
    let npz_neck = load(neck(&d), "second_fpn", SECOND_FPN_KEYS);
    let npz_head = load(head(&d), "head", HEAD_KEYS);
    assert_same_values(&values(&model.img_neck), &values(&npz_neck));
    let imported_head = Head {
        final_conv: model.final_conv.clone(),
        predicter: model.predicter.clone(),
    };
    assert_same_values(&values(&imported_head), &values(&npz_head));
    // and the head still computes the PyTorch output
    let io = Io::open("head");
    let out = occ_head_forward(&model.final_conv, &model.predicter, io.tensor("input", &d));
    assert_close(
        "head from .pth",
        out,
        io.tensor("out", &d),
        &ErrorBudget::of_module(&imported_head),
    );

    // burnpack round trip (atomic write over an existing file)
    let dir = std::env::temp_dir().join(format!("occ-import-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let out = dir.join("neck_head.bpk");
    std::fs::write(&out, b"stale").expect("stale file");
    save_bpk(&model, &out).expect("saves");
    let fresh = NeckHead {
        img_neck: neck(&d),
        final_conv: head_cfg().init_final_conv(&d),
        predicter: head_cfg().init_predicter(&d),
    };
    let back = load_bpk(fresh, &out).expect("loads");
    assert_same_values(&values(&back), &values(&model));
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .expect("dir")
        .map(|e| e.expect("entry").file_name())
        .collect();
    assert_eq!(leftovers.len(), 1, "no temporary files left: {leftovers:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn ema_and_bare_module_prefixed_files_import() {
    let d = Device::flex();
    let npz_head = values(&load(head(&d), "head", HEAD_KEYS));
    let ema = read_pth(&pth("ema_head.pth")).expect("reads");
    assert!(ema.container.is_ema(), "{}", ema.container);
    assert!(
        matches!(
            ema.container,
            Container::Wrapped {
                epoch: Some(24),
                updates: Some(10584),
                ..
            }
        ),
        "{}",
        ema.container
    );
    let (h, _) = import_official(head(&d), &ema, CheckpointKind::OfficialEma).expect("imports");
    assert_same_values(&values(&h), &npz_head);

    let bare = read_pth(&pth("bare_module_head.pth")).expect("reads");
    assert_eq!(bare.container, Container::StateDict);
    assert!(bare.stripped_module_prefix);
    let (h, _) = import_official(head(&d), &bare, CheckpointKind::Official).expect("imports");
    assert_same_values(&values(&h), &npz_head);
    // a non-EMA file is refused as official-ema
    let err = import_official(head(&d), &bare, CheckpointKind::OfficialEma).expect_err("not EMA");
    assert!(matches!(err, CheckpointError::Container { .. }), "{err}");
}

#[test]
fn a_removed_key_fails_naming_it() {
    let d = Device::flex();
    let ckpt = read_pth(&pth("missing_key_head.pth")).expect("reads");
    let err = import_official(head(&d), &ckpt, CheckpointKind::Official).expect_err("missing");
    let CheckpointError::Mismatch { source, .. } = &err else {
        panic!("{err}");
    };
    assert_eq!(source.missing, ["predicter.1.bias (predicter.1.bias)"]);
    assert!(source.unused.is_empty(), "{err}");
    let text = err.to_string();
    assert!(text.contains("missing: predicter.1.bias"), "{text}");
    assert!(text.contains("missing_key_head.pth"), "{text}");
}

#[test]
fn an_extra_key_fails_naming_it() {
    let d = Device::flex();
    let ckpt = read_pth(&pth("extra_key_head.pth")).expect("reads");
    let err = import_official(head(&d), &ckpt, CheckpointKind::Official).expect_err("extra");
    let CheckpointError::Mismatch { source, .. } = &err else {
        panic!("{err}");
    };
    assert!(source.missing.is_empty(), "{err}");
    assert_eq!(source.unused, ["predicter.4.weight"]);
    assert!(
        err.to_string().contains("unused: predicter.4.weight"),
        "{err}"
    );
}

#[test]
fn timm_b3_keys_map_onto_the_mmcls_backbone() {
    let path = fixture_dir("import").join("timm_tf_efficientnet_b3_keys.txt");
    let text = std::fs::read_to_string(&path).expect("key list");
    let mut shapes = BTreeMap::new();
    let mut n = 0;
    for line in text.lines() {
        let mut it = line.split(' ');
        let (timm, mmcls) = (it.next().expect("timm key"), it.next().expect("mmcls key"));
        let shape: Vec<usize> = it
            .next()
            .filter(|s| !s.is_empty())
            .map(|s| s.split(',').map(|x| x.parse().expect("dim")).collect())
            .unwrap_or_default();
        if mmcls == "-" {
            assert!(
                TIMM_DROPPED_PREFIXES.iter().any(|p| timm.starts_with(p)),
                "{timm} must be dropped"
            );
            continue;
        }
        assert_eq!(timm_b3_key(timm), mmcls, "{timm}");
        shapes.insert(timm_b3_key(timm), shape);
        n += 1;
    }
    assert_eq!(n, 572, "timm keys without the classifier");
    let backbone = EfficientNetConfig::b3().init(&Device::flex());
    let checked = check_layout(&backbone, &shapes, &[]).unwrap_or_else(|e| panic!("{e}"));
    assert!(checked > 400, "{checked}");
}

#[test]
fn npz_fixture_weights_are_what_the_pth_holds() {
    // guards the premise of the tests above: the containers were built from these npz files
    let ckpt = read_pth(&pth("ema_head.pth")).expect("reads");
    let npz: TensorMap = weights("head");
    assert_eq!(ckpt.tensors, npz);
}
