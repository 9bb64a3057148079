"""Label accuracy and time of the exemplar classifier on synthetic 640x576 bins of 20 objects.

    .venv/bin/python -m bench.bench_exemplar
    .venv/bin/python -m bench.bench_exemplar --teach-scenes 1 --test-scenes 10
    .venv/bin/python -m bench.bench_exemplar --sim                         # the MuJoCo cell's heaps
    .venv/bin/python -m bench.bench_exemplar --sim --seeds 0-2,200-202     # other heaps (held out)
    .venv/bin/python -m bench.bench_exemplar --sim --masks segmenter --teach-masks both --teach-heaps 3
    .venv/bin/python -m bench.bench_exemplar --mask-category DIR            # top-1/top-3 on its split

Teaches every ground-truth object of `--teach-scenes` synthetic scenes (seeds 1000...), then classifies
all objects of `--test-scenes` other scenes (seeds 1...) and prints the share right, wrong and "unknown",
the calibration learned, and the median time of one `classify` call for 20 objects. Colours in
`pipeline.synthetic` do not follow the category, so shape and size must decide.

`--sim`: teach exactly as `seg2grasp bench` does (`sim.bench.Bench`, `sim.teaching`), then classify
the ground-truth masks (at least 400 depth pixels) of every heap of `--seeds` (default 100-109, the seeds
the descriptor was tuned on) at each level, without picking, and print per level the share right, wrong
and "unknown" and the share whose best category is right. Picking favours the top of the heap, so
`seg2grasp bench`'s label_accuracy (over picked objects) differs from these shares. `--masks segmenter`
classifies the masks the cell's segmenter cuts instead (what the cell is shown), each against the category
of the object covering most of it (`sim.teaching.majority_objects`: at least 400 depth pixels, one object
covering 65 % of it; the others are not counted). `--teach-masks` and `--teach-heaps` set the teaching's
`classification.sim_teach_masks` and `sim_teach_heaps` (default: the cell file's defaults).

`--mask-category DIR` (a folder of `seg2grasp dataset --mask-category`, with depth): the held-out split of
`seg2grasp train-classifier` (--heldout, --seed; by object), every `--teach-every`-th training view taught,
top-1 and top-3 of the held-out views printed (the table `train-classifier` prints for CLIP).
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
    ap.add_argument("--seeds", default="100-109", help="--sim: heap seeds, e.g. 0-2,200-202")
    ap.add_argument(
        "--masks", choices=("objects", "segmenter"), default="objects", help="--sim: masks classified"
    )
    ap.add_argument("--teach-masks", choices=("objects", "segmenter", "both"), help="--sim: masks taught")
    ap.add_argument("--teach-heaps", type=int, help="--sim: teaching heaps per level")
    ap.add_argument("--mask-category", metavar="DIR", help="evaluate on a mask-category folder's split")
    ap.add_argument("--heldout", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--teach-every", type=int, default=6, help="--mask-category: teach every k-th view")
    args = ap.parse_args()
    if args.sim:
        cfg = CellConfig()
        cfg.classification.sim_teach_masks = args.teach_masks or cfg.classification.sim_teach_masks
        cfg.classification.sim_teach_heaps = args.teach_heaps or cfg.classification.sim_teach_heaps
        sim_heaps(cfg, parse_seeds(args.seeds), args.masks)
        return
    if args.mask_category:
        mask_category(Path(args.mask_category), args.heldout, args.seed, args.teach_every)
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


def mask_category(root: Path, heldout: float, seed: int, every: int) -> None:
    import json

    import numpy as np

    from core.config import Category, ClassificationConfig, VocabularyConfig
    from pipeline.classify.dataset import read_folder, split, top_k_accuracy
    from pipeline.classify.exemplar import labels_from_probabilities

    names, items = read_folder(root)
    train, held = split(items, heldout, seed)
    with tempfile.TemporaryDirectory() as d:
        cfg = CellConfig(
            classification=ClassificationConfig(exemplar_file="ex.json"),
            vocabulary=VocabularyConfig([Category(n) for n in names]),
        )
        clf = make_classifier(cfg, base_dir=Path(d))
        assert isinstance(clf, ExemplarClassifier)
        taught = 0
        t0 = time.perf_counter()
        for it in train[::every]:
            view = it.rgbd()
            if view is None:
                raise SystemExit(f"{it.path}: no depth or camera; --mask-category needs the sim's folder")
            frame, mask = view
            clf.teach(frame, mask, frame.points_world(), it.category)
            taught += 1
        rows, truth = [], []
        for it in held:
            frame, mask = it.rgbd()  # type: ignore[misc]
            rows.append(clf.probabilities(frame, [mask], frame.points_world())[1][0])
            truth.append(names.index(it.category))
        probs, y = np.array(rows), np.array(truth)
        report = {
            "data": str(root),
            "taught_views": taught,
            "heldout_views": len(held),
            "heldout_objects": len({(i.category, i.group) for i in held}),
            "top1": round(top_k_accuracy(probs, y, 1), 4),
            "top3": round(top_k_accuracy(probs, y, 3), 4),
            "labelled_right": round(  # with the default threshold 0.5: "unknown" counts as wrong
                float(
                    np.mean(
                        [
                            labels_from_probabilities(r, names, 0.5, 1).label == names[t]
                            for r, t in zip(probs, y, strict=True)
                        ]
                    )
                ),
                4,
            ),
            "weights": {k: round(v, 3) for k, v in clf.weights.items()},
            "seconds": round(time.perf_counter() - t0, 1),
        }
    print(json.dumps(report))


def parse_seeds(text: str) -> list[int]:
    """ "0-2,200" -> [0, 1, 2, 200]."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi or lo) + 1))
    return seeds


