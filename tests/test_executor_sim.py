"""The same executor, unchanged, on the simulated cell's arm and suction cup (MuJoCo)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from core.config import CellConfig  # noqa: E402
from pipeline.ranking import single_point_ranking
from robot.devices import make_arm, make_gripper  # noqa: E402
from robot.executor import Executor  # noqa: E402
from robot.planning import PickPlan  # noqa: E402
from sim.cell import SimCell  # noqa: E402
from sim.objects import ObjectSpec, Part  # noqa: E402

pytestmark = pytest.mark.slow


def test_executor_picks_a_box_in_the_simulated_cell():
    cfg = CellConfig()
    spec = ObjectSpec(
        "box", "box", "box", 0.2, (0.8, 0.5, 0.2, 1.0), [Part("box", (0.05, 0.04, 0.025))], (0.1, 0.08, 0.05)
    )
    cell = SimCell(cfg, heap=[(spec, 0)], time_scale=0.0)
    try:
        with cell.lock:  # the box upright at the bin's centre
            qa = cell.obj_qpos[0]
            cell.d.qpos[qa : qa + 7] = (0.0, 0.0, 0.025, 1.0, 0.0, 0.0, 0.0)
            cell._settle(max_s=1.0)
        arm, gripper = make_arm(cfg, sim_cell=cell), make_gripper(cfg, sim_cell=cell)
        arm.connect()
        gripper.connect()
        with Executor(arm, gripper, cfg) as ex:
            plan = ex.offer(single_point_ranking((0.0, 0.0, 0.05), (0.0, 0.0, 1.0), "box"), 1, 1)
            assert isinstance(plan, PickPlan), plan
            assert ex.approve(plan.id, "alice").accepted
            assert ex.wait_idle(120.0)
            assert ex.state == "done", ([(e.state, e.reason) for e in ex.events()][-4:], cell.last_break)
            reasons = [e.reason for e in ex.events()]
        assert "grip confirmed" in reasons and "release confirmed" in reasons
        assert cell.remaining_objects() == []  # the box left the bin with the cup
        # It came to rest on the box tray: delivered (and the tray emptied), not knocked out.
        assert cell.sweep_released() == ([1], []) and cell.delivered == [1]
    finally:
        cell.close()


def test_the_cup_pushes_a_part_it_runs_into():
    # The bellows above its stroke and the tube collide: a linear move whose tool passes through a box
    # standing in its way shoves the box aside (the lip's own contact stays the seal test).
    cfg = CellConfig()
    spec = ObjectSpec(
        "box", "box", "box", 0.2, (0.8, 0.5, 0.2, 1.0), [Part("box", (0.03, 0.03, 0.04))], (0.06, 0.06, 0.08)
    )
    cell = SimCell(cfg, heap=[(spec, 0)], time_scale=0.0)
    try:
        with cell.lock:
            qa = cell.obj_qpos[0]
            cell.d.qpos[qa : qa + 7] = (0.0, 0.0, 0.04, 1.0, 0.0, 0.0, 0.0)
            cell._settle(max_s=1.0)
        arm = make_arm(cfg, sim_cell=cell)
        arm.connect()
        base = cfg.robot.T_world_base()[:3, 3]
        down = [0.0, np.pi, 0.0]  # tool z pointing down, as at home
        above = [*(np.array([-0.1, 0.0, 0.3]) - base), *down]
        arm.move_j(arm.inverse_kinematics(above, cell.joint_states()), 1.0, 1.4)
        for target in ([-0.1, 0.0, 0.04], [0.1, 0.0, 0.04]):  # the lip 4 cm above the floor, across the box
            while arm.motion_status() == "moving":
                time.sleep(0.01)
            assert arm.motion_status() == "done"
            arm.move_l([*(np.array(target) - base), *down], 0.25, 0.5)
        while arm.motion_status() == "moving":
            time.sleep(0.01)
        with cell.lock:
            moved = float(np.linalg.norm(cell.d.xpos[cell.obj_body[0], :2]))
        assert moved > 0.02, moved
    finally:
        cell.close()
