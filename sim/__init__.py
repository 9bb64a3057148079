"""The simulated bin-picking cell (MuJoCo): scene, heaps, RGB-D camera, UR5e twin, suction, benchmark.

Start at `sim.cell.SimCell`; the levels are in `sim.levels`, the suction model in `sim.suction`, the
episodes and metrics in `sim.bench`. docs/sim.md describes all of it.
"""
