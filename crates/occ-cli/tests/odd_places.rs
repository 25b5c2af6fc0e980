//! Odd places (`occ_data::places`): read-only output folders, outputs where a file or a folder
//! stands, missing parents, data reached through symbolic links (and links that loop or point
//! nowhere), and folder names that are not UTF-8. Each gets an error that says what is wrong
//! with the place, or works.
//!
//! The read-only folder is a tmpfs mounted read-only in a private user + mount namespace
//! (`unshare --user --map-root-user --mount`): permission bits would not stop root, a read-only
//! mount does, and the mount vanishes with the shell that made it.

use std::ffi::OsStr;
use std::os::unix::ffi::OsStrExt as _;
use std::os::unix::fs::symlink;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::{forecastocc, run_ok, synth_nuscenes};

const BIN: &str = env!("CARGO_BIN_EXE_forecastocc");

fn run(args: &[&OsStr]) -> Output {
    forecastocc(args).output().expect("forecastocc runs")
}

/// [`run_ok`]'s stdout.
fn ok(args: &[&OsStr]) -> String {
    String::from_utf8_lossy(&run_ok(args).stdout).into_owned()
}

/// Runs `args`, expecting status 2 and an error containing every one of `want`.
fn refused(args: &[&OsStr], want: &[&str]) {
    let out = run(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    for w in want {
        assert!(err.contains(w), "{args:?}: {w:?} not in {err}");
    }
}

fn os(s: &str) -> &OsStr {
    OsStr::new(s)
}

fn synth(out: &Path) {
    synth_nuscenes(out, 2, 9, "64x36");
}

fn train<'a>(data: &'a Path, run_dir: &'a Path, steps: &'a str) -> Vec<&'a OsStr> {
    let mut v: Vec<&OsStr> = [
        "train",
        "--preset",
        "tiny",
        "--stage",
        "current",
        "--epochs",
        "100",
        "--warmup",
        "0",
        "--seed",
        "2",
        "--max-steps",
    ]
    .into_iter()
    .map(os)
    .collect();
    v.extend([os(steps), os("--data"), data.as_os_str(), os("--run")]);
    v.push(run_dir.as_os_str());
    v
}

fn predict<'a>(weights: &'a Path, data: &'a Path, out: &'a Path) -> Vec<&'a OsStr> {
    vec![
        os("predict"),
        os("--weights"),
        weights.as_os_str(),
        os("--data"),
        data.as_os_str(),
        os("--pngs"),
        os("1"),
        os("--out"),
        out.as_os_str(),
    ]
}

fn fresh(name: &str) -> PathBuf {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).expect("root");
    root
}

