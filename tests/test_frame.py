"""The frame format: a round trip, and one clear error line for every bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from core.errors import FrameError
from core.frame import Frame, Intrinsics, load_frame, load_masks, save_frame, save_masks


def make_frame(w: int = 8, h: int = 6) -> Frame:
    rng = np.random.default_rng(0)
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 0.6, (h, w)).astype(np.float32)
    depth[0, 0] = 0.0
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.2, 0.5]
    masks = np.zeros((h, w), np.uint16)
    masks[2:4, 3:6] = 7
    return Frame(
        color, depth, Intrinsics(w, h, 50.0, 51.0, 3.5, 2.5), pose, masks, {"7": {"category": "box"}}
    )


def test_round_trip(tmp_path):
    f = make_frame()
    save_frame(f, tmp_path / "f")
    g = load_frame(tmp_path / "f")
    np.testing.assert_array_equal(g.color, f.color)
    np.testing.assert_allclose(g.depth, f.depth, atol=0.0005 + 1e-7)  # millimetres on disk
    assert g.depth[0, 0] == 0.0 and not g.valid[0, 0]
    assert g.intrinsics == f.intrinsics
    np.testing.assert_allclose(g.T_world_camera, f.T_world_camera)
    np.testing.assert_array_equal(g.gt_masks, f.gt_masks)
    assert g.gt_objects == {"7": {"category": "box"}}


def test_save_replaces_a_frame_atomically(tmp_path):
    save_frame(make_frame(), tmp_path / "f")
    f = make_frame()
    f.gt_masks = None
    f.gt_objects = None
    save_frame(f, tmp_path / "f")
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == ["camera.json", "color.png", "depth.png"]
    assert [p.name for p in tmp_path.iterdir()] == ["f"]  # no temporary directory left behind


def test_masks_round_trip_and_shape_check(tmp_path):
    m = np.zeros((6, 8), np.uint16)
    m[1, 1] = 300
    save_masks(m, tmp_path / "m.png")
    np.testing.assert_array_equal(load_masks(tmp_path / "m.png", (6, 8)), m)
    with pytest.raises(FrameError, match=r"masks are 8x6 but the frame is 9x6"):
        load_masks(tmp_path / "m.png", (6, 9))
    with pytest.raises(FrameError, match="not a readable PNG"):
        load_masks(tmp_path / "missing.png", (6, 8))


def _saved(tmp_path) -> tuple:
    d = tmp_path / "f"
    save_frame(make_frame(), d)
    return d, json.loads((d / "camera.json").read_text())


def _one_line(excinfo: pytest.ExceptionInfo) -> str:
    text = str(excinfo.value)
    assert "\n" not in text and text
    return text


@pytest.mark.parametrize("name", ["color.png", "depth.png", "camera.json"])
def test_missing_file(tmp_path, name):
    d, _ = _saved(tmp_path)
    (d / name).unlink()
    with pytest.raises(FrameError, match=f"missing {name}") as e:
        load_frame(d)
    _one_line(e)


def test_missing_directory(tmp_path):
    with pytest.raises(FrameError, match="frame directory not found"):
        load_frame(tmp_path / "nope")


def test_mismatched_sizes_name_both_shapes(tmp_path):
    d, _ = _saved(tmp_path)
    cv2.imwrite(str(d / "color.png"), np.zeros((6, 9, 3), np.uint8))
    with pytest.raises(FrameError, match=r"color.png is 9x6 but depth.png is 8x6") as e:
        load_frame(d)
    _one_line(e)


def test_camera_size_mismatch(tmp_path):
    d, cam = _saved(tmp_path)
    cam["width"] = 10
    (d / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(FrameError, match=r"camera is 10x6 but the images are 8x6"):
        load_frame(d)


def test_all_zero_depth(tmp_path):
    d, _ = _saved(tmp_path)
    cv2.imwrite(str(d / "depth.png"), np.zeros((6, 8), np.uint16))
    with pytest.raises(FrameError, match="every depth pixel is 0") as e:
        load_frame(d)
    _one_line(e)


def test_eight_bit_depth(tmp_path):
    d, _ = _saved(tmp_path)
    cv2.imwrite(str(d / "depth.png"), np.full((6, 8), 9, np.uint8))
    with pytest.raises(FrameError, match="expected a 16-bit single-channel PNG"):
        load_frame(d)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("fx", float("nan"), "fx must be a finite number"),
        ("cy", float("inf"), "cy must be a finite number"),
        ("fy", "abc", "fy must be a finite number"),
        ("fx", -5.0, "fx and fy must be positive"),
    ],
)
def test_bad_intrinsics(tmp_path, key, value, message):
    d, cam = _saved(tmp_path)
    cam[key] = value
    (d / "camera.json").write_text(json.dumps(cam))  # json writes NaN / Infinity literals
    with pytest.raises(FrameError, match=message) as e:
        load_frame(d)
    _one_line(e)


def test_missing_intrinsic(tmp_path):
    d, cam = _saved(tmp_path)
    del cam["cx"]
    (d / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(FrameError, match="missing cx"):
        load_frame(d)


def test_bad_camera_json(tmp_path):
    d, _ = _saved(tmp_path)
    (d / "camera.json").write_text("{not json")
    with pytest.raises(FrameError, match="camera.json: not valid JSON"):
        load_frame(d)


@pytest.mark.parametrize("pose", [[[1, 0], [0, 1]], [[1, 0, 0, "x"]] * 4, [[float("nan")] * 4] * 4])
def test_bad_pose(tmp_path, pose):
    d, cam = _saved(tmp_path)
    cam["T_world_camera"] = pose
    (d / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(FrameError, match="T_world_camera must be a") as e:
        load_frame(d)
    _one_line(e)


def test_bad_ground_truth(tmp_path):
    d, _ = _saved(tmp_path)
    cv2.imwrite(str(d / "masks.png"), np.zeros((3, 3), np.uint16))
    with pytest.raises(FrameError, match="masks.png: expected a 16-bit image of the depth image's size 8x6"):
        load_frame(d)
    (d / "masks.png").unlink()
    (d / "objects.json").write_text("[")
    with pytest.raises(FrameError, match="objects.json: not valid JSON"):
        load_frame(d)
