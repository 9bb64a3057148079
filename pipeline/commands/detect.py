"""`seg2grasp detect`: run the perception pipeline on one frame directory.

Examples:
    seg2grasp detect recordings/frame_0001 --json
    seg2grasp detect FRAME --masks FRAME/masks.png --json          # grasping on given masks (ids kept)
    seg2grasp detect FRAME --save-masks /tmp/masks.png --weights 1,0,0 --target-rule nearest
    seg2grasp detect FRAME --segmenter mask2former --config cell.toml

Without --json a readable table is printed. Bad input (a missing file, mismatched masks, bad weights, a bad
configuration, a frame larger than the largest accepted, 4096 x 3072 pixels, refused from the PNG headers
before decoding) prints one `error:` line and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import math

from core.config import load_config
from core.errors import UserError
from core.frame import (
    MAX_FRAME_HEIGHT,
    MAX_FRAME_WIDTH,
    check_png_destination,
    load_frame,
    load_masks,
    save_masks,
)
from pipeline.ranking import Ranking, rank
from pipeline.result import Weights


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "frame",
        metavar="FRAME_DIR",
        help="frame directory (color.png, depth.png, camera.json), "
        f"at most {MAX_FRAME_WIDTH}x{MAX_FRAME_HEIGHT} pixels",
    )
    parser.add_argument(
        "--masks", metavar="MASKS_PNG", help="16-bit instance ids to use instead of segmenting"
    )
    parser.add_argument("--save-masks", metavar="OUT_PNG", help="write the instance masks used (16-bit)")
    parser.add_argument(
        "--weights", metavar="W_THETA,W_D,W_G", help="score weights (non-negative; normalised to sum to 1)"
    )
    parser.add_argument(
        "--segmenter", choices=("geometric", "learned", "mask2former"), help="segmentation backend"
    )
    parser.add_argument(
        "--target-rule", choices=("highest", "nearest", "highest-free"), help="Alg. 1's target rule"
    )
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("--config", metavar="CELL_TOML", help="cell configuration file (default: built-in)")


def parse_weights(text: str) -> Weights:
    """ "0.5,0.2,0.3" -> normalised Weights. Raises UserError naming the problem."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise UserError(f"--weights: expected three comma-separated numbers, got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UserError(f"--weights: expected three comma-separated numbers, got {text!r}") from None
    try:
        return Weights.normalised(*values)
    except ValueError as e:
        raise UserError(f"--weights: {e}") from None


def run(args: argparse.Namespace) -> int:
    from pipeline.run import Pipeline

    cfg = load_config(args.config)
    weights = parse_weights(args.weights) if args.weights is not None else Weights.from_config(cfg.grasp)
    if args.segmenter:
        cfg.segmentation.backend = args.segmenter
    if args.target_rule:
        cfg.filtering.target_rule = args.target_rule
    if args.save_masks:
        check_png_destination(args.save_masks)  # before the work whose result it would hold
    frame = load_frame(args.frame)
    masks = load_masks(args.masks, frame.shape) if args.masks else None
    with Pipeline(cfg) as pipeline:
        result = pipeline.run(frame, masks)
    ranking = rank(result, weights)
    if args.save_masks:
        save_masks(result.masks, args.save_masks)
    if args.json:
        print(json.dumps(ranking.to_json()))
    else:
        print(format_table(ranking, args.frame))
    return 0


def format_table(ranking: Ranking, source: str) -> str:
    """The readable form of a ranked result: one line per object, the target marked with '*'."""

    def vec(v: list[float] | None) -> str:
        return "-" if v is None else "(" + ", ".join(f"{x:+.3f}" for x in v) + ")"

    doc = ranking.to_json()
    lines = [
        f"{source}: {len(doc['objects'])} objects, {doc['coordinates']} coordinates, target "
        f"{doc['target'] if doc['target'] is not None else 'none'}",
        f"{'':1}{'id':>4} {'area_px':>8} {'label':>14} {'conf':>5} {'centroid (m)':>24} {'A (cm2)':>8} "
        f"{'suction point (m)':>24} {'normal':>24} {'score':>6} {'S_th':>5} {'S_d':>5} {'S_g':>5}  rejected",
    ]
    for o in doc["objects"]:
        s = o["suction"]
        mark = "*" if o["id"] == doc["target"] else " "
        terms = s["terms"] if s else None
        lines.append(
            f"{mark}{o['id']:>4} {o['area_px']:>8} {o['label'][:14]:>14} {o['label_confidence']:>5.2f} "
            f"{vec(o['centroid']):>24} {o['plane_area_m2'] * 1e4:>8.1f} {vec(s and s['point']):>24} "
            f"{vec(s and s['normal']):>24} {s['score'] if s else math.nan:>6.3f} "
            f"{terms['S_theta'] if terms else math.nan:>5.2f} {terms['S_d'] if terms else math.nan:>5.2f} "
            f"{terms['S_g'] if terms else math.nan:>5.2f}  {o['rejected'] or ''}"
        )
    t = doc["timings_ms"]
    lines.append("timings (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in t.items()))
    return "\n".join(lines)