#[test]
fn links_loops_files_in_the_way_and_missing_parents() {
    let root = fresh("odd_places_links");
    let data = root.join("data");
    synth(&data);
    let (file, folder) = (root.join("a_file"), root.join("a_folder"));
    std::fs::write(&file, b"x").expect("file");
    std::fs::create_dir(&folder).expect("folder");
    let (link, looped, dangling) = (root.join("link"), root.join("loop"), root.join("dangling"));
    symlink("data", &link).expect("link");
    symlink("loop", &looped).expect("loop");
    symlink("nowhere", &dangling).expect("dangling");

    // a dataset through a link works, and so do missing parents of the outputs
    let run_dir = root.join("deep/er/run");
    ok(&train(&link, &run_dir, "2"));
    let pred = root.join("p/q/pred");
    ok(&predict(&run_dir, &link, &pred));
    ok(&[
        os("eval"),
        os("--pred"),
        pred.as_os_str(),
        os("--data"),
        link.as_os_str(),
        os("--out"),
        root.join("r/s/metrics.json").as_os_str(),
    ]);

    // links that do not resolve, as data and as outputs
    let loops = "a symbolic link that loops";
    refused(&[os("inspect"), looped.as_os_str()], &[loops]);
    refused(&train(&looped, &root.join("r1"), "1"), &[loops]);
    refused(&train(&data, &looped, "1"), &[loops]);
    refused(&predict(&run_dir, &data, &looped), &[loops]);
    refused(
        &train(&data, &dangling, "1"),
        &["a symbolic link to nowhere, which does not exist"],
    );
    assert!(!root.join("r1").exists(), "a refused run left its folder");

    // a file where a folder goes, a folder where a file goes, a file as a parent
    let is_file = "is a file; give a folder";
    refused(&train(&data, &file, "1"), &["the run folder ", is_file]);
    refused(
        &predict(&run_dir, &data, &file),
        &["the output folder ", is_file],
    );
    refused(
        &[
            os("synth"),
            os("--scenes"),
            os("1"),
            os("--out"),
            file.as_os_str(),
        ],
        &[is_file],
    );
    refused(
        &train(&data, &file.join("run"), "1"),
        &["cannot be created", "a_file is a file"],
    );
    refused(
        &[os("inspect"), file.as_os_str()],
        &["is a file, not a folder"],
    );
    refused(
        &train(&file, &root.join("r2"), "1"),
        &["is a file, not a folder"],
    );
    let folder_given = "--out is a folder; give a file name";
    refused(
        &[
            os("eval"),
            os("--pred"),
            pred.as_os_str(),
            os("--data"),
            data.as_os_str(),
            os("--out"),
            folder.as_os_str(),
        ],
        &[folder_given],
    );
    refused(
        &[
            os("render-gt"),
            data.as_os_str(),
            os("--out"),
            folder.as_os_str(),
        ],
        &[folder_given],
    );

    // a camera image inside the dataset that is a looping link: inspect lists it, predict
    // names it
    let cams = data.join("samples/CAM_FRONT");
    let mut images: Vec<PathBuf> = std::fs::read_dir(&cams)
        .expect("images")
        .flatten()
        .map(|e| e.path())
        .collect();
    images.sort();
    for image in &images {
        std::fs::remove_file(image).expect("remove");
        symlink(image.file_name().expect("name"), image).expect("self link");
    }
    let out = run(&[os("inspect"), os("--strict"), data.as_os_str()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stdout.contains("Too many levels of symbolic links"),
        "{stdout}"
    );
    refused(
        &predict(&run_dir, &data, &root.join("p2")),
        &["CAM_FRONT", "Too many levels of symbolic links"],
    );
    assert!(!root.join("p2").exists() && !root.join("p2.partial").exists());
}

#[test]
fn names_that_are_not_utf8_work_end_to_end() {
    let root = fresh("odd_places_utf8");
    let odd = root.join(OsStr::from_bytes(b"caf\xe9 \xff"));
    let (data, run_dir, pred) = (odd.join("data"), odd.join("run"), odd.join("pred"));
    synth(&data);
    let report = ok(&[os("inspect"), os("--json"), data.as_os_str()]);
    let report: serde_json::Value = serde_json::from_str(&report).expect("inspect --json");
    assert_eq!(
        report["dataroot"]["unix_bytes"].as_array().map(|a| a.len()),
        Some(data.as_os_str().len()),
        "{}",
        report["dataroot"]
    );
    ok(&train(&data, &run_dir, "2"));
    let mut resume = train(&data, &run_dir, "3");
    resume.push(os("--resume"));
    let stdout = ok(&resume);
    assert!(stdout.starts_with("3 steps (1 this run"), "{stdout}");
    ok(&predict(&run_dir, &data, &pred));
    let metrics = odd.join("metrics.json");
    ok(&[
        os("eval"),
        os("--pred"),
        pred.as_os_str(),
        os("--data"),
        data.as_os_str(),
        os("--out"),
        metrics.as_os_str(),
    ]);
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&metrics).expect("metrics")).expect("json");
    assert!(m.is_object());
    let recorded: serde_json::Value =
        serde_json::from_slice(&std::fs::read(pred.join("predict.json")).expect("predict.json"))
            .expect("json");
    assert!(
        recorded["out_dir"]["unix_bytes"].is_array(),
        "{}",
        recorded["out_dir"]
    );
}

#[test]
fn a_read_only_output_folder_is_named_with_the_reason() {
    let root = fresh("odd_places_ro");
    let data = root.join("data");
    synth(&data);
    let run_dir = root.join("run");
    ok(&train(&data, &run_dir, "1"));
    let ro = root.join("ro");
    std::fs::create_dir(&ro).expect("mount point");
    let q = |p: &Path| format!("'{}'", p.to_str().expect("utf-8"));
    let (d, r) = (q(&data), q(&run_dir));
    let commands = [
        format!("train --preset tiny --stage current --max-steps 1 --data {d} --run \"$RO/run\""),
        format!("predict --weights {r} --data {d} --out \"$RO/pred\""),
        "synth --scenes 1 --keyframes 9 --image-size 64x36 --out \"$RO/data\"".to_string(),
        format!("render-gt {d} --out \"$RO/gt.png\""),
    ];
    let script: String = std::iter::once("mount -t tmpfs -o ro occ-test \"$RO\"\n".to_owned())
        .chain(commands.iter().map(|c| {
            format!("rc=0; \"$BIN\" {c} >/dev/null 2>\"$ERR\" || rc=$?; echo \"rc=$rc $(tail -n1 \"$ERR\")\"\n")
        }))
        .collect();
    let out = Command::new("unshare")
        .args([
            "--user",
            "--map-root-user",
            "--mount",
            "sh",
            "-euc",
            &script,
        ])
        .env("RO", &ro)
        .env("BIN", BIN)
        .env("ERR", root.join("stderr"))
        .env_remove("RUST_LOG")
        .output()
        .expect("unshare runs (util-linux)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), commands.len(), "{stdout}");
    for (line, c) in lines.iter().zip(&commands) {
        assert!(line.starts_with("rc=2 error: "), "{c}: {line}");
        assert!(line.contains("Read-only file system"), "{c}: {line}");
        assert!(
            line.contains("/ro/"),
            "{c}: the error names no path: {line}"
        );
    }
    assert!(
        std::fs::read_dir(&ro).expect("ro").next().is_none(),
        "the mount is visible outside its namespace"
    );
}
