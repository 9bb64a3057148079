"""`seg2grasp bench`: picking episodes in the simulated cell, with the paper's metrics (Table I).

Examples:
    seg2grasp bench --level easy --sets 1 --seed 0 --json
    seg2grasp bench --level hard --sets 3 --seed 10 --planner highest-point
    seg2grasp bench --level medium --sets 2 --seed 0 --camera-height 1.0 --bin basket --json
    seg2grasp bench --paper --sets 2 --seed 0 --out bench/paper.md   # all levels, heights, bins, planners
    seg2grasp bench --level hard --sets 3 --seed 0 --segmenter learned   # the learned segmenter

Sets use seeds S, S+1, ..., S+N-1; every planner runs on the same heaps. The classifier (the default
exemplar one) is taught first from separate teaching heaps (one per level, seed 900000).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from core.errors import UserError
from sim.commands.common import add_cell_arguments, cell_config

STUDY_OBJECTS = 25
"""The paper's robustness studies: 25 objects per set (HARD composition), at most 75 attempts."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_cell_arguments(parser)
    parser.add_argument("--sets", type=int, default=1, help="number of episodes (seeds S..S+N-1)")
    parser.add_argument(
        "--planner", choices=("seg2grasp", "highest-point", "mask-centroid"), default="seg2grasp"
    )
    parser.add_argument("--max-attempts", type=int, default=None, help="cap attempts per set (default 3 x N)")
    parser.add_argument(
        "--oracle-masks", action="store_true", help="give the pipeline the true masks (isolates grasping)"
    )
    parser.add_argument(
        "--no-failure-memory",
        action="store_true",
        help="retry without steering away from failed points (the plain loop; default: pipeline.memory)",
    )
    parser.add_argument(
        "--drop-jitter-m",
        type=float,
        default=0.0,
        help="move every drop position of the heap build by a seeded offset of up to this, m (1e-9: another "
        "CPU's floating-point order; the reproducibility check in docs/sim.md)",
    )
    parser.add_argument(
        "--segmenter",
        choices=("geometric", "learned", "mask2former"),
        default=None,
        help="segmentation backend (default: the configuration's)",
    )
    parser.add_argument("--json", action="store_true", help="print the JSON document")
    parser.add_argument("--paper", action="store_true", help="Table I and both studies, one Markdown report")
    parser.add_argument("--out", default="bench/paper.md", help="--paper: where the report goes")


def run(args: argparse.Namespace) -> int:
    from sim.bench import Bench, summarise

    if args.sets < 1:
        raise UserError("--sets must be at least 1")
    if not 0.0 <= args.drop_jitter_m <= 0.01:
        raise UserError(f"--drop-jitter-m {args.drop_jitter_m}: must lie between 0 and 0.01 m")
    cfg = cell_config(args)
    if args.segmenter:
        cfg.segmentation.backend = args.segmenter
    bench = Bench(cfg)
    try:
        if args.paper:
            return _paper(bench, args)
        t0 = time.perf_counter()
        sets = [
            bench.run_set(
                args.level,
                args.seed + k,
                args.planner,
                args.bin,
                args.camera_height,
                max_attempts=args.max_attempts,
                oracle_masks=args.oracle_masks,
                failure_memory=not args.no_failure_memory,
                drop_jitter_m=args.drop_jitter_m,
            )
            for k in range(args.sets)
        ]
        doc = summarise(args.level, sets)
        doc["planner"] = args.planner
        doc["segmenter"] = cfg.segmentation.backend
        doc["drop_jitter_m"] = args.drop_jitter_m
        doc["wall_s"] = round(time.perf_counter() - t0, 1)
    finally:
        bench.close()
    if args.json:
        print(json.dumps(doc, indent=1))
    else:
        print(
            f"{args.level} / {args.planner}: pr {doc['pr']:.2f}  or {doc['or']:.2f}  sr {doc['sr']:.2f}  "
            f"labels {doc['label_accuracy']:.2f}  {doc['picks_per_hour']:.0f} picks/h  "
            f"perception {doc['perception_ms_median']:.0f} ms  ({doc['attempts']} attempts, "
            f"{doc['removed']}/{doc['objects']} removed; failures {doc['failures']}; {doc['wall_s']} s)"
        )
    return 0


