"""`seg2grasp rerun DIR`: run the current pipeline over a recording offline and report every frame whose
chosen target or suction point differs from the recorded one.

    seg2grasp rerun recordings/20261214-101500
    seg2grasp rerun recordings/20261214-101500 --weights 0.3,0.3,0.4 --tolerance-mm 3 --json

The recorded choice is Alg. 1's target of the recorded detections (an operator's override is shown
beside it). Each frame is ranked again with the failure memory the cell had on it (the recording's
`memory` lines), so a point that had failed before is not reported as a difference. Exit status 0 when
nothing differs, 1 when something does, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from app.recording import frame_dirs, read_log
from core.config import load_config
from core.errors import UserError
from core.frame import load_frame
from pipeline.commands.detect import parse_weights
from pipeline.memory import FailureMemory
from pipeline.ranking import rank
from pipeline.result import Weights


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="recording directory")
    parser.add_argument("--config", help="cell file (default: built-in defaults)")
    parser.add_argument("--weights", help="w_theta,w_d,w_g (normalised), e.g. 0.5,0.2,0.3")
    parser.add_argument(
        "--tolerance-mm",
        type=float,
        default=5.0,
        help="suction points closer than this agree (recorded depth is quantised to millimetres)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON document")


def _point(doc: dict[str, Any], object_id: int | None) -> np.ndarray | None:
    for o in doc.get("objects", []):
        if o.get("id") == object_id and o.get("suction"):
            return np.asarray(o["suction"]["point"], float)
    return None


def compare(recording: str | Path, cfg: Any, weights: Weights | None, tol_mm: float) -> list[dict[str, Any]]:
    """One row per recorded frame: recorded and new target, suction-point distance, whether they differ."""
    from pipeline.run import Pipeline

    d = Path(recording)
    frames = frame_dirs(d)
    if not frames:
        raise UserError(f"{d}: the recording holds no frames")
    recorded: dict[int, dict[str, Any]] = {}
    memories: dict[int, FailureMemory] = {}
    for line in read_log(d):
        if not isinstance(line.get("frame_id"), int):
            continue
        if line.get("kind") == "detections":
            recorded[line["frame_id"]] = line
        elif line.get("kind") == "memory":
            memories[line["frame_id"]] = FailureMemory.from_json(line)
    w = weights if weights is not None else Weights.from_config(cfg.grasp)
    rows = []
    with Pipeline(cfg) as pipeline:
        for fd in frames:
            frame_id = int(fd.name)
            # The failure memory the cell had when it ranked this frame (recorded beside its detections).
            new = rank(pipeline.run(load_frame(fd)), w, memories.get(frame_id)).to_json()
            rec = recorded.get(frame_id)
            row: dict[str, Any] = {"frame_id": frame_id, "new_target": new["target"]}
            if rec is None:
                row.update(
                    recorded_target=None, distance_mm=None, differs=True, note="no recorded detections"
                )
                rows.append(row)
                continue
            rec_target = rec.get("alg1_target", rec.get("target"))
            row["recorded_target"] = rec_target
            row["override"] = rec.get("override")
            a, b = _point(rec, rec_target), _point(new, new["target"])
            dist = None if a is None or b is None else float(np.linalg.norm(a - b) * 1000.0)
            row["distance_mm"] = None if dist is None else round(dist, 2)
            same_target = rec_target == new["target"]
            row["differs"] = (
                not same_target or (dist is not None and dist > tol_mm) or ((a is None) != (b is None))
            )
            row["note"] = (
                ""
                if not row["differs"]
                else ("target differs" if not same_target else "suction point differs")
            )
            rows.append(row)
    return rows


MAX_TOLERANCE_MM = 1000.0


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    weights = parse_weights(args.weights) if args.weights else None
    if not 0.0 <= args.tolerance_mm <= MAX_TOLERANCE_MM:  # also refuses nan
        raise UserError(
            f"--tolerance-mm must lie in [0, {MAX_TOLERANCE_MM:g}] millimetres, got {args.tolerance_mm}"
        )
    if not Path(args.dir).is_dir():
        raise UserError(f"recording not found: {args.dir}")
    rows = compare(args.dir, cfg, weights, args.tolerance_mm)
    differs = [r for r in rows if r["differs"]]
    if args.json:
        print(json.dumps({"frames": len(rows), "differ": len(differs), "rows": rows}, indent=1))
    else:
        print(f"{'frame':>6} {'recorded':>8} {'new':>6} {'dist mm':>8}  note")
        for r in rows:
            dist = "-" if r.get("distance_mm") is None else f"{r['distance_mm']:.1f}"
            rec, new = str(r.get("recorded_target")), str(r["new_target"])
            print(f"{r['frame_id']:>6} {rec:>8} {new:>6} {dist:>8}  {r['note']}")
        print(f"{len(differs)} of {len(rows)} frames differ (tolerance {args.tolerance_mm} mm)")
    return 1 if differs else 0
