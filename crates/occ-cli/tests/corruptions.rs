//! A table of corrupted inputs run against the real `forecastocc` binary: each row damages a
//! fresh copy of a small synthetic dataset (written by the binary itself), runs one command and
//! checks the outcome class. Only `std::process::Command`, so this test does not link burn.
//!
//! - `Error(x)`: non-zero exit, stderr names `x` (a file, key, flag or line), no panic.
//! - `Warning(x)`: exit 0, stderr names `x`.
//! - `Accepted`: exit 0.
//!
//! `@M` in an expectation is replaced by what the row's mutation returns (the damaged file's
//! name). In the arguments `@D` is the row's dataset copy, `@W` its scratch folder, `@RUN` a run
//! folder trained for one step and `@CONFIGS` the repository's `configs/`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

use crate::s;

const BIN: &str = env!("CARGO_BIN_EXE_forecastocc");

#[derive(Debug, Clone, Copy)]
enum Expect {
    Error(&'static str),
    Warning(&'static str),
    Accepted,
}

#[derive(Debug, Clone, Copy)]
enum Base {
    NuScenes,
    Kitti,
}

/// What a mutation sees.
struct Ctx<'a> {
    /// The row's own copy of the dataset.
    data: &'a Path,
    /// The row's scratch folder.
    work: &'a Path,
    fixtures: &'a Fixtures,
}

struct Row {
    name: &'static str,
    base: Base,
    /// Damages the copy; returns the name `@M` stands for.
    mutate: fn(&Ctx) -> String,
    args: &'static [&'static str],
    expect: Expect,
    /// An extra check on the scratch folder after the command.
    after: Option<fn(&Path)>,
}

/// The clean inputs, written once.
struct Fixtures {
    nuscenes: PathBuf,
    /// A nuScenes set with smaller camera images (source of a wrong-size JPEG).
    small: PathBuf,
    kitti: PathBuf,
    /// A tiny model trained for one step on `nuscenes`.
    run: PathBuf,
    /// copy-current-GT predictions for `nuscenes` and `kitti`.
    nu_pred: PathBuf,
    kitti_pred: PathBuf,
}

fn forecastocc(args: &[String]) -> Output {
    Command::new(BIN)
        .args(args)
        .env_remove("RUST_LOG")
        .output()
        .expect("forecastocc runs")
}

