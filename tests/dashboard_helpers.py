"""Shared set-up of the dashboard tests: a real dashboard on the simulated cell (MuJoCo camera, arm and
gripper, the real executor and pipeline), with ground-truth masks (segmentation has its own tests) and
users of every role."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

from app.auth import hash_password  # noqa: E402
from app.control import commands as cmds
from app.server import DashboardServer, build_cell  # noqa: E402
from core.config import CellConfig, User, load_config  # noqa: E402

PASSWORDS = {"vera": "viewer-pass", "otto": "operator-pass", "ingrid": "integrator-pass"}
ROLES = {"vera": "viewer", "otto": "operator", "ingrid": "integrator"}
TOKEN = "test-token-0123456789"

HELLO = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [0.0, -0.75, 0.85],
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 600,
    "image_width": 800,
    "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0],
}
"""A browser's first camera report: viser counts a client as connected after it."""


def dashboard_config(tmp_path: Path) -> CellConfig:
    cfg = load_config(None)
    cfg.app.recordings_dir = str(tmp_path / "recordings")
    cfg.app.cloud_voxel_m = 0.007  # < 20k points: software WebGL in the browser tests
    cfg.classification.exemplar_file = str(tmp_path / "exemplars.json")
    cfg.app.users = [User(n, ROLES[n], hash_password(p, iterations=1000)) for n, p in PASSWORDS.items()]  # type: ignore[arg-type]
    return cfg


def make_server(
    tmp_path: Path,
    seed: int = 1,
    n_objects: int = 6,
    start: bool = True,
    time_scale: float = 0.0,
    configure: Callable[[CellConfig], None] | None = None,
    **server_kwargs: Any,
) -> DashboardServer:
    """A dashboard on 127.0.0.1 (ephemeral port) whose camera only captures when asked or after a pick;
    `configure` edits the configuration first, `server_kwargs` go to DashboardServer (tls_cert, ...)."""
    cfg = dashboard_config(tmp_path)
    if configure is not None:
        configure(cfg)
    cell = build_cell(cfg, level="easy", seed=seed, n_objects=n_objects, time_scale=time_scale)
    server = DashboardServer(
        cfg,
        cell,
        host="127.0.0.1",
        port=0,
        token=TOKEN,
        camera_period_s=1e6,
        ground_truth_masks=True,
        **server_kwargs,
    )
    if start:
        server.start()
    wait_for(lambda: server.controller.snapshot().frame_id >= 1, 60, "the first frame")
    return server


def wait_for(pred, timeout: float, what) -> None:
    """Wait until `pred()` holds; `what` (a string, or a function giving one at the timeout) says what for."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what() if callable(what) else what}")


def teach_ground_truth(server: DashboardServer) -> int:
    """Teach every object of the current frame its simulated category (as an integrator would, by
    example), then re-classify; returns how many objects were taught."""
    c = server.controller
    snap = c.snapshot()
    names = {cat.name for cat in server.cfg.vocabulary.categories}
    taught = 0
    for o in snap.ranking.objects:
        cat = (snap.frame.gt_objects or {}).get(str(o.id), {}).get("category")
        if cat in names:
            r = c.submit(cmds.Teach(o.id, cat), None)
            assert r.ok, r
            taught += 1
    r = c.submit(cmds.Reclassify(), None)
    assert r.ok, r
    return taught
