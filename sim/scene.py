"""The MuJoCo model of the cell as MJCF: table, bin, place trays, heap objects, suction cup, UR5e twin.

World frame: z up, origin at the centre of the bin floor's inner surface, metres. Geom groups: 0 the
environment and the objects (what the seal test's rays see), 2 the cup and the arm twin (drawn, never
hit by the seal test's rays). The arm twin collides with nothing; the cup's bellows above its stroke and
the tool's tube collide with the objects (a mocap body: it pushes what it meets), while the lip's own
contact is the analytic seal test (`sim.suction`).
Objects not in the bin (not dropped yet, or removed) are parked far away with gravity compensation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from core.config import CellConfig
from robot import kinematics
from sim.objects import ObjectSpec, Part, ycb_hull
from sim.suction import cup_spec

TIMESTEP = 0.002
"""Physics step, seconds."""
WELD_SOLREF = "0.004 1"
WELD_SOLIMP = "0.95 0.99 0.001"
PARK_ORIGIN = np.array([30.0, 30.0, 0.0])
"""Parked objects wait at PARK_ORIGIN + a 0.6 m grid offset, gravity-compensated."""
IMAGE_WIDTH, IMAGE_HEIGHT = 640, 576


@dataclass(frozen=True)
class BinSpec:
    """A bin: inner extents, wall thickness, colour, wall openings."""

    name: str
    inner: tuple[float, float, float]
    """Inner length (x), width (y) and wall height (z), metres."""
    wall: float
    rgba: tuple[float, float, float, float]
    openings: bool = False
    """Walls made of horizontal slats with gaps (a shopping basket)."""


BINS: dict[str, BinSpec] = {
    "yellow": BinSpec("yellow", (0.58, 0.38, 0.12), 0.012, (0.93, 0.78, 0.10, 1.0)),
    "basket": BinSpec("basket", (0.44, 0.30, 0.13), 0.008, (0.80, 0.12, 0.12, 1.0), openings=True),
    "white": BinSpec("white", (0.34, 0.24, 0.10), 0.008, (0.92, 0.92, 0.90, 1.0)),
}
"""The paper's three bins: a large yellow bin, a shopping basket, a small white box. Walls stay below
`robot.lift_m` (0.15 m) so a part lifted off the floor clears them before the transfer."""


def bin_spec(name: str | BinSpec) -> BinSpec:
    """The bin called `name` (a `BinSpec` is its own spec: a bin of another size or colour, as the dataset
    generator makes them). Raises ValueError naming the choices."""
    if isinstance(name, BinSpec):
        return name
    if name not in BINS:
        raise ValueError(f"unknown bin {name!r}: choose one of {', '.join(BINS)}")
    return BINS[name]


def park_position(i: int) -> np.ndarray:
    """Where object i waits while not in the bin, (3,)."""
    return PARK_ORIGIN + np.array([0.6 * (i % 8), 0.6 * (i // 8), 0.0])


def _f(v: object) -> str:
    if isinstance(v, (list, tuple, np.ndarray)):
        return " ".join(f"{float(x):.6g}" for x in v)
    return f"{float(v):.6g}"  # type: ignore[arg-type]


def _bin_xml(b: BinSpec) -> str:
    lx, ly, h = b.inner
    t = b.wall
    rgba = _f(b.rgba)
    out = [
        f'<geom name="bin_floor" type="box" size="{_f((lx / 2 + t, ly / 2 + t, 0.005))}" '
        f'pos="0 0 -0.005" rgba="{rgba}"/>'
    ]
    walls = [
        ("x+", (lx / 2 + t / 2, 0.0), (t / 2, ly / 2 + t)),
        ("x-", (-lx / 2 - t / 2, 0.0), (t / 2, ly / 2 + t)),
        ("y+", (0.0, ly / 2 + t / 2), (lx / 2, t / 2)),
        ("y-", (0.0, -ly / 2 - t / 2), (lx / 2, t / 2)),
    ]
    for name, (x, y), (sx, sy) in walls:
        if not b.openings:
            out.append(
                f'<geom name="bin_wall_{name}" type="box" size="{_f((sx, sy, h / 2))}" '
                f'pos="{_f((x, y, h / 2))}" '
                f'rgba="{rgba}"/>'
            )
            continue
        # A basket: a bottom band, then slats with 2 cm gaps, and a top rim (0.13 m in all).
        z0, k = 0.0, 0
        for band in (0.03, 0.015, 0.015, 0.01):
            out.append(
                f'<geom name="bin_wall_{name}_{k}" type="box" size="{_f((sx, sy, band / 2))}" '
                f'pos="{_f((x, y, z0 + band / 2))}" rgba="{rgba}"/>'
            )
            z0 += band + 0.02
            k += 1
        for side in (-1, 1):  # corner posts hold the slats
            px, py = (x, side * (ly / 2 + t / 2)) if name[0] == "x" else (side * (lx / 2 - t / 2), y)
            out.append(
                f'<geom type="box" size="{_f((t / 2, t / 2, h / 2))}" '
                f'pos="{_f((px, py, h / 2))}" rgba="{rgba}"/>'
            )
    return "\n".join(out)


TRAY_HALF_M = 0.08
"""A place tray's inner half side, metres (16 x 16 cm, low rims)."""