fn ok(args: &[&str]) {
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    let out = forecastocc(&args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Fixtures {
    fn build(root: &Path) -> Self {
        let f = Self {
            nuscenes: root.join("nuscenes"),
            small: root.join("small"),
            kitti: root.join("kitti"),
            run: root.join("run"),
            nu_pred: root.join("nu_pred"),
            kitti_pred: root.join("kitti_pred"),
        };
        let (nu, small, kitti) = (s(&f.nuscenes), s(&f.small), s(&f.kitti));
        #[rustfmt::skip]
        let synth: [&[&str]; 3] = [
            &["synth", "--format", "nuscenes", "--scenes", "2", "--keyframes", "7",
              "--image-size", "64x36", "--out", nu],
            &["synth", "--format", "nuscenes", "--scenes", "1", "--keyframes", "2",
              "--image-size", "32x18", "--out", small],
            &["synth", "--format", "kitti", "--scenes", "2", "--keyframes", "7",
              "--image-size", "64x20", "--out", kitti],
        ];
        for args in synth {
            ok(args);
        }
        ok(&[
            "train",
            "--preset",
            "tiny",
            "--stage",
            "current",
            "--data",
            nu,
            "--run",
            s(&f.run),
            "--max-steps",
            "1",
        ]);
        ok(&["baseline", "copy-gt", "--data", nu, "--out", s(&f.nu_pred)]);
        ok(&[
            "baseline",
            "copy-gt",
            "--data",
            kitti,
            "--out",
            s(&f.kitti_pred),
        ]);
        f
    }
}

/// Hard-links every file of `from` into `to` (mutations replace files, never edit them).
fn link_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for entry in std::fs::read_dir(from).expect("read_dir") {
        let entry = entry.expect("entry");
        let target = to.join(entry.file_name());
        if entry.file_type().expect("file type").is_dir() {
            link_tree(&entry.path(), &target);
        } else {
            std::fs::hard_link(entry.path(), &target).expect("hard link");
        }
    }
}

/// Replaces `path` by `f(its bytes)` (a new file, so the clean set it links to is untouched).
fn rewrite(path: &Path, f: impl FnOnce(Vec<u8>) -> Vec<u8>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    std::fs::remove_file(path).expect("remove");
    std::fs::write(path, f(bytes)).expect("write");
}

fn rewrite_text(path: &Path, f: impl FnOnce(String) -> String) {
    rewrite(path, |b| {
        f(String::from_utf8(b).expect("utf-8")).into_bytes()
    });
}

/// Replaces the first `"key": [...]` array value (nested brackets included) by `new`.
fn replace_json_array(text: String, key: &str, new: &str) -> String {
    let at = text.find(&format!("\"{key}\":")).expect("key present");
    let open = at + text[at..].find('[').expect("array");
    let mut depth = 0;
    for (i, c) in text[open..].char_indices() {
        match c {
            '[' => depth += 1,
            ']' => {
                depth -= 1;
                if depth == 0 {
                    return format!("{}{new}{}", &text[..open], &text[open + i + 1..]);
                }
            }
            _ => {}
        }
    }
    panic!("unbalanced array for {key}");
}

/// The first file (sorted) of `dir`.
fn first_file(dir: &Path) -> PathBuf {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .expect("read_dir")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files.into_iter().next().expect("a file")
}

fn file_name(p: &Path) -> String {
    p.file_name().expect("name").to_string_lossy().into_owned()
}

fn cam_front(ctx: &Ctx) -> PathBuf {
    first_file(&ctx.data.join("samples/CAM_FRONT"))
}

/// The first val-scene (`scene-0103`) `labels.npz`.
fn val_labels(ctx: &Ctx) -> PathBuf {
    let mut dirs: Vec<_> = std::fs::read_dir(ctx.data.join("gts/scene-0103"))
        .expect("gts")
        .map(|e| e.expect("entry").path())
        .collect();
    dirs.sort();
    dirs[0].join("labels.npz")
}

fn kitti_seq(ctx: &Ctx) -> PathBuf {
    ctx.data.join("sequences/08")
}

/// Re-encodes KITTI `image_2/000005.png` in `colour` (same pixels, as far as it holds them).
fn kitti_image_as(ctx: &Ctx, colour: image::ColorType) {
    let path = kitti_seq(ctx).join("image_2/000005.png");
    let img = image::open(&path).expect("png");
    let converted = match colour {
        image::ColorType::L8 => image::DynamicImage::ImageLuma8(img.to_luma8()),
        image::ColorType::Rgb16 => image::DynamicImage::ImageRgb16(img.to_rgb16()),
        other => panic!("{other:?}"),
    };
    std::fs::remove_file(&path).expect("remove");
    converted.save(&path).expect("save png");
}

/// A file of `crates/occ-data/tests/fixtures/images/` (tools/parity/image_fixtures.py).
fn image_fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../occ-data/tests/fixtures/images")
        .join(name)
}

/// `configs/tiny.toml` with one line replaced, written to `@W/model.toml`.
fn tiny_config_with(ctx: &Ctx, from: &str, to: &str) -> String {
    let tiny = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/tiny.toml");
    let text = std::fs::read_to_string(tiny).expect("tiny.toml");
    assert!(text.contains(from), "{from:?} not in tiny.toml");
    std::fs::write(ctx.work.join("model.toml"), text.replacen(from, to, 1)).expect("write");
    String::new()
}

/// Sets the declared uncompressed size of the first zip member (local header and central
/// directory) to 1000 bytes, so it inflates beyond it.
fn understate_first_member(bytes: Vec<u8>) -> Vec<u8> {
    let mut b = bytes;
    assert_eq!(&b[..4], b"PK\x03\x04", "a zip local header first");
    b[22..26].copy_from_slice(&1000u32.to_le_bytes());
    let central = b
        .windows(4)
        .position(|w| w == b"PK\x01\x02")
        .expect("central directory");
    b[central + 24..central + 28].copy_from_slice(&1000u32.to_le_bytes());
    b
}

