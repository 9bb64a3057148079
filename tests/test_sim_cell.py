"""The simulated cell: suction physics (seal, weld, break rule), rendering with ground truth, devices."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import time

import numpy as np
import pytest

from app.cli import main
from core.config import CellConfig
from core.frame import load_frame
from robot.interfaces import NotConnectedError
from sim.cell import BUILD_BATCH, SimCell
from sim.levels import LEVEL_DEFS, make_heap
from sim.objects import ObjectSpec, Part
from sim.scene import BINS, park_position
from sim.suction import BreakRule, cup_spec

pytestmark = pytest.mark.slow


def box(ext: tuple[float, float, float], mass: float, name: str = "box") -> ObjectSpec:
    return ObjectSpec(
        name, "box", "box", mass, (0.8, 0.5, 0.2, 1.0), [Part("box", tuple(e / 2 for e in ext))], ext
    )


def place(cell: SimCell, poses: list[list[float]]) -> None:
    """Put the heap's objects at given positions (upright) and let them settle."""
    with cell.lock:
        for i, pos in enumerate(poses):
            qa = cell.obj_qpos[i]
            cell.d.qpos[qa : qa + 3] = pos
            cell.d.qpos[qa + 3 : qa + 7] = (1.0, 0.0, 0.0, 0.0)
        cell._settle(max_s=1.0)


@pytest.fixture
def cfg() -> CellConfig:
    return CellConfig()


def one_box(cfg: CellConfig, mass: float) -> SimCell:
    cell = SimCell(cfg, heap=[(box((0.10, 0.08, 0.05), mass), 0)], time_scale=0.0)
    place(cell, [[0.0, 0.0, 0.025]])
    return cell


def test_centred_pick_on_a_light_box_succeeds(cfg: CellConfig) -> None:
    cell = one_box(cfg, 0.2)
    try:
        out = cell.pick([0.0, 0.0, 0.05], [0.0, 0.0, 1.0])
        assert out.success, out
        assert out.reason == "ok" and out.object_id == 1 and out.seal > 0.9
        assert cell.remaining_objects() == [] and cell.delivered == [1]
    finally:
        cell.close()


def test_cup_on_the_seam_of_two_touching_boxes_does_not_seal(cfg: CellConfig) -> None:
    cell = SimCell(
        cfg, heap=[(box((0.1, 0.08, 0.05), 0.2), 0), (box((0.1, 0.08, 0.05), 0.2), 0)], time_scale=0.0
    )
    try:
        place(cell, [[-0.05, 0.0, 0.025], [0.05, 0.0, 0.025]])
        seal = cell.seal_test([0.004, 0.0, 0.05], [0.0, 0.0, 1.0])
        assert not seal.sealed and seal.reason == "two_bodies"
        out = cell.pick([0.004, 0.0, 0.05], [0.0, 0.0, 1.0])
        assert not out.success and out.reason == "two_bodies"
        assert cell.remaining_objects() == [1, 2]
        # The same cup well inside one box seals.
        assert cell.seal_test([0.05, 0.0, 0.05], [0.0, 0.0, 1.0]).sealed
    finally:
        cell.close()


def test_box_heavier_than_the_vacuum_allows_pulls_off(cfg: CellConfig) -> None:
    rule = BreakRule(cup_spec(cfg.gripper.cup, cfg.grasp.cup_radius_m), cfg.gripper.vacuum_kpa)
    mass = 1.3 * rule.vacuum_force / 9.81  # 30 % more weight than the vacuum holds
    cell = one_box(cfg, mass)
    try:
        out = cell.pick([0.0, 0.0, 0.05], [0.0, 0.0, 1.0])
        assert not out.success and out.reason == "vacuum"
        assert cell.remaining_objects() == [1]
    finally:
        cell.close()
    light = one_box(cfg, 0.7 * rule.vacuum_force / 9.81)
    try:
        assert light.pick([0.0, 0.0, 0.05], [0.0, 0.0, 1.0]).success
    finally:
        light.close()