def tray_places(cfg: CellConfig) -> list[tuple[float, float, float]]:
    """The place locations that get a tray: every category's, then the unsorted tote's."""
    places = [c.place for c in cfg.vocabulary.categories]
    if cfg.vocabulary.sort_unknown:
        places.append(cfg.vocabulary.unknown_place)
    return places


def _tray_xml(i: int, place: tuple[float, float, float]) -> str:
    x, y = place[0], place[1]
    rim = "0.55 0.55 0.6 1"
    return "\n".join(
        [
            f'<geom name="tray{i}" type="box" size="0.08 0.08 0.004" pos="{_f((x, y, -0.006))}" '
            'rgba="0.35 0.35 0.4 1"/>',
            f'<geom type="box" size="0.08 0.004 0.02" pos="{_f((x, y + 0.08, 0.01))}" rgba="{rim}"/>',
            f'<geom type="box" size="0.08 0.004 0.02" pos="{_f((x, y - 0.08, 0.01))}" rgba="{rim}"/>',
            f'<geom type="box" size="0.004 0.08 0.02" pos="{_f((x + 0.08, y, 0.01))}" rgba="{rim}"/>',
            f'<geom type="box" size="0.004 0.08 0.02" pos="{_f((x - 0.08, y, 0.01))}" rgba="{rim}"/>',
        ]
    )


def _part_volume(p: Part) -> float:
    if p.type == "box":
        return 8 * p.size[0] * p.size[1] * p.size[2]
    if p.type == "cylinder":
        return math.pi * p.size[0] ** 2 * 2 * p.size[1]
    if p.type == "sphere":
        return 4 / 3 * math.pi * p.size[0] ** 3
    if p.type == "capsule":
        return math.pi * p.size[0] ** 2 * (2 * p.size[1] + 4 / 3 * p.size[0])
    return 1.0


def _object_xml(i: int, spec: ObjectSpec) -> str:
    vols = [_part_volume(p) for p in spec.parts]
    total = sum(vols)
    geoms = []
    material = f' material="{spec.material}"' if spec.material else ""
    for k, (p, v) in enumerate(zip(spec.parts, vols, strict=True)):
        shape = f'mesh="{p.mesh}"' if p.type == "mesh" else f'size="{_f(p.size)}"'
        geoms.append(
            f'<geom name="obj{i}_{k}" type="{p.type}" {shape} pos="{_f(p.pos)}" quat="{_f(p.quat)}" '
            f'mass="{spec.mass_kg * v / total:.6g}" rgba="{_f(spec.rgba)}"{material} group="0"/>'
        )
    pos = _f(park_position(i))
    joint = f'<freejoint name="obj{i}_joint"/>'
    return f'<body name="obj{i}" pos="{pos}" gravcomp="1">{joint}{"".join(geoms)}</body>'


