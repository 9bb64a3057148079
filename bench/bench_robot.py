"""Time the robot layer: pick planning, and the executor on the fake-ur emulator at real speed (K = 1).

    .venv/bin/python -m bench.bench_robot
    .venv/bin/python -m bench.bench_robot --plans 50 --picks 3

Reports: `plan_pick` time over random bin points (pure planning), `UR5eArm.connect()` (port probes, worker
start, ur_rtde handshake and script upload), `arm.state()` latency (a cached snapshot), `Executor.offer`
(planning plus `check_plan` through the worker: the controller's IK and safety-limit queries), whole pick
cycles through the real ur_rtde client (wall time against the planned duration, final TCP error), the
latency of `stop()` until the executor reports `stopped`, of a killed controller until `fault`, and of the
restarted controller until the link is up again.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from collections import Counter

import numpy as np

from core.config import CellConfig  # noqa: E402
from pipeline.ranking import single_point_ranking
from robot.executor import Executor  # noqa: E402
from robot.fake_ur.process import start_fake_ur  # noqa: E402
from robot.planning import PickPlan, plan_pick  # noqa: E402
from robot.robotiq import RobotiqAirPick  # noqa: E402
from robot.ur5e import UR5eArm  # noqa: E402

POINT = (0.05, 0.02, 0.06)


def _ms(xs: list[float]) -> str:
    return f"median {1e3 * statistics.median(xs):.1f} ms, max {1e3 * max(xs):.1f} ms (n={len(xs)})"


def _wait(pred, timeout: float) -> float:
    t0 = time.perf_counter()
    while not pred():
        if time.perf_counter() - t0 > timeout:
            raise SystemExit(f"timed out after {timeout} s")
        time.sleep(0.002)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plans", type=int, default=30, help="random plans to time")
    ap.add_argument("--picks", type=int, default=2, help="whole pick cycles at real speed")
    args = ap.parse_args()
    cfg = CellConfig()
    rng = np.random.default_rng(0)
    times: list[float] = []
    refused: Counter[str] = Counter()
    for _ in range(args.plans):
        p = (rng.uniform(-0.25, 0.25), rng.uniform(-0.15, 0.15), rng.uniform(0.0, 0.2))
        n = rng.normal([0, 0, 1], [0.2, 0.2, 0.0])
        t = time.perf_counter()
        r = plan_pick(single_point_ranking(p, n), 1, 1, cfg, np.array(cfg.robot.home_q), time.time)
        times.append(time.perf_counter() - t)
        if not isinstance(r, PickPlan):
            refused.update(reason.split(":")[0] for reason in r.reasons)
    print(f"plan_pick: {_ms(times)}; refusals {dict(refused)} of {args.plans} random points")

    base = cfg.robot.T_world_base()[:3, 3]
    obj = (*(np.array(POINT) - base), 0.03)
    with start_fake_ur(speed=1.0, objects=[obj]) as ur:
        cfg.robot = dataclasses.replace(cfg.robot, backend="ur5e", host=ur.host)
        cfg.gripper = dataclasses.replace(cfg.gripper, backend="robotiq", host=ur.host)
        arm = UR5eArm(ur.host, tcp_offset=[0, 0, cfg.robot.tool_offset_m, 0, 0, 0])
        t = time.perf_counter()
        arm.connect()
        print(f"UR5eArm.connect: {1e3 * (time.perf_counter() - t):.0f} ms")
        gripper = RobotiqAirPick(ur.host)
        gripper.connect()
        states = []
        for _ in range(200):
            t = time.perf_counter()
            arm.state()
            states.append(time.perf_counter() - t)
        print(f"arm.state(): {_ms(states)}")
        with Executor(arm, gripper, cfg) as ex:
            offers, frame = [], 0
            for _ in range(10):
                frame += 1
                t = time.perf_counter()
                plan = ex.offer(single_point_ranking(POINT, (0, 0, 1)), 1, frame)
                offers.append(time.perf_counter() - t)
                assert isinstance(plan, PickPlan), plan
            print(f"Executor.offer (plan + check_plan through the worker): {_ms(offers)}")
            for _ in range(args.picks):
                ur.control("object {} {} {} {}".format(*obj))
                frame += 1
                plan = ex.offer(single_point_ranking(POINT, (0, 0, 1)), 1, frame)
                assert isinstance(plan, PickPlan), plan
                t = time.perf_counter()
                assert ex.approve(plan.id, "bench").accepted
                assert ex.wait_idle(60.0)
                wall = time.perf_counter() - t
                err = ex.events()[-1].data.get("final_error_m", float("nan"))
                print(
                    f"pick cycle: {ex.state}, {wall:.2f} s wall for {plan.duration_s:.2f} s planned "
                    f"({len(plan.waypoints)} moves), final TCP error {1e3 * err:.3f} mm"
                )
            frame += 1
            plan = ex.offer(single_point_ranking(POINT, (0, 0, 1)), 1, frame)
            assert isinstance(plan, PickPlan) and ex.approve(plan.id, "bench").accepted
            _wait(lambda: ex.state == "moving", 10)
            time.sleep(0.3)
            t = time.perf_counter()
            ex.stop("bench")
            _wait(lambda: ex.state == "stopped", 5)
            print(f"stop -> stopped: {1e3 * (time.perf_counter() - t):.0f} ms")
            ex.acknowledge("bench")
            frame += 1
            plan = ex.offer(single_point_ranking(POINT, (0, 0, 1)), 1, frame)
            assert isinstance(plan, PickPlan) and ex.approve(plan.id, "bench").accepted
            _wait(lambda: ex.state == "moving", 10)
            time.sleep(0.3)
            t = time.perf_counter()
            ur.kill()
            _wait(lambda: ex.state == "fault", 5)
            print(f"controller killed mid-move -> fault: {1e3 * (time.perf_counter() - t):.0f} ms")
            t = time.perf_counter()
            ur.restart()
            _wait(lambda: arm.state().link == "up", 30)
            took = time.perf_counter() - t
            print(f"controller restarted -> link up again: {took:.2f} s (including the emulator's start)")
        gripper.disconnect()
        arm.disconnect()


if __name__ == "__main__":
    main()
