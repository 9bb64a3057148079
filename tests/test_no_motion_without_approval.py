"""No motion without a valid approval: seeded random sequences of offers, approvals (valid, reused, expired,
foreign, concurrent), stops, acknowledgements and new frames against the fake-ur emulator, through the real
ur_rtde client. Every move the emulator executed must belong to a plan that was validly approved exactly
once."""

from __future__ import annotations

import dataclasses
import random
import threading
from collections import Counter

import numpy as np
import pytest

from core.config import CellConfig
from pipeline.ranking import single_point_ranking
from robot.executor import BUSY, Decision, Executor
from robot.fake_ur.process import start_fake_ur
from robot.planning import PickPlan
from robot.robotiq import RobotiqAirPick
from robot.ur5e import UR5eArm

pytestmark = pytest.mark.slow

POINTS = [(0.05, 0.02, 0.06), (-0.08, 0.05, 0.04), (0.1, -0.06, 0.05)]
ACTIONS = ["offer"] * 4 + ["approve"] * 3 + ["reused", "expired", "foreign", "concurrent"]
ACTIONS += ["stop", "acknowledge", "acknowledge", "new_frame", "wait"]


class ManualClock:
    """The executor's clock, advanced by the test to expire approvals."""

    def __init__(self) -> None:
        self.t = 1_000_000.0

    def __call__(self) -> float:
        return self.t


def _race(ex: Executor, plan_id: str, n: int) -> list[Decision]:
    """`n` threads approve `plan_id` at the same moment."""
    results: list[Decision] = []
    barrier = threading.Barrier(n)

    def approve() -> None:
        barrier.wait()
        results.append(ex.approve(plan_id, "op"))

    threads = [threading.Thread(target=approve) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return results


def _matches(move: dict, plan: PickPlan) -> bool:
    target = np.array(move["target"])
    for w in plan.waypoints:
        if move["type"] == "moveJ" and w.motion == "move_j" and np.allclose(target, w.q, atol=1e-6):
            return True
        if move["type"] == "moveL" and np.allclose(target, w.pose, atol=1e-6):
            return True  # a linear waypoint, or the back-off to the approach pose after a failed grip
    return False


@pytest.mark.parametrize("seed", [11, 12])
def test_every_move_belongs_to_a_plan_approved_exactly_once(seed):
    rng = random.Random(seed)
    base = np.array(CellConfig().robot.base_in_world)
    objects = [(*(np.array(p) - base), 0.03) for p in POINTS]
    with start_fake_ur(speed=20.0, objects=objects) as ur:
        cfg = CellConfig()
        cfg.robot = dataclasses.replace(cfg.robot, backend="ur5e", host=ur.host)
        cfg.gripper = dataclasses.replace(cfg.gripper, backend="robotiq", host=ur.host, grip_timeout_s=1.0)
        clock = ManualClock()
        arm, gripper = (
            UR5eArm(ur.host, tcp_offset=[0, 0, cfg.robot.tool_offset_m, 0, 0, 0]),
            RobotiqAirPick(ur.host),
        )
        arm.connect()
        gripper.connect()
        ex = Executor(arm, gripper, cfg, clock=clock)
        ex.start()
        plans: dict[str, PickPlan] = {}
        accepted: Counter[str] = Counter()
        refused = Counter()
        frame = 1
        try:
            for _ in range(60):
                action = rng.choice(ACTIONS)
                offered = ex.status().offered
                if action == "offer":
                    i = rng.randrange(len(POINTS))
                    ur.control("object {} {} {} {}".format(*objects[i]))
                    r = ex.offer(single_point_ranking(POINTS[i], (0, 0, 1)), 1, frame)
                    if isinstance(r, PickPlan):
                        plans[r.id] = r
                elif action == "approve" and offered is not None:
                    d = ex.approve(offered.id, "op")
                    if d.accepted:
                        accepted[offered.id] += 1
                elif action == "reused" and accepted:
                    pid = rng.choice(sorted(accepted))
                    d = ex.approve(pid, "op")
                    assert not d.accepted and d.reason.startswith("reused:")
                    refused["reused"] += 1
                elif action == "expired" and offered is not None:
                    clock.t = offered.expires_at + 1.0
                    d = ex.approve(offered.id, "op")
                    assert not d.accepted and d.reason.startswith("expired:"), d
                    refused["expired"] += 1
                elif action == "foreign":
                    d = ex.approve(f"{rng.getrandbits(48):012x}", "intruder")
                    assert not d.accepted and d.reason.startswith("foreign:")
                    refused["foreign"] += 1
                elif action == "concurrent" and offered is not None:
                    results = _race(ex, offered.id, 4)
                    wins = sum(d.accepted for d in results)
                    assert wins <= 1
                    if wins:
                        accepted[offered.id] += 1
                    refused["concurrent"] += len(results) - wins
                elif action == "stop":
                    ex.stop("op")
                elif action == "acknowledge":
                    ex.wait_idle(10.0)
                    ex.acknowledge("op")
                elif action == "new_frame":
                    frame += 1
                    ex.new_frame(frame)
                    if offered is not None:
                        d = ex.approve(offered.id, "op")
                        assert not d.accepted and d.reason.startswith(("stale:", "reused:")), d
                        refused["stale"] += 1
                elif action == "wait":
                    assert ex.wait_idle(15.0)
            assert ex.wait_idle(15.0)
            assert ex.state not in BUSY
        finally:
            ex.close()
            gripper.disconnect()
            arm.disconnect()
        moves = ur.query("moves")

    assert all(n == 1 for n in accepted.values()), accepted
    for m in moves:
        owners = [pid for pid in accepted if _matches(m, plans[pid])]
        assert owners, f"move {m['seq']} ({m['type']} to {m['target']}) belongs to no approved plan"
    # The sequence did exercise motion and the refusals. How many offers find the executor free to accept
    # depends on how fast its picks run (a clean clone's run accepted one plan with seed 11, seven moves).
    assert len(moves) >= 5 and len(accepted) >= 1, (len(moves), accepted)
    assert sum(refused.values()) >= 3, refused