def _twin_xml(base: tuple[float, float, float]) -> str:
    """The UR5e twin: one mocap body per DH frame, capsules from the previous frame's origin."""
    out = [
        f'<body name="ur_base" mocap="true" pos="{_f(base)}">'
        '<geom type="cylinder" size="0.065 0.045" pos="0 0 0.045" rgba="0.3 0.32 0.35 1" group="2" '
        'contype="0" conaffinity="0"/></body>'
    ]
    for i in range(6):
        ca, sa = math.cos(kinematics.ALPHA[i]), math.sin(kinematics.ALPHA[i])
        a, d = kinematics.A[i], kinematics.D[i]
        # Origin of frame i seen from frame i+1: Rx(-alpha) (-a, 0, -d).
        prev = np.array([-a, -d * sa, -d * ca])
        colour = "0.55 0.62 0.70 1" if i % 2 == 0 else "0.2 0.45 0.75 1"
        geoms = [
            '<geom type="cylinder" size="0.045 0.05" rgba="0.25 0.27 0.3 1" group="2" contype="0" '
            'conaffinity="0"/>'
        ]
        if np.linalg.norm(prev) > 1e-6:
            geoms.append(
                f'<geom type="capsule" size="0.038" fromto="0 0 0 {_f(prev)}" rgba="{colour}" group="2" '
                'contype="0" conaffinity="0"/>'
            )
        out.append(f'<body name="ur_link{i + 1}" mocap="true" pos="{_f(base)}">{"".join(geoms)}</body>')
    return "\n".join(out)


BOARD_HALF_THICKNESS_M = 0.002
"""The calibration board's plate: a thin box whose top face carries the ChArUco texture."""
BOARD_TEXTURE_PX_PER_M = 4000.0
BOARD_PARK = (-30.0, -30.0, 0.0)
"""Where the plate waits while it is not mounted (out of every view)."""


def board_spec(cfg: CellConfig) -> tuple[tuple[int, int], float, float, str]:
    """(squares, square_m, marker_m, dictionary) of the configured calibration board."""
    c = cfg.calibration
    return (c.board_squares[0], c.board_squares[1]), c.square_m, c.marker_m, c.dictionary


def assets(cfg: CellConfig) -> dict[str, bytes]:
    """Files the MJCF names: the calibration board's texture (charuco.png, OpenCV's drawing of the board)."""
    import cv2

    squares, square, marker, dictionary = board_spec(cfg)
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    board = cv2.aruco.CharucoBoard(squares, square, marker, d)
    size = (
        round(squares[0] * square * BOARD_TEXTURE_PX_PER_M),
        round(squares[1] * square * BOARD_TEXTURE_PX_PER_M),
    )
    img = board.generateImage(size, marginSize=0)
    return {"charuco.png": cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))[1].tobytes()}


def T_plate_board(cfg: CellConfig) -> np.ndarray:  # noqa: N802
    """The board's frame (OpenCV's: origin at its first corner, z into the board) in the plate's frame (the
    box's centre; the texture lies on its +z face, image columns along +x, rows along -y), 4x4."""
    squares, square, _, _ = board_spec(cfg)
    w, h = squares[0] * square, squares[1] * square
    t = np.diag([1.0, -1.0, -1.0, 1.0])
    t[:3, 3] = (-w / 2, h / 2, BOARD_HALF_THICKNESS_M)
    return t


def T_tool_plate(cfg: CellConfig) -> np.ndarray:  # noqa: N802
    """The plate held by the tool: its printed face looks back along -z of the tool (up, when the tool
    points down), centred at `calibration.board_in_tool`, 4x4."""
    t = np.diag([1.0, -1.0, -1.0, 1.0])
    t[:3, 3] = np.asarray(cfg.calibration.board_in_tool) + (0.0, 0.0, BOARD_HALF_THICKNESS_M)
    return t


