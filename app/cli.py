"""The `seg2grasp` console script.

Each subcommand lives in its own module, which exposes `add_arguments(parser)` and `run(args) -> int`;
modules are imported only when their command runs. A `UserError` (bad file, flag or configuration) prints
one `error: ...` line and exits with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from core.errors import UserError

COMMANDS: dict[str, tuple[str, str]] = {
    "default-config": ("app.commands.default_config", "print the documented default cell file (cell.toml)"),
    "detect": ("pipeline.commands.detect", "run the perception pipeline on a frame directory"),
    "bench-perception": (
        "pipeline.commands.bench_perception",
        "time every pipeline stage on a 20-object frame",
    ),
    "train-segmenter": (
        "pipeline.commands.train_segmenter",
        "train the learned segmenter (or the paper's Mask2Former) on simulated frames",
    ),
    "export-ply": ("app.commands.export_ply", "write a frame's or a recording's point cloud as PLY"),
    "sim-frame": ("sim.commands.sim_frame", "write one simulated frame with ground truth"),
    "bench": ("sim.commands.bench", "run picking episodes in the simulated cell (Table I metrics)"),
    "dataset": (
        "sim.commands.dataset",
        "write a training data set from the simulated cell (the segmenter's frames, --mask-category)",
    ),
    "train-classifier": (
        "pipeline.commands.train_classifier",
        "tune Mask-CLIP's mask prompts (or fine-tune CLIP) on a mask-category folder",
    ),
    "fake-ur": ("robot.commands.fake_ur", "serve a protocol-level UR controller emulator"),
    "cameras": ("robot.commands.cameras", "list the RGB-D cameras connected now"),
    "capture": ("sim.commands.capture", "write one frame from the cell's camera"),
    "calibrate": (
        "sim.commands.calibrate",
        "hand-eye calibration with a ChArUco board; print the board; teach the world frame",
    ),
    "serve": ("app.commands.serve", "run the operator dashboard"),
    "replay": ("app.commands.replay", "serve a recording in the dashboard as if it were the camera"),
    "rerun": ("app.commands.rerun", "re-run the current pipeline over a recording and report differences"),
}


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    parser = argparse.ArgumentParser(prog="seg2grasp", description="Seg2Grasp suction bin-picking cell")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    argv = sys.argv[1:] if argv is None else argv
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == wanted:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader of our output went away (e.g. `| head`): not an error of ours, and no traceback.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
