"""How many parts of each level's heaps no suction cup of the cell can hold (they stay in `objects`).

    .venv/bin/python -m bench.holdable --seeds 3                 # seeds 0..2, every composition
    .venv/bin/python -m bench.holdable --seeds 3 --cup rigid-ring

A part is held by nothing when, alone on the floor, in none of `POSES` resting poses (random orientations
dropped and settled) any point of a 5 mm grid over its footprint seals with the cup approaching straight
down (`sim.suction.cup_seal`: smaller than the cup, too thin or too curved everywhere), or when its weight
exceeds the vacuum force V (too heavy). Prints per composition: parts, too small (no seal), too heavy, and
their names; the per-seed counts are the same heaps as `seg2grasp bench` (`sim.levels.make_heap`).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import argparse
from collections import Counter

import sim  # noqa: F401 - the package loads triton before MuJoCo (sim/__init__.py)

# isort: split
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from core.config import CellConfig
from sim import scene
from sim.levels import make_heap
from sim.objects import ObjectSpec
from sim.suction import CUPS, BreakRule, CupSpec, cup_seal, cup_spec

POSES = 6
GRID_M = 0.005
COMPOSITIONS: dict[str, tuple[str, int | None]] = {
    "easy": ("easy", None),
    "medium": ("medium", None),
    "hard": ("hard", None),
    "hard25": ("hard", 25),
}


def _world_box(m: mujoco.MjModel, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """The world-axis bounding box of the part's geoms (from MuJoCo's local geom boxes), (lo, hi)."""
    corners = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != 1:
            continue
        c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        local = c + h * np.array([[a, b, e] for a in (-1, 1) for b in (-1, 1) for e in (-1, 1)])
        corners.append(d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T)
    pts = np.vstack(corners)
    return pts.min(axis=0), pts.max(axis=0)


def seals_somewhere(spec: ObjectSpec, cup: CupSpec, seed: int) -> bool:
    """Whether the cup, straight down, seals anywhere on the part in one of POSES resting poses."""
    xml = scene.lone_object_xml(spec)
    m = mujoco.MjModel.from_xml_string(xml)
    m.body_gravcomp[1] = 0.0
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    for _ in range(POSES):
        mujoco.mj_resetData(m, d)
        d.qpos[:3] = (0.0, 0.0, 0.3)
        d.qpos[3:7] = Rotation.random(random_state=int(rng.integers(1 << 31))).as_quat(scalar_first=True)
        for _ in range(int(2.0 / scene.TIMESTEP)):
            mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)
        lo, hi = _world_box(m, d)
        top = float(hi[2])
        for x in np.arange(lo[0], hi[0], GRID_M):
            for y in np.arange(lo[1], hi[1], GRID_M):
                if cup_seal(m, d, [x, y, top], [0.0, 0.0, 1.0], cup).sealed:
                    return True
    return False


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cup", choices=CUPS, default=CellConfig().gripper.cup)
    ap.add_argument("--levels", default=",".join(COMPOSITIONS))
    args = ap.parse_args()
    cfg = CellConfig()
    cup = cup_spec(args.cup, cfg.grasp.cup_radius_m)
    vacuum = BreakRule(cup, cfg.gripper.vacuum_kpa).vacuum_force
    print(f"cup {cup.name}, V = {vacuum:.1f} N at {cfg.gripper.vacuum_kpa:g} kPa; seeds {args.seed}..")
    print("| composition | parts | no seal anywhere | too heavy (m g > V) | which (no seal) |")
    print("| --- | --- | --- | --- | --- |")
    for name in args.levels.split(","):
        level, n = COMPOSITIONS[name]
        parts = small = heavy = 0
        names: Counter[str] = Counter()
        for seed in range(args.seed, args.seed + args.seeds):
            for k, (spec, _) in enumerate(make_heap(level, seed, n)):
                parts += 1
                if spec.mass_kg * 9.81 > vacuum:
                    heavy += 1
                if not seals_somewhere(spec, cup, seed * 1000 + k):
                    small += 1
                    names[spec.ycb or spec.name] += 1
        which = ", ".join(f"{k} {v}" for k, v in names.most_common()) or "-"
        print(f"| {name} | {parts} | {small} | {heavy} | {which} |", flush=True)


if __name__ == "__main__":
    main()
