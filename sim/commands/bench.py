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
STUDY_HEIGHTS = (0.5, 1.0, 1.5)
"""The camera study's heights, metres (yellow bin)."""
STUDY_BINS = ("basket", "white")
"""The bin study's other bins at 0.5 m; its yellow row is the camera study's first (run once)."""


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
    parser.add_argument(
        "--log", default="", help="write one JSON line per attempt (object, reason, tilt, point, seal) here"
    )
    parser.add_argument(
        "--jobs", type=int, default=1, help="--paper: sets run in this many processes at once (default 1)"
    )
    parser.add_argument("--paper", action="store_true", help="Table I and both studies, one Markdown report")
    parser.add_argument("--out", default="bench/paper.md", help="--paper: where the report goes")


def run(args: argparse.Namespace) -> int:
    from sim.bench import Bench, summarise

    if args.sets < 1:
        raise UserError("--sets must be at least 1")
    if not 0.0 <= args.drop_jitter_m <= 0.01:
        raise UserError(f"--drop-jitter-m {args.drop_jitter_m}: must lie between 0 and 0.01 m")
    if args.jobs < 1:
        raise UserError("--jobs must be at least 1")
    cfg = cell_config(args)
    if args.segmenter:
        cfg.segmentation.backend = args.segmenter
    if args.paper:
        return _paper(cfg, args)
    bench = Bench(cfg)
    log: list[dict[str, Any]] = []
    try:
        t0 = time.perf_counter()
        sets = []
        for k in range(args.sets):
            start = len(log)
            sets.append(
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
                    log=log,
                )
            )
            for rec in log[start:]:
                rec["seed"] = args.seed + k
        doc = summarise(args.level, sets)
        doc["planner"] = args.planner
        doc["segmenter"] = cfg.segmentation.backend
        doc["drop_jitter_m"] = args.drop_jitter_m
        doc["wall_s"] = round(time.perf_counter() - t0, 1)
    finally:
        bench.close()
    if args.log:
        Path(args.log).write_text("".join(json.dumps(rec) + "\n" for rec in log))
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


_WORKER: dict[str, Any] = {}


def _worker_set(cfg: Any, job: tuple[Any, ...]) -> tuple[dict[str, Any], int]:
    """One set of `--paper` (in a worker process: its own Bench, taught once per process); with the number
    of teaching examples."""
    from sim.bench import Bench

    if "bench" not in _WORKER:
        _WORKER["bench"] = Bench(cfg)
    bench = _WORKER["bench"]
    level, seed, planner, b, h, n, max_attempts, oracle, memory, jitter = job
    return bench.run_set(
        level,
        seed,
        planner,
        b,
        h,
        n_objects=n,
        max_attempts=max_attempts,
        oracle_masks=oracle,
        failure_memory=memory,
        drop_jitter_m=jitter,
    ), bench.taught


