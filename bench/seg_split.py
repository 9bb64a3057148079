"""sr per group of a dataset split (`seg2grasp dataset`'s frames) for the geometric segmenter and learned
models with each grouping, and the segmentation step's time, all on the same frames:

    .venv/bin/python -m bench.seg_split --data data/seg/test --model models/segmenter/model.pt
    .venv/bin/python -m bench.seg_split --data data/seg/test --model a.pt --model b.pt --frames 100

Each frame: input preparation and the pipeline's normals once (as `Pipeline.run` computes them), then the
geometric segmenter on them (`segment_reusing_normals`, the pipeline's call) and, per model, one network
forward grouped by centre offsets, by the watershed and by the boundary (`learned.GROUPINGS`). sr is the
paper's rule (`pipeline.metrics`), pooled per group (`easy` 1-12 objects, `medium` 13-24, `hard` 25+,
`empty`) and over all frames; each frame is scored against its own workspace box (scene.json). Times
(median ms per frame): `geometric` its whole call; for a model `forward` (input at network scale and the
network), then per grouping the forward plus that grouping (the learned segmenter's whole
`segment_reusing_normals` call). The machine's load changes the times: say what else ran.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any


def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    from core.config import CellConfig
    from core.frame import load_frame
    from pipeline.fusion import prepare
    from pipeline.metrics import segmentation_counts
    from pipeline.normals import estimate_normals, scale_for
    from pipeline.segment.frames import frame_dirs, frame_group, frame_workspace, spread
    from pipeline.segment.geometric import GeometricSegmenter
    from pipeline.segment.learned import GROUPINGS, LearnedSegmenter, group, prepared_input
    from pipeline.segment.region import mask_region

    parser = argparse.ArgumentParser(prog="python -m bench.seg_split", description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="a split written by seg2grasp dataset")
    parser.add_argument("--model", action="append", default=[], help="a learned model file (repeatable)")
    parser.add_argument("--frames", type=int, default=0, help="at most this many frames, evenly spaced")
    parser.add_argument("--no-geometric", action="store_true")
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args(argv)
    cfg = CellConfig()
    min_area = cfg.segmentation.min_area_px
    dirs = frame_dirs(Path(args.data), allow_test=True)
    if args.frames:
        dirs = spread(dirs, args.frames)
    geo = None if args.no_geometric else GeometricSegmenter(cfg.segmentation)
    models = {m: LearnedSegmenter(cfg.segmentation, Path(m)) for m in args.model}
    counts: dict[str, dict[str, list[int]]] = {}
    times: dict[str, list[float]] = {}

    def add(name: str, grp: str, s: int, o: int) -> None:
        for g in ("all", grp):
            acc = counts.setdefault(name, {}).setdefault(g, [0, 0])
            acc[0] += s
            acc[1] += o

    for d in tqdm(dirs, desc="frames", unit="frame", file=sys.stderr):
        frame = load_frame(d)
        gt = frame.gt_masks
        assert gt is not None
        grp = frame_group(d)
        prep = prepare(frame, frame_workspace(d))
        spacing, smooth = scale_for(prep.depth, prep.valid)
        normals, normal_ok = estimate_normals(prep.depth, prep.valid, frame.intrinsics, spacing, smooth)
        if geo is not None:
            t0 = time.perf_counter()
            ids = geo.segment_reusing_normals(
                frame, prep.fused, prep.valid, prep.workspace, prep.points_camera, normals, normal_ok
            )
            times.setdefault("geometric", []).append((time.perf_counter() - t0) * 1e3)
            add("geometric", grp, *segmentation_counts(gt, ids, min_area))
        for path, seg in models.items():
            t0 = time.perf_counter()
            net = prepared_input(frame, prep.fused, prep.valid, prep.workspace, seg.ppm, (normals, normal_ok))
            out = seg.forward(net)
            t_fwd = (time.perf_counter() - t0) * 1e3
            times.setdefault(f"{path} forward", []).append(t_fwd)
            region = mask_region(prep.workspace, prep.valid)
            for grouping in GROUPINGS:
                t1 = time.perf_counter()
                ids = group(out, net, prep.valid.shape, region, min_area, grouping, seg.heat_threshold)  # type: ignore[arg-type]
                times.setdefault(f"{path} {grouping}", []).append(t_fwd + (time.perf_counter() - t1) * 1e3)
                add(f"{path} {grouping}", grp, *segmentation_counts(gt, ids, min_area))
    doc: dict[str, Any] = {
        "data": args.data,
        "frames": len(dirs),
        "shape": list(prep.valid.shape),
        "sr": {
            name: {
                g: {"sr": round(s / o, 4) if o else None, "segmented": s, "objects": o}
                for g, (s, o) in per.items()
            }
            for name, per in counts.items()
        },
        "median_ms": {k: round(statistics.median(v), 1) for k, v in times.items()},
    }
    groups = [g for g in ("easy", "medium", "hard", "all") if any(g in per for per in counts.values())]
    print(f"{args.data}: {len(dirs)} frames; sr per group (segmented/objects)")
    for name, per in counts.items():
        cells = [
            f"{g} {per[g][0] / per[g][1]:.3f} ({per[g][0]}/{per[g][1]})"
            for g in groups
            if per.get(g, [0, 0])[1]
        ]
        print(f"  {name}: " + ", ".join(cells))
    for k, v in doc["median_ms"].items():
        print(f"  {k}: {v} ms median")
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
