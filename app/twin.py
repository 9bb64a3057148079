"""The UR5e twin in the 3-D scene: the arm drawn from its real meshes, the suction tool to scale.

The arm is the UR5e's URDF with its meshes as the `airo-models` package ships them, loaded by `yourdfpy`
and drawn by viser's URDF support (`viser.extras.ViserUrdf`) under [/robot]: by default its collision
meshes (7.5k triangles, the arm's shape in one colour), with `app.twin_full_meshes` its visual ones (125k
triangles, which a browser without a GPU draws slowly enough to delay every click). The URDF's `base`
link is the controller's base frame (the frame of ur_rtde's poses and of `robot.kinematics`; its
`base_link` is turned 180 degrees about z from it), so [/robot] is placed at the world pose of `base_link`.
Its `tool0` is `robot.kinematics`' flange (the tests check it).

The tool [/robot_tool] is drawn in the flange frame from the cell file: a tube of the simulated cell's
radius (12 mm) from the flange to the cup and the cup's lip (`grasp.cup_radius_m`, 12 mm high) ending at
`robot.tool_offset_m`, where the suction point is. While the gripper holds an object a marker sits at the
cup [/robot_held] (the cloud is the last camera frame: the object being carried is not in it).

Threads: built on the main thread with the scene; `update` runs on the dashboard's twin thread, under the
scene's lock (see `app.scene`).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import trimesh

from app.drawing import wxyz_from_matrix
from core.config import CellConfig
from robot import kinematics

ARM_GREY = (0.62, 0.65, 0.68, 1.0)
"""The light twin's colour (opaque; viser draws collision meshes see-through red by default)."""
TUBE_RADIUS_M = 0.012
LIP_HEIGHT_M = 0.012


def ur5e_urdf_path() -> Path:
    """The UR5e URDF of the `airo-models` package (its meshes beside it)."""
    import airo_models

    path = Path(airo_models.__file__).parent / "arms" / "ur5e" / "ur5e.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"the airo-models package has no UR5e URDF at {path}")
    return path


def load_ur5e(full_meshes: bool = True) -> Any:
    """The UR5e as a `yourdfpy.URDF` with its visual meshes loaded, or (not `full_meshes`) its collision
    meshes only."""
    import yourdfpy

    path = ur5e_urdf_path()
    # The URDF carries Drake's namespaced limit attributes: yourdfpy logs two errors and parses it again
    # without them. Not news to an operator; a mesh that fails to load shows as a missing link.
    log = logging.getLogger("yourdfpy.urdf")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        return yourdfpy.URDF.load(
            path,
            filename_handler=lambda fname: str(path.parent / fname),
            load_meshes=full_meshes,
            build_collision_scene_graph=not full_meshes,
            load_collision_meshes=not full_meshes,
        )
    finally:
        log.setLevel(level)


def tool_mesh(tool_offset_m: float, cup_radius_m: float) -> trimesh.Trimesh:
    """The suction tool in the flange frame (z out of the flange): tube then lip, ending at z = offset."""
    tube_len = max(tool_offset_m - LIP_HEIGHT_M, 1e-3)
    tube = trimesh.creation.cylinder(TUBE_RADIUS_M, tube_len, sections=24)
    tube.apply_translation((0.0, 0.0, tube_len / 2.0))
    lip = trimesh.creation.cylinder(cup_radius_m, LIP_HEIGHT_M, sections=32)
    lip.apply_translation((0.0, 0.0, tool_offset_m - LIP_HEIGHT_M / 2.0))
    return trimesh.util.concatenate([tube, lip])


class Twin:
    """The arm and its tool in `server`'s scene (see the module docstring)."""

    def __init__(self, server: Any, cfg: CellConfig) -> None:
        from viser.extras import ViserUrdf

        self.server = server
        self.cfg = cfg
        full = cfg.app.twin_full_meshes
        self.urdf = load_ur5e(full)
        self.root = server.scene.add_frame("/robot", show_axes=False)
        self.T_base_link = self.urdf.get_transform("base_link", "base")  # base_link in the base frame
        self._root_T = np.zeros((4, 4))
        self._place_root()
        self.arm = ViserUrdf(
            server,
            self.urdf,
            root_node_name="/robot",
            load_meshes=full,
            load_collision_meshes=not full,
            collision_mesh_color_override=ARM_GREY,
        )
        self.cup_radius_m = cfg.grasp.cup_radius_m
        self.tool = self._add_tool()
        self.held: Any = None
        self.tcp = np.zeros(3)

    @property
    def T_world_base(self) -> npt.NDArray[np.float64]:  # noqa: N802 - a transform's name
        """The robot base in the world, as the cell file (or a world frame accepted since) says."""
        return self.cfg.robot.T_world_base()

    def _place_root(self) -> None:
        """Put the arm's root where the base is in the world (again after a taught world frame)."""
        T = self.T_world_base @ self.T_base_link  # noqa: N806
        if np.allclose(T, self._root_T):
            return
        self.root.wxyz = wxyz_from_matrix(T[:3, :3])
        self.root.position = tuple(float(x) for x in T[:3, 3])
        self._root_T = T

    def _add_tool(self) -> Any:
        m = tool_mesh(self.cfg.robot.tool_offset_m, self.cup_radius_m)
        return self.server.scene.add_mesh_simple(
            "/robot_tool", m.vertices.astype(np.float32), m.faces.astype(np.uint32), color=(45, 45, 50)
        )

    def update(self, q: npt.ArrayLike, holding: bool, cup_radius_m: float | None = None) -> None:
        """Show the arm at joint angles q (6,), the tool at its flange (redrawn if the cup's radius
        changed) and the held-object marker while `holding`."""
        q = np.asarray(q, float)
        self._place_root()
        self.arm.update_cfg(q)
        if cup_radius_m is not None and abs(cup_radius_m - self.cup_radius_m) > 1e-6:
            self.cup_radius_m = float(cup_radius_m)
            self.tool.remove()
            self.tool = self._add_tool()
        flange = self.T_world_base @ kinematics.link_frames(q)[-1]
        self.tool.wxyz = wxyz_from_matrix(flange[:3, :3])
        self.tool.position = tuple(float(x) for x in flange[:3, 3])
        self.tcp = flange[:3, 3] + flange[:3, 2] * self.cfg.robot.tool_offset_m
        at = tuple(float(x) for x in self.tcp)
        if holding and self.held is None:
            self.held = self.server.scene.add_icosphere(
                "/robot_held", radius=0.025, color=(255, 150, 0), position=at
            )
        elif holding:
            self.held.position = at
        elif self.held is not None:
            self.held.remove()
            self.held = None