def _paper(cfg: Any, args: argparse.Namespace) -> int:
    """Table I and both studies: every (study, planner) row over the seeds, sets in `--jobs` processes."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    from sim.bench import PLANNERS, Bench

    seeds = [args.seed + k for k in range(args.sets)]
    rows: list[tuple[str, str, float | None, str, int | None]] = []
    for level in ("easy", "medium", "hard"):
        rows.append(("table", level, None, "yellow", None))
    for h in STUDY_HEIGHTS:
        rows.append(("camera", "hard", h, "yellow", STUDY_OBJECTS))
    for b in STUDY_BINS:
        rows.append(("bin", "hard", 0.5, b, STUDY_OBJECTS))
    keys = [(row, planner, s) for row in rows for planner in PLANNERS for s in seeds]
    jobs = [
        (row[1], s, planner, row[3], row[2], row[4], args.max_attempts, args.oracle_masks,
         not args.no_failure_memory, args.drop_jitter_m)
        for row, planner, s in keys
    ]  # fmt: skip
    bar = tqdm(total=len(jobs), desc="bench --paper", unit="set", file=sys.stderr)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done: dict[int, tuple[dict[str, Any], int]] = {}

    def finished(k: int, rec: tuple[dict[str, Any], int]) -> None:
        """Keep a finished set; rewrite the report when it completes a row (a cut-off run keeps those)."""
        done[k] = rec
        bar.update(1)
        row, planner, _ = keys[k]
        if all(j in done for j, key in enumerate(keys) if key[:2] == (row, planner)):
            _write_paper(out, rows, keys, done, seeds, cfg)

    if args.jobs == 1:
        _WORKER["bench"] = Bench(cfg)
        try:
            for k, job in enumerate(jobs):
                finished(k, _worker_set(cfg, job))
        finally:
            _WORKER.pop("bench").close()
    else:
        with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(_worker_set, cfg, job) for job in jobs]
            for k, f in enumerate(futures):
                finished(k, f.result())  # in submission order: Table I first
    bar.close()
    print(f"wrote {out} and {out.with_suffix('.json')}")
    return 0


def _write_paper(
    out: Path,
    rows: list[tuple[str, str, float | None, str, int | None]],
    keys: list[tuple[Any, ...]],
    done: dict[int, tuple[dict[str, Any], int]],
    seeds: list[int],
    cfg: Any,
) -> None:
    """bench/paper.md and paper.json from the rows whose sets have all finished."""
    from sim.bench import PLANNERS, summarise

    results: dict[tuple[Any, ...], dict[str, Any]] = {}
    for row in rows:
        for planner in PLANNERS:
            idx = [k for k, key in enumerate(keys) if key[:2] == (row, planner)]
            if all(k in done for k in idx):
                results[(row[0], row[1], row[2], row[3], planner)] = summarise(
                    row[1], [done[k][0] for k in idx]
                )
    taught = next(iter(done.values()))[1]
    out.write_text(_report(results, seeds, taught, cfg))
    out.with_suffix(".json").write_text(
        json.dumps({"|".join(str(x) for x in k): v for k, v in results.items()}, indent=1)
    )


def _report(results: dict[tuple[Any, ...], dict[str, Any]], seeds: list[int], taught: int, cfg: Any) -> str:
    from sim.bench import PLANNERS

    def row(label: str, key: tuple[Any, ...]) -> list[str]:
        lines = []
        for planner in PLANNERS:
            r = results.get((*key, planner))
            if r is None:
                lines.append(f"| {label} | {planner} | not run yet | | | | | | | |")
                continue
            fails = ", ".join(f"{k} {v}" for k, v in sorted(r["failures"].items(), key=lambda kv: -kv[1]))
            lines.append(
                f"| {label} | {planner} | {r['pr']:.2f} | {r['or']:.2f} | {r['sr']:.2f} | "
                f"{r['label_accuracy']:.2f} | {r['picks_per_hour']:.0f} | {r['attempts']} | "
                f"{r['removed']} / {r['objects']} | {fails or '-'} |"
            )
        return lines

    head = (
        "| {} | method | pr | or | sr | labels | picks/h | attempts | removed / objects | "
        "failures (reason: count) |"
    )
    sep = "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    out = [
        "# Seg2Grasp in the simulated cell: the paper's experiments",
        "",
        f"Seeds of every set: {', '.join(map(str, seeds))} (each method on the same heaps). "
        f"Classifier ({cfg.classification.backend}) taught with {taught} examples from teaching heaps "
        f"({cfg.classification.sim_teach_heaps} per level from seed 900000, "
        f"{cfg.classification.sim_teach_masks} masks). "
        "sr is per frame (pooled over every frame captured); see docs/sim.md for the definitions. "
        "Every pick runs on the dashboard's path (plan_pick, both checks, the Executor on the simulated "
        f"UR5e twin) with the {cfg.gripper.cup} cup at {cfg.gripper.vacuum_kpa:g} kPa; options: "
        f"segmentation {cfg.segmentation.backend}, target_rule {cfg.filtering.target_rule}, "
        f"hold_tilt_deg {cfg.filtering.hold_tilt_deg:g}, "
        f"wall_clearance_m {cfg.filtering.wall_clearance_m:g}, max_overhang {cfg.filtering.max_overhang:g}, "
        f"curved_support {cfg.grasp.curved_support}, max_com_offset_m {cfg.grasp.max_com_offset_m:g}, "
        f"contact_press_m {cfg.robot.contact_press_m:g}, withdraw_m {cfg.robot.withdraw_m:g} "
        f"({cfg.robot.withdraw_direction}); failure memory forgets {cfg.executor.forget_failures}.",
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
    for h in STUDY_HEIGHTS:
        out += row(f"{h * 100:.0f} cm", ("camera", "hard", h, "yellow"))
    out += ["", f"## Bin study (HARD composition, {STUDY_OBJECTS} objects, camera 0.5 m)", ""]
    out += [head.format("bin"), sep]
    out += row("yellow (the 50 cm row above)", ("camera", "hard", 0.5, "yellow"))
    for b in STUDY_BINS:
        out += row(b, ("bin", "hard", 0.5, b))
    return "\n".join(out) + "\n"
