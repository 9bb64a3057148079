"""`seg2grasp calibrate`: hand-eye calibration with a ChArUco board; `seg2grasp calibrate board`: the board;
`seg2grasp calibrate world`: the world frame from three floor corners touched with the TCP
(`robot.commands.calibrate_world`).

Examples:

    seg2grasp calibrate board --out board.pdf            # print at 100 %, measure a square
    seg2grasp calibrate board --out board.png --dpi 300
    seg2grasp calibrate --config cell.toml               # a person approves each move on this terminal
    seg2grasp calibrate --config cell.toml --json        # unattended: --json approves every move itself
    seg2grasp calibrate --config cell.toml --json --write  # and store camera.T_base_camera in the cell file
    seg2grasp calibrate --config cell.toml --json --poses taught.json  # visit the poses a person taught
    seg2grasp calibrate world --config cell.toml --touch X1 Y1 Z1 X2 Y2 Z2 X3 Y3 Z3 --write  # base_in_world

The procedure, eye-to-hand (`calibration.mode`, the default): the tool holds the board
(`calibration.board_in_tool`; the simulated cell mounts it), the arm visits `calibration.poses` poses in a
cone in front of the camera, each frame's board pose is found, and the hand-eye solvers are compared
(docs/cameras.md); the result is camera.T_base_camera. Eye-in-hand: the camera rides on the wrist (the
simulated cell mounts one at its true `sim.scene.T_tool_wrist_camera`), the board lies at the centre of the
bin floor, the poses look down at it from a cone, and the result is camera.T_tool_camera. Every move is
a plan of the executor, the only code that moves the arm: checked as a pick's is (reachable, joint limits,
the TCP above the bin's walls, the controller's safety limits and IK) when planned and again just before
motion, and executed only once approved. Without --json each move is shown and waits for `y` on the
terminal; with --json nobody is asked: running it unattended is the approval (for the simulated cell and
scripts), so watch a real arm as it moves. It prints the camera pose in the robot base frame (eye-in-hand:
in the tool frame) and the residuals; with the simulated camera also the error against the simulator's
true camera pose (mount). The arm is the cell file's: the simulated cell's, or a UR5e (or the `seg2grasp
fake-ur` emulator, through ur_rtde); with `camera.backend = "sim"` and a UR5e the simulated camera renders
the board where the arm holds it, or sees from where the arm holds it (a dry run of the procedure on the
emulator).

`--poses FILE` visits the poses of a JSON file instead of generated ones, in either mode
(`robot.calibration.load_taught_poses`: a list of [x, y, z, rx, ry, rz] TCP poses in the base frame, or
{"q": [6 joints]}; docs/cameras.md), each through the executor as above; a refused one is skipped.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = "Examples:\n\n" + __doc__.split("Examples:\n\n", 1)[1] + "\nSee docs/cameras.md."
    parser.add_argument(
        "what",
        nargs="?",
        choices=["board", "world"],
        help="board: write a printable board; world: teach robot.base_in_world from touched floor corners",
    )
    parser.add_argument("--config", default=None, help="cell configuration file (TOML)")
    parser.add_argument("--out", help="board: the file to write (.pdf or .png)")
    parser.add_argument("--dpi", type=int, default=300, help="board: print resolution (default 300)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.add_argument(
        "--write",
        action="store_true",
        help="store camera.T_base_camera (eye-in-hand: camera.T_tool_camera; world: robot.base_in_world) in "
        "--config's file",
    )
    parser.add_argument(
        "--poses",
        metavar="FILE",
        help="visit the taught TCP poses of this JSON file instead of generated ones: a list of "
        '[x, y, z, rx, ry, rz] (base frame, metres, rotation vector) or {"q": [6 joints]} (radians)',
    )
    parser.add_argument(
        "--touch",
        nargs="+",
        metavar="N",
        help="world: X1 Y1 Z1 X2 Y2 Z2 X3 Y3 Z3, the TCP at floor corners p1, p2 (along the length), p3 "
        "(diagonally opposite p1), metres in the base frame",
    )
    parser.add_argument(
        "--up",
        nargs="+",
        metavar="N",
        default=["0", "0", "1"],
        help="world: the base frame's direction that points up (default 0 0 1; a ceiling mount 0 0 -1)",
    )


def run(args: argparse.Namespace) -> int:
    from core.config import load_config, write_matrix
    from core.errors import UserError
    from robot.calibration import Board, load_taught_poses, write_board

    if args.poses and args.what:
        raise UserError(f"--poses belongs to `calibrate` itself, not `calibrate {args.what}`")
    if args.what == "world":
        from robot.commands.calibrate_world import run as run_world

        return run_world(args)
    if args.touch:
        raise UserError("--touch belongs to `calibrate world`")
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
    # Read before anything moves: a bad file is one line.
    taught = load_taught_poses(args.poses, cfg.robot.tool_offset_m) if args.poses else None
    if args.json:
        result = calibrate(cfg, approve=lambda plan: True, who="calibrate --json (unattended)", poses=taught)
    else:
        import sys

        if not sys.stdin.isatty():
            raise UserError(
                "calibrate: without --json every move waits for a person's `y` on a terminal; scripts run "
                "--json (unattended: it approves every move itself)"
            )
        result = calibrate(cfg, approve=_ask, who="calibrate (terminal)", poses=taught)
    key = "T_base_camera" if cfg.calibration.mode == "eye-to-hand" else "T_tool_camera"
    if args.write:
        write_matrix(args.config, "camera", key, result[key])
    if args.json:
        print(json.dumps(result))
    else:
        truth = (
            f"; against the simulator's camera {result['error_vs_truth_mm']:.2f} mm / "
            f"{result['error_vs_truth_deg']:.3f} deg"
            if "error_vs_truth_mm" in result
            else ""
        )
        print(
            f"{key} from {result['poses_used']} poses ({result['solver']}): residual "
            f"{result['residual_mm']:.2f} mm / {result['residual_deg']:.3f} deg{truth} "
            f"({result['seconds']:.0f} s)" + (f"; written to {args.config}" if args.write else "")
        )
    return 0


def _ask(plan: object) -> bool:
    """A person's approval of one move, on the terminal."""
    from robot.planning import PickPlan

    assert isinstance(plan, PickPlan)
    p = ", ".join(f"{v:.3f}" for v in plan.point_world)
    answer = input(f"{plan.category}: TCP to ({p}) m in the world, {plan.duration_s:.1f} s. Move? [y/N] ")
    return answer.strip().lower() in ("y", "yes")