fn nothing(_: &Ctx) -> String {
    String::new()
}

/// Every sample's timestamp mirrored, so each scene's times run against its prev/next chain.
fn reverse_timestamps(ctx: &Ctx) -> String {
    rewrite_text(&ctx.data.join("v1.0-mini/sample.json"), |t| {
        let mut v: serde_json::Value = serde_json::from_str(&t).expect("sample.json");
        for s in v.as_array_mut().expect("array") {
            let ts = s["timestamp"].as_i64().expect("timestamp");
            s["timestamp"] = serde_json::json!(3_000_000_000_000_000i64 - ts);
        }
        serde_json::to_string(&v).expect("json")
    });
    String::new()
}

fn truncate_jpeg(ctx: &Ctx) -> String {
    let jpg = cam_front(ctx);
    rewrite(&jpg, |b| b[..500.min(b.len() / 2)].to_vec());
    file_name(&jpg)
}

fn copy_run(ctx: &Ctx) -> String {
    link_tree(&ctx.fixtures.run, &ctx.work.join("run"));
    String::new()
}

/// Copies the trained run to `@W/run` and rewrites its checkpoint: `f` gets the JSON header and
/// the tensor data (f32 little endian, in header order). Returns the checkpoint's file name.
fn edit_checkpoint(ctx: &Ctx, f: impl FnOnce(&mut serde_json::Value, &mut Vec<u8>)) -> String {
    copy_run(ctx);
    let ckpt = ctx.work.join("run/checkpoints/step-00000001.ckpt");
    rewrite(&ckpt, |b| {
        assert_eq!(&b[..8], b"OCCCKPT1");
        let hlen = u64::from_le_bytes(b[8..16].try_into().expect("8 bytes")) as usize;
        let mut header: serde_json::Value =
            serde_json::from_slice(&b[16..16 + hlen]).expect("checkpoint header");
        let mut data = b[16 + hlen..].to_vec();
        f(&mut header, &mut data);
        let h = serde_json::to_vec(&header).expect("header");
        let mut out = b"OCCCKPT1".to_vec();
        out.extend_from_slice(&(h.len() as u64).to_le_bytes());
        out.extend_from_slice(&h);
        out.extend_from_slice(&data);
        out
    });
    file_name(&ckpt)
}

/// Grows the first tensor of `group` whose name ends with `suffix` by one value (header and
/// data), keeping the file well-formed; returns its name.
fn grow_tensor(header: &mut serde_json::Value, data: &mut Vec<u8>, group: &str) -> String {
    let tensors = header["tensors"].as_array_mut().expect("tensors");
    let mut offset = 0;
    for t in tensors.iter_mut() {
        let len = t["len"].as_u64().expect("len") as usize;
        let name = t["name"].as_str().expect("name").to_string();
        if name.starts_with(group) && t["dims"].as_array().is_some_and(|d| d.len() == 1) {
            t["len"] = (len + 1).into();
            t["dims"] = serde_json::json!([len + 1]);
            let end = offset + 4 * len;
            data.splice(end..end, 0f32.to_le_bytes());
            return name;
        }
        offset += 4 * len;
    }
    panic!("no 1-D {group} tensor");
}

fn metrics_kept(work: &Path) {
    let text = std::fs::read_to_string(work.join("run/metrics.jsonl")).expect("metrics.jsonl");
    assert_eq!(
        text.lines().count(),
        1,
        "the run's metrics were truncated: {text:?}"
    );
}

fn copy_nu_pred(ctx: &Ctx) -> String {
    link_tree(&ctx.fixtures.nu_pred, &ctx.work.join("pred"));
    String::new()
}

fn extra_pred_file(ctx: &Ctx) -> String {
    copy_nu_pred(ctx);
    std::fs::write(ctx.work.join("pred/notes.txt"), "hello").expect("write");
    String::new()
}

