"""The Python bindings against the CLI: the same window forecast by `forecastocc predict` and
by `Model.forecast`, the same metrics from `forecastocc eval` and `metrics.Evaluator`, and
errors that carry the Rust message. Run by tools/test_python.sh (CI: .ci/run)."""

import json
import os
import subprocess

import numpy as np
import pytest

import forecastocc as fo

HERE = os.path.dirname(os.path.abspath(__file__))
BIN = os.environ.get(
    "FORECASTOCC_BIN", os.path.join(HERE, "..", "..", "..", "target", "debug", "forecastocc")
)
# the parity fixture's weights as an official mmcv .pth (amplified: its forecasts vary) and
# their architecture (crates/occ-model/tests/fixtures/forecastocc_tiny/README.md)
FIXTURE = os.path.join(HERE, "..", "..", "occ-model", "tests", "fixtures", "forecastocc_tiny")
PTH, TOML = os.path.join(FIXTURE, "official.pth"), os.path.join(FIXTURE, "model.toml")


def cli(*args):
    subprocess.run([BIN, *map(str, args)], check=True, capture_output=True)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("py")
    data = root / "data"
    assert fo.synth.write_nuscenes(data, scenes=2, keyframes=8, seed=5, image_size=(96, 54)) == 2
    run = root / "run"
    cli("train", "--preset", "tiny", "--stage", "current", "--data", data, "--run", run,
        "--max-steps", "2", "--lr", "1e-3", "--checkpoint-every", "0")
    pred = root / "pred"
    cli("predict", "--weights", PTH, "--config", TOML, "--data", data, "--out", pred, "--pngs", "0")
    cc = root / "cc"
    cli("predict", "--weights", PTH, "--config", TOML, "--data", data, "--out", cc, "--pngs", "0",
        "--copy-current")
    metrics = root / "metrics.json"
    cli("eval", "--pred", pred, "--data", data, "--out", metrics, "--convention", "both")
    return data, run, pred, cc, json.loads(metrics.read_text())


def test_forecast_equals_the_cli_predict(world):
    data, run, pred, cc, _ = world
    model = fo.Model.load(PTH, config=TOML)
    assert model.weights_format == "pth" and model.cams == [0, 1]
    ds = fo.NuScenes(data)
    windows = ds.windows("val")
    assert len(windows) == 2
    for i, w in enumerate(windows):
        inputs = ds.window_inputs(i, split="val", image_size=model.image_size)
        assert inputs["imgs"].shape == (24, 3, *model.image_size)
        assert inputs["sensor2egos"].shape == (24, 4, 4)
        occ = model.forecast(**inputs)
        assert occ.dtype == np.uint8 and occ.shape == (3, 200, 200, 16)
        # not a constant field, so a layout mistake would show
        assert len(np.unique(occ)) > 2
        np.testing.assert_array_equal(occ, np.load(pred / f"{w['current']}.npz")["semantics"])
        current = model.forecast(**inputs, copy_current=True)
        np.testing.assert_array_equal(current, np.load(cc / f"{w['current']}.npz")["semantics"])
    # a training checkpoint loads as well, with its EMA weights
    trained = fo.Model.load(run)
    assert trained.weights_format == "checkpoint" and trained.used_ema


def test_evaluator_equals_the_cli_eval(world):
    data, _, pred, _, metrics = world
    ds = fo.NuScenes(data)
    official, occ3d = fo.metrics.Evaluator("official"), fo.metrics.Evaluator("occ3d")
    for i, w in enumerate(ds.windows("val")):
        p = np.load(pred / f"{w['current']}.npz")["semantics"]
        gt = fo.read_future_gt(ds, i)
        official.add(p, gt)
        occ3d.add(p, gt, fo.read_future_gt(ds, i, key="mask_camera"))
    got = official.result()
    assert got["samples"] == 2
    for key in ("+1s_miou", "+2s_iou", "+3s_iou_manmade", "+1s_precision"):
        assert got[key] == pytest.approx(metrics[key], abs=1e-9), key
    got = occ3d.result()
    for key in ("+1s_miou", "+3s_iou_terrain"):
        want = metrics["occ3d"][key]
        if want is None:  # NaN in the Occ3D convention (class absent)
            assert np.isnan(got[key])
        else:
            assert got[key] == pytest.approx(want, abs=1e-9), key
    # a perfect forecast scores 100 on the classes it holds
    gt = fo.read_future_gt(ds, 0)
    perfect = fo.metrics.evaluate(gt, gt)
    assert perfect["+1s_iou"] == pytest.approx(100.0)
    # one frame scores as +1 s only
    single = fo.metrics.evaluate(gt[0], gt[0])
    assert "+1s_miou" in single and "+2s_miou" not in single
    # a refused sample changes nothing
    ev = fo.metrics.Evaluator()
    ev.add(gt, gt)
    before = ev.result()
    bad = gt.copy()
    bad[2, 0, 0, 0] = 40
    with pytest.raises(ValueError, match="class 40"):
        ev.add(gt, bad)
    with pytest.raises(ValueError, match="horizon"):
        ev.add(gt[0], gt[0])
    assert ev.result() == before