def test_object_pinned_under_a_heavy_one_slips(cfg: CellConfig) -> None:
    heap = [(box((0.22, 0.04, 0.02), 0.3, "bar"), 0), (box((0.08, 0.12, 0.04), 3.0, "slab"), 0)]
    cell = SimCell(cfg, heap=heap, time_scale=0.0)
    try:
        place(cell, [[0.0, 0.0, 0.01], [0.07, 0.0, 0.04]])
        out = cell.pick([-0.08, 0.0, 0.02], [0.0, 0.0, 1.0])
        assert out.seal > 0.9  # it sealed ...
        assert not out.success and out.reason in (
            "vacuum",
            "friction",
            "bending",
            "torsion",
        )  # ... then slipped
        assert out.lift_m < 0.05
        assert cell.remaining_objects() == [1, 2]
        # The break record: the averaged wrench that broke the hold, and the slab lying on the bar.
        assert cell.last_break == out.reason and cell.last_break_wrench is not None
        assert cell.last_break_wrench.shape == (6,)
        assert cell.last_break_contacts.get("object", 0.0) > 9.81  # more than the bar's own weight
    finally:
        cell.close()


def test_ground_truth_masks_match_the_rendered_depth(cfg: CellConfig) -> None:
    cell = SimCell(cfg, "easy", seed=3, time_scale=0.0)
    try:
        t0 = time.perf_counter()
        frame = cell.render(noise=False)
        render_ms = (time.perf_counter() - t0) * 1e3
        assert frame.gt_masks is not None and frame.gt_objects is not None
        pts = frame.points_world()
        assert set(np.unique(frame.gt_masks)) - {0} == {int(k) for k in frame.gt_objects}
        for key, info in frame.gt_objects.items():
            m = frame.gt_masks == int(key)
            p = pts[m]
            centre = np.asarray(info["position"])
            reach = 0.5 * float(np.linalg.norm(info["size_m"])) + 0.003
            # Every masked pixel's depth lands on the object (within its bounding sphere), above the floor.
            assert np.all(np.linalg.norm(p - centre, axis=1) <= reach), key
            assert np.all(p[:, 2] > -0.001) and np.median(p[:, 2]) > 0.01
        # Background pixels inside the bin are floor (z = 0), not objects.
        bg = (frame.gt_masks == 0) & (np.abs(pts[..., 0]) < 0.25) & (np.abs(pts[..., 1]) < 0.15)
        assert np.median(np.abs(pts[bg][:, 2])) < 0.002
        print(f"render {render_ms:.0f} ms")
        noisy = cell.render()
        assert 0.9 < noisy.valid.mean() < 1.0  # holes at edges and on dark surfaces, but mostly readings
        err = (noisy.depth - frame.depth)[noisy.valid & frame.valid]
        assert 0.0005 < float(np.std(err)) < 0.005  # ToF-like noise at 0.3-0.5 m
    finally:
        cell.close()


def test_sim_frame_output_loads_through_the_frame_loader(tmp_path) -> None:
    out = tmp_path / "frame"
    assert (
        main(["sim-frame", "--level", "medium", "--seed", "1", "--camera-height", "1.0", "--out", str(out)])
        == 0
    )
    frame = load_frame(out)
    assert frame.shape == (576, 640) and frame.color.shape == (576, 640, 3)
    assert frame.T_world_camera is not None and frame.T_world_camera[2, 3] == pytest.approx(1.0)
    assert frame.gt_masks is not None and frame.gt_objects is not None
    ids = {int(k) for k in frame.gt_objects}
    assert set(np.unique(frame.gt_masks)) - {0} == ids and len(ids) >= 10
    assert {v["category"] for v in frame.gt_objects.values()} <= {
        c.name for c in CellConfig().vocabulary.categories
    }


