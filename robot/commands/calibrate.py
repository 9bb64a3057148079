"""`seg2grasp calibrate`: hand-eye calibration with a ChArUco board; `seg2grasp calibrate board`: the board.

Examples:

    seg2grasp calibrate board --out board.pdf            # print at 100 %, measure a square
    seg2grasp calibrate board --out board.png --dpi 300
    seg2grasp calibrate --config cell.toml --json        # unattended, in the simulated cell
    seg2grasp calibrate --config cell.toml --write       # and store camera.T_base_camera in the cell file

The procedure (eye-to-hand): the simulated cell's tool holds the board (`calibration.board_in_tool`), the
arm visits `calibration.poses` poses in a cone in front of the camera, each frame's board pose is found,
and the hand-eye solvers are compared (docs/cameras.md). It prints the camera pose in the robot base frame,
the residuals and, in the simulated cell, the error against the simulator's true camera pose. The arm is
moved directly through its Arm interface (robot.calibration.move_arm_directly): this runs only in the
simulated cell until the moves go through the executor.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = "Examples:\n\n" + __doc__.split("Examples:\n\n", 1)[1] + "\nSee docs/cameras.md."
    parser.add_argument("what", nargs="?", choices=["board"], help="board: write a printable board")
    parser.add_argument("--config", default=None, help="cell configuration file (TOML)")
    parser.add_argument("--out", help="board: the file to write (.pdf or .png)")
    parser.add_argument("--dpi", type=int, default=300, help="board: print resolution (default 300)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.add_argument("--write", action="store_true", help="store camera.T_base_camera in --config's file")


def run(args: argparse.Namespace) -> int:
    from core.config import load_config
    from core.errors import UserError
    from robot.calibration import Board, write_board

    cfg = load_config(args.config)
    if args.what == "board":
        if not args.out:
            raise UserError("calibrate board: --out FILE.pdf or FILE.png is required")
        if not 72 <= args.dpi <= 1200:
            raise UserError(f"--dpi {args.dpi}: must lie between 72 and 1200")
        print(write_board(Board.from_config(cfg.calibration), args.out, args.dpi))
        return 0
    if args.write and not args.config:
        raise UserError("--write needs --config FILE (the cell file to update)")
    result = calibrate_sim(cfg)
    if args.write:
        write_camera_pose(Path(args.config), result["T_base_camera"])
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"T_base_camera from {result['poses_used']} poses ({result['solver']}): residual "
            f"{result['residual_mm']:.2f} mm / {result['residual_deg']:.3f} deg; against the simulator's "
            f"camera {result['error_vs_truth_mm']:.2f} mm / {result['error_vs_truth_deg']:.3f} deg "
            f"({result['seconds']:.0f} s)" + (f"; written to {args.config}" if args.write else "")
        )
    return 0


def calibrate_sim(cfg: object) -> dict:
    """The eye-to-hand procedure in the simulated cell; the --json object."""
    from core.config import CellConfig
    from core.errors import UserError
    from robot import calibration as cal
    from robot import kinematics
    from sim import scene
    from sim.cell import SimCell

    assert isinstance(cfg, CellConfig)
    if cfg.robot.backend != "sim" or cfg.camera.backend != "sim":
        raise UserError(
            'calibrate: runs in the simulated cell only (robot.backend and camera.backend "sim"); a real arm '
            "moves for calibration only through the executor, which this version does not do yet"
        )
    if cfg.calibration.mode != "eye-to-hand":
        raise UserError(
            "calibrate: the simulated cell's camera is fixed: calibration.mode must be eye-to-hand"
        )
    board = cal.Board.from_config(cfg.calibration)
    cell = SimCell(cfg, heap=[], time_scale=0.0)
    try:
        cell.arm.connect()
        cell.camera.connect()
        cell.mount_board("tool")
        t_bw = np.linalg.inv(cfg.robot.T_world_base())
        truth = t_bw @ cell.T_world_camera()
        believed = cfg.camera.T_base_camera
        rough = np.asarray(believed, float) if believed else truth
        wall = scene.bin_spec(cell.bin).inner[2]
        t_wb = cfg.robot.T_world_base()

        def reachable(tool: np.ndarray) -> bool:
            pose = kinematics.matrix_to_pose(tool)
            return (
                cell.arm.inverse_kinematics(pose, np.asarray(cfg.robot.home_q)) is not None
                and cell.arm.is_pose_within_safety_limits(pose)
                and float((t_wb @ tool)[2, 3]) > wall + 0.03
            )

        poses = cal.generate_poses(
            cfg.calibration, board, rough, cal.T_tool_board_nominal(cfg.calibration, board), reachable
        )
        if len(poses) < 3:
            raise UserError(f"calibrate: only {len(poses)} reachable poses in the cone; check calibration.*")
        run = cal.run_procedure(
            cell.arm, cell.camera, cfg.calibration, poses, cal.move_arm_directly, cfg.camera.max_frame_age_s
        )
        cell.arm.move_j(np.asarray(cfg.robot.home_q), 1.0, 1.0)
    finally:
        cell.close()
    best = run.calibration.best
    err_mm, err_deg = cal.pose_error(best.X, truth)
    used = run.calibration.used
    return {
        "T_base_camera": [[round(float(v), 6) for v in row] for row in best.X],
        "residual_mm": round(best.rms_mm, 3),
        "residual_deg": round(best.rms_deg, 4),
        "poses_used": len(used),
        "poses_dropped": len(run.calibration.dropped),
        "poses_without_board": len(run.skipped),
        "solver": best.solver,
        "solvers": {
            k: {"mm": round(mm, 3), "deg": round(deg, 4)} for k, (mm, deg) in run.calibration.solvers.items()
        },
        "per_pose": [
            {"mm": round(float(mm), 3), "deg": round(float(deg), 4)}
            for mm, deg in zip(best.residual_mm, best.residual_deg, strict=True)
        ],
        "median_rotation_between_poses_deg": round(cal.median_rotation_between_deg(poses), 1),
        "error_vs_truth_mm": round(err_mm, 3),
        "error_vs_truth_deg": round(err_deg, 4),
        "seconds": round(run.seconds, 1),
    }


def write_camera_pose(path: Path, matrix: list[list[float]]) -> None:
    """Set `T_base_camera` in the [camera] table of the TOML file at `path`, keeping everything else."""
    from core.config import load_config
    from core.errors import UserError

    text = path.read_text()
    value = (
        "T_base_camera = ["
        + ", ".join("[" + ", ".join(f"{v:.6f}" for v in row) + "]" for row in matrix)
        + "]"
    )
    lines = text.splitlines()
    start = next((i for i, line in enumerate(lines) if line.strip() == "[camera]"), None)
    if start is None:
        lines += ["", "[camera]", value]
    else:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")), len(lines))
        key = next((i for i in range(start + 1, end) if re.match(r"\s*T_base_camera\s*=", lines[i])), None)
        if key is None:
            lines.insert(start + 1, value)
        else:
            stop, depth = key, 0
            for stop in range(key, end):  # the old value may span lines
                depth += lines[stop].count("[") - lines[stop].count("]")
                if depth <= 0:
                    break
            lines[key : stop + 1] = [value]
    path.write_text("\n".join(lines) + "\n")
    stored = load_config(path).camera.T_base_camera
    if not np.allclose(stored, matrix, atol=1e-5) or not math.isfinite(float(np.sum(stored))):
        raise UserError(f"{path}: T_base_camera did not read back as written")
