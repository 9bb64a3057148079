"""Label accuracy and time of the exemplar classifier on synthetic 640x576 bins of 20 objects.

    .venv/bin/python -m bench.bench_exemplar
    .venv/bin/python -m bench.bench_exemplar --teach-scenes 1 --test-scenes 10
    .venv/bin/python -m bench.bench_exemplar --sim      # the MuJoCo cell's heaps instead (about 20 s)

Teaches every ground-truth object of `--teach-scenes` synthetic scenes (seeds 1000...), then classifies
all objects of `--test-scenes` other scenes (seeds 1...) and prints the share right, wrong and "unknown",
the calibration learned, and the median time of one `classify` call for 20 objects. Colours in
`pipeline.synthetic` do not follow the category, so shape and size must decide.

`--sim`: teach exactly as `seg2grasp bench` does (`sim.bench.Bench`: one heap per level), then classify
the ground-truth masks (at least 400 depth pixels) of two heaps per level (seeds 1, 2), without picking.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from core.config import CellConfig
from pipeline.classify import UNKNOWN, make_classifier
from pipeline.classify.exemplar import ExemplarClassifier
from pipeline.synthetic import synthetic_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--teach-scenes", type=int, default=3)
    ap.add_argument("--test-scenes", type=int, default=6)
    ap.add_argument("--sim", action="store_true", help="use the MuJoCo cell's heaps")
    args = ap.parse_args()
    if args.sim:
        sim_heaps()
        return
    with tempfile.TemporaryDirectory() as d:
        clf = make_classifier(CellConfig(), base_dir=Path(d))
        assert isinstance(clf, ExemplarClassifier)
        for seed in range(1000, 1000 + args.teach_scenes):
            frame = synthetic_scene(20, seed)
            pts = frame.points_world()
            for key, obj in (frame.gt_objects or {}).items():
                clf.teach(frame, frame.gt_masks == int(key), pts, obj["category"])
        cal = clf.calibration
        print(
            f"taught {len(clf.examples)} objects; weights "
            + ", ".join(f"{k} {v:.2f}" for k, v in clf.weights.items())
            + f"; tau {cal.tau:.3f}, novelty {cal.novelty:.3f}"
        )
        right = wrong = unknown = 0
        times = []
        for seed in range(1, 1 + args.test_scenes):
            frame = synthetic_scene(20, seed)
            pts = frame.points_world()
            keys = sorted(frame.gt_objects or {}, key=int)
            masks = [frame.gt_masks == int(k) for k in keys]
            t0 = time.perf_counter()
            labels = clf.classify(frame, masks, pts)
            times.append(1000 * (time.perf_counter() - t0))
            for k, lb in zip(keys, labels, strict=True):
                if lb.label == UNKNOWN:
                    unknown += 1
                elif lb.label == frame.gt_objects[k]["category"]:
                    right += 1
                else:
                    wrong += 1
        n = right + wrong + unknown
        print(
            f"{n} test objects: {right / n:.0%} right, {wrong / n:.0%} wrong, {unknown / n:.0%} unknown; "
            f"classify 20 objects: median {statistics.median(times):.0f} ms"
        )


def sim_heaps() -> None:
    import os
    from collections import Counter

    os.environ.setdefault("MUJOCO_GL", "osmesa")
    import numpy as np

    from pipeline.fusion import prepare
    from sim.bench import Bench
    from sim.cell import SimCell

    bench = Bench(CellConfig())
    clf = bench.classifier
    assert isinstance(clf, ExemplarClassifier)
    cal = clf.calibration
    print(
        f"taught {bench.taught} objects {clf.counts()}; weights "
        + ", ".join(f"{k} {v:.2f}" for k, v in clf.weights.items())
        + f"; tau {cal.tau:.3f}, novelty {cal.novelty:.3f}"
    )
    outcome: Counter[str] = Counter()
    for level in ("easy", "medium", "hard"):
        for seed in (1, 2):
            cell = SimCell(bench.cfg, level, seed, time_scale=0.0)
            try:
                frame = cell.render()
                prep = prepare(frame, cell.workspace())
                assert frame.gt_masks is not None and frame.gt_objects is not None
                keys = [
                    k
                    for k in frame.gt_objects
                    if np.count_nonzero((frame.gt_masks == int(k)) & frame.valid) >= 400
                ]
                labels = clf.classify(frame, [frame.gt_masks == int(k) for k in keys], prep.points)
                for k, lb in zip(keys, labels, strict=True):
                    truth = frame.gt_objects[k]["category"]
                    outcome[
                        "unknown" if lb.label == UNKNOWN else "right" if lb.label == truth else "wrong"
                    ] += 1
                    outcome["top-1 right"] += bool(lb.top_k) and lb.top_k[0][0] == truth
            finally:
                cell.close()
    n = outcome["right"] + outcome["wrong"] + outcome["unknown"]
    print(
        f"{n} objects in 6 heaps: {outcome['right'] / n:.0%} right, {outcome['wrong'] / n:.0%} wrong, "
        f"{outcome['unknown'] / n:.0%} unknown; best category right (ignoring the threshold) "
        f"{outcome['top-1 right'] / n:.0%}"
    )


if __name__ == "__main__":
    main()