def test_sim_frame_rejects_a_bad_camera_height(tmp_path, capsys) -> None:
    assert main(["sim-frame", "--camera-height", "7", "--out", str(tmp_path / "f")]) == 2
    assert "camera-height" in capsys.readouterr().err
    assert not (tmp_path / "f").exists()


def test_heaps_are_reproducible_and_follow_the_level() -> None:
    for name, lv in LEVEL_DEFS.items():
        a, b = make_heap(name, 5), make_heap(name, 5)
        assert [(s.name, s.mass_kg, w) for s, w in a] == [(s.name, s.mass_kg, w) for s, w in b]
        assert lv.count[0] <= len(a) <= lv.count[1]
        assert all(lv.mass_kg[0] <= s.mass_kg <= max(lv.mass_kg[1], 1.0) for s, _ in a)
    assert make_heap("hard", 1) != make_heap("hard", 2)


def test_sim_devices_follow_the_interface_contracts(cfg: CellConfig) -> None:
    cell = one_box(cfg, 0.2)
    arm, gripper, camera = cell.arm, cell.gripper, cell.camera
    try:
        with pytest.raises(NotConnectedError):
            arm.state()
        with pytest.raises(NotConnectedError):
            arm.move_l(np.zeros(6), 0.1, 1.0)
        with pytest.raises(NotConnectedError):
            gripper.grip()
        with pytest.raises(NotConnectedError):
            camera.capture()
        arm.connect(), gripper.connect(), camera.connect()
        gripper.activate()
        base = cell.T_world_base[:3, 3]  # the default base has the world's axes

        def wait() -> str:
            while arm.motion_status() == "moving":
                time.sleep(0.002)
            return arm.motion_status()

        above = np.array([*(np.array([0.0, 0.0, 0.13]) - base), np.pi, 0.0, 0.0])
        arm.move_j(arm.inverse_kinematics(above, arm.state().q), 1.0, 1.0)
        assert wait() == "done"
        target = above.copy()
        target[0] += 0.03
        arm.move_l(target, 0.25, 1.2)
        assert wait() == "done"
        assert np.allclose(arm.state().tcp_pose[:3], target[:3], atol=1e-3)
        arm.move_l(above, 0.25, 1.2)
        wait()
        arm.move_until_contact(np.array([0.0, 0.0, -0.05, 0.0, 0.0, 0.0]), 0.5)
        assert wait() == "done"
        assert arm.state().tcp_pose[2] + base[2] == pytest.approx(0.05, abs=0.003)  # the box's top face
        gripper.grip()
        assert gripper.state().object == "held"
        lifted = arm.state().tcp_pose.copy()
        lifted[2] += 0.2
        arm.move_l(lifted, 0.25, 1.2)
        assert wait() == "done"
        assert gripper.state().object == "held"
        assert cell.d.xpos[cell.obj_body[0], 2] > 0.2  # the box rose with the cup
        assert camera.capture().depth.shape == (576, 640)  # the camera works while the arm holds the box
        gripper.release()
        assert gripper.state().object == "none"
        assert cell.joint_states().shape == (6,)
    finally:
        cell.close()
    with pytest.raises(NotConnectedError):
        arm.state()


def test_capture_from_another_thread_while_the_arm_moves(cfg: CellConfig) -> None:
    import threading

    cell = SimCell(cfg, "easy", seed=1, time_scale=2.0)
    try:
        cell.arm.connect(), cell.camera.connect()
        q = np.asarray(cfg.robot.home_q, dtype=float)
        q[0] += 0.6
        frames: list[int] = []
        errors: list[BaseException] = []

        def grab() -> None:
            try:
                for _ in range(3):
                    frames.append(len(cell.camera.capture().gt_objects or {}))
            except BaseException as e:  # noqa: BLE001 - reported below
                errors.append(e)

        cell.arm.move_j(q, 1.0, 1.0)
        t = threading.Thread(target=grab)
        t.start()
        seen_moving = cell.arm.motion_status() == "moving"
        t.join()
        while cell.arm.motion_status() == "moving":
            time.sleep(0.005)
        assert not errors and frames == [len(cell.remaining_objects())] * 3
        assert seen_moving and cell.arm.motion_status() == "done"
        assert np.allclose(cell.joint_states(), q, atol=1e-6)
    finally:
        cell.close()


