"""Time the real ur_rtde client against the UR controller emulator on this machine.

    .venv/bin/python -m bench.bench_fake_ur                 # 127.0.0.N picked at random, speed x1
    .venv/bin/python -m bench.bench_fake_ur --repeats 200

Starts `seg2grasp fake-ur` as a subprocess and reports: the constructor times of RTDEReceiveInterface and
RTDEControlInterface (handshake plus script upload), the round trip of a query command
(`isPoseWithinSafetyLimits`, the full ready/command/done/clear handshake), a 0.10 m blocking moveL at
0.25 m/s and 1.2 m/s^2 (the trapezoid says 0.61 s), the streaming rate seen by the receive interface, and
the emulator's CPU use (fraction of one core) while two clients are connected and idle.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import rtde_control
import rtde_receive

from robot.fake_ur.process import start_fake_ur  # noqa: E402


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=100, help="query round trips to time")
    args = ap.parse_args()
    with start_fake_ur(speed=1.0) as ur:
        t = time.perf_counter()
        recv = rtde_receive.RTDEReceiveInterface(ur.host)
        t_recv = time.perf_counter() - t
        t = time.perf_counter()
        ctrl = rtde_control.RTDEControlInterface(ur.host)
        t_ctrl = time.perf_counter() - t
        pose = recv.getActualTCPPose()
        trips = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            ctrl.isPoseWithinSafetyLimits(pose)
            trips.append(time.perf_counter() - t)
        target = [pose[0] + 0.10, *pose[1:]]
        t = time.perf_counter()
        ok = ctrl.moveL(target, 0.25, 1.2)
        t_move = time.perf_counter() - t
        assert ur.proc is not None
        stamps = set()
        c0, w0 = _cpu_s(ur.proc.pid), time.perf_counter()
        while time.perf_counter() - w0 < 2.0:
            stamps.add(recv.getTimestamp())
            time.sleep(0.0005)
        cpu = (_cpu_s(ur.proc.pid) - c0) / (time.perf_counter() - w0)
        print(f"RTDEReceiveInterface constructor: {t_recv * 1000:.0f} ms")
        print(f"RTDEControlInterface constructor (with script upload): {t_ctrl * 1000:.0f} ms")
        print(
            f"query round trip (isPoseWithinSafetyLimits), median of {args.repeats}: "
            f"{statistics.median(trips) * 1000:.2f} ms, max {max(trips) * 1000:.2f} ms"
        )
        print(
            f"blocking moveL 0.10 m at 0.25 m/s, 1.2 m/s^2: {t_move:.3f} s (returned {ok}; trapezoid 0.608 s)"
        )
        print(f"distinct timestamps seen by the receive interface: {len(stamps) / 2.0:.0f} per second")
        print(f"emulator CPU, two idle clients at 500 Hz: {cpu:.2f} of one core")
        ctrl.disconnect()
        recv.disconnect()


if __name__ == "__main__":
    main()
