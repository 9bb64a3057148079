"""Assembly of the dashboard: the cell's devices, the pipeline, the executor, the controller, viser and
FastAPI, served by uvicorn on the public port.

Threads and who owns what:
- main thread (or the caller's): builds everything; `serve_forever` runs uvicorn's event loop here
  (`start` runs it on a background thread instead: tests and benchmarks);
- uvicorn's loop: HTTP handlers and the websocket pass-through; blocking calls go to Starlette's workers,
  password checks to the auth's hasher pool (two threads);
- viser's own thread and loop (a private Unix socket, `app.gui.guard`) plus its 32-thread callback pool;
- the controller thread: the only owner of the cell's state (`app.control.controller`);
- the executor thread: the only code that moves the arm (`robot.executor`);
- the twin thread: redraws the UR5e twin from joint states (`app.gui`);
- the pipeline's classification pool.
"""

from __future__ import annotations

import contextlib
import ipaddress
import socket
import ssl
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import uvicorn

from app.auth import Auth
from app.control.controller import Controller
from app.gui import Dashboard
from app.gui.guard import MAX_CLIENT_FRAME
from app.recording import RecordingCamera
from app.web import make_app
from core.config import CellConfig
from core.errors import UserError
from robot.interfaces import Camera, DeviceError


@dataclass
class Cell:
    """The devices the dashboard drives, and how to release them."""

    camera: Camera
    arm: Any
    gripper: Any
    backend: str
    joint_states: Callable[[], Any] | None = None
    closers: list[Callable[[], None]] = field(default_factory=list)
    refill: Callable[[], str] | None = None
    """The simulated cell's *Refill bin* (a new heap of the same level, the next seed); None on a real
    cell or a replay."""
    mount_board: Callable[[str | None], None] | None = None
    """The simulated cell's ChArUco plate on the tool ("tool") or away (None), for the Calibrate tab."""
    true_camera: Callable[[], Any] | None = None
    """The simulated camera's true pose in the robot base frame (the calibration's error against it)."""


def build_cell(cfg: CellConfig, replay: str | Path | None = None, **sim_kwargs: Any) -> Cell:
    """The simulated cell (the default) or the real backends the cell file names; `replay` serves a
    recording as the camera instead of the cell's camera."""
    closers: list[Callable[[], None]] = []
    joint_states = None
    sim_cell = None
    if cfg.robot.backend == "sim" or cfg.gripper.backend == "sim" or cfg.camera.backend == "sim":
        from sim.cell import SimCell

        sim_cell = SimCell(cfg, **sim_kwargs)
        closers.append(sim_cell.close)
    from robot import devices

    arm = devices.make_arm(cfg, sim_cell=sim_cell)
    gripper = devices.make_gripper(cfg, sim_cell=sim_cell)
    if sim_cell is not None and cfg.robot.backend == "sim":
        joint_states = sim_cell.joint_states
    camera: Camera = RecordingCamera(replay) if replay is not None else devices.make_camera(cfg, sim_cell)
    for dev in (camera, arm, gripper):
        if not dev.is_connected:
            try:
                dev.connect()
            except (DeviceError, OSError) as e:
                for fn in closers:
                    with contextlib.suppress(Exception):
                        fn()
                raise UserError(f"cannot connect the {type(dev).__name__}: {e}") from None
        closers.insert(0, dev.disconnect)
    backend = cfg.robot.backend
    refill = None
    if sim_cell is not None and replay is None and cfg.robot.backend == "sim" and cfg.camera.backend == "sim":
        refill = _refiller(sim_cell, sim_kwargs.get("n_objects"))
    mount_board = true_camera = None
    if sim_cell is not None and replay is None and cfg.camera.backend == "sim" and cfg.robot.backend == "sim":
        # The board rides on the simulated arm's tool (a real arm's moves are not mirrored here: the
        # emulator's dry run of the procedure is `seg2grasp calibrate`'s).
        mount_board = sim_cell.mount_board

        def true_camera() -> Any:
            return np.linalg.inv(cfg.robot.T_world_base()) @ sim_cell.T_world_camera()

    return Cell(camera, arm, gripper, backend, joint_states, closers, refill, mount_board, true_camera)


def _refiller(sim_cell: Any, n_objects: int | None) -> Callable[[], str]:
    def refill() -> str:
        seed = sim_cell.seed + 1
        sim_cell.reset(sim_cell.level, seed, n_objects=n_objects)
        return f"a new {sim_cell.level} heap of {len(sim_cell.specs)} parts (seed {seed})"

    return refill