def sim_heaps(cfg: CellConfig, seeds: list[int], masks: str) -> None:
    import os
    from collections import Counter

    os.environ.setdefault("MUJOCO_GL", "osmesa")
    import numpy as np

    from pipeline.fusion import prepare
    from sim.bench import Bench
    from sim.cell import render_heap
    from sim.teaching import majority_objects, object_masks, segment_heap

    t0 = time.perf_counter()
    bench = Bench(cfg)
    teach_s = time.perf_counter() - t0
    clf = bench.classifier
    assert isinstance(clf, ExemplarClassifier)
    cal = clf.calibration
    print(
        f"taught {bench.taught} masks ({cfg.classification.sim_teach_masks}, "
        f"{cfg.classification.sim_teach_heaps} heap(s) per level, {teach_s:.0f} s) {clf.counts()}; weights "
        + ", ".join(f"{k} {v:.2f}" for k, v in clf.weights.items())
        + f"; tau {cal.tau:.3f}, novelty {cal.novelty:.3f}"
    )
    times = []
    for level in ("easy", "medium", "hard"):
        outcome: Counter[str] = Counter()
        by_category: Counter[tuple[str, str]] = Counter()
        for seed in seeds:
            frame, workspace = render_heap(bench.cfg, level, seed)
            prep = prepare(frame, workspace)
            assert frame.gt_masks is not None and frame.gt_objects is not None
            if masks == "segmenter":
                ids = segment_heap(bench.cfg, frame, workspace, clf)
                majority = majority_objects(frame.gt_masks, ids, frame.valid)
                keys = [str(g) for g in majority.values()]
                shown = [ids == s for s in majority]
                outcome["segments"] += len([i for i in np.unique(ids) if i != 0])
            else:
                whole = object_masks(frame)
                keys, shown = [k for k, _ in whole], [m for _, m in whole]
            t0 = time.perf_counter()
            labels = clf.classify(frame, shown, prep.points)
            times.append(1000 * (time.perf_counter() - t0) / max(1, len(keys)))
            for k, lb in zip(keys, labels, strict=True):
                truth = frame.gt_objects[k]["category"]
                outcome["unknown" if lb.label == UNKNOWN else "right" if lb.label == truth else "wrong"] += 1
                outcome["top-1 right"] += bool(lb.top_k) and lb.top_k[0][0] == truth
                by_category[truth, "n"] += 1
                by_category[truth, "right"] += lb.label == truth
        n = outcome["right"] + outcome["wrong"] + outcome["unknown"]
        what = f"segmented masks (of {outcome['segments']})" if masks == "segmenter" else "objects"
        print(
            f"{level}: {n} {what} in {len(seeds)} heaps: {outcome['right'] / n:.0%} right, "
            f"{outcome['wrong'] / n:.0%} wrong, {outcome['unknown'] / n:.0%} unknown; best category right "
            f"(ignoring the threshold) {outcome['top-1 right'] / n:.0%}; right per category: "
            + ", ".join(
                f"{c} {by_category[c, 'right']}/{by_category[c, 'n']}"
                for c in sorted({c for c, _ in by_category})
            )
        )
    print(f"classify: median {statistics.median(times):.1f} ms per object")


if __name__ == "__main__":
    main()
