"""Does Alg. 2's cup-disc support foresee the simulated cup's seal? Offline, without picking.

For each heap seed: the simulated cell's frame is run through the pipeline; every object's six best and six
random valid candidates (seeded) are put to the simulator's seal test (`SimCell.seal_test`: the configured
cup, the SPB1 30's spring model by default) at their planned point and normal; then a random part is taken
out and the next frame is looked at (`--frames` per heap). Printed: the share of candidates that seal, for
all objects and for the ranking's target, at each S_g threshold (the share of the 37 cup-disc samples that
Alg. 2 finds supported; psi / 37).

    .venv/bin/python -m bench.seal_foresight --seeds 100-107 --config examples/deep-heap.toml
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from bench.bench_exemplar import parse_seeds
from core.config import load_config
from pipeline.ranking import Weights, rank
from pipeline.run import Pipeline
from sim.cell import SimCell

THRESHOLDS = (30, 33, 35, 36, 37)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="100-107", help="heap seeds, e.g. 100-107 or 0-2,200-202")
    ap.add_argument("--level", default="hard", choices=("easy", "medium", "hard"))
    ap.add_argument("--frames", type=int, default=6, help="frames per heap (a random part out between them)")
    ap.add_argument("--config", default=None, help="cell configuration file (TOML)")
    ap.add_argument("--segmenter", choices=("geometric", "learned"), help="default: the configuration's")
    ap.add_argument("--camera-height", type=float, default=None, help="camera above the bin floor, m")
    args = ap.parse_args()
    cfg = load_config(args.config)
    if args.segmenter:
        cfg.segmentation.backend = args.segmenter
    weights = Weights.from_config(cfg.grasp)
    rng = np.random.default_rng(0)
    rows: list[tuple[float, bool, str]] = []  # (S_g, on the target, the seal's reason)
    for seed in parse_seeds(args.seeds):
        cell = SimCell(cfg, args.level, seed, "yellow", args.camera_height, time_scale=0.0)
        pipe = Pipeline(cfg)
        try:
            for _ in range(args.frames):
                result = pipe.run(cell.render())
                target = rank(result, weights).target
                for o in result.objects:
                    c = o.candidates
                    valid = np.nonzero(c.reason == 0)[0] if len(c) else np.zeros(0, int)
                    if not len(valid):
                        continue
                    order = valid[np.argsort(-c.scores(weights)[valid])]
                    chosen = list(order[:6]) + list(rng.choice(order, min(6, len(order)), replace=False))
                    for i in chosen:
                        seal = cell.seal_test(c.points[i].astype(float), c.normals[i].astype(float))
                        rows.append((float(c.terms[i, 2]), o.id == target, seal.reason))
                left = cell.remaining_objects()
                if not left:
                    break
                cell.take_out([left[int(rng.integers(len(left)))]])
        finally:
            cell.close()
        print(f"seed {seed}: {len(rows)} candidates so far", flush=True)
    for k in THRESHOLDS:
        passed = [r for r in rows if r[0] >= k / 37 - 1e-6]
        for who, sel in (("all", passed), ("target", [r for r in passed if r[1]])):
            reasons = Counter(r[2] for r in sel)
            share = reasons["sealed"] / max(1, len(sel))
            print(f"S_g >= {k}/37, {who:6s}: {len(sel):5d} candidates, {share:.2f} seal  {dict(reasons)}")


if __name__ == "__main__":
    main()
