"""Device factories: the arm, the gripper and the camera named by the cell configuration.

`robot.backend` / `gripper.backend`:
- `ur5e` / `robotiq`: a real UR5e with an AirPick (or the `seg2grasp fake-ur` emulator) at `robot.host` /
  `gripper.host`, through `robot.ur5e.UR5eArm` and `robot.robotiq.RobotiqAirPick`.
- `sim`: the simulated cell's UR5e twin and suction cup (`sim_cell.arm`, `sim_cell.gripper` of a
  `sim.cell.SimCell`, passed as `sim_cell`).

`camera.backend`: `sim` (the simulated cell's camera), or a real camera of `robot.cameras` (`realsense`,
`orbbec`, `azure-kinect`); `replay` is served by `seg2grasp replay DIR`, not made here.

Backends are imported lazily, so a cell without ur_rtde still starts. The devices are returned
unconnected: call `connect()` (or use them as context managers). `UR5eArm.connect()` raises `DeviceError`
with one line saying which port or handshake failed.
"""

from __future__ import annotations

from typing import Any

from core.config import CellConfig
from core.errors import ConfigError
from robot.interfaces import Arm, Camera, VacuumGripper


def make_arm(cfg: CellConfig, sim_cell: Any = None) -> Arm:
    """The arm of `robot.backend`; `sim_cell` is the simulated cell (required for "sim")."""
    backend = cfg.robot.backend
    if backend == "ur5e":
        from robot.ur5e import UR5eArm

        return UR5eArm(cfg.robot.host, tcp_offset=[0.0, 0.0, cfg.robot.tool_offset_m, 0.0, 0.0, 0.0])
    if backend == "sim":
        if sim_cell is None:
            raise ConfigError('robot.backend = "sim" needs the simulated cell (sim.cell.SimCell)')
        return sim_cell.arm
    raise ConfigError(f"robot.backend: unknown backend {backend!r}")


def make_gripper(cfg: CellConfig, sim_cell: Any = None) -> VacuumGripper:
    """The gripper of `gripper.backend`; `sim_cell` is the simulated cell (required for "sim")."""
    backend = cfg.gripper.backend
    if backend == "robotiq":
        from robot.robotiq import RobotiqAirPick

        return RobotiqAirPick(cfg.gripper.host)
    if backend == "sim":
        if sim_cell is None:
            raise ConfigError('gripper.backend = "sim" needs the simulated cell (sim.cell.SimCell)')
        return sim_cell.gripper
    raise ConfigError(f"gripper.backend: unknown backend {backend!r}")


def make_camera(cfg: CellConfig, sim_cell: Any = None) -> Camera:
    """The camera of `camera.backend`; `sim_cell` is the simulated cell (required for "sim")."""
    backend = cfg.camera.backend
    if backend == "sim":
        if sim_cell is None:
            raise ConfigError('camera.backend = "sim" needs the simulated cell (sim.cell.SimCell)')
        return sim_cell.camera
    if backend == "replay":
        raise ConfigError('camera.backend = "replay" needs a recording: use `seg2grasp replay DIR`')
    from robot.cameras import make_camera as make_real_camera

    return make_real_camera(cfg)


def camera_source(cfg: CellConfig) -> str:
    """The `Frame.meta["source"]` that this cell's configured camera stamps on its frames ("sim", "replay",
    "realsense", "realsense-playback", "orbbec", "azure-kinect"): the executor executes only plans whose
    frame says it."""
    if cfg.camera.backend == "realsense" and cfg.camera.playback_file:
        return "realsense-playback"
    return cfg.camera.backend


def sees_the_bin(cfg: CellConfig) -> bool:
    """True when the configured camera is a live camera (not the simulator, a recording or a playback file):
    the only frames a real arm may act on without `seg2grasp serve --dry-run`."""
    return camera_source(cfg) in ("realsense", "orbbec", "azure-kinect")