def test_errors_carry_the_rust_message(world, tmp_path):
    data, run, _, _, _ = world
    with pytest.raises(RuntimeError, match="nope.pth"):
        fo.Model.load(tmp_path / "nope.pth")
    junk = tmp_path / "weights.bin"
    junk.write_bytes(b"hello world")
    with pytest.raises(RuntimeError, match="not a weights file"):
        fo.Model.load(junk)
    with pytest.raises(ValueError, match="unknown preset|preset"):
        fo.Model.load(run, preset="no_such_preset")
    model = fo.Model.load(run)
    inputs = fo.NuScenes(data).window_inputs(0, image_size=model.image_size)
    inputs["imgs"] = inputs["imgs"][:, :, :10]
    with pytest.raises(RuntimeError, match="images are"):
        model.forecast(**inputs)
    with pytest.raises(ValueError, match="shape"):
        fo.metrics.evaluate(np.zeros((5, 5), np.uint8), np.zeros((5, 5), np.uint8))
    with pytest.raises(ValueError, match="mask"):
        fo.metrics.evaluate(np.zeros((200, 200, 16), np.uint8),
                            np.zeros((200, 200, 16), np.uint8), convention="occ3d")
    truncated = tmp_path / "labels.npz"
    gts = data / "gts"
    first = next(gts.rglob("labels.npz"))
    truncated.write_bytes(first.read_bytes()[:100])
    with pytest.raises(RuntimeError, match="labels.npz"):
        fo.read_occ3d(truncated)
    with pytest.raises(ValueError, match="split"):
        fo.NuScenes(data).windows("validation")


def test_read_semantickitti_voxels_gives_the_evaluation_target(tmp_path):
    data = tmp_path / "kitti"
    cli("synth", "--format", "kitti", "--scenes", "2", "--keyframes", "8", "--out", data)
    pred = tmp_path / "pred"
    cli("baseline", "copy-gt", "--data", data, "--out", pred, "--split", "val")
    first = sorted((pred / "08").glob("*.npz"))[0]
    copied = np.load(first)["semantics"][0]  # the current frame's SSC target, +1 s slot
    voxels = data / "sequences" / "08" / "voxels"
    by_file = fo.read_semantickitti_voxels(voxels / f"{first.stem}.label")
    by_frame = fo.read_semantickitti_voxels(voxels, frame=int(first.stem))
    assert set(by_file) == {"occupancy", "labels", "invalid", "occluded", "ssc"}
    for key, value in by_file.items():
        assert value.shape == (256, 256, 32), key
        assert np.array_equal(value, by_frame[key]), key
    ssc, invalid = by_file["ssc"], by_file["invalid"].astype(bool)
    assert by_file["labels"].dtype == np.uint16 and ssc.dtype == np.uint8
    assert (ssc[invalid] == 255).all(), "invalid voxels are ignored (255)"
    scored = ssc != 255
    assert np.array_equal(ssc[scored], copied[scored])
    assert 0 < np.count_nonzero(ssc[scored]) < ssc.size
    with pytest.raises(ValueError, match="frame"):
        fo.read_semantickitti_voxels(voxels)
    with pytest.raises(RuntimeError, match="000999"):
        fo.read_semantickitti_voxels(voxels, frame=999)