def calibrate(
    cfg: object, approve: Callable[[Any], bool], who: str, poses: list[np.ndarray] | None = None
) -> dict:
    """The procedure of `calibration.mode` in the cell the configuration names, every move through the
    executor; the --json object. `approve(plan)` decides on each move's plan (True: move). `poses`: taught
    TCP poses (4x4, base frame) to visit instead of generated ones."""
    from core.config import CellConfig
    from core.errors import UserError
    from robot import calibration as cal
    from robot import devices
    from robot.executor import Executor
    from robot.interfaces import DeviceError

    assert isinstance(cfg, CellConfig)
    fixed = cfg.calibration.mode == "eye-to-hand"
    if cfg.camera.backend == "replay":
        raise UserError('calibrate: camera.backend = "replay" shows no board that the arm moves')
    sim_cell = None
    if cfg.robot.backend == "sim" or cfg.camera.backend == "sim":
        from sim.cell import SimCell

        sim_cell = SimCell(cfg, heap=[], time_scale=0.0)
    try:
        arm = devices.make_arm(cfg, sim_cell)
        gripper = devices.make_gripper(cfg, sim_cell)  # never used: calibration moves carry no part
        camera = devices.make_camera(cfg, sim_cell)
        # X's truth in the simulated cell: the fixed camera's pose in the base, or the wrist camera's mount.
        truth = None
        if cfg.camera.backend == "sim" and sim_cell is not None:
            t_bw = np.linalg.inv(cfg.robot.T_world_base())
            truth = t_bw @ sim_cell.T_world_camera() if fixed else sim_cell.T_tool_camera
        key = "T_base_camera" if fixed else "T_tool_camera"
        believed = getattr(cfg.camera, key)
        if poses is None and not believed and truth is None:
            raise UserError(
                f"calibrate: set a rough camera.{key} (a tape measure's) first: the poses are aimed with it "
                "(or visit taught poses: --poses FILE)"
            )
        rough = np.asarray(believed, float) if believed else truth
        try:
            arm.connect()
            camera.connect()
        except DeviceError as e:
            raise UserError(f"calibrate: {e}") from None
        mirror = sim_cell is not None and cfg.robot.backend != "sim"
        if sim_cell is not None:
            sim_cell.mount_board("tool" if fixed else "floor")
        if poses is None:
            plan_poses = cal.plan_poses if fixed else cal.plan_poses_eye_in_hand
            poses = plan_poses(cfg, arm, rough)
        sim_arm = cfg.robot.backend == "sim"
        clock = (lambda: arm.state().timestamp) if sim_arm else time.monotonic
        with Executor(arm, gripper, cfg, motion_clock=clock) as ex:
            through = cal.move_through_executor(ex, approve, who)

            def move(target: np.ndarray, label: str) -> str:
                why = through(target, label)
                if not why and mirror:  # the simulated camera sees the board (or sees from) where the arm is
                    sim_cell.show_arm_at(np.asarray(arm.state().q, float))
                return why

            try:
                run = cal.run_procedure(arm, camera, cfg.calibration, poses, move, cfg.camera.max_frame_age_s)
            finally:
                pose, q = cal.home_pose(cfg)
                plan = ex.offer_move(pose, "back home", q_target=q)
                if not isinstance(plan, cal.Refusal) and approve(plan) and ex.approve(plan.id, who).accepted:
                    ex.wait_idle(120.0)
        arm.disconnect()
        camera.disconnect()
    finally:
        if sim_cell is not None:
            sim_cell.close()
    result = cal.result_doc(run, poses, truth)
    return {**result, "arm": cfg.robot.backend, "approved_by": who}
