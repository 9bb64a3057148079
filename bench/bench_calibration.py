"""What hand-eye calibration is worth in the simulated cell (issue 12's three figures): picks with the camera
pose the simulator knows, with a cell file whose camera pose is off by 2 cm and 3 deg, and after
`seg2grasp calibrate --write` has corrected that file; plus the calibration's error against the true pose.

Every step is the command a user runs (`seg2grasp bench ... --config FILE --json`, `seg2grasp calibrate
--config FILE --json --write`), in subprocesses, on the same seeded MEDIUM heaps. Run:
`.venv/bin/python -m bench.bench_calibration [--sets 3] [--seed 0] [--out /tmp/calibration.json]`.
The wrong pose: the true T_base_camera moved 2 cm along the world's x and turned 3 deg about the world's y
(about the camera's own centre), as a tape measure and a spirit level might leave it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from core.config import CellConfig, write_matrix
from robot.calibration import pose_error

OFFSET_M = (0.02, 0.0, 0.0)
TURN_DEG = 3.0


def true_T_base_camera(cfg: CellConfig) -> np.ndarray:  # noqa: N802
    """The simulated camera's true pose in the robot base frame (sim.cell.SimCell.T_world_camera)."""
    t_wc = np.eye(4)
    t_wc[:3, :3] = np.diag([1.0, -1.0, -1.0])
    t_wc[:3, 3] = (0.0, 0.0, cfg.camera.height_m)
    return np.linalg.inv(cfg.robot.T_world_base()) @ t_wc


def wrong_pose(cfg: CellConfig) -> np.ndarray:
    """The true pose moved by OFFSET_M and turned by TURN_DEG about the world's y (world axes, base frame)."""
    truth = true_T_base_camera(cfg)
    r_wb = cfg.robot.T_world_base()[:3, :3]
    turn = r_wb.T @ Rotation.from_euler("y", TURN_DEG, degrees=True).as_matrix() @ r_wb
    out = truth.copy()
    out[:3, :3] = turn @ truth[:3, :3]
    out[:3, 3] = truth[:3, 3] + r_wb.T @ np.asarray(OFFSET_M)
    return out


def _run(args: list[str]) -> dict:
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, check=False)
    if p.returncode != 0:
        raise SystemExit(f"seg2grasp {' '.join(args)} failed: {p.stderr.strip()[-2000:]}")
    doc = json.loads(p.stdout)
    doc["_wall_s"] = round(time.monotonic() - t0, 1)
    return doc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--level", default="medium")
    ap.add_argument("--out", default="")
    a = ap.parse_args()
    cfg = CellConfig()
    bench = ["bench", "--level", a.level, "--sets", str(a.sets), "--seed", str(a.seed), "--json"]
    with tempfile.TemporaryDirectory() as d:
        cell = Path(d) / "cell.toml"
        cell.write_text("# the simulated cell; its camera pose is written below\n")
        out: dict = {"sets": a.sets, "seed": a.seed, "level": a.level}
        out["true_pose"] = _run([*bench, "--config", str(cell)])
        wrong = wrong_pose(cfg)
        mm, deg = pose_error(wrong, true_T_base_camera(cfg))
        out["wrong_pose_error"] = {"mm": round(mm, 2), "deg": round(deg, 3)}
        write_matrix(cell, "camera", "T_base_camera", wrong)
        out["wrong_pose"] = _run([*bench, "--config", str(cell)])
        out["calibration"] = _run(["calibrate", "--config", str(cell), "--json", "--write"])
        out["calibrated_pose"] = _run([*bench, "--config", str(cell)])
    keys = ("pr", "or", "sr", "attempts", "successes", "objects", "_wall_s")
    summary = {k: {f: out[k][f] for f in keys} for k in ("true_pose", "wrong_pose", "calibrated_pose")}
    summary["wrong_pose_error"] = out["wrong_pose_error"]
    cal = out["calibration"]
    fields = ("error_vs_truth_mm", "error_vs_truth_deg", "residual_mm", "residual_deg", "poses_used")
    summary["calibration"] = {f: cal[f] for f in fields}
    print(json.dumps(summary, indent=1))
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