FLANGE_TO_WRIST_CAMERA_M = (0.08, 0.0, 0.04)
"""Where the simulated wrist camera sits on its bracket, in the flange frame: 8 cm beside the tool's axis,
4 cm in front of the flange (out of the flange's and the cup's way in its view)."""


def T_tool_wrist_camera(cfg: CellConfig) -> np.ndarray:  # noqa: N802
    """The simulated wrist camera's true pose in the tool (TCP) frame (eye-in-hand), OpenCV axes, 4x4: at
    `FLANGE_TO_WRIST_CAMERA_M` on the flange, looking along the tool's z (parallel to the cup), its image's
    x along the tool's y, so that the cup lies below the image's bottom edge (with the default 0.12 m tool
    offset the camera is 8 cm behind the TCP)."""
    t = np.eye(4)
    t[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    t[:3, 3] = np.asarray(FLANGE_TO_WRIST_CAMERA_M) - (0.0, 0.0, cfg.robot.tool_offset_m)
    return t


def _board_xml(cfg: CellConfig) -> str:
    squares, square, _, _ = board_spec(cfg)
    size = (squares[0] * square / 2, squares[1] * square / 2, BOARD_HALF_THICKNESS_M)
    return (
        f'<body name="calib_board" mocap="true" pos="{_f(BOARD_PARK)}"><geom type="box" size="{_f(size)}" '
        'material="charuco" group="2" contype="0" conaffinity="0"/></body>'
    )


CAMERA_FOVY_DEG = 65.0
"""Vertical field of view of the depth camera (Azure Kinect NFOV: about 75 x 65 degrees; square pixels here
give 70.5 x 65)."""


@dataclass(frozen=True)
class Texture:
    """A surface pattern from MuJoCo's built-in texture generator (a cube map, so it covers every primitive
    and the YCB hulls): the appearance randomisation of the dataset generator (`sim.dataset`)."""

    name: str
    builtin: Literal["checker", "gradient", "flat"]
    rgb1: tuple[float, float, float]
    rgb2: tuple[float, float, float]
    mark: Literal["none", "edge", "cross", "random"] = "none"
    markrgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    random: float = 0.0
    """Share of the pixels marked with `markrgb` for mark="random" (printed-like noise)."""
    size_px: int = 64
    specular: float = 0.0
    shininess: float = 0.0
    reflectance: float = 0.0
    """Material terms: a shiny-looking surface."""

    def xml(self) -> str:
        """The texture and its material (both named `name`) for the MJCF `<asset>` block."""
        return (
            f'<texture name="{self.name}" type="cube" builtin="{self.builtin}" rgb1="{_f(self.rgb1)}" '
            f'rgb2="{_f(self.rgb2)}" mark="{self.mark}" markrgb="{_f(self.markrgb)}" '
            f'random="{self.random:.4g}" '
            f'width="{self.size_px}" height="{self.size_px}"/>'
            f'<material name="{self.name}" texture="{self.name}" specular="{self.specular:.4g}" '
            f'shininess="{self.shininess:.4g}" reflectance="{self.reflectance:.4g}"/>'
        )


def lone_object_xml(spec: ObjectSpec) -> str:
    """One part (body `obj0`, parked) above a fixed floor at z = 0 and nothing else: MJCF for studying a part
    alone (`bench/holdable.py`)."""
    mesh = f'<mesh name="ycb_{spec.ycb}" vertex="{_f(ycb_hull(spec.ycb).ravel())}"/>' if spec.ycb else ""
    return (
        f'<mujoco><option timestep="{TIMESTEP}"/><asset>{mesh}</asset><worldbody>'
        f'<geom type="box" size="0.5 0.5 0.01" pos="0 0 -0.01"/>{_object_xml(0, spec)}</worldbody></mujoco>'
    )


def build_xml(
    cfg: CellConfig,
    bin_name: str | BinSpec,
    heap: list[ObjectSpec],
    camera_height: float,
    textures: tuple[Texture, ...] = (),
) -> str:
    """The whole cell as MJCF text. `textures`: extra materials the objects may name (`ObjectSpec.material`;
    none in the bench's cell)."""
    b = bin_spec(bin_name)
    cup = cup_spec(cfg.gripper.cup, cfg.grasp.cup_radius_m)
    r = cup.radius_m
    tool = cfg.robot.tool_offset_m
    # The bellows above its stroke (and the tube above it) collide: the lip conforms within the stroke.
    rb, stroke = max(cup.outer_radius_m, r), cup.stroke_m
    bellows = max(0.002, 0.02 - stroke)
    meshes = []
    for name in sorted({s.ycb for s in heap if s.ycb}):
        meshes.append(f'<mesh name="ycb_{name}" vertex="{_f(ycb_hull(name).ravel())}"/>')
    trays = "\n".join(_tray_xml(i, place) for i, place in enumerate(tray_places(cfg)))
    objects = "\n".join(_object_xml(i, s) for i, s in enumerate(heap))
    first_obj = "obj0" if heap else "table_anchor"
    return f"""
<mujoco model="seg2grasp_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="pyramidal" iterations="30"
          ls_iterations="10"/>
  <size memory="128M"/>
  <statistic extent="2" center="0 0 0"/>
  <visual>
    <global offwidth="{IMAGE_WIDTH}" offheight="{IMAGE_HEIGHT}"/>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="0.005" zfar="2.5"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.3 0.3 0.3" specular="0 0 0"/>
  </visual>
  <default>
    <geom friction="0.7 0.01 0.001" solref="0.004 1" condim="3"/>
  </default>
  <asset>{"".join(meshes)}{"".join(t.xml() for t in textures)}
    <texture name="charuco" type="2d" file="charuco.png"/>
    <material name="charuco" texture="charuco" specular="0" shininess="0"/>
  </asset>
  <worldbody>
    <light name="key" directional="true" pos="0.3 0.2 2" dir="-0.15 -0.1 -1" diffuse="0.6 0.6 0.6"
           castshadow="false"/>
    <geom name="table" type="box" size="1.0 1.0 0.02" pos="0 -0.3 -0.03" rgba="0.45 0.42 0.38 1"/>
    {_bin_xml(b)}
    {trays}
    <camera name="rgbd" pos="0 0 {camera_height:.6g}" xyaxes="1 0 0 0 1 0" fovy="{CAMERA_FOVY_DEG}"/>
    <body name="table_anchor" pos="0 0 -0.5"/>
    {objects}
    <body name="cup" mocap="true" pos="0 0 0.6" quat="0 1 0 0">
      <geom name="cup_lip" type="cylinder" size="{r:.6g} {stroke / 2:.6g}" pos="0 0 {-stroke / 2:.6g}"
            rgba="0.15 0.15 0.15 1" group="2" contype="0" conaffinity="0"/>
      <geom name="cup_bellows" type="cylinder" size="{rb:.6g} {bellows / 2:.6g}"
            pos="0 0 {-(stroke + bellows / 2):.6g}" rgba="0.15 0.15 0.15 1" group="2" contype="1"
            conaffinity="1"/>
      <geom name="cup_tube" type="cylinder" size="0.012 {(tool - stroke - bellows) / 2:.6g}"
            pos="0 0 {-(tool + stroke + bellows) / 2:.6g}"
            rgba="0.6 0.6 0.62 1" group="2" contype="1" conaffinity="1"/>
    </body>
    {_twin_xml(tuple(cfg.robot.T_world_base()[:3, 3]))}
    {_board_xml(cfg)}
  </worldbody>
  <equality>
    <weld name="suction" body1="cup" body2="{first_obj}" active="false" solref="{WELD_SOLREF}"
          solimp="{WELD_SOLIMP}"/>
  </equality>
</mujoco>
"""
