"""Segmentation rate (the paper's sr, per frame) of segmenters on the bench's own heaps, without picking.

    .venv/bin/python -m bench.seg_quality --seeds 10 --first-seed 5000 --json out.json
    .venv/bin/python -m bench.seg_quality --seeds 4 --segmenters geometric,learned --only levels
    .venv/bin/python -m bench.seg_quality --seeds 3 --pictures docs/figures   # the worst frame per condition

One frame per heap right after the build: the levels of Table I (yellow bin, camera 0.5 m) and the studies'
HARD composition with 25 objects at camera heights 1.0 and 1.5 m and in the basket and the white box, at
seeds the bench never uses (the default starts at 5000; `seg2grasp bench` uses 0-2) and the dataset
generator never draws (its heaps are its own, `sim.dataset`). Every segmenter sees the same frames. Also
times each segmenter's `segment` call (median, ms). `--pictures DIR` writes, per condition, the frame where
the last segmenter listed did worst: colour | true masks | its masks, true objects it missed outlined in red.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from typing import Any

from core.config import CellConfig
from pipeline.fusion import prepare
from pipeline.metrics import segmentation_counts
from pipeline.segment import make_segmenter

CONDITIONS = {
    "levels": [("easy", 0.5, "yellow", None), ("medium", 0.5, "yellow", None), ("hard", 0.5, "yellow", None)],
    "studies": [
        ("hard25", 0.5, "yellow", 25),
        ("hard25", 1.0, "yellow", 25),
        ("hard25", 1.5, "yellow", 25),
        ("hard25", 0.5, "basket", 25),
        ("hard25", 0.5, "white", 25),
    ],
}


def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    from sim.cell import render_heap

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=5000)
    parser.add_argument("--segmenters", default="geometric,learned")
    parser.add_argument("--only", choices=("levels", "studies"), default=None)
    parser.add_argument("--json", default=None, help="write the figures to this file")
    parser.add_argument("--pictures", default=None, help="write the worst frame of each condition here")
    args = parser.parse_args(argv)
    names = args.segmenters.split(",")
    base = CellConfig()
    conditions = [c for k, v in CONDITIONS.items() if args.only in (None, k) for c in v]
    counts: dict[str, dict[str, list[int]]] = {}
    times: dict[str, list[float]] = {n: [] for n in names}
    bar = tqdm(total=len(conditions) * args.seeds, unit="heap", file=sys.stderr)
    segmenters: dict[tuple[str, str], Any] = {}
    for level, height, bin_name, n_obj in conditions:
        key = f"{level} {height:.1f} m {bin_name}"
        worst: tuple[float, Any, Any] | None = None
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            frame, ws = render_heap(base, level.replace("25", ""), seed, bin_name, height, n_objects=n_obj)
            prep = prepare(frame, ws)
            for n in names:
                if (n, bin_name) not in segmenters:  # as the bench does: the bin's workspace box
                    cfg = copy.deepcopy(base)
                    cfg.segmentation.backend = n
                    cfg.workspace = ws
                    segmenters[(n, bin_name)] = make_segmenter(cfg)
                seg = segmenters[(n, bin_name)]
                t = time.perf_counter()
                ids = seg.segment(frame, prep.fused, prep.valid, prep.workspace)
                times[n].append((time.perf_counter() - t) * 1e3)
                s, o = segmentation_counts(frame.gt_masks, ids, base.segmentation.min_area_px)
                acc = counts.setdefault(key, {}).setdefault(n, [0, 0])
                acc[0] += s
                acc[1] += o
                if n == names[-1] and o and (worst is None or s / o < worst[0]):
                    worst = (s / o, frame, ids)
            bar.update(1)
        if args.pictures and worst is not None:
            _picture(
                worst[1],
                worst[2],
                base.segmentation.min_area_px,
                f"{args.pictures}/seg_{key.replace(' ', '_')}.png",
            )
    bar.close()
    doc: dict[str, Any] = {
        "seeds": [args.first_seed, args.first_seed + args.seeds - 1],
        "sr": {k: {n: round(s / max(o, 1), 3) for n, (s, o) in v.items()} for k, v in counts.items()},
        "counts": counts,
        "segment_ms_median": {n: round(statistics.median(t), 1) for n, t in times.items() if t},
    }
    print(f"{'condition':<24}" + "".join(f"{n:>12}" for n in names))
    for k, v in doc["sr"].items():
        print(f"{k:<24}" + "".join(f"{v[n]:>12.3f}" for n in names))
    print(f"{'segment ms (median)':<24}" + "".join(f"{doc['segment_ms_median'][n]:>12.1f}" for n in names))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(doc, fh, indent=1)
    return 0


def _picture(frame: Any, ids: Any, min_area: int, path: str) -> None:
    """colour | true masks | predicted masks (random colours), missed true objects outlined in red."""
    import cv2
    import numpy as np

    def paint(labels: Any) -> Any:
        lut = np.random.default_rng(1).integers(60, 255, (int(labels.max()) + 1, 3)).astype(np.uint8)
        lut[0] = 0
        return lut[labels]

    gt = frame.gt_masks
    missed = np.zeros(gt.shape, np.uint8)
    for g in np.unique(gt[gt > 0]):
        m = gt == g
        if m.sum() < min_area:
            continue
        if segmentation_counts(m.astype(np.uint16), ids, min_area)[0] == 0:
            missed |= m.astype(np.uint8)
    edges = cv2.morphologyEx(missed, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    panels = [frame.color.copy(), paint(gt), paint(ids)]
    for p in panels[1:]:
        p[edges] = (255, 0, 0)
    img = np.concatenate(panels, axis=1)
    cv2.imwrite(
        path, cv2.cvtColor(cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2)), cv2.COLOR_RGB2BGR)
    )


if __name__ == "__main__":
    sys.exit(main())
