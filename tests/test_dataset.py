"""`seg2grasp dataset`: randomised frames with ground truth, resumable, split by seed; the scene options it
uses (a camera pose, a bin of another size, textures, a sensor model) with the bench's defaults unchanged."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.cli import main
from core.config import CellConfig
from core.errors import UserError
from core.frame import load_frame
from sim.cell import SensorModel, SimCell
from sim.dataset import KINDS, TEST_SEEDS, generate, group_of, look_at, plan_heap, plan_view, split_of
from sim.objects import YCB_NOVEL, YCB_OBJECTS, make_box
from sim.scene import BinSpec, Texture

pytestmark = pytest.mark.slow

SMALL_HEAP = 23
"""A training seed whose heap has 3 objects (fast to build)."""


def test_frames_carry_their_truth_and_a_rerun_adds_only_what_is_missing(tmp_path):
    out = tmp_path / "data"
    doc = generate(out, 4, SMALL_HEAP, workers=1, progress=False)
    assert doc["frames"] == 4 and doc["heaps"] == 1 and doc["split"] == "train" and doc["seed"] == SMALL_HEAP
    assert sum(doc["groups"].values()) == 4
    for k in range(4):
        d = out / f"frame_{k:06d}"
        frame = load_frame(d)
        scene = json.loads((d / "scene.json").read_text())
        assert frame.gt_masks is not None and frame.T_world_camera is not None
        ids = {int(i) for i in np.unique(frame.gt_masks) if i}
        assert ids == {int(i) for i in frame.gt_objects}
        assert scene["heap_seed"] == SMALL_HEAP and scene["view"] == k and scene["split"] == "train"
        assert scene["group"] == group_of(scene["objects_in_bin"]) and scene["objects_in_bin"] <= 3
        assert 0.35 <= scene["camera"]["height_m"] <= 1.65 and scene["camera"]["tilt_deg"] <= 30
        # the camera pose written with the frame is the one the view drew
        assert abs(frame.T_world_camera[2, 3] - scene["camera"]["height_m"]) < 1e-3
    stamps = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("frame_*/color.png")}
    generate(out, 4, SMALL_HEAP, workers=1, progress=False)
    assert {p.parent.name: p.stat().st_mtime_ns for p in out.glob("frame_*/color.png")} == stamps
    (out / "frame_000002" / "scene.json").unlink()  # an interrupted frame
    doc = generate(out, 4, SMALL_HEAP, workers=1, progress=False)
    assert doc["frames"] == 4 and len(doc["generation_s"]) == 3
    after = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("frame_*/color.png")}
    assert [k for k in after if after[k] != stamps.get(k)] == ["frame_000002"]
    with pytest.raises(UserError, match="holds frames of seed"):
        generate(out, 4, SMALL_HEAP + 1, progress=False)


def test_splits_are_fixed_by_seed_range(capsys):
    assert split_of(0) == "train" and split_of(TEST_SEEDS.start) == "test"
    with pytest.raises(UserError, match="cross from the train into the val split"):
        generate("/nonexistent", 8, 999_999, progress=False)
    assert main(["dataset", "--out", "/tmp/x", "--frames", "0"]) == 2
    assert capsys.readouterr().err.strip() == "error: --frames must be at least 1"


def test_the_randomisation_covers_what_the_issue_lists():
    plans = [plan_heap(s) for s in range(300)]
    counts = [len(p.heap) for p in plans]
    assert min(counts) == 0 and max(counts) >= 45
    kinds = {s.name for p in plans for s, _ in p.heap}
    assert {"box", "flat box", "can", "ball", "bottle", "toy", "stick", "bar", "puck"} <= kinds
    ycb = {s.ycb for p in plans for s, _ in p.heap if s.ycb}
    assert len(ycb) >= 28 and set(YCB_NOVEL) <= ycb and ycb <= set(YCB_OBJECTS)
    bins = [p.bin for p in plans]
    assert {"yellow", "basket", "white"} <= {b for b in bins if isinstance(b, str)}
    sizes = [b.inner for b in bins if isinstance(b, BinSpec)]
    assert len(sizes) > 60 and max(s[0] for s in sizes) > 0.6 and min(s[0] for s in sizes) < 0.3
    assert {p.colour_mode for p in plans} == {"random", "palette", "single"}
    assert {p.layout for p in plans} == {"grid", "drop"}
    assert sum(bool(s.material) for p in plans for s, _ in p.heap) > 500
    sizes_m = [max(s.size_m) for p in plans for s, _ in p.heap]
    assert min(sizes_m) < 0.03 and max(sizes_m) > 0.2
    rng = np.random.default_rng(0)
    views = [plan_view(rng, (0.58, 0.38, 0.12), v % 4) for v in range(400)]
    heights = [v.height_m for v in views]
    assert min(heights) < 0.45 and max(heights) > 1.55 and all(0.35 <= h <= 1.65 for h in heights)
    tilts = [v.tilt_deg for v in views]
    assert max(tilts) > 27 and max(tilts) <= 30 and tilts.count(0.0) > 50
    assert any(v.sensor == {} for v in views) and any(v.sensor.get("speckle_p", 0) > 0.02 for v in views)
    assert len(KINDS) == 10


def test_a_tilted_camera_sees_the_bin_where_its_pose_says(tmp_path):
    cfg = CellConfig()
    rng = np.random.default_rng(1)
    heap = [(make_box(rng, (0.2, 0.3)), 0) for _ in range(3)]
    cell = SimCell(cfg, "easy", 0, heap=heap, time_scale=0.0)
    try:
        a = math.radians(25)
        pose = look_at((0.6 * math.tan(a), 0.0, 0.6), (0.0, 0.0, 0.0), yaw=0.4)
        cell.set_camera_pose(pose)
        frame = cell.render(noise=False)
        np.testing.assert_allclose(frame.T_world_camera, pose)
        world = frame.points_world()
        inside = (np.abs(world[..., 0]) < 0.25) & (np.abs(world[..., 1]) < 0.15) & frame.valid
        floor = inside & (frame.gt_masks == 0)
        assert floor.sum() > 5000 and np.median(np.abs(world[..., 2][floor])) < 0.002
        for oid in np.unique(frame.gt_masks[frame.gt_masks > 0]):  # each object's pixels lie on it
            pts = world[frame.gt_masks == oid]
            centre = np.array(frame.gt_objects[str(oid)]["position"])
            assert np.median(np.linalg.norm(pts - centre, axis=1)) < 0.08
    finally:
        cell.close()


def test_a_bin_of_another_size_textures_and_a_sensor_model():
    cfg = CellConfig()
    b = BinSpec("random", (0.30, 0.22, 0.07), 0.01, (0.2, 0.3, 0.8, 1.0), openings=True)
    rng = np.random.default_rng(2)
    spec = make_box(rng, (0.2, 0.3))
    spec.material = "tex0"
    tex = (Texture("tex0", "checker", (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),)
    cell = SimCell(cfg, "easy", 0, b, heap=[(spec, 0)], time_scale=0.0, textures=tex)
    try:
        ws = cell.workspace()
        assert ws.max[:2] == pytest.approx((0.15, 0.11)) and cell.remaining_objects() == [1]
        clean = cell.render(noise=False)
        assert clean.meta["bin"] == "random"
        assert len(np.unique(clean.color[clean.gt_masks == 1].reshape(-1, 3), axis=0)) > 10  # textured
        holes = cell.render(sensor=SensorModel(speckle_p=0.2))
        assert 0.15 < np.mean(holes.depth[clean.depth > 0.2] == 0) < 0.5
        assert np.mean(cell.render().depth[clean.depth > 0.2] == 0) < 0.1  # the bench's model: edges only
    finally:
        cell.close()
    empty = SimCell(cfg, "easy", 0, heap=[], time_scale=0.0)
    try:
        frame = empty.render()
        assert not frame.gt_masks.any() and frame.gt_objects == {}
    finally:
        empty.close()
