"""Speed of the simulated cell: heap build time, render time, physics rate.

    .venv/bin/python -m bench.sim_speed            # prints one line per measurement

Measures (wall clock, this machine): building a 40-object HARD heap (3 seeds), one 640x576 RGB + depth +
segmentation render with and without the sensor model (median of 20, 30-object heap), and physics steps
per second of a settled 40-object heap.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import statistics
import time

from core.config import CellConfig
from sim.cell import SimCell


def main() -> None:
    cfg = CellConfig()
    builds = []
    cell = None
    for seed in range(3):
        if cell is not None:
            cell.close()
        cell = SimCell(cfg, "hard", seed, n_objects=40, time_scale=0.0)
        builds.append(cell.build_s)
        n = len(cell.remaining_objects())
        print(f"heap build, 40 objects, seed {seed}: {cell.build_s:.2f} s ({n} in the bin)")
    assert cell is not None
    t0 = time.perf_counter()
    with cell.lock:
        cell._step(1000)
    print(f"physics, 40-object heap: {1000 / (time.perf_counter() - t0):.0f} steps/s (2 ms steps)")
    cell.close()
    cell = SimCell(cfg, "hard", 0, n_objects=30, time_scale=0.0)
    for noise in (False, True):
        ts = []
        for _ in range(20):
            t = time.perf_counter()
            cell.render(noise=noise)
            ts.append((time.perf_counter() - t) * 1e3)
        label = "with the sensor model" if noise else "render only"
        print(
            f"render 640x576 RGB + depth + masks, 30 objects, {label}: median {statistics.median(ts):.0f} ms"
        )
    cell.close()
    print(f"heap build median: {statistics.median(builds):.2f} s")


if __name__ == "__main__":
    main()