fn bad_label_id(ctx: &Ctx) -> String {
    link_tree(&ctx.fixtures.kitti_pred, &ctx.work.join("pred"));
    // 000010 is a future frame of the one val window (000000); 123 is no raw label id
    rewrite(&kitti_seq(ctx).join("voxels/000010.label"), |mut b| {
        b[..4].copy_from_slice(&123u32.to_le_bytes());
        b
    });
    String::new()
}

fn no_pred_folder(work: &Path) {
    assert!(
        !work.join("pred").exists(),
        "a failed predict left {}",
        work.join("pred").display()
    );
}

fn row(
    name: &'static str,
    base: Base,
    mutate: fn(&Ctx) -> String,
    args: &'static [&'static str],
    expect: Expect,
) -> Row {
    Row {
        name,
        base,
        mutate,
        args,
        expect,
        after: None,
    }
}

#[rustfmt::skip]
fn rows() -> Vec<Row> {
    use Base::{Kitti, NuScenes};
    use Expect::{Accepted, Error, Warning};
    const TRAIN: &[&str] = &["train", "--preset", "tiny", "--stage", "current", "--data", "@D",
                             "--run", "@W/run", "--max-steps", "1"];
    const INSPECT: &[&str] = &["inspect", "@D", "--strict"];
    const RENDER: &[&str] = &["render-gt", "@D", "--out", "@W/gt.png"];
    const RENDER_KITTI: &[&str] = &["render-gt", "@D", "--sample", "08/000005", "--out", "@W/gt.png"];
    const CONFIG: &[&str] = &["train", "--config", "@W/model.toml", "--stage", "current", "--data",
                              "@D", "--run", "@W/run", "--max-steps", "1"];
    vec![
        // clean inputs
        row("clean nuscenes inspect", NuScenes, nothing, INSPECT, Accepted),
        row("clean kitti inspect", Kitti, nothing, INSPECT, Accepted),
        row("clean nuscenes render-gt", NuScenes, nothing, RENDER, Accepted),
        row("clean eval", NuScenes, copy_nu_pred,
            &["eval", "--pred", "@W/pred", "--data", "@D", "--out", "@W/m.json", "--strict"], Accepted),
        // (1) run folders
        row("fresh train into a used run folder", NuScenes, copy_run, TRAIN, Error("--resume")),
        row("train --overwrite into a used run folder", NuScenes, copy_run,
            &["train", "--preset", "tiny", "--stage", "current", "--data", "@D", "--run", "@W/run",
              "--max-steps", "1", "--overwrite"], Accepted),
        // (2) decoded data
        row("truncated camera JPEG: inspect", NuScenes, truncate_jpeg, INSPECT, Error("@M")),
        row("truncated camera JPEG: render-gt", NuScenes, truncate_jpeg, RENDER, Error("@M")),
        row("truncated camera JPEG: train", NuScenes, |ctx| {
            // every CAM_FRONT image, so the one-step run meets one
            for entry in std::fs::read_dir(ctx.data.join("samples/CAM_FRONT")).expect("dir") {
                rewrite(&entry.expect("entry").path(), |b| b[..300].to_vec());
            }
            String::new()
        }, TRAIN, Error("CAM_FRONT")),
        row("PNG renamed .jpg: inspect", NuScenes, |ctx| {
            let jpg = cam_front(ctx);
            let png = first_file(&ctx.fixtures.nuscenes.join("maps"));
            rewrite(&jpg, |_| std::fs::read(png).expect("png"));
            file_name(&jpg)
        }, INSPECT, Error("@M")),
        row("camera JPEG of the wrong size: inspect", NuScenes, |ctx| {
            let jpg = cam_front(ctx);
            let small = first_file(&ctx.fixtures.small.join("samples/CAM_FRONT"));
            rewrite(&jpg, |_| std::fs::read(small).expect("jpg"));
            file_name(&jpg)
        }, INSPECT, Error("@M")),
        row("KITTI image of the wrong size: inspect", Kitti, |ctx| {
            let png = first_file(&ctx.fixtures.nuscenes.join("maps")); // 64x64, not 64x20
            rewrite(&kitti_seq(ctx).join("image_2/000005.png"), |_| std::fs::read(png).expect("png"));
            String::new()
        }, INSPECT, Error("000005")),
        row("missing KITTI image: inspect", Kitti, |ctx| {
            std::fs::remove_file(kitti_seq(ctx).join("image_2/000005.png")).expect("remove");
            String::new()
        }, INSPECT, Error("image_2/000005.png")),
        row("LiDAR .pcd.bin of NaN points only: inspect", NuScenes, |ctx| {
            let pcd = first_file(&ctx.data.join("samples/LIDAR_TOP"));
            rewrite(&pcd, |b| b.chunks(4).flat_map(|_| f32::NAN.to_le_bytes()).collect());
            file_name(&pcd)
        }, INSPECT, Error("@M")),
        row("KITTI voxel .bin of the wrong size: inspect", Kitti, |ctx| {
            rewrite(&kitti_seq(ctx).join("voxels/000000.bin"), |b| b[..1000].to_vec());
            String::new()
        }, INSPECT, Error("000000.bin")),
        row("sample timestamps that run backwards: inspect", NuScenes, reverse_timestamps,
            INSPECT, Error("timestamp")),
        row("sample timestamps that run backwards: predict", NuScenes, reverse_timestamps,
            &["predict", "--checkpoint", "@RUN", "--data", "@D", "--out", "@W/pred"],
            Error("sample.json")),
        row("sample timestamps that run backwards: train", NuScenes, reverse_timestamps, TRAIN,
            Error("sample.json")),
        // (3) geometry
        row("all-zero calibrated_sensor quaternion: inspect", NuScenes, |ctx| {
            rewrite_text(&ctx.data.join("v1.0-mini/calibrated_sensor.json"),
                         |t| replace_json_array(t, "rotation", "[0.0, 0.0, 0.0, 0.0]"));
            String::new()
        }, INSPECT, Error("calibrated_sensor.json")),
        row("all-zero calibrated_sensor quaternion: render-gt", NuScenes, |ctx| {
            rewrite_text(&ctx.data.join("v1.0-mini/calibrated_sensor.json"),
                         |t| replace_json_array(t, "rotation", "[0.0, 0.0, 0.0, 0.0]"));
            String::new()
        }, RENDER, Error("calibrated_sensor.json")),
        row("non-unit calibrated_sensor quaternion: train", NuScenes, |ctx| {
            rewrite_text(&ctx.data.join("v1.0-mini/calibrated_sensor.json"),
                         |t| replace_json_array(t, "rotation", "[2.0, 0.0, 0.0, 0.0]"));
            String::new()
        }, TRAIN, Error("calibrated_sensor.json")),
        row("zero camera intrinsics: inspect", NuScenes, |ctx| {
            rewrite_text(&ctx.data.join("v1.0-mini/calibrated_sensor.json"),
                         |t| replace_json_array(t, "camera_intrinsic", "[[0, 0, 0], [0, 0, 0], [0, 0, 0]]"));
            String::new()
        }, INSPECT, Error("camera_intrinsic")),
        row("1e300 ego_pose translation: inspect", NuScenes, |ctx| {
            rewrite_text(&ctx.data.join("v1.0-mini/ego_pose.json"),
                         |t| replace_json_array(t, "translation", "[1e300, 0.0, 0.0]"));
            String::new()
        }, INSPECT, Error("ego_pose.json")),
        row("1e300 calibrated_sensor translation: the distance, not inf", NuScenes, |ctx| {
            rewrite_text(&ctx.data.join("v1.0-mini/calibrated_sensor.json"),
                         |t| replace_json_array(t, "translation", "[1e300, 0.0, 0.0]"));
            String::new()
        }, INSPECT, Error("is 1e300 m from the origin")),
        row("NaN in KITTI calib.txt: inspect", Kitti, |ctx| {
            rewrite_text(&kitti_seq(ctx).join("calib.txt"), |t| {
                let at = t.find("P2: ").expect("P2") + 4;
                let end = at + t[at..].find(' ').expect("value");
                format!("{}nan{}", &t[..at], &t[end..])
            });
            String::new()
        }, INSPECT, Error("calib.txt")),
        row("NaN in KITTI poses.txt: inspect", Kitti, |ctx| {
            rewrite_text(&kitti_seq(ctx).join("poses.txt"), |t| {
                let second = t.find('\n').expect("two lines") + 1;
                let end = second + t[second..].find(' ').expect("value");
                format!("{}nan{}", &t[..second], &t[end..])
            });
            String::new()
        }, INSPECT, Error("line 2")),
        // (4) configs and flags
        row("model file voxel_size_m = 0", NuScenes,
            |ctx| tiny_config_with(ctx, "voxel_size_m = 1.0", "voxel_size_m = 0.0"),
            CONFIG, Error("voxel_size_m")),
        row("model file voxel_size_m = nan", NuScenes,
            |ctx| tiny_config_with(ctx, "voxel_size_m = 1.0", "voxel_size_m = nan"),
            CONFIG, Error("voxel_size_m")),
        row("model file with a misspelt key names the file and line", NuScenes,
            |ctx| tiny_config_with(ctx, "voxel_size_m = 1.0", "voxel_size_m = 1.0\nvoxel_sise = 2"),
            CONFIG, Error("model.toml (line")),
        row("model file width_mult = 0", NuScenes,
            |ctx| tiny_config_with(ctx, "width_mult = 0.25", "width_mult = 0.0"),
            CONFIG, Error("width_mult")),
        row("model file 4000^3 grid", NuScenes,
            |ctx| tiny_config_with(ctx, "grid_dims = [16, 16, 4]", "grid_dims = [4000, 4000, 4000]"),
            CONFIG, Error("grid_dims")),
        row("train --budget nan", NuScenes, nothing,
            &["train", "--preset", "tiny", "--stage", "current", "--data", "@D", "--run", "@W/run",
              "--budget", "nan"], Error("'--budget <SECS>'")),
        row("train --budget inf", NuScenes, nothing,
            &["train", "--preset", "tiny", "--stage", "current", "--data", "@D", "--run", "@W/run",
              "--budget", "inf"], Error("'--budget <SECS>'")),
        row("train --budget -1", NuScenes, nothing,
            &["train", "--preset", "tiny", "--stage", "current", "--data", "@D", "--run", "@W/run",
              "--budget", "-1"], Error("'--budget <SECS>': must be a finite number >= 0 (got -1)")),
        row("train --lr 0", NuScenes, nothing,
            &["train", "--preset", "tiny", "--stage", "current", "--data", "@D", "--run", "@W/run",
              "--lr", "0"], Error("'--lr <LR>'")),
        row("train --cams 1,1", NuScenes, nothing,
            &["train", "--preset", "tiny", "--stage", "current", "--data", "@D", "--run", "@W/run",
              "--max-steps", "1", "--cams", "1,1"], Error("cams")),
        // (5) labels.npz
        row("labels.npz member inflating beyond its size: inspect", NuScenes, |ctx| {
            rewrite(&val_labels(ctx), understate_first_member);
            String::new()
        }, INSPECT, Error("labels.npz")),
        row("labels.npz member inflating beyond its size: eval", NuScenes, |ctx| {
            copy_nu_pred(ctx);
            // every val keyframe's, so the scored window meets one
            for entry in std::fs::read_dir(ctx.data.join("gts/scene-0103")).expect("gts") {
                rewrite(&entry.expect("entry").path().join("labels.npz"), understate_first_member);
            }
            String::new()
        }, &["eval", "--pred", "@W/pred", "--data", "@D", "--out", "@W/m.json"], Error("semantics.npy")),
        row("truncated labels.npz: inspect", NuScenes, |ctx| {
            rewrite(&val_labels(ctx), |b| b[..b.len() / 2].to_vec());
            String::new()
        }, INSPECT, Error("labels.npz")),
        // (7) prediction folders and raw labels
        row("extra file in a prediction folder: eval", NuScenes, extra_pred_file,
            &["eval", "--pred", "@W/pred", "--data", "@D", "--out", "@W/m.json"], Warning("notes.txt")),
        row("extra file in a prediction folder: eval --strict", NuScenes, extra_pred_file,
            &["eval", "--pred", "@W/pred", "--data", "@D", "--out", "@W/m.json", "--strict"],
            Error("notes.txt")),
        row("unknown raw SemanticKITTI label id: inspect", Kitti, bad_label_id, INSPECT,
            Error("000010.label")),
        row("unknown raw SemanticKITTI label id: eval", Kitti, bad_label_id,
            &["eval", "--pred", "@W/pred", "--data", "@D", "--out", "@W/m.json"], Error("000010.label")),
        // (8) a failed predict leaves no output folder
        Row {
            name: "predict on a truncated JPEG",
            base: NuScenes,
            mutate: |ctx| {
                for entry in std::fs::read_dir(ctx.data.join("samples/CAM_FRONT")).expect("dir") {
                    rewrite(&entry.expect("entry").path(), |b| b[..300].to_vec());
                }
                String::new()
            },
            args: &["predict", "--checkpoint", "@RUN", "--data", "@D", "--out", "@W/pred"],
            expect: Error("CAM_FRONT"),
            after: Some(no_pred_folder),
        },
        // (6) checkpoints whose values would panic or silently poison the model
        row("NaN weight in a checkpoint: predict", NuScenes, |ctx| {
            edit_checkpoint(ctx, |_, data| data[..4].copy_from_slice(&f32::NAN.to_le_bytes()))
        }, &["predict", "--checkpoint", "@W/run", "--data", "@D", "--out", "@W/pred"],
            Error("holds NaN at element 0")),
        Row {
            name: "AdamW moment longer than its parameter: train --resume",
            base: NuScenes,
            mutate: |ctx| {
                let mut moment = String::new();
                edit_checkpoint(ctx, |h, d| moment = grow_tensor(h, d, "optim/"));
                moment
            },
            args: &["train", "--preset", "tiny", "--stage", "current", "--data", "@D", "--run",
                    "@W/run", "--max-steps", "2", "--resume"],
            expect: Error("@M holds"),
            // an unreadable only checkpoint is an error, not a fresh start over the run
            after: Some(metrics_kept),
        },
        row("EMA average longer than its parameter: predict", NuScenes, |ctx| {
            let mut avg = String::new();
            edit_checkpoint(ctx, |h, d| avg = grow_tensor(h, d, "ema/"));
            avg
        }, &["predict", "--checkpoint", "@W/run/checkpoints/step-00000001.ckpt", "--data", "@D",
             "--out", "@W/pred"], Error("@M holds")),
        // (10) images as the world makes them (decode.rs `refused_layout`; what Pillow gives:
        // tools/parity/image_fixtures.py)
        row("grey 8-bit KITTI image: inspect", Kitti, |ctx| {
            kitti_image_as(ctx, image::ColorType::L8);
            String::new()
        }, INSPECT, Accepted),
        row("16-bit KITTI image: inspect", Kitti, |ctx| {
            kitti_image_as(ctx, image::ColorType::Rgb16);
            String::new()
        }, INSPECT, Error("a 16-bit image")),
        row("16-bit KITTI image: render-gt", Kitti, |ctx| {
            kitti_image_as(ctx, image::ColorType::Rgb16);
            String::new()
        }, RENDER_KITTI, Error("000005.png")),
        row("CMYK camera JPEG: inspect", NuScenes, |ctx| {
            let jpg = cam_front(ctx);
            rewrite(&jpg, |_| std::fs::read(image_fixture("cmyk.jpg")).expect("cmyk"));
            file_name(&jpg)
        }, INSPECT, Error("a CMYK JPEG")),
        row("CMYK camera JPEGs: train", NuScenes, |ctx| {
            for entry in std::fs::read_dir(ctx.data.join("samples/CAM_FRONT")).expect("dir") {
                let cmyk = std::fs::read(image_fixture("cmyk_64x36.jpg")).expect("cmyk");
                rewrite(&entry.expect("entry").path(), |_| cmyk);
            }
            String::new()
        }, TRAIN, Error("a CMYK JPEG")),
        // (11) odd places (occ_data::places)
        row("camera JPEG that is a link to itself: inspect", NuScenes, |ctx| {
            let jpg = cam_front(ctx);
            std::fs::remove_file(&jpg).expect("remove");
            std::os::unix::fs::symlink(jpg.file_name().expect("name"), &jpg).expect("link");
            file_name(&jpg)
        }, INSPECT, Error("Too many levels of symbolic links")),
        row("--data a link that loops: train", NuScenes, |ctx| {
            std::os::unix::fs::symlink("loop", ctx.work.join("loop")).expect("link");
            String::new()
        }, &["train", "--preset", "tiny", "--stage", "current", "--data", "@W/loop", "--run",
             "@W/run", "--max-steps", "1"], Error("a symbolic link that loops")),
        row("--run a file: train", NuScenes, |ctx| {
            std::fs::write(ctx.work.join("run"), b"x").expect("file");
            String::new()
        }, TRAIN, Error("the run folder is a file")),
        row("eval --out a folder", NuScenes, |ctx| {
            copy_nu_pred(ctx);
            std::fs::create_dir(ctx.work.join("m.json")).expect("folder");
            String::new()
        }, &["eval", "--pred", "@W/pred", "--data", "@D", "--out", "@W/m.json"],
            Error("--out is a folder")),
        // (9) arguments
        row("render-gt --sample abc/def (KITTI)", Kitti, nothing,
            &["render-gt", "@D", "--sample", "abc/def", "--out", "@W/gt.png"], Error("abc/def")),
        row("render-gt --sample 08 (KITTI, no frame)", Kitti, nothing,
            &["render-gt", "@D", "--sample", "08", "--out", "@W/gt.png"], Error("SEQ/FRAME")),
        row("render-gt --sample abc/def (nuScenes)", NuScenes, nothing,
            &["render-gt", "@D", "--sample", "abc/def", "--out", "@W/gt.png"], Error("abc/def")),
        row("clean kitti render-gt", Kitti, nothing, RENDER_KITTI, Accepted),
    ]
}

