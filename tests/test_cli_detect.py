"""`seg2grasp detect`: the JSON contract, --masks, --save-masks, --weights, and one `error:` line (exit 2,
no traceback) for every bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from perception_helpers import box, scene, standing_cylinder

from app.cli import main
from core.frame import save_frame

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def frame_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("detect") / "frame"
    save_frame(scene(box(-0.1, 0.02, 0.07, 0.06, 0.05), standing_cylinder(0.1, -0.03, 0.035, 0.09)), d)
    return d


def detect(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(["detect", *args])
    out, err = capsys.readouterr()
    return rc, out, err


def test_json_document(frame_dir, capsys):
    rc, out, err = detect(capsys, str(frame_dir), "--json")
    assert rc == 0, err
    doc = json.loads(out)
    assert set(doc) == {"coordinates", "target", "objects", "timings_ms"}
    assert doc["coordinates"] == "world"
    assert set(doc["timings_ms"]) == {"segmentation", "filtering", "grasping", "classification", "total"}
    assert len(doc["objects"]) == 2
    keys = {"id", "area_px", "centroid", "plane_area_m2", "label", "label_confidence", "suction", "rejected"}
    for o in doc["objects"]:
        assert set(o) == keys
        assert len(o["centroid"]) == 3 and o["area_px"] > 100 and o["plane_area_m2"] > 0
        s = o["suction"]
        assert set(s) == {"point", "normal", "score", "terms"}
        # The paper's names, and the same values under the names of the first detect --json contract.
        assert set(s["terms"]) == {"S_theta", "S_d", "S_g", "angle", "distance", "count"}
        t = s["terms"]
        assert (t["S_theta"], t["S_d"], t["S_g"]) == (t["angle"], t["distance"], t["count"])
        assert abs(np.linalg.norm(s["normal"]) - 1) < 1e-3 and s["normal"][2] > 0.9
        assert o["rejected"] is None
    target = next(o for o in doc["objects"] if o["id"] == doc["target"])
    assert target["centroid"][2] == pytest.approx(0.09, abs=0.004)  # the taller cylinder


def test_given_masks_saved_masks_and_weights(frame_dir, tmp_path, capsys):
    gt = cv2.imread(str(frame_dir / "masks.png"), cv2.IMREAD_UNCHANGED)
    masks = np.zeros_like(gt)
    masks[gt == 1] = 3
    masks[gt == 2] = 8
    cv2.imwrite(str(tmp_path / "given.png"), masks)
    out_png = tmp_path / "used.png"
    rc, out, err = detect(
        capsys,
        str(frame_dir),
        "--masks",
        str(tmp_path / "given.png"),
        "--save-masks",
        str(out_png),
        "--weights",
        "2,0,0",
        "--json",
    )
    assert rc == 0, err
    doc = json.loads(out)
    assert sorted(o["id"] for o in doc["objects"]) == [3, 8] and doc["target"] == 8
    saved = cv2.imread(str(out_png), cv2.IMREAD_UNCHANGED)
    assert saved.dtype == np.uint16
    np.testing.assert_array_equal(saved, masks)
    for o in doc["objects"]:  # weights 2,0,0 normalise to 1,0,0: the score is the angle term
        assert o["suction"]["score"] == pytest.approx(o["suction"]["terms"]["angle"], abs=1e-4)


def test_save_masks_writes_the_segmenters_ids(frame_dir, tmp_path, capsys):
    out_png = tmp_path / "seg.png"
    rc, out, _ = detect(
        capsys, str(frame_dir), "--save-masks", str(out_png), "--json", "--target-rule", "nearest"
    )
    assert rc == 0
    doc = json.loads(out)
    saved = cv2.imread(str(out_png), cv2.IMREAD_UNCHANGED)
    assert sorted(int(i) for i in np.unique(saved) if i) == sorted(o["id"] for o in doc["objects"])
    for o in doc["objects"]:
        assert int((saved == o["id"]).sum()) == o["area_px"]


def test_readable_table(frame_dir, capsys):
    rc, out, _ = detect(capsys, str(frame_dir))
    assert rc == 0
    lines = out.splitlines()
    assert "2 objects, world coordinates, target" in lines[0]
    assert "suction point (m)" in lines[1]
    assert sum(line.startswith("*") for line in lines) == 1  # the target's row
    assert lines[-1].startswith("timings (ms): segmentation")


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--weights", "1,2"], "--weights: expected three comma-separated numbers"),
        (["--weights", "1,-1,0"], "--weights: w_d must not be negative"),
        (["--weights", "0,0,0"], "--weights: the weights must not all be zero"),
        (["--weights", "nan,1,1"], "--weights: w_theta must be a finite number"),
        (["--weights", "1e308,1e308,1"], "--weights: w_theta must be at most 1000"),
    ],
)
def test_bad_weights(frame_dir, capsys, extra, message):
    rc, out, err = detect(capsys, str(frame_dir), *extra)
    assert rc == 2 and out == ""
    assert err.strip().startswith("error: " + message) and len(err.strip().splitlines()) == 1


def test_bad_files(frame_dir, tmp_path, capsys):
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((4, 4), np.uint16))
    (tmp_path / "bad.toml").write_text("[grasp]\nradius = 1\n")
    cases = [
        ([str(tmp_path / "nope")], "frame directory not found"),
        ([str(frame_dir), "--masks", str(tmp_path / "small.png")], "masks are 4x4 but the frame is 320x288"),
        ([str(frame_dir), "--masks", str(tmp_path / "none.png")], "not a readable PNG image"),
        ([str(frame_dir), "--config", str(tmp_path / "bad.toml")], "unknown configuration key: grasp.radius"),
        ([str(frame_dir), "--save-masks", str(tmp_path / "no" / "dir" / "m.png")], "could not write"),
    ]
    for args, message in cases:
        rc, out, err = detect(capsys, *args)
        assert rc == 2, args
        assert message in err and err.startswith("error: ") and len(err.strip().splitlines()) == 1, err


def test_bad_frame_from_a_subprocess_has_no_traceback(tmp_path):
    d = tmp_path / "frame"
    save_frame(scene(box(0.0, 0.0, 0.05, 0.05, 0.05)), d)
    cv2.imwrite(str(d / "depth.png"), np.zeros((288, 320), np.uint16))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", "detect", str(d), "--json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.strip() == f"error: {d / 'depth.png'}: every depth pixel is 0 (no readings)"


def test_a_reader_that_stops_early_gets_no_traceback(frame_dir):
    # `seg2grasp detect FRAME | head -0`: the reader is gone before the table is written.
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "app.cli", "detect", str(frame_dir)],
            stdout=write_end,
            stderr=subprocess.PIPE,
            timeout=120,
        )
    finally:
        os.close(write_end)
    err = proc.stderr.decode()
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert proc.returncode == 141
