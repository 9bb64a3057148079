"""The same executor, unchanged, on the simulated cell's arm and suction cup (MuJoCo)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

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
    finally:
        cell.close()
