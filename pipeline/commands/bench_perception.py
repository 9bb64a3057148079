"""`seg2grasp bench-perception`: time every perception stage on a synthetic 640x576 bin of 20 objects.

Examples:
    seg2grasp bench-perception                      # 20 objects, median of 15 runs
    seg2grasp bench-perception --objects 8 --repeat 30 --json
    seg2grasp bench-perception --quality 5          # segmentation rate on 5 bins of 8, 20 and 30 objects
    seg2grasp bench-perception --quality 5 --segmenter learned
    seg2grasp bench-perception --quality 0 --data data/seg/test --segmenter learned   # a held-out split
    seg2grasp bench-perception --segmenter learned  # stage timings with the learned segmenter
    make bench-perception

Reports the median wall time of each stage (input preparation, geometric segmentation, normals, Alg. 1
filtering, Alg. 2 grasping, classification, the whole `Pipeline.run`), the sum normals + filtering +
grasping (target < 40 ms), and the same Alg. 2 work done by the straightforward reference implementation
in `pipeline/grasping_reference.py` (a per-candidate loop over a k-d tree), with the speed ratio
(target >= 20x).
Grasping and filtering are timed on the ground-truth masks so they do not depend on segmentation; the
segmentation quality on the frame (objects within +-20 % of their true area, IoU >= 0.5) is printed too.
Timings are measured, not asserted: this machine is shared, so run it when it is quiet.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from core.config import load_config
from core.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--objects", type=int, default=20, help="objects in the synthetic bin (default 20)")
    parser.add_argument("--repeat", type=int, default=15, help="timed runs per stage (default 15)")
    parser.add_argument(
        "--reference-repeat", type=int, default=3, help="timed runs of the reference (default 3)"
    )
    parser.add_argument("--seed", type=int, default=0, help="scene seed")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--config", metavar="CELL_TOML", help="cell configuration file (default: built-in)")
    parser.add_argument(
        "--quality",
        type=int,
        metavar="SEEDS",
        help="instead: the segmenter's +-20 %% rate on SEEDS synthetic bins each of 8, 20 and 30 objects "
        "(and on the frames of --data)",
    )
    parser.add_argument(
        "--segmenter",
        choices=("geometric", "learned", "mask2former"),
        default=None,
        help="segmentation backend (default: the configuration's)",
    )
    parser.add_argument(
        "--data", metavar="DIR", help="--quality: also the frames of DIR (seg2grasp dataset), per group"
    )


_CPU: dict[str, float] = {}
"""Median process CPU time of each timed stage, ms (filled by `_median_ms`)."""


def _median_ms(fn: Callable[[], Any], repeat: int, name: str = "") -> tuple[float, Any]:
    """Median wall time in ms over `repeat` runs after one warm-up, and the last output; the median CPU
    time of the process goes to _CPU[name] (on a shared machine it shows the work without the waiting)."""
    out = fn()  # warm-up
    times = []
    cpu = []
    for _ in range(repeat):
        t = time.perf_counter()
        c = time.process_time()
        out = fn()
        cpu.append((time.process_time() - c) * 1e3)
        times.append((time.perf_counter() - t) * 1e3)
    if name:
        _CPU[name] = statistics.median(cpu)
    return statistics.median(times), out


def _quality(cfg: Any, seeds: int, first_seed: int, as_json: bool, data: str | None) -> int:
    """The segmentation rate by the paper's rule over `seeds` synthetic bins per object count, and over the
    frames of `data` per group (each frame with its own workspace box, scene.json's)."""
    from pathlib import Path

    from pipeline.fusion import prepare
    from pipeline.metrics import segmentation_counts
    from pipeline.segment import make_segmenter
    from pipeline.segment.frames import evaluate, frame_dirs
    from pipeline.synthetic import synthetic_scene

    if seeds < 0 or (seeds == 0 and data is None):
        raise UserError("--quality needs at least 1 seed (0 only with --data)")
    segmenter = make_segmenter(cfg)
    doc: dict[str, Any] = {"segmenter": cfg.segmentation.backend}
    if not as_json:
        print(f"segmenter: {cfg.segmentation.backend}")
    if data is not None:

        def run(frame: Any, ws: Any) -> Any:
            prep = prepare(frame, ws)
            return segmenter.segment(frame, prep.fused, prep.valid, prep.workspace)

        dirs = frame_dirs(Path(data), allow_test=True)
        groups = evaluate(run, dirs, cfg.segmentation.min_area_px)
        doc["data"] = {"dir": data, "frames": len(dirs), "groups": groups}
        if not as_json:
            for g in ("easy", "medium", "hard", "all"):
                if g in groups:
                    r = groups[g]
                    print(f"{data} {g:>6}: {r['segmented']}/{r['objects']} within +-20 % ({r['sr']})")
    for n in (8, 20, 30) if seeds else ():
        good = total = 0
        for seed in range(first_seed, first_seed + seeds):
            frame = synthetic_scene(n, seed)
            prep = prepare(frame, cfg.workspace)
            labels = segmenter.segment(frame, prep.fused, prep.valid, prep.workspace)
            g, t = segmentation_counts(frame.gt_masks, labels, cfg.segmentation.min_area_px)
            good, total = good + g, total + t
        doc[str(n)] = {"segmented": good, "objects": total, "rate": round(good / max(total, 1), 3)}
        if not as_json:
            print(f"{n:>3} objects x {seeds} bins: {good}/{total} within +-20 % ({good / max(total, 1):.2f})")
    if as_json:
        print(json.dumps(doc))
    return 0


def run(args: argparse.Namespace) -> int:
    from pipeline.filtering import filter_masks
    from pipeline.fusion import prepare
    from pipeline.grasping import GraspScene, grasp_objects
    from pipeline.metrics import segmentation_counts
    from pipeline.normals import estimate_normals, rotate_normals, smoothed_cloud
    from pipeline.result import Weights
    from pipeline.run import Pipeline
    from pipeline.segment.geometric import GeometricSegmenter
    from pipeline.synthetic import synthetic_scene

    if args.objects < 1 or args.repeat < 1 or args.reference_repeat < 1:
        raise UserError("--objects, --repeat and --reference-repeat must be at least 1")
    cfg = load_config(args.config)
    if args.segmenter:
        cfg.segmentation.backend = args.segmenter
    if args.data is not None and args.quality is None:
        raise UserError("--data goes with --quality")
    if args.quality is not None:
        return _quality(cfg, args.quality, args.seed, args.json, args.data)
    frame = synthetic_scene(args.objects, args.seed)
    assert frame.gt_masks is not None and frame.T_world_camera is not None
    gt = frame.gt_masks
    k = frame.intrinsics
    figures: dict[str, float] = {}

    figures["preparation"], prep = _median_ms(
        lambda: prepare(frame, cfg.workspace), args.repeat, "preparation"
    )
    segmenter = GeometricSegmenter(cfg.segmentation, cfg.workspace)
    figures["segmentation_geometric"], labels = _median_ms(
        lambda: segmenter.segment(frame, prep.fused, prep.valid, prep.workspace),
        args.repeat,
        "segmentation_geometric",
    )
    backend = cfg.segmentation.backend
    if backend != "geometric":
        from pipeline.segment import make_segmenter

        chosen = make_segmenter(cfg)
        figures[f"segmentation_{backend}"], labels = _median_ms(
            lambda: chosen.segment(frame, prep.fused, prep.valid, prep.workspace),
            args.repeat,
            f"segmentation_{backend}",
        )
    figures["normals"], (normals_cam, ok) = _median_ms(
        lambda: estimate_normals(prep.depth, prep.valid, k), args.repeat, "normals"
    )
    figures["filtering"], planes = _median_ms(
        lambda: filter_masks(prep.points_camera, prep.valid, gt, k, cfg.filtering), args.repeat, "filtering"
    )
    rot = frame.T_world_camera[:3, :3]
    trans = frame.T_world_camera[:3, 3]
    centroids = {i: rot @ p.centroid + trans for i, p in planes.items() if p is not None}
    normals = rotate_normals(normals_cam, rot)
    t_cr = np.linalg.inv(frame.T_world_camera)
    up = np.array([0.0, 0.0, 1.0])

    def alg2() -> dict[int, Any]:
        cloud = smoothed_cloud(prep.depth, prep.valid, k)
        scene = GraspScene(prep.points, cloud, normals_cam, ok, gt, k, t_cr, up, True)
        return grasp_objects(scene, centroids, cfg.grasp, cfg.workspace)

    figures["grasping_alg2"], candidates = _median_ms(alg2, args.repeat, "grasping_alg2")

    def core() -> None:
        n_c, ok_c = estimate_normals(prep.depth, prep.valid, k)
        pl = filter_masks(prep.points_camera, prep.valid, gt, k, cfg.filtering)
        cents = {i: rot @ p.centroid + trans for i, p in pl.items() if p is not None}
        cloud = smoothed_cloud(prep.depth, prep.valid, k)
        scene = GraspScene(prep.points, cloud, n_c, ok_c, gt, k, t_cr, up, True)
        grasp_objects(scene, cents, cfg.grasp, cfg.workspace)

    figures["normals_filtering_grasping"], _ = _median_ms(core, args.repeat, "normals_filtering_grasping")

    with Pipeline(cfg) as pipeline:
        runs = [pipeline.run(frame) for _ in range(args.repeat + 1)][1:]
    for stage in ("segmentation", "filtering", "grasping", "classification", "total"):
        figures[f"pipeline_{stage}"] = statistics.median(r.timings_ms[stage] for r in runs)

    from pipeline import grasping_reference as reference

    camera_position = trans

    def reference_all() -> dict[int, Any]:
        return {
            i: reference.reference_grasp(
                prep.points, normals, ok, gt, i, c, camera_position, k.fx, up, cfg.grasp, cfg.workspace
            )
            for i, c in centroids.items()
        }

    figures["reference_alg2"], ref = _median_ms(reference_all, args.reference_repeat, "reference_alg2")
    figures["speedup"] = figures["reference_alg2"] / max(figures["grasping_alg2"], 1e-9)
    cpu_speedup = _CPU["reference_alg2"] / max(_CPU["grasping_alg2"], 1e-9)

    weights = Weights.from_config(cfg.grasp)
    gaps = []
    agree = 0
    for i, cand in candidates.items():
        best = cand.best(weights)
        r = ref[i]
        agree += (best is None) == (r.best_point is None)
        if best is not None and r.best_point is not None:
            gaps.append(float(np.linalg.norm(cand.points[best] - r.best_point)))
    good, total = segmentation_counts(gt, labels, cfg.segmentation.min_area_px)
    n_candidates = sum(len(c) for c in candidates.values())
    doc = {
        "frame": {"width": k.width, "height": k.height, "objects": args.objects, "seed": args.seed},
        "candidates": n_candidates,
        "median_ms": {key: round(v, 2) for key, v in figures.items() if key != "speedup"},
        "median_cpu_ms": {key: round(v, 2) for key, v in _CPU.items()},
        "speedup_vs_reference": round(figures["speedup"], 1),
        "speedup_vs_reference_cpu": round(cpu_speedup, 1),
        "reference_agreement": {
            "same_pickability": f"{agree}/{len(candidates)}",
            "median_best_point_gap_m": round(statistics.median(gaps), 4) if gaps else None,
        },
        "segmentation_within_20pct": f"{good}/{total}",
        "targets": {
            "normals_filtering_grasping_ms": 40,
            "segmentation_ms": 150 if backend == "geometric" else 250,
            "pipeline_total_ms": 400,
            "speedup": 20,
        },
    }
    if args.json:
        print(json.dumps(doc, indent=1))
        return 0
    print(
        f"bench-perception: {k.width}x{k.height}, {args.objects} objects (seed {args.seed}), "
        f"{n_candidates} suction candidates, median of {args.repeat} runs (ms: wall, process CPU)"
    )
    rows = [
        ("input preparation (Eq. 1, cloud, workspace)", "preparation"),
        ("geometric segmentation", "segmentation_geometric"),
        *(
            [(f"{backend} segmentation (incl. its normals)", f"segmentation_{backend}")]
            if backend != "geometric"
            else []
        ),
        ("image-space normals", "normals"),
        ("mask filtering (Alg. 1, RANSAC)", "filtering"),
        ("suction grasping (Alg. 2 + Eq. 2)", "grasping_alg2"),
        ("normals + filtering + grasping  [target < 40]", "normals_filtering_grasping"),
        ("Pipeline.run: segmentation (incl. preparation, normals)", "pipeline_segmentation"),
        ("Pipeline.run: filtering", "pipeline_filtering"),
        ("Pipeline.run: grasping (Alg. 2)", "pipeline_grasping"),
        ("Pipeline.run: classification (parallel)", "pipeline_classification"),
        ("Pipeline.run: total", "pipeline_total"),
        (f"reference Alg. 2 (k-d tree loop, {args.reference_repeat} runs)", "reference_alg2"),
    ]
    for name, key in rows:
        cpu = f"{_CPU[key]:>9.1f}" if key in _CPU else f"{'':>9}"
        print(f"  {name:<56} {figures[key]:>9.1f} {cpu}")
    print(
        f"  speed-up of Alg. 2 over the reference: {figures['speedup']:.0f}x wall, {cpu_speedup:.0f}x CPU"
        "  [target >= 20x]"
    )
    if os.getloadavg()[0] > (os.cpu_count() or 1):
        print(
            f"  note: load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: "
            "the wall times include waiting for a core"
        )
    print(
        f"  reference agreement: same pickability {agree}/{len(candidates)}, median best-point gap "
        f"{doc['reference_agreement']['median_best_point_gap_m']} m"
    )
    print(f"  {backend} segmentation: {good}/{total} objects within +-20 % of their true area")
    return 0
