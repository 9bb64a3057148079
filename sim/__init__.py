"""The simulated bin-picking cell (MuJoCo): scene, heaps, RGB-D camera, UR5e twin, suction, benchmark.

Start at `sim.cell.SimCell`; the levels are in `sim.levels`, the suction model in `sim.suction`, the
episodes and metrics in `sim.bench`. docs/sim.md describes all of it.
"""

import contextlib

# Loading triton's native library after MuJoCo's crashes the process (a segmentation fault in the dynamic
# loader, seen with mujoco 4.1.0 and triton 3.8.0, both from the lock); torch loads triton lazily, for
# example when transformers builds a Mask2Former, so a process that simulates and then segments with a
# learned model would crash. Loading it first, before any module of this package imports mujoco, avoids
# that (tests/test_sim_cell.py checks the order). triton comes with the torch build of the lock.
with contextlib.suppress(ImportError):
    import triton  # noqa: F401