def test_reset_builds_a_new_seeded_heap_in_another_bin(cfg: CellConfig) -> None:
    cell = SimCell(cfg, "easy", seed=0, time_scale=0.0)
    try:
        first = [s.name for s in cell.specs]
        cell.reset("medium", 4, bin="white")
        assert cell.bin == "white" and cell.level == "medium"
        assert [s.name for s in cell.specs] == [s.name for s, _ in make_heap("medium", 4)] != first
        # A MEDIUM heap can hold more than the small white box does (docs/sim.md): every part lies in the box
        # (within its footprint, on the floor or on the heap) or is parked away, out of the heap.
        remaining = set(cell.remaining_objects())
        lx, ly, h = BINS["white"].inner
        for i, body in enumerate(cell.obj_body):
            p = cell.d.xpos[body]
            if i + 1 in remaining:
                assert abs(p[0]) <= lx / 2 and abs(p[1]) <= ly / 2 and -0.02 <= p[2] <= h + 0.3, i
            else:
                assert not cell.active[i] and np.allclose(p, park_position(i)), i
        # The first batch lands on the empty floor inside the walls, under the rest: it cannot climb out.
        assert set(range(1, BUILD_BATCH + 1)) <= remaining
        ws = cell.workspace()
        assert ws.max[0] == pytest.approx(0.17) and ws.max[1] == pytest.approx(0.12)
        frame = cell.render()
        assert {int(k) for k in frame.gt_objects or {}} <= remaining
        # Back in the yellow bin, EASY is one layer released at rest on the floor inside the walls: every
        # part of the heap stays in the bin.
        cell.reset("easy", 4, bin="yellow")
        assert cell.bin == "yellow" and cell.remaining_objects() == list(range(1, len(cell.specs) + 1))
    finally:
        cell.close()


def test_a_learned_model_can_load_after_the_simulator() -> None:
    """torch's triton must be loaded before MuJoCo (sim/__init__.py): the other order crashes the process."""
    import subprocess
    import sys

    code = (
        "import sim.cell; import torch._dynamo; "
        "from transformers import Mask2FormerConfig, Mask2FormerForUniversalSegmentation; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-500:]


def test_a_heap_that_fits_keeps_every_part_in_the_bin(cfg: CellConfig) -> None:
    # A MEDIUM heap fills the yellow bin to well below its rim (solid volume at most half the bin's): released
    # from just above the heap, inside the walls and with speeds capped, no part can climb over a wall.
    cell = SimCell(cfg, "medium", seed=1, time_scale=0.0)
    try:
        assert cell.remaining_objects() == list(range(1, len(cell.specs) + 1))
        lx, ly, _ = BINS["yellow"].inner
        for body in cell.obj_body:
            assert abs(cell.d.xpos[body, 0]) < lx / 2 and abs(cell.d.xpos[body, 1]) < ly / 2
    finally:
        cell.close()


def test_a_drop_jitter_perturbs_the_heap_build(cfg: CellConfig) -> None:
    def poses(jitter: float) -> np.ndarray:
        cell = SimCell(cfg, "easy", seed=2, time_scale=0.0, drop_jitter_m=jitter)
        try:
            assert cell.remaining_objects() == list(range(1, len(cell.specs) + 1))
            return cell.d.xpos[cell.obj_body].copy()
        finally:
            cell.close()

    plain = poses(0.0)
    assert np.array_equal(plain, poses(0.0))  # one machine, one seed: the same heap, bit for bit
    jittered = poses(1e-9)
    assert not np.array_equal(plain, jittered)  # another "CPU's" float order: a slightly different settle
    with pytest.raises(ValueError, match="jitter"):
        SimCell(cfg, "easy", seed=2, drop_jitter_m=-1e-9)
