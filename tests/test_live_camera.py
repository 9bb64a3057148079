"""What a real arm may act on: the server's refusal of a real arm with a camera that does not see its bin, and
the executor's check that a plan's frame came from this cell's live camera and was fresh.

The real arm is the `seg2grasp fake-ur` emulator driven through the real ur_rtde client (its own 127.0.0.N).
"""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import subprocess
import sys
import time

import httpx
import pytest

from app.cli import main
from core.config import CellConfig
from pipeline.ranking import single_point_ranking
from robot.devices import make_arm, make_gripper
from robot.executor import Executor
from robot.kinematic_arm import InstantGripper, KinematicArm
from robot.planning import PickPlan, Refusal

POINT = (0.05, 0.02, 0.06)


def _ur_cell_file(tmp_path, host: str, camera: str = "", extra: str = "") -> str:
    path = tmp_path / "cell.toml"
    path.write_text(
        f'[robot]\nbackend = "ur5e"\nhost = "{host}"\n[gripper]\nbackend = "robotiq"\nhost = "{host}"\n'
        f"[camera]\n{camera}\n"
        f'[app]\nrecordings_dir = "{tmp_path / "rec"}"\n'
        f'[classification]\nexemplar_file = "{tmp_path / "ex.json"}"\n{extra}'
    )
    return str(path)


@pytest.mark.parametrize(
    ("camera", "said"),
    [
        ("", "camera.backend = 'sim'"),
        ('backend = "realsense"\nplayback_file = "x.db3"', "camera.backend = 'realsense-playback'"),
    ],
)
def test_serve_refuses_a_real_arm_with_a_camera_that_does_not_see_its_bin(tmp_path, capsys, camera, said):
    # Nothing listens on 127.0.0.254: the refusal comes before any device is touched.
    rc = main(["serve", "--config", _ur_cell_file(tmp_path, "127.0.0.254", camera), "--port", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith('error: robot.backend = "ur5e" with ' + said)
    assert "--dry-run" in err[0] and "live camera" in err[0]


@pytest.mark.slow
def test_serve_dry_run_starts_a_real_arm_with_the_simulated_camera(tmp_path, fake_ur):
    ur = fake_ur(speed=10.0)
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--config", _ur_cell_file(tmp_path, ur.host)]
        + ["--port", "0", "--dry-run"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        printed, link = [], None
        for _ in range(50):
            printed.append(proc.stdout.readline())
            if m := re.search(r"(http://127\.0\.0\.1:\d+)/\?token=(\S+)", printed[-1]):
                link = m
                break
        assert link is not None, printed
        assert any(ln.startswith(f"DRY RUN: the ur5e arm at {ur.host}") for ln in printed), printed
        c = httpx.Client(
            base_url=link.group(1), headers={"Authorization": f"Bearer {link.group(2)}"}, timeout=30
        )
        st = c.get("/api/status").json()
        assert st["robot"]["backend"] == "ur5e" and st["robot"]["connected"]
    finally:
        os.kill(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=30) in (0, 130)
        proc.stdout.close()


def _real_cell_cfg(host: str) -> CellConfig:
    cfg = CellConfig()
    cfg.robot = dataclasses.replace(cfg.robot, backend="ur5e", host=host)
    cfg.gripper = dataclasses.replace(cfg.gripper, backend="robotiq", host=host)
    cfg.camera = dataclasses.replace(cfg.camera, backend="realsense")
    return cfg


@pytest.mark.slow
def test_the_executor_acts_only_on_fresh_frames_of_the_cells_live_camera(fake_ur):
    base = [p - b for p, b in zip(POINT, CellConfig().robot.base_in_world, strict=True)]
    ur = fake_ur(speed=10.0, objects=[(*base, 0.03)])  # a part at POINT
    cfg = _real_cell_cfg(ur.host)
    arm, gripper = make_arm(cfg), make_gripper(cfg)
    arm.connect()
    gripper.connect()
    try:
        with Executor(arm, gripper, cfg) as ex:
            for source, age, why in [
                ("sim", 0.0, "not_live: the plan's frame came from 'sim', not from this cell's camera"),
                ("realsense-playback", 0.0, "not_live: the plan's frame came from 'realsense-playback'"),
                ("", 0.0, "not_live: the plan's frame came from an unknown source"),
                ("realsense", 2.0, "stale_frame: the plan's frame was 2.00 s old when perceived"),
                ("realsense", None, "stale_frame: the plan's frame does not say when it was received"),
            ]:
                r = ex.offer(single_point_ranking(POINT, (0, 0, 1), source=source, frame_age_s=age), 1, 1)
                assert isinstance(r, Refusal) and r.reason.startswith(why), r.reason
                assert (
                    "(camera.backend 'realsense')" in r.reason or "camera.max_frame_age_s = 0.5 s" in r.reason
                )

            # At approval the check runs again on the plan as it stands (here: a plan whose frame is changed
            # after the offer), and the dashboard shows the reason in words.
            plan = ex.offer(single_point_ranking(POINT, (0, 0, 1), source="realsense"), 1, 1)
            assert isinstance(plan, PickPlan), plan
            plan.frame_source = "sim"
            d = ex.approve(plan.id, "alice")
            assert not d.accepted and d.reason.startswith("not_live:"), d.reason
            assert ex.events()[-1].reason == "approval refused: " + d.reason
            plan.frame_source = "realsense"
            assert ex.approve(plan.id, "alice").accepted
            assert ex.wait_idle(30.0)
            assert ex.state == "done", ex.events()[-3:]
        assert [m["type"] for m in ur.query("moves")][:1] == ["moveJ"]
    finally:
        gripper.disconnect()
        arm.disconnect()


def test_the_frame_is_checked_again_just_before_motion():
    cfg = CellConfig()
    arm = KinematicArm(cfg.robot.home_q, cfg.robot.tool_offset_m, speedup=50.0)
    arm.connect()
    ex = Executor(arm, InstantGripper(), cfg)
    plan = ex.offer(single_point_ranking(POINT, (0, 0, 1), frame_age_s=0.1), 1, 1)
    assert isinstance(plan, PickPlan) and plan.frame_source == "sim" and plan.frame_age_s == 0.1
    assert ex.approve(plan.id, "alice").accepted
    plan.frame_age_s = 9.0  # between the approval and the executor thread's start
    with ex:
        assert ex.wait_idle(5.0)
    assert ex.state == "failed" and arm.moves == []
    assert ex.events()[-1].reason.startswith("refused at execution: stale_frame: the plan's frame was 9.00 s")


def test_perception_says_how_old_the_frame_was():
    from types import SimpleNamespace

    from pipeline.run import _frame_age_s

    assert 0.25 <= _frame_age_s(SimpleNamespace(meta={"received_monotonic": time.monotonic() - 0.25})) < 5.0
    assert _frame_age_s(SimpleNamespace(meta={"source": "sim"})) is None  # a frame read from disk