#[test]
fn corrupted_inputs_are_reported_not_panicked_on() {
    let start = Instant::now();
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("corruptions");
    let _ = std::fs::remove_dir_all(&root);
    let fixtures = Fixtures::build(&root.join("clean"));
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let mut failures = Vec::new();
    for (i, row) in rows().iter().enumerate() {
        let work = root.join(format!("row-{i:02}"));
        let data = work.join("data");
        let clean = match row.base {
            Base::NuScenes => &fixtures.nuscenes,
            Base::Kitti => &fixtures.kitti,
        };
        link_tree(clean, &data);
        let ctx = Ctx {
            data: &data,
            work: &work,
            fixtures: &fixtures,
        };
        let marker = (row.mutate)(&ctx);
        let args: Vec<String> = row
            .args
            .iter()
            .map(|a| {
                a.replace("@D", s(&data))
                    .replace("@W", s(&work))
                    .replace("@RUN", s(&fixtures.run))
                    .replace("@CONFIGS", s(&configs))
            })
            .collect();
        let out = forecastocc(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        let code = out.status.code();
        let verdict = match row.expect {
            _ if stderr.contains("panicked") => Err("panicked".to_string()),
            Expect::Error(x) => {
                let x = x.replace("@M", &marker);
                match code {
                    Some(0) => Err("exit 0, expected an error".to_string()),
                    _ if !stderr.contains(&x) => Err(format!("stderr does not name {x:?}")),
                    _ => Ok(()),
                }
            }
            Expect::Warning(x) => match code {
                Some(0) if stderr.contains(x) => Ok(()),
                Some(0) => Err(format!("stderr does not name {x:?}")),
                _ => Err(format!("exit {code:?}, expected a warning")),
            },
            Expect::Accepted if code == Some(0) => Ok(()),
            Expect::Accepted => Err(format!("exit {code:?}, expected success")),
        };
        if let Err(why) = verdict {
            failures.push(format!(
                "{}: {why}\n  args: {args:?}\n  stderr: {stderr}",
                row.name
            ));
        } else if let Some(after) = row.after {
            after(&work);
        }
        let _ = std::fs::remove_dir_all(&work);
    }
    eprintln!("{} rows in {:.1?}", rows().len(), start.elapsed());
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