class DashboardServer:
    """Everything of one dashboard process. `start()` serves in a background thread; `serve_forever()`
    on the caller's thread; `close()` stops it all (threads joined, devices released). With `tls_cert` and
    `tls_key` (PEM files) the public port serves HTTPS (uvicorn's TLS) and cookies are Secure."""

    def __init__(
        self,
        cfg: CellConfig,
        cell: Cell,
        host: str = "127.0.0.1",
        port: int = 8080,
        token: str | None = None,
        pipeline: Any = None,
        camera_period_s: float = 1.0,
        ground_truth_masks: bool = False,
        tls_cert: str | None = None,
        tls_key: str | None = None,
        config_path: str | None = None,
    ) -> None:
        """`config_path`: the cell file (`serve --config`) that an accepted calibration is written to."""
        from pipeline.run import Pipeline
        from robot.executor import Executor

        self.cfg = cfg
        self.cell = cell
        self.tls = check_tls(tls_cert, tls_key)
        self.auth = Auth(cfg.app, token)
        self.pipeline = pipeline if pipeline is not None else Pipeline(cfg)
        self.executor = Executor(cell.arm, cell.gripper, cfg, camera=cell.camera)
        self.controller = Controller(
            cfg,
            cell.camera,
            self.pipeline,
            self.executor,
            backend=cell.backend,
            camera_period_s=camera_period_s,
            ground_truth_masks=ground_truth_masks,
            refill=cell.refill,
            config_path=config_path,
            mount_board=cell.mount_board,
            true_camera=cell.true_camera,
        )
        self.dashboard = Dashboard(self.controller, cfg, joint_states=cell.joint_states)
        self.app = make_app(
            self.controller, self.dashboard, self.auth, tls=self.tls, allowed_hosts=cfg.app.allowed_hosts
        )
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((host, port))
            # Listening now (not when uvicorn starts): a browser or script that follows the printed login
            # link at once waits in the backlog instead of being refused.
            self.sock.listen(128)
        except OSError as e:
            self.sock.close()
            raise UserError(f"cannot listen on {host}:{port}: {e.strerror}") from None
        self.host = host
        self.port = self.sock.getsockname()[1]
        self.uvicorn = uvicorn.Server(
            uvicorn.Config(
                self.app,
                log_level="warning",
                ws_max_size=4 * MAX_CLIENT_FRAME,  # larger client frames close the socket (none is needed)
                lifespan="off",
                ssl_certfile=tls_cert if self.tls else None,
                ssl_keyfile=tls_key if self.tls else None,
            )
        )
        self._thread: threading.Thread | None = None
        self.executor.start()
        self.controller.start()

    @property
    def url(self) -> str:
        return f"{'https' if self.tls else 'http'}://{self.host}:{self.port}"

    @property
    def login_link(self) -> str:
        return f"{self.url}/?token={self.auth.token}"

    def serve_forever(self) -> None:
        self.uvicorn.run(sockets=[self.sock])

    def start(self) -> None:
        self._thread = threading.Thread(target=self.serve_forever, name="uvicorn", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 20
        while not self.uvicorn.started and time.monotonic() < deadline:
            time.sleep(0.02)

    def close(self) -> None:
        self.uvicorn.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.controller.close()
        self.executor.close()
        self.dashboard.close()
        self.auth.close()
        with contextlib.suppress(Exception):
            self.pipeline.close()
        for fn in self.cell.closers:
            with contextlib.suppress(Exception):
                fn()
        self.sock.close()


def plain_http_beyond_loopback(host: str, tls: bool) -> bool:
    """Whether listening on `host` lets other machines in without TLS (passwords, cookies and the token
    would cross the network in clear): `seg2grasp serve` warns then."""
    if tls:
        return False
    try:
        return not ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host != "localhost"


def check_tls(cert: str | None, key: str | None) -> bool:
    """Whether to serve TLS: both PEM files given and loadable. Raises UserError naming the problem."""
    if cert is None and key is None:
        return False
    if cert is None or key is None:
        raise UserError("--tls-cert and --tls-key go together: give both PEM files")
    try:
        ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER).load_cert_chain(cert, key)
    except (OSError, ssl.SSLError) as e:
        raise UserError(f"--tls-cert {cert} / --tls-key {key}: cannot load them: {e}") from None
    return True
