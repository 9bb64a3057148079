"""`seg2grasp calibrate world`: teach the world frame (`robot.base_in_world`) from three floor corners
touched with the TCP.

Examples:

    seg2grasp calibrate world --touch -0.29 0.31 0.0  0.29 0.31 0.0  0.29 0.69 0.0
    seg2grasp calibrate world --config cell.toml --touch X1 Y1 Z1 X2 Y2 Z2 X3 Y3 Z3 --write
    seg2grasp calibrate world --config cell.toml --touch X1 Y1 Z1 X2 Y2 Z2 X3 Y3 Z3 --json

The nine numbers are the TCP positions (metres, the robot base frame: the pendant's Base feature, the frame
of ur_rtde's TCP pose) at three corners of the bin floor: p1 a corner, p2 the next corner along the bin's
length, p3 the corner diagonally opposite p1 (seen from above p1 -> p2 -> p3 turn counter-clockwise). The
world's origin is the floor's centre (the midpoint of p1 and p3), x runs p1 -> p2, z is the floor's normal
(up). It prints the new `base_in_world` (TOML to paste) with the fit's report and the change from the cell
file's current value (the defaults without --config); `--write` stores it in --config's file, keeping its
other lines; `--json` prints one object: `T_world_base`, the report's fields, `change_mm`, `change_deg`
and `written`. A ceiling-mounted arm gives `--up 0 0 -1` (the base's direction that points up).
See `robot.world_frame` for the second procedure (the floor plane and two clicked corners).
"""

from __future__ import annotations

import argparse
import json
import math

from core.errors import UserError


def run(args: argparse.Namespace) -> int:
    """`calibrate world` with the options of `sim.commands.calibrate`: --touch, --up, --config, --write,
    --json."""
    from core.config import load_config, toml_matrix, write_matrix
    from robot.calibration import pose_error
    from robot.world_frame import from_touched_points

    if not args.touch:
        raise UserError("--touch X1 Y1 Z1 X2 Y2 Z2 X3 Y3 Z3 is required (metres, the base frame)")
    if args.write and not args.config:
        raise UserError("--write needs --config FILE (the cell file to update)")
    touch = _numbers("--touch", args.touch, 9)
    up = _numbers("--up", args.up, 3)
    cfg = load_config(args.config)
    world = from_touched_points(touch[0:3], touch[3:6], touch[6:9], up=up)
    change_mm, change_deg = pose_error(world.T_world_base, cfg.robot.T_world_base())
    rows = (
        write_matrix(args.config, "robot", "base_in_world", world.T_world_base)
        if args.write
        else [[round(float(v), 6) + 0.0 for v in row] for row in world.T_world_base]
    )
    if args.json:
        result = {
            "T_world_base": rows,
            **world.report,
            "change_mm": round(change_mm, 2),
            "change_deg": round(change_deg, 3),
            "written": bool(args.write),
        }
        print(json.dumps(result))
        return 0
    r = world.report
    print(
        f"the world from 3 touched corners: floor {r['floor_length_mm']:.1f} x {r['floor_width_mm']:.1f} mm, "
        f"corner at p2 off a right angle by {r['corner_error_deg']:+.2f} deg, floor tilted "
        f"{r['tilt_deg']:.2f} deg from the base's up"
    )
    print(toml_matrix("base_in_world", rows))
    was = args.config or "the defaults"
    print(
        f"change from the base_in_world of {was}: {change_mm:.1f} mm / {change_deg:.3f} deg"
        + (f"; written to [robot] of {args.config}" if args.write else "; not written (--write stores it)")
    )
    return 0


def _numbers(option: str, texts: list[str], count: int) -> list[float]:
    """`count` finite numbers from an option's words, else one UserError line."""
    values = []
    for text in texts:
        try:
            value = float(text)
        except ValueError:
            raise UserError(f"{option}: {text!r} is not a number") from None
        if not math.isfinite(value):
            raise UserError(f"{option}: {text!r} is not a finite number")
        values.append(value)
    if len(values) != count:
        raise UserError(f"{option}: expected {count} numbers (x y z of each point), got {len(values)}")
    return values
