"""How many objects of a freshly built heap end inside the bin, per bin and level.

    .venv/bin/python -m bench.heap_retention --seeds 20          # seeds 0..19, every bin and level
    .venv/bin/python -m bench.heap_retention --seeds 5 --bins white --levels hard,hard25
    .venv/bin/python -m bench.heap_retention --seeds 20 --bins white --drop-jitter-m 1e-9   # another "CPU"

For each bin (yellow, basket, white) and composition (easy, medium, hard, and `hard25`: the studies' HARD
composition with 25 objects) it builds the heaps of seeds S..S+N-1 with `SimCell` and counts the objects
in the bin after the build (`remaining_objects()`) against the objects of the heap (`len(cell.specs)`).
Prints one row each: the lowest and the mean count over the heap size, the % retained (pooled over the
seeds), how many of those in the bin left it in the next `--after` seconds of free physics (a heap that was
not at rest), the heap's solid volume against the bin's inner volume (mean, max), and the build time (mean
and max, wall clock).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import argparse
import statistics

import numpy as np
from scipy.spatial import ConvexHull

from core.config import CellConfig
from sim import scene
from sim.cell import SimCell
from sim.objects import ObjectSpec, ycb_hull
from sim.scene import BINS

COMPOSITIONS: dict[str, tuple[str, int | None]] = {
    "easy": ("easy", None),
    "medium": ("medium", None),
    "hard": ("hard", None),
    "hard25": ("hard", 25),
}
"""Row name -> (level, n_objects): hard25 is the bin and camera studies' heap."""


def solid_volume(spec: ObjectSpec) -> float:
    """An object's solid volume, m^3 (its parts' volumes; a YCB item's hull)."""
    total = 0.0
    for p in spec.parts:
        total += ConvexHull(ycb_hull(p.mesh[4:])).volume if p.type == "mesh" else scene._part_volume(p)
    return total


def measure(
    bin_name: str, comp: str, seeds: list[int], after_s: float, jitter: float = 0.0
) -> dict[str, float | int | str]:
    """Build one heap per seed; the retention figures of one (bin, composition) row."""
    level, n = COMPOSITIONS[comp]
    cfg = CellConfig()
    bin_l = float(np.prod(scene.bin_spec(bin_name).inner)) * 1e3
    kept, sizes, times, left_later, fill = [], [], [], 0, []
    for seed in seeds:
        cell = SimCell(cfg, level, seed, bin_name, n_objects=n, time_scale=0.0, drop_jitter_m=jitter)
        try:
            kept.append(len(cell.remaining_objects()))
            sizes.append(len(cell.specs))
            times.append(cell.build_s)
            fill.append(sum(solid_volume(s) for s in cell.specs) * 1e3 / bin_l)
            with cell.lock:
                cell._step(int(round(after_s / scene.TIMESTEP)))
            left_later += kept[-1] - len(cell.remaining_objects())
        finally:
            cell.close()
    worst = min(range(len(seeds)), key=lambda k: (kept[k] / sizes[k], kept[k]))
    return {
        "bin": bin_name,
        "level": comp,
        "min": f"{kept[worst]} / {sizes[worst]} (seed {seeds[worst]})",
        "mean": f"{statistics.mean(kept):.1f} / {statistics.mean(sizes):.1f}",
        "retained_pct": round(100.0 * sum(kept) / sum(sizes), 1),
        "lost": sum(sizes) - sum(kept),
        "left_later": left_later,
        "fill": f"{statistics.mean(fill):.2f} ({max(fill):.2f})",
        "build_s_mean": round(statistics.mean(times), 2),
        "build_s_max": round(max(times), 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20, help="number of seeds (S..S+N-1)")
    ap.add_argument("--start", type=int, default=0, help="first seed S")
    ap.add_argument("--after", type=float, default=2.0, help="seconds of free physics after the build")
    ap.add_argument(
        "--drop-jitter-m", type=float, default=0.0, help="SimCell's build perturbation (1e-9: another CPU)"
    )
    ap.add_argument("--bins", default=",".join(BINS), help="comma-separated bins")
    ap.add_argument(
        "--levels", default=",".join(COMPOSITIONS), help="comma-separated: " + ", ".join(COMPOSITIONS)
    )
    args = ap.parse_args()
    seeds = list(range(args.start, args.start + args.seeds))
    print(
        "| bin | level | min in bin / heap | mean in bin / heap | retained | lost | left later "
        "| solid volume / bin volume | build s mean / max |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for b in args.bins.split(","):
        for comp in args.levels.split(","):
            r = measure(b, comp, seeds, args.after, args.drop_jitter_m)
            print(
                f"| {r['bin']} | {r['level']} | {r['min']} | {r['mean']} | {r['retained_pct']} % "
                f"| {r['lost']} | {r['left_later']} | {r['fill']} "
                f"| {r['build_s_mean']} / {r['build_s_max']} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