def _paper(bench: Any, args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sim.bench import PLANNERS, summarise

    seeds = [args.seed + k for k in range(args.sets)]
    jobs: list[tuple[str, str, float | None, str, int | None]] = []
    for level in ("easy", "medium", "hard"):
        jobs.append(("table", level, None, "yellow", None))
    for h in (0.5, 1.0, 1.5):
        jobs.append(("camera", "hard", h, "yellow", STUDY_OBJECTS))
    for b in ("yellow", "basket", "white"):
        jobs.append(("bin", "hard", 0.5, b, STUDY_OBJECTS))
    results: dict[tuple[str, str, float | None, str, str], dict[str, Any]] = {}
    bar = tqdm(
        total=len(jobs) * len(PLANNERS) * len(seeds), desc="bench --paper", unit="set", file=sys.stderr
    )
    for study, level, h, b, n in jobs:
        for planner in PLANNERS:
            sets = []
            for s in seeds:
                sets.append(
                    bench.run_set(
                        level,
                        s,
                        planner,
                        b,
                        h,
                        n_objects=n,
                        max_attempts=args.max_attempts,
                        oracle_masks=args.oracle_masks,
                        failure_memory=not args.no_failure_memory,
                        drop_jitter_m=args.drop_jitter_m,
                    )
                )
                bar.update(1)
            results[(study, level, h, b, planner)] = summarise(level, sets)
    bar.close()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(_report(results, seeds, bench.taught))
    out.with_suffix(".json").write_text(
        json.dumps({"|".join(str(x) for x in k): v for k, v in results.items()}, indent=1)
    )
    print(f"wrote {out} and {out.with_suffix('.json')}")
    return 0


def _report(results: dict[tuple[Any, ...], dict[str, Any]], seeds: list[int], taught: int) -> str:
    from sim.bench import PLANNERS

    def row(label: str, key: tuple[Any, ...]) -> list[str]:
        lines = []
        for planner in PLANNERS:
            r = results[(*key, planner)]
            fails = ", ".join(f"{k} {v}" for k, v in sorted(r["failures"].items(), key=lambda kv: -kv[1]))
            lines.append(
                f"| {label} | {planner} | {r['pr']:.2f} | {r['or']:.2f} | {r['sr']:.2f} | "
                f"{r['label_accuracy']:.2f} | {r['picks_per_hour']:.0f} | {r['attempts']} | {fails or '-'} |"
            )
        return lines

    head = "| {} | method | pr | or | sr | labels | picks/h | attempts | failures (reason: count) |"
    sep = "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    out = [
        "# Seg2Grasp in the simulated cell: the paper's experiments",
        "",
        f"Seeds of every set: {', '.join(map(str, seeds))} (each method on the same heaps). "
        f"Classifier taught with {taught} examples from teaching heaps (one per level, seed 900000). "
        "sr is per frame (pooled over every frame captured); see docs/sim.md for the definitions.",
        "",
        "## Table I: optimal conditions (yellow bin, camera 0.5 m)",
        "",
        head.format("level"),
        sep,
    ]
    for level, paper in (
        ("easy", "0.89 / 0.96 / 0.91"),
        ("medium", "0.87 / 0.91 / 0.89"),
        ("hard", "0.79 / 0.86 / 0.83"),
    ):
        out += row(f"{level.upper()} (paper {paper})", ("table", level, None, "yellow"))
    out += ["", f"## Camera height study (HARD composition, {STUDY_OBJECTS} objects, yellow bin)", ""]
    out += [head.format("camera"), sep]
    for h in (0.5, 1.0, 1.5):
        out += row(f"{h * 100:.0f} cm", ("camera", "hard", h, "yellow"))
    out += ["", f"## Bin study (HARD composition, {STUDY_OBJECTS} objects, camera 0.5 m)", ""]
    out += [head.format("bin"), sep]
    for b in ("yellow", "basket", "white"):
        out += row(b, ("bin", "hard", 0.5, b))
    return "\n".join(out) + "\n"
