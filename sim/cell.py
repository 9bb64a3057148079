"""The simulated bin-picking cell: a MuJoCo scene with an RGB-D camera, a UR5e twin and a suction cup.

`SimCell(cfg, level, seed, bin, camera_height)` builds a table with a bin (yellow bin, shopping basket or
small white box), place trays at the vocabulary's `place` locations, and a heap of objects dropped in
waves (seeded, `sim.levels`). Its devices implement the robot interfaces, so the application cannot tell
them from real ones: `cell.camera` (`SimCamera`), `cell.arm` (`SimArm`), `cell.gripper` (`SimGripper`).

The heap build (`_drop_waves`): the level's waves in order; objects that land on the bare floor are
released BUILD_BATCH at a time, those that land on the heap one at a time, and each release settles before
the next. An object gets a random orientation (EASY's grid: a resting pose on its grid cell, or a free place
on the floor when the cell would overlap a neighbour); its bounding box in that pose lies inside the walls,
and it is released BUILD_CLEARANCE_M above the highest point of the heap under that box (ray cast), the
lowest of BUILD_TRIES random poses. While the heap is built, object speeds are capped at BUILD_SPEED_CAP
(never during picks); the build ends with an uncapped settle. Objects that still leave the bin (a heap
larger than a small bin holds) are parked and are not part of the heap: `remaining_objects()` right after
the build is the heap the bench counts.

Threads: every access to the MuJoCo model and data holds `cell.lock` (a re-entrant lock).
- `camera.capture()`, `joint_states()`, `remaining_objects()`, the device `state()` snapshots and `seal_test`
  may be called from any thread (the dashboard's controller thread captures while the arm moves).
- The motion methods of `SimArm` and `SimGripper.grip/release` belong to the executor's thread (as for the
  real devices); the motion itself runs on the cell's own motion thread, which steps physics in ticks of
  `TICK_S` and releases the lock between ticks.
- `pick()` (the direct routine the physics tests use; the bench picks through the executor), `reset()` and
  `sweep_released()` run on the caller's thread and must not overlap an arm motion (they take the lock for
  their whole duration).
"""

from __future__ import annotations

import copy
import math
import queue
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import cv2
import mujoco
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation, Slerp

from core.config import CellConfig, WorkspaceConfig
from core.frame import Frame, Intrinsics
from core.transforms import translation
from robot import kinematics
from robot.interfaces import (
    Arm,
    ArmState,
    Camera,
    CameraHealth,
    DeviceError,
    GripperState,
    InProcessDevice,
    Joints,
    MotionStatus,
    Pose,
    VacuumGripper,
    requires_connection,
)
from sim import scene
from sim.levels import level_def, make_heap
from sim.objects import ObjectSpec
from sim.suction import IN_WORDS, BreakReason, BreakRule, SealResult, cup_seal, cup_spec

TICK_S = 0.01
"""The motion thread sets arm targets and checks the suction every tick (5 physics steps)."""
DROP_WAIT_S = 5.0
"""At time_scale 0 a move whose part dropped waits this long (wall) for the executor's stop, then goes on."""
LINE_SAMPLE_M, LINE_SAMPLE_RAD = 0.005, 0.02
"""A linear move solves the inverse kinematics every 5 mm (or 0.02 rad of turn) and interpolates the joints
in between (off the straight line by far less than a millimetre)."""
WRENCH_WINDOW = 25
"""The break rule sees the weld wrench averaged over this many steps (50 ms)."""
RISE_OBJECT_M = 0.003
RISE_CUP_M = 0.02
"""The break rule starts once the object rose 3 mm, or the cup 2 cm (a pinned object)."""
NOISE_SIGMA_A, NOISE_SIGMA_B = 0.0006, 0.0025
"""ToF depth noise: sigma(z) = a + b z^2, metres (1.2 mm at 0.5 m, 3.1 mm at 1 m, 6.2 mm at 1.5 m)."""
MIN_RANGE_M = 0.15
EDGE_JUMP_M = 0.012
"""A depth step above this (plus 1 % of depth) within 3x3 pixels is a depth edge: readings drop out there."""
EDGE_DROP_P, DARK_DROP_P, DARK_LUMA = 0.6, 0.7, 30


@dataclass(frozen=True)
class SensorModel:
    """The depth camera's noise and holes and the colour camera's gain and noise. The defaults are the
    bench's ToF-like model (the constants above); the dataset generator (`sim.dataset`) draws others."""

    sigma_a: float = NOISE_SIGMA_A
    sigma_b: float = NOISE_SIGMA_B
    """Depth noise sigma(z) = sigma_a + sigma_b z^2, metres."""
    edge_jump_m: float = EDGE_JUMP_M
    edge_window_px: int = 3
    edge_drop_p: float = EDGE_DROP_P
    """Readings drop out with this probability where the depth steps more than edge_jump_m (+ 1 %) within
    an edge_window_px square."""
    dark_drop_p: float = DARK_DROP_P
    dark_luma: float = DARK_LUMA
    bright_drop_p: float = 0.0
    """Readings drop out with this probability on specular highlights (luma >= 245): shiny surfaces."""
    speckle_p: float = 0.0
    """Readings drop out at random with this probability anywhere."""
    gain: tuple[float, float] = (0.85, 1.15)
    tint: float = 0.05
    pixel_sigma: float = 2.0
    """Colour: an RGB gain drawn in `gain`, times a per-channel tint within +-tint, plus Gaussian pixel noise
    of this sigma (of 255)."""


BUILD_BATCH = 3
"""Objects that land on the bare floor are released this many at a time (those that land on the heap one at
a time); each release settles before the next."""
BUILD_TRIES = 4
"""Random drop poses tried per object: the one released lowest wins (hollows fill before the heap rises)."""
BUILD_FLOOR_TRIES = 16
"""EASY's grid: floor places tried for an object whose cell overlaps a neighbour (then it goes on top)."""
BUILD_CLEARANCE_M = 0.005
"""An object is released this far above the heap (or floor) under its footprint: a low drop, not a throw."""
BUILD_WALL_MARGIN_M = 0.005
"""A released object's bounding box stays this far inside the walls."""
BUILD_SPEED_CAP = 0.15
"""While a heap is built (never during picks), object speeds are capped at this, m/s: parts slide and roll
into place instead of gaining speed down the heap's slopes and leaving the bin."""
BUILD_SETTLE_S = 1.5
"""A release settles until every object in the bin moves slower than 2 cm/s, or this long (s)."""
BUILD_REST_SPEED = 0.005
"""The build ends with an uncapped settle until every object moves slower than this, m/s (at most 3 s)."""
_BUILD_RAY_GROUPS = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
"""The build's rays see geom group 0: the table, the bin, the trays and the objects."""

SLEEP_SPEED = 0.003
"""During picks an island of parts all slower than this (m/s; the build's rest speed is 5 mm/s) sleeps."""
PRELOAD_N, PRELOAD_S = 15.0, 0.04
"""A cup that touches a part without sealing presses it with this force for this long (the approach's
pre-load on a bellows cup)."""
PICK_SPEED, PICK_ACCELERATION = 0.5, 2.0
"""Peak speed (m/s) and acceleration (m/s^2) of the direct pick routine's minimum-jerk segments."""


def min_jerk_duration(dist: float) -> float:
    """Duration of a minimum-jerk segment of `dist` metres within the pick speed and acceleration, s."""
    return max(0.2, 1.875 * dist / PICK_SPEED, math.sqrt(5.774 * dist / PICK_ACCELERATION))


def min_jerk(s: float) -> float:
    """Minimum-jerk progress in [0, 1] for normalised time s in [0, 1]."""
    s = min(1.0, max(0.0, s))
    return s**3 * (10 - 15 * s + 6 * s**2)


def approach_rotation(approach: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """A rotation whose z axis is the unit `approach` direction (the cup frame), 3x3."""
    z = approach / np.linalg.norm(approach)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


@dataclass
class PickOutcome:
    """What one suction pick did."""

    success: bool
    reason: str
    """"ok", a seal reason (no_object, leak, two_bodies, poke, poor_fit), a break reason (friction, torsion,
    bending, vacuum), or "unreachable"."""
    object_id: int = 0
    """Object under the cup (1-based, as in masks.png), 0: none."""
    seal: float = 0.0
    lift_m: float = 0.0
    """How far the object rose with the cup before it was released or lost."""


@dataclass
class _Suction:
    body: int = -1
    obj_z0: float = 0.0
    cup_z0: float = 0.0
    wrenches: deque[npt.NDArray[np.float64]] = field(default_factory=lambda: deque(maxlen=WRENCH_WINDOW))
    armed: bool = False


class SimCell:
    """The MuJoCo cell. See the module docstring for which thread may call what."""

    def __init__(
        self,
        cfg: CellConfig,
        level: str = "easy",
        seed: int = 0,
        bin: str | scene.BinSpec = "yellow",  # noqa: A002 - the issue's name
        camera_height: float | None = None,
        n_objects: int | None = None,
        time_scale: float = 1.0,
        heap: list[tuple[ObjectSpec, int]] | None = None,
        drop_jitter_m: float = 0.0,
        textures: tuple[scene.Texture, ...] = (),
    ) -> None:
        """`time_scale`: simulated seconds per wall second for arm motions (0: as fast as possible).
        `heap` replaces the level's seeded heap (tests build small scenes this way). `drop_jitter_m`: every
        drop position of a heap build is moved by a seeded uniform offset of up to this (metres; 0: none):
        a 1e-9 m jitter stands in for another CPU's floating-point order (the reproducibility check).
        `bin`: one of `scene.BINS` by name, or a `scene.BinSpec` of another size or colour; `textures`:
        materials that the heap's objects may name (the dataset generator's; none in the bench)."""
        if not 0.0 <= drop_jitter_m <= 0.01:
            raise ValueError(f"drop jitter {drop_jitter_m} m is outside 0..0.01 m")
        self.drop_jitter_m = float(drop_jitter_m)
        self.cfg = cfg
        self.lock = threading.RLock()
        self.time_scale = time_scale
        self.bin: str | scene.BinSpec = bin if isinstance(bin, scene.BinSpec) else scene.bin_spec(bin).name
        self.textures = tuple(textures)
        self.camera_pose: npt.NDArray[np.float64] | None = None
        """T_world_camera set by `set_camera_pose` (None: looking straight down from `camera_height`)."""
        self.T_tool_camera: npt.NDArray[np.float64] | None = (
            scene.T_tool_wrist_camera(cfg) if cfg.calibration.mode == "eye-in-hand" else None
        )
        """The camera's true pose in the tool frame when it rides on the wrist (the cell file's
        `calibration.mode = "eye-in-hand"`: every placement of the twin moves it to T_world_tool
        T_tool_camera); None: the fixed camera above the bin (the default)."""
        self.camera_height = float(camera_height if camera_height is not None else cfg.camera.height_m)
        if not 0.3 <= self.camera_height <= 2.5:
            raise ValueError(f"camera height {self.camera_height} m is outside 0.3..2.5 m")
        self.cup = cup_spec(cfg.gripper.cup, cfg.grasp.cup_radius_m)
        self.break_rule = BreakRule(self.cup, cfg.gripper.vacuum_kpa)
        self.trays = np.array([p[:2] for p in scene.tray_places(cfg)], dtype=float)
        self.T_world_base = cfg.robot.T_world_base()
        self.tool = kinematics.tool_matrix(cfg.robot.tool_offset_m)
        self.q = np.asarray(cfg.robot.home_q, dtype=float)
        self.renderer: mujoco.Renderer | None = None
        self._renderers: list[mujoco.Renderer] = []
        weakref.finalize(self, _close_renderers, self._renderers)
        self.camera = SimCamera(self)
        self.arm = SimArm(self)
        self.gripper = SimGripper(self)
        self.last_break: BreakReason | None = None
        self.last_break_wrench: npt.NDArray[np.float64] | None = None
        """The averaged cup-frame wrench (f, tau) that broke the last hold (`_weld_wrench`)."""
        self.last_break_contacts: dict[str, float] = {}
        """What touched the part when its hold broke (`_touching`)."""
        self.board_mount: str | None = None
        """Where the calibration board is: "tool" (held by the tool), "floor" (on the bin floor) or None."""
        self.build_s = 0.0
        self.reset(level, seed, n_objects=n_objects, heap=heap)

    # ---- building -------------------------------------------------------------------------------------
    def reset(
        self,
        level: str = "easy",
        seed: int = 0,
        bin: str | None = None,  # noqa: A002
        n_objects: int | None = None,
        heap: list[tuple[ObjectSpec, int]] | None = None,
    ) -> None:
        """Build a new heap (level, seed) and drop it in waves. Any thread; waits for a running motion."""
        self.arm.stop()
        with self.lock:
            t0 = time.perf_counter()
            level_def(level)
            self.level, self.seed = level, seed
            if bin is not None:
                self.bin = scene.bin_spec(bin).name
            self.heap = heap if heap is not None else make_heap(level, seed, n_objects)
            self.specs = [s for s, _ in self.heap]
            xml = scene.build_xml(self.cfg, self.bin, self.specs, self.camera_height, self.textures)
            self.m = mujoco.MjModel.from_xml_string(xml, scene.assets(self.cfg))
            self.d = mujoco.MjData(self.m)
            self._index()
            self.rng = np.random.default_rng([seed, 7])
            self._light()
            if self.camera_pose is not None:
                self.set_camera_pose(self.camera_pose)
            _close_renderers(self._renderers)
            model = self.m
            self.renderer = _on_gl(lambda: mujoco.Renderer(model, scene.IMAGE_HEIGHT, scene.IMAGE_WIDTH))
            self._renderers.append(self.renderer)
            self.suction = _Suction()
            self.delivered: list[int] = []
            """Ids of the objects that reached a place location (in order): carried there by `pick`, or
            found resting on a tray by `sweep_released` after the executor's release."""
            self.last_break = None
            self.last_break_wrench = None
            self.last_break_contacts = {}
            self.q = np.asarray(self.cfg.robot.home_q, dtype=float)
            self._set_twin(self.q)
            mujoco.mj_forward(self.m, self.d)
            self._drop_waves()
            # During picks, islands of parts at rest sleep (MuJoCo's sleeping: a contact with a moving body,
            # the weld, a force or a pose set wakes a whole island): a heap the arm does not touch costs
            # nothing to step. The build above runs without it.
            self.m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
            self.m.opt.sleep_tolerance = SLEEP_SPEED
            self.build_s = time.perf_counter() - t0

    def _index(self) -> None:
        m = self.m
        n = len(self.specs)
        self.obj_body = np.array([m.body(f"obj{i}").id for i in range(n)], dtype=int)
        self.obj_qpos = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self.obj_body], dtype=int)
        self.obj_dof = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self.obj_body], dtype=int)
        self.body_to_obj = np.zeros(m.nbody, dtype=int)
        self.body_to_obj[self.obj_body] = np.arange(1, n + 1)
        self.geom_to_obj = self.body_to_obj[m.geom_bodyid].astype(np.uint16)
        self.cup_body = m.body("cup").id
        self.cup_mocap = m.body_mocapid[self.cup_body]
        self.twin_mocap = [m.body_mocapid[m.body("ur_base").id]] + [
            m.body_mocapid[m.body(f"ur_link{i}").id] for i in range(1, 7)
        ]
        self.weld = m.equality("suction").id
        self.cam_id = m.camera("rgbd").id
        self.board_mocap = m.body_mocapid[m.body("calib_board").id]
        self.active = np.zeros(n, dtype=bool)
        self.obj_hull = [self._geom_points(m, int(b)) for b in self.obj_body]

    def _light(self) -> None:
        """Lighting variation per heap: key light direction and intensity."""
        li = self.m.light("key").id
        self.m.light_dir[li] = np.array([*self.rng.uniform(-0.35, 0.35, 2), -1.0])
        self.m.light_diffuse[li] = np.full(3, self.rng.uniform(0.45, 0.75))

    def _park(self, i: int) -> None:
        qa, da = self.obj_qpos[i], self.obj_dof[i]
        self.d.qpos[qa : qa + 3] = scene.park_position(i)
        self.d.qpos[qa + 3 : qa + 7] = (1.0, 0.0, 0.0, 0.0)
        self.d.qvel[da : da + 6] = 0.0
        self.m.body_gravcomp[self.obj_body[i]] = 1.0
        self.active[i] = False

    def _drop_waves(self) -> None:
        """Build the heap: the level's waves in order, every object released from just above the heap under
        its footprint, inside the walls, with speeds capped (build only). Objects that land on the bare floor
        are released BUILD_BATCH at a time (EASY's grid: the whole layer at once), those that land on the heap
        one at a time; each release settles before the next. Then an uncapped settle. Parts that left the bin
        are parked: they are not part of the heap (`remaining_objects()`)."""
        lv = level_def(self.level)
        lx, ly, _ = scene.bin_spec(self.bin).inner
        rng = np.random.default_rng([self.seed, 11])
        jitter = np.random.default_rng([self.seed, 13])
        for wave in sorted({w for _, w in self.heap}):
            idx = [i for i, (_, w) in enumerate(self.heap) if w == wave]
            grid = lv.layout == "grid" and wave == 0
            cells = self._grid_cells(len(idx), lx, ly, rng) if grid else None
            pending = 0
            for k, i in enumerate(idx):
                pos, quat, base = self._drop_pose(i, rng, cells[k] if cells is not None else None)
                if self.drop_jitter_m > 0:
                    pos = pos + jitter.uniform(-self.drop_jitter_m, self.drop_jitter_m, 3)
                qa = self.obj_qpos[i]
                self.d.qpos[qa : qa + 3] = pos
                self.d.qpos[qa + 3 : qa + 7] = quat
                self.d.qvel[self.obj_dof[i] : self.obj_dof[i] + 6] = 0.0
                self.m.body_gravcomp[self.obj_body[i]] = 0.0
                self.active[i] = True
                mujoco.mj_kinematics(self.m, self.d)  # the next drop's rays see this object
                pending += 1
                last = k == len(idx) - 1
                on_floor = base <= BUILD_CLEARANCE_M + 1e-6
                if last or not on_floor or (not grid and pending >= BUILD_BATCH):
                    self._settle(BUILD_SETTLE_S, 0.1, 0.02, speed_cap=BUILD_SPEED_CAP, building=True)
                    pending = 0
        self._settle(3.0, 0.1, rest_speed=BUILD_REST_SPEED, building=True)
        mujoco.mj_forward(self.m, self.d)

    def _drop_pose(
        self, i: int, rng: np.random.Generator, cell: npt.NDArray[np.float64] | None = None
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]:
        """Where object i is released: (position, quaternion wxyz, height of its lowest point). A random
        orientation (for a grid `cell`:
        a resting pose with a random yaw), its bounding box in that pose BUILD_WALL_MARGIN_M inside the walls,
        its lowest point BUILD_CLEARANCE_M above the highest point of the heap or floor under that box. Of
        BUILD_TRIES random poses the one released lowest wins. On a grid the first try is the cell; up to
        BUILD_FLOOR_TRIES - 1 more (random places and yaws) are made only while the object would overlap a
        neighbour: one layer where the floor has room."""
        lx, ly, _ = scene.bin_spec(self.bin).inner
        best: tuple[float, npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None
        for k in range(BUILD_TRIES if cell is None else BUILD_FLOOR_TRIES):
            if cell is not None:
                quat = self._flat_quat(self.specs[i], rng)
            else:
                quat = Rotation.random(random_state=rng.integers(1 << 31)).as_quat(scalar_first=True)
            lo, hi = self._extent(i, Rotation.from_quat(quat, scalar_first=True).as_matrix())
            half, mid = (hi - lo)[:2] / 2, (hi + lo)[:2] / 2
            free = np.maximum(0.0, np.array([lx, ly]) / 2 - BUILD_WALL_MARGIN_M - half)
            centre = np.clip(cell, -free, free) if cell is not None and k == 0 else rng.uniform(-free, free)
            base = max(0.0, self._local_top(centre - half, centre + half)) + BUILD_CLEARANCE_M
            if best is None or base < best[0]:
                best = (base, np.array([*(centre - mid), base - lo[2]]), quat)
            if cell is not None and base <= BUILD_CLEARANCE_M + 1e-6:
                break  # on the floor
        assert best is not None
        return best[1], best[2], best[0]

    def _extent(
        self, i: int, rot: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Object i's axis-aligned bounding box when rotated by `rot` (3x3): (lo, hi) relative to its body
        origin, (3,) each, from its geoms' bounding points."""
        pts, rad = self.obj_hull[i]
        w = pts @ rot.T
        return (w - rad[:, None]).min(axis=0), (w + rad[:, None]).max(axis=0)

    def _local_top(self, lo: npt.NDArray[np.float64], hi: npt.NDArray[np.float64]) -> float:
        """The highest point of the floor, walls and objects in the bin under the xy box [lo, hi], metres
        (a 5 x 5 grid of rays straight down; parked objects are far away, the cup and twin are not hit)."""
        gid = np.zeros(1, np.int32)
        top0 = scene.bin_spec(self.bin).inner[2] + 1.0
        top = -math.inf
        down = np.array([0.0, 0.0, -1.0])
        for x in np.linspace(lo[0], hi[0], 5):
            for y in np.linspace(lo[1], hi[1], 5):
                dist = mujoco.mj_ray(
                    self.m, self.d, np.array([x, y, top0]), down, _BUILD_RAY_GROUPS, 1, -1, gid
                )
                if dist >= 0:
                    top = max(top, top0 - dist)
        return top

    @staticmethod
    def _geom_points(m: mujoco.MjModel, body: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Points (body frame, (K, 3)) and radii (K,) whose spheres bound the body's geoms: box corners,
        cylinder rims (24 points each, within 0.9 % of the radius), sphere and capsule centres with their
        radius, mesh vertices."""
        pts, rad = [], []
        for g in range(m.body_geomadr[body], m.body_geomadr[body] + m.body_geomnum[body]):
            t, s = m.geom_type[g], m.geom_size[g]
            if t == mujoco.mjtGeom.mjGEOM_BOX:
                loc = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * s
                r = np.zeros(len(loc))
            elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
                a = np.linspace(0.0, 2 * math.pi, 24, endpoint=False)
                ring = np.column_stack([s[0] * np.cos(a), s[0] * np.sin(a)])
                loc = np.vstack([np.column_stack([ring, np.full(24, z)]) for z in (-s[1], s[1])])
                r = np.zeros(len(loc))
            elif t == mujoco.mjtGeom.mjGEOM_SPHERE:
                loc, r = np.zeros((1, 3)), np.array([s[0]])
            elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
                loc, r = np.array([[0.0, 0.0, -s[1]], [0.0, 0.0, s[1]]]), np.full(2, s[0])
            elif t == mujoco.mjtGeom.mjGEOM_MESH:
                adr, num = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
                loc = m.mesh_vert[adr : adr + num].astype(float)
                r = np.zeros(len(loc))
            else:
                raise ValueError(f"object geom type {t} has no bounding points")
            rot = Rotation.from_quat(m.geom_quat[g], scalar_first=True).as_matrix()
            pts.append(m.geom_pos[g] + loc @ rot.T)
            rad.append(r)
        return np.vstack(pts), np.concatenate(rad)

    @staticmethod
    def _grid_cells(n: int, lx: float, ly: float, rng: np.random.Generator) -> list[npt.NDArray[np.float64]]:
        cols = math.ceil(math.sqrt(n * lx / ly))
        rows = math.ceil(n / cols)
        cx, cy = lx / cols, ly / rows
        cells = [
            np.array([-lx / 2 + cx * (c + 0.5), -ly / 2 + cy * (r + 0.5)])
            for r in range(rows)
            for c in range(cols)
        ]
        order = rng.permutation(len(cells))[:n]
        return [cells[j] + rng.uniform(-0.15, 0.15, 2) * (cx, cy) for j in order]

    @staticmethod
    def _flat_quat(spec: ObjectSpec, rng: np.random.Generator) -> npt.NDArray[np.float64]:
        yaw = Rotation.from_euler("z", rng.uniform(0, math.pi))
        if spec.shape == "cylinder" and rng.random() < 0.4:
            yaw = yaw * Rotation.from_euler("x", math.pi / 2)  # a can lying on its side
        return yaw.as_quat(scalar_first=True)

    def _settle(
        self,
        max_s: float,
        min_s: float = 0.3,
        rest_speed: float = 0.03,
        speed_cap: float | None = None,
        building: bool = False,
    ) -> None:
        """Step until the active objects rest (speed < `rest_speed`, m/s) or `max_s` passed. `speed_cap`
        (the heap build only): after every step, an object faster than this is slowed to it (m/s).
        `building`: objects outside the bin do not count for the rest test, and are parked at the end."""
        steps, chunk = 0, 50
        lin = self.obj_dof[np.flatnonzero(self.active)][:, None] + np.arange(3)[None, :]
        while steps * scene.TIMESTEP < max_s:
            if speed_cap is None:
                self._step(chunk)
            else:
                for _ in range(chunk):
                    self._step(1)
                    v = self.d.qvel[lin]
                    speed = np.linalg.norm(v, axis=1, keepdims=True)
                    self.d.qvel[lin] = v * np.minimum(1.0, speed_cap / np.maximum(speed, 1e-12))
            steps += chunk
            if steps * scene.TIMESTEP >= min_s and self._max_speed(in_bin_only=building) < rest_speed:
                break
        if building:
            for i in range(len(self.specs)):  # a part that left the bin is not part of the heap
                if self.active[i] and not self._in_bin(i):
                    self._park(i)

    def _max_speed(self, in_bin_only: bool = False) -> float:
        """The fastest active object's speed, m/s; `in_bin_only`: of those in the bin (a part that fell out
        and rolls on the table does not keep a heap build waiting)."""
        idx = np.flatnonzero(self.active)
        if in_bin_only:
            idx = np.array([i for i in idx if self._in_bin(int(i))], dtype=int)
        if len(idx) == 0:
            return 0.0
        dofs = self.obj_dof[idx][:, None] + np.arange(3)[None, :]
        return float(np.max(np.linalg.norm(self.d.qvel[dofs], axis=1)))

    def _in_bin(self, i: int) -> bool:
        lx, ly, h = scene.bin_spec(self.bin).inner
        p = self.d.xpos[self.obj_body[i]]
        return bool(abs(p[0]) <= lx / 2 and abs(p[1]) <= ly / 2 and -0.02 <= p[2] <= h + 0.3)

    # ---- physics and suction ----------------------------------------------------------------------------
    def _step(self, n: int) -> None:
        """Advance physics n steps; with the weld on, apply the break rule each step (lock held)."""
        for _ in range(n):
            mujoco.mj_step(self.m, self.d)
            if self.d.eq_active[self.weld]:
                self._check_suction()

    def _weld_wrench(self) -> npt.NDArray[np.float64]:
        """The wrench the cup applies to the held object at the cup tip, cup frame, (6,): f (N), tau (N m)."""
        d, m = self.d, self.m
        rows = (d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (d.efc_id == self.weld)
        vec = np.where(rows, d.efc_force, 0.0)
        qfrc = np.zeros(m.nv)
        mujoco.mj_mulJacTVec(m, d, qfrc, vec)
        da = m.jnt_dofadr[m.body_jntadr[self.suction.body]]
        r_obj = d.xmat[self.suction.body].reshape(3, 3)
        force = qfrc[da : da + 3]
        torque = r_obj @ qfrc[da + 3 : da + 6]
        tip = d.mocap_pos[self.cup_mocap]
        torque_tip = torque + np.cross(d.xpos[self.suction.body] - tip, force)
        r_cup = d.xmat[self.cup_body].reshape(3, 3)
        return np.concatenate([r_cup.T @ force, r_cup.T @ torque_tip])

    def _check_suction(self) -> None:
        s = self.suction
        if not s.armed:
            rose = self.d.xpos[s.body, 2] - s.obj_z0 > RISE_OBJECT_M
            cup_rose = self.d.mocap_pos[self.cup_mocap, 2] - s.cup_z0 > RISE_CUP_M
            s.armed = bool(rose or cup_rose)
            if not s.armed:
                return  # the switch-on transient and the pre-load never enter the average
        s.wrenches.append(self._weld_wrench())
        if len(s.wrenches) < WRENCH_WINDOW:
            return
        mean = np.mean(np.array(s.wrenches), axis=0)
        reason = self.break_rule.violated(mean)
        if reason is not None:
            self.d.eq_active[self.weld] = 0
            self.last_break = reason
            self.last_break_wrench = mean
            self.last_break_contacts = self._touching(s.body)
            self.gripper._lost = True

    def _touching(self, body: int) -> dict[str, float]:
        """What touches `body` now: "object", "cup" or the world's geom ("bin_wall", "bin_floor", ...) -> the
        sum of the contacts' normal forces, newtons (the break record's: what held a lost part back)."""
        m, d = self.m, self.d
        out: dict[str, float] = {}
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            if body not in (b1, b2):
                continue
            other = b2 if b1 == body else b1
            theirs = c.geom2 if b1 == body else c.geom1
            if self.body_to_obj[other]:
                kind = "object"
            elif other == self.cup_body:
                kind = "cup"
            else:  # the world's geoms by name: bin_floor, bin_wall (bin_wall_px, ...), table, tray (tray0)
                kind = "_".join((m.geom(theirs).name or "world").split("_")[:2]).rstrip("0123456789")
            mujoco.mj_contactForce(m, d, i, f6)
            out[kind] = round(out.get(kind, 0.0) + float(abs(f6[0])), 2)
        return out

    def seal_test(self, point: npt.ArrayLike, normal: npt.ArrayLike) -> SealResult:
        """The analytic seal test at a world point and outward normal (any thread)."""
        with self.lock:
            return cup_seal(self.m, self.d, point, normal, self.cup)

    def _set_cup(self, pos: npt.NDArray[np.float64], rot: npt.NDArray[np.float64]) -> None:
        self.d.mocap_pos[self.cup_mocap] = pos
        self.d.mocap_quat[self.cup_mocap] = _quat(rot)

    def _cup_pose(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        q = self.d.mocap_quat[self.cup_mocap]
        return self.d.mocap_pos[self.cup_mocap].copy(), Rotation.from_quat(q, scalar_first=True).as_matrix()

    def _weld_on(self, body: int) -> None:
        """Switch the dormant weld on between the cup and `body` at their current relative pose."""
        m, d, e = self.m, self.d, self.weld
        mujoco.mj_forward(m, d)
        p_cup, r_cup = self._cup_pose()
        q_cup = Rotation.from_matrix(r_cup)
        q_obj = Rotation.from_quat(d.xquat[body], scalar_first=True)
        m.eq_obj2id[e] = body
        m.eq_data[e, 0:3] = 0.0
        m.eq_data[e, 3:6] = r_cup.T @ (d.xpos[body] - p_cup)
        m.eq_data[e, 6:10] = (q_cup.inv() * q_obj).as_quat(scalar_first=True)
        m.eq_data[e, 10] = 1.0
        d.eq_active[e] = 1
        self.suction = _Suction(body=body, obj_z0=float(d.xpos[body, 2]), cup_z0=float(p_cup[2]))
        self.last_break = None

    def _weld_off(self) -> None:
        self.d.eq_active[self.weld] = 0

    @property
    def holding(self) -> int:
        """Object id (1-based) held by the weld now, 0: none."""
        with self.lock:
            return int(self.body_to_obj[self.suction.body]) if self.d.eq_active[self.weld] else 0

    # ---- the arm twin ---------------------------------------------------------------------------------
    def _set_twin(self, q: npt.NDArray[np.float64]) -> None:
        """Place the twin's links from the DH frames, the cup at the TCP, and what rides on the tool (the
        board on it, the wrist camera). Caller holds the lock."""
        base = self.T_world_base
        frames = [base @ f for f in kinematics.link_frames(q)]
        for mocap, f in zip(self.twin_mocap[1:], frames, strict=True):
            self.d.mocap_pos[mocap] = f[:3, 3]
            self.d.mocap_quat[mocap] = _quat(f[:3, :3])
        self.d.mocap_pos[self.twin_mocap[0]] = base[:3, 3]
        self.d.mocap_quat[self.twin_mocap[0]] = _quat(base[:3, :3])
        tcp = frames[-1] @ self.tool
        self._set_cup(tcp[:3, 3], tcp[:3, :3])
        if self.board_mount == "tool":
            self._set_board(tcp @ scene.T_tool_plate(self.cfg))
        if self.T_tool_camera is not None:
            self.set_camera_pose(tcp @ self.T_tool_camera)
        self.q = np.array(q, dtype=float)

    def _set_board(self, plate: npt.NDArray[np.float64]) -> None:
        self.d.mocap_pos[self.board_mocap] = plate[:3, 3]
        self.d.mocap_quat[self.board_mocap] = Rotation.from_matrix(plate[:3, :3]).as_quat(scalar_first=True)

    def show_arm_at(self, q: npt.ArrayLike) -> None:
        """Place the twin (and a board or a camera on its tool) at joints `q` (6,) without simulating a
        motion: the simulated camera then sees where another arm (the fake-ur emulator's) holds the board,
        or sees from where that arm holds the camera. Any thread; no arm motion may run."""
        with self.lock:
            self._set_twin(np.asarray(q, float))
            mujoco.mj_forward(self.m, self.d)

    def mount_board(self, where: str | None) -> None:
        """Put the ChArUco plate on the tool ("tool", eye-to-hand), on the bin floor ("floor", eye-in-hand)
        or away (None). Any thread; no arm motion may run."""
        with self.lock:
            self.board_mount = where
            if where == "floor":
                self._set_board(translation((0.0, 0.0, scene.BOARD_HALF_THICKNESS_M)))
            elif where is None:
                self._set_board(translation(scene.BOARD_PARK))
            self._set_twin(self.q)
            mujoco.mj_forward(self.m, self.d)

    def T_world_board(self) -> npt.NDArray[np.float64]:  # noqa: N802
        """The board's true pose in the world (OpenCV board frame), 4x4 (any thread)."""
        with self.lock:
            plate = np.eye(4)
            plate[:3, :3] = Rotation.from_quat(
                self.d.mocap_quat[self.board_mocap], scalar_first=True
            ).as_matrix()
            plate[:3, 3] = self.d.mocap_pos[self.board_mocap]
        return plate @ scene.T_plate_board(self.cfg)

    def joint_states(self) -> npt.NDArray[np.float64]:
        """The twin's joint angles, (6,), radians (any thread)."""
        with self.lock:
            return self.q.copy()

    # ---- scene queries --------------------------------------------------------------------------------
    def remaining_objects(self) -> list[int]:
        """Ids (1-based, as in masks.png) of the objects still in the bin (any thread)."""
        with self.lock:
            return [i + 1 for i in range(len(self.specs)) if self.active[i] and self._in_bin(i)]

    def take_out(self, object_ids: list[int], settle_s: float = 0.6) -> None:
        """Park the objects (1-based ids) as if picked, let the heap settle for up to `settle_s` and park
        what left the bin: a partly emptied heap (the dataset generator's). Caller's thread, no arm motion
        running (it holds the lock throughout)."""
        with self.lock:
            for oid in object_ids:
                self._park(oid - 1)
            self._settle(max_s=settle_s, min_s=0.1, building=True)
            mujoco.mj_forward(self.m, self.d)

    def sim_time(self) -> float:
        """The physics clock, simulated seconds (any thread)."""
        with self.lock:
            return float(self.d.time)

    def seal_object(self, res: SealResult | None) -> int:
        """The object (1-based id) under a seal test's centre, 0: none (any thread)."""
        return int(self.body_to_obj[res.body]) if res is not None and res.body >= 0 else 0

    def sweep_released(self) -> tuple[list[int], list[int]]:
        """After a pick (caller's thread, no arm motion running): let the parts outside the bin come to rest,
        then count those resting on a place tray as delivered (`delivered`; the tray is emptied: they are
        parked) and park the others outside the bin (knocked out, on the table or fallen off it). Returns
        (delivered, knocked out) ids of this sweep."""
        with self.lock:
            out = [i for i in range(len(self.specs)) if self.active[i] and not self._in_bin(i)]
            if out:
                self._settle(max_s=1.5, min_s=0.0)
            delivered, knocked = [], []
            for i in range(len(self.specs)):
                if not self.active[i] or self._in_bin(i):
                    continue
                p = self.d.xpos[self.obj_body[i]]
                on_tray = bool(
                    np.any(np.all(np.abs(self.trays - p[:2]) <= scene.TRAY_HALF_M, axis=1)) and p[2] < 0.2
                )
                (delivered if on_tray else knocked).append(i + 1)
                self._park(i)
            self.delivered += delivered
            return delivered, knocked

    def workspace(self) -> WorkspaceConfig:
        """The pipeline's workspace box for this cell's bin (the yellow bin matches the defaults)."""
        lx, ly, h = scene.bin_spec(self.bin).inner
        ws = copy.deepcopy(self.cfg.workspace)
        ws.min = (-lx / 2, -ly / 2, -0.01)
        ws.max = (lx / 2, ly / 2, max(0.3, h + 0.1))
        return ws

    def object_coms(self) -> npt.NDArray[np.float64]:
        """World position of every object's centre of mass, (n, 3), row i = object i + 1 (any thread)."""
        with self.lock:
            return self.d.xipos[self.obj_body].copy()

    def object_info(self, object_id: int) -> dict[str, Any]:
        """Ground truth of one object (1-based id)."""
        return self.specs[object_id - 1].ground_truth()

    # ---- rendering ------------------------------------------------------------------------------------
    def intrinsics(self) -> Intrinsics:
        f = (scene.IMAGE_HEIGHT / 2) / math.tan(math.radians(scene.CAMERA_FOVY_DEG) / 2)
        return Intrinsics(
            scene.IMAGE_WIDTH,
            scene.IMAGE_HEIGHT,
            f,
            f,
            scene.IMAGE_WIDTH / 2 - 0.5,
            scene.IMAGE_HEIGHT / 2 - 0.5,
        )

    def T_world_camera(self) -> npt.NDArray[np.float64]:  # noqa: N802 - the frame format's name
        """Camera pose in the world, OpenCV axes (x right, y down, z forward), 4x4."""
        if self.camera_pose is not None:
            return self.camera_pose.copy()
        t = np.eye(4)
        t[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
        t[:3, 3] = (0.0, 0.0, self.camera_height)
        return t

    def set_camera_pose(self, T_world_camera: npt.ArrayLike) -> None:  # noqa: N803 - the frame format's name
        """Move the RGB-D camera to `T_world_camera` (4x4, OpenCV axes), e.g. a higher or tilted view (the
        dataset generator's); kept across `reset`. Any thread. The bench's camera looks straight down from
        `camera_height`; a wrist camera (`T_tool_camera`) is moved here with the twin, over any pose set."""
        t = np.asarray(T_world_camera, dtype=np.float64)
        rot = t[:3, :3]
        # MuJoCo's camera looks along its -z with y up: OpenCV's x, -y, -z.
        mj = np.column_stack([rot[:, 0], -rot[:, 1], -rot[:, 2]])
        with self.lock:
            self.m.cam_pos[self.cam_id] = t[:3, 3]
            self.m.cam_quat[self.cam_id] = Rotation.from_matrix(mj).as_quat(scalar_first=True)
            # The camera hangs from the world body, whose kinematics MuJoCo's sleeping (on after the build)
            # no longer recomputes in mj_forward: the rendered pose is written here as well.
            self.d.cam_xpos[self.cam_id] = t[:3, 3]
            self.d.cam_xmat[self.cam_id] = mj.ravel()
            self.camera_pose = t.copy()

    def render(self, noise: bool = True, sensor: SensorModel | None = None) -> Frame:
        """One RGB-D frame with ground truth (any thread): masks of the visible objects, objects.json.
        `sensor`: the noise model when `noise` (default: the bench's `SensorModel()`)."""
        with self.lock:
            r = self.renderer
            assert r is not None
            mujoco.mj_forward(self.m, self.d)
            rgb, depth, seg = _on_gl(lambda: _render_three(r, self.d, self.cam_id))
            ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
            masks = np.where(ids >= 0, self.geom_to_obj[np.clip(ids, 0, None)], 0).astype(np.uint16)
            rng = np.random.default_rng(self.rng.integers(1 << 31))
            sim_time = float(self.d.time)
            tcp = self.T_world_base @ kinematics.forward(self.q, self.tool)
            present = np.unique(masks)
            objects = {}
            for oid in present[present > 0]:
                info = self.object_info(int(oid))
                i = int(oid) - 1
                info["position"] = [round(float(x), 4) for x in self.d.xpos[self.obj_body[i]]]
                info["visible_px"] = int(np.count_nonzero(masks == oid))
                objects[str(int(oid))] = info
        if noise:
            rgb, depth = self._sensor_noise(rgb, depth, rng, sensor or SensorModel())
        meta = {"source": "sim", "level": self.level, "seed": self.seed, "bin": scene.bin_spec(self.bin).name}
        meta.update(timestamp_s=sim_time, received_monotonic=time.monotonic())
        # The pose the cell file believes when set, else the simulator's true one: camera.T_base_camera for
        # the fixed camera; for the wrist camera camera.T_tool_camera at the arm's pose of this capture.
        pose = self.cfg.T_world_camera()
        if self.T_tool_camera is not None:
            believed = self.cfg.camera.T_tool_camera
            pose = tcp @ np.asarray(believed, dtype=np.float64) if believed else None
        return Frame(
            rgb,
            depth,
            self.intrinsics(),
            self.T_world_camera() if pose is None else pose,
            masks,
            objects,
            meta,
        )

    @staticmethod
    def _sensor_noise(
        rgb: npt.NDArray[np.uint8], depth: npt.NDArray[np.float32], rng: np.random.Generator, sm: SensorModel
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
        """ToF-like depth (noise ~ z^2, holes at depth edges and on dark surfaces) and an RGB gain."""
        z = depth
        kernel = np.ones((sm.edge_window_px, sm.edge_window_px), np.uint8)
        jump = cv2.dilate(z, kernel) - cv2.erode(z, kernel)
        edge = jump > sm.edge_jump_m + 0.01 * z
        luma = rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
        dark = luma < sm.dark_luma
        u = rng.random(z.shape, dtype=np.float32)
        holes = (edge & (u < sm.edge_drop_p)) | (dark & (u < sm.dark_drop_p)) | (z < MIN_RANGE_M)
        sigma = sm.sigma_a + sm.sigma_b * z * z
        noisy = z + sigma * rng.standard_normal(z.shape, dtype=np.float32)
        noisy[holes] = 0.0
        gain = rng.uniform(*sm.gain) * rng.uniform(1.0 - sm.tint, 1.0 + sm.tint, 3)
        col = rgb.astype(np.float32) * gain.astype(np.float32) + rng.normal(
            0.0, sm.pixel_sigma, rgb.shape
        ).astype(np.float32)
        if sm.bright_drop_p > 0 or sm.speckle_p > 0:  # extra hole models, drawn after the bench's draws
            v = rng.random(z.shape, dtype=np.float32)
            noisy[((luma >= 245) & (v < sm.bright_drop_p)) | (v > 1.0 - sm.speckle_p)] = 0.0
        return np.clip(col, 0, 255).astype(np.uint8), noisy.astype(np.float32)

    # ---- the direct pick routine (the physics tests; the bench picks through the executor) -----------------
    def pick(
        self, point: npt.ArrayLike, normal: npt.ArrayLike, place: npt.ArrayLike | None = None
    ) -> PickOutcome:
        """Execute one suction pick with the cup moved kinematically (caller's thread, no arm motion running):
        the tests of what the suction physics guarantees use it; the bench and the dashboard pick through the
        executor on `SimArm` / `SimGripper`.

        Approach along -normal to the first touch, seal test, weld, minimum-jerk lift of `robot.lift_m`,
        transfer to `place` (world, (3,); default: the object's category's place location), release. The
        same suction physics as the executor's path; the twin stays where it is.
        """
        n = np.asarray(normal, dtype=float)
        n = n / np.linalg.norm(n)
        with self.lock:
            if n[2] < math.cos(math.radians(self.cfg.robot.max_tilt_deg)) - 1e-9:
                return PickOutcome(False, "unreachable")
            seal = self.seal_test(point, n)
            oid = int(self.body_to_obj[seal.body]) if seal.body >= 0 else 0
            if not seal.sealed:
                if oid:
                    self._nudge(seal.body, seal.contact, -n)
                return PickOutcome(False, seal.reason, oid, seal.score)
            rot = approach_rotation(-n)
            self._set_cup(seal.contact, rot)
            self._weld_on(seal.body)
            lift = self.cfg.robot.lift_m
            start = seal.contact.copy()
            if not self._move_cup(
                lambda s: start + np.array([0.0, 0.0, lift * min_jerk(s)]), rot, min_jerk_duration(lift)
            ):
                return self._lost(oid, seal.score)
            up = start + np.array([0.0, 0.0, lift])
            if place is None:
                cat = self.specs[oid - 1].category
                place = next(
                    (c.place for c in self.cfg.vocabulary.categories if c.name == cat), (0.0, -0.45, 0.15)
                )
            # Clear the bin's walls with the object hanging below the cup, then cross to the place location.
            hang = float(up[2] - self.d.xpos[seal.body, 2]) + 0.5 * float(
                np.linalg.norm(self.specs[oid - 1].size_m)
            )
            safe = max(float(up[2]), scene.bin_spec(self.bin).inner[2] + hang + 0.03, float(place[2]) + hang)
            above = np.array([up[0], up[1], safe])
            dest = np.array([place[0], place[1], safe])
            for a, b in ((up, above), (above, dest)):
                dur = min_jerk_duration(float(np.linalg.norm(b - a)))
                if not self._move_cup(lambda s, a=a, b=b: a + (b - a) * min_jerk(s), rot, dur):
                    return self._lost(oid, seal.score)
            self._weld_off()
            self._park(oid - 1)
            self.delivered.append(oid)
            self._set_cup(np.array([0.0, 0.0, 0.6]), approach_rotation(np.array([0.0, 0.0, -1.0])))
            return PickOutcome(True, "ok", oid, seal.score, lift)

    def _nudge(self, body: int, contact: npt.NDArray[np.float64], push: npt.NDArray[np.float64]) -> None:
        """The cup's pre-load on a part it touched without sealing: PRELOAD_N along `push` at the contact
        for PRELOAD_S, then the heap settles (a failed attempt disturbs the heap as a real one does)."""
        force = PRELOAD_N * push / np.linalg.norm(push)
        self.d.xfrc_applied[body, :3] = force
        self.d.xfrc_applied[body, 3:] = np.cross(contact - self.d.xipos[body], force)
        self._step(int(round(PRELOAD_S / scene.TIMESTEP)))
        self.d.xfrc_applied[body] = 0.0
        self._settle(max_s=0.6, min_s=0.2)
        for i in range(len(self.specs)):
            if self.active[i] and not self._in_bin(i):
                self._park(i)

    def _move_cup(self, path: Any, rot: npt.NDArray[np.float64], duration: float) -> bool:
        """Drive the cup along path(s), s in [0, 1], over `duration` s; False when the grasp broke."""
        steps = max(1, int(round(duration / scene.TIMESTEP)))
        for k in range(1, steps + 1):
            self._set_cup(path(k / steps), rot)
            self._step(1)
            if not self.d.eq_active[self.weld]:
                return False
        return True

    def _lost(self, oid: int, score: float) -> PickOutcome:
        body = self.suction.body
        risen = float(self.d.xpos[body, 2] - self.suction.obj_z0) if body >= 0 else 0.0
        reason = self.last_break or "lost"
        self._set_cup(np.array([0.0, 0.0, 0.6]), approach_rotation(np.array([0.0, 0.0, -1.0])))
        self._settle(max_s=1.0, min_s=0.2)
        for i in range(len(self.specs)):
            if self.active[i] and not self._in_bin(i):
                self._park(i)
        return PickOutcome(False, reason, oid, score, risen)

    def close(self) -> None:
        """Stop the motion thread and free the renderer (any thread)."""
        self.arm.disconnect()
        with self.lock:
            _close_renderers(self._renderers)
            self.renderer = None


def render_heap(cfg: CellConfig, *args: Any, **kwargs: Any) -> tuple[Frame, WorkspaceConfig]:
    """One rendered frame (with ground truth) of a fresh `SimCell(cfg, *args, **kwargs)` (level, seed, bin,
    camera height, ...) and the workspace box of its bin; the cell is closed again. Any thread."""
    cell = SimCell(cfg, *args, **{"time_scale": 0.0, **kwargs})
    try:
        return cell.render(), cell.workspace()
    finally:
        cell.close()


def _quat(rot: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The unit quaternion (w, x, y, z) of a 3x3 rotation matrix (MuJoCo's conversion: cheap per tick)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, dtype=float).ravel())
    return q


def _render_three(r: mujoco.Renderer, d: mujoco.MjData, cam_id: int) -> tuple[Any, Any, Any]:
    """Colour, depth and segmentation of one view (on the GL thread)."""
    r.update_scene(d, camera=cam_id)
    rgb = r.render().copy()
    r.enable_depth_rendering()
    depth = r.render().astype(np.float32)
    r.disable_depth_rendering()
    r.enable_segmentation_rendering()
    seg = r.render()
    r.disable_segmentation_rendering()
    return rgb, depth, seg


def _close_renderers(renderers: list[mujoco.Renderer]) -> None:
    """Free the OSMesa contexts (also run at interpreter exit, before ctypes is torn down)."""
    while renderers:
        _on_gl(renderers.pop().close)


class _GLThread:
    """The one thread of the process that creates, uses and frees OpenGL contexts. An OSMesa context
    freed in one thread while it is still current in another (the thread that created it) crashes that
    other thread at its next GL call: a heap rebuilt on the dashboard's controller thread and a cell
    closed on the main thread did. A daemon thread, so it still serves the interpreter's exit hooks."""

    def __init__(self) -> None:
        self._q: queue.Queue[tuple[Callable[[], Any], Future[Any]]] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._start = threading.Lock()

    def call(self, fn: Callable[[], Any]) -> Any:
        if threading.current_thread() is self._thread:
            return fn()
        with self._start:
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="sim-gl", daemon=True)
                self._thread.start()
        fut: Future[Any] = Future()
        self._q.put((fn, fut))
        return fut.result()

    def _run(self) -> None:
        while True:
            fn, fut = self._q.get()
            try:
                fut.set_result(fn())
            except BaseException as e:  # noqa: BLE001 - handed to the caller
                fut.set_exception(e)


_GL = _GLThread()
_on_gl = _GL.call


class SimCamera(InProcessDevice, Camera):
    """The cell's RGB-D camera (Azure Kinect NFOV-like, 640x576). `capture()`, `health()`, `stop_delivering()`
    and `resume()`: any thread.

    `stop_delivering(reason)` stands for a camera that stopped (unplugged, frozen timestamps): `capture()`
    then raises DeviceError and `health()` says lost, as a real backend's (`robot.cameras.base`); `resume()`
    is the camera back, and the next `capture()` delivers again (a reconnect)."""

    def __init__(self, cell: SimCell) -> None:
        self.cell = cell
        self._stopped = ""
        """Why the camera stopped delivering ("" while it delivers)."""
        self._reconnects = 0

    def stop_delivering(self, reason: str = "unplugged") -> None:
        self._stopped = reason or "stopped"

    def resume(self) -> None:
        if self._stopped:
            self._stopped = ""
            self._reconnects += 1

    def health(self) -> CameraHealth:
        if not self.is_connected:
            return CameraHealth("disconnected", reconnects=self._reconnects)
        if self._stopped:
            return CameraHealth("lost", self._lost_reason(), reconnects=self._reconnects)
        return CameraHealth("ok", reconnects=self._reconnects)

    def _lost_reason(self) -> str:
        return f"camera lost: sim: {self._stopped} (reconnecting)"

    @requires_connection
    def capture(self) -> Frame:
        if self._stopped:
            raise DeviceError(self._lost_reason())
        return self.cell.render()


class SimArm(InProcessDevice, Arm):
    """The UR5e twin. Motion methods belong to the executor's thread; a move runs on the cell's motion thread.

    Poses are TCP poses `[x, y, z, rx, ry, rz]` in the robot base frame (the TCP is the cup's lip).
    """

    def __init__(self, cell: SimCell) -> None:
        self.cell = cell
        self._thread: threading.Thread | None = None
        self._cancel = threading.Event()
        self._status: MotionStatus = "idle"
        self._t = 0.0

    def disconnect(self) -> None:
        self.stop()
        super().disconnect()

    @requires_connection
    def state(self) -> ArmState:
        with self.cell.lock:
            q = self.cell.q.copy()
        return ArmState(
            q=q,
            tcp_pose=kinematics.matrix_to_pose(kinematics.forward(q, self.cell.tool)),
            moving=self._status == "moving",
            timestamp=self._t,
        )

    def motion_status(self) -> MotionStatus:
        return self._status

    def stop(self) -> None:
        self._cancel.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join()
        self._thread = None
        if self._status == "moving":
            self._status = "done"

    def inverse_kinematics(self, pose: Pose, q_near: Joints) -> Joints | None:
        flange = kinematics.pose_to_matrix(pose) @ np.linalg.inv(self.cell.tool)
        return kinematics.inverse(flange, q_near)

    def is_pose_within_safety_limits(self, pose: Pose) -> bool:
        p = np.asarray(pose, dtype=float)
        world_z = float((self.cell.T_world_base @ kinematics.pose_to_matrix(p))[2, 3])
        return bool(np.linalg.norm(p[:3]) <= 0.85 and world_z > -0.02)

    @requires_connection
    def move_j(self, q: Joints, speed: float, acceleration: float) -> None:
        q0 = self.cell.joint_states()
        q1 = np.asarray(q, dtype=float)
        dur = max(0.05, float(np.max(np.abs(q1 - q0))) / max(speed, 1e-3) * 1.5)
        self._start(lambda s: q0 + (q1 - q0) * min_jerk(s), dur)

    @requires_connection
    def move_l(self, pose: Pose, speed: float, acceleration: float) -> None:
        q0 = self.cell.joint_states()
        t0 = kinematics.forward(q0, self.cell.tool)
        t1 = kinematics.pose_to_matrix(pose)
        if self.inverse_kinematics(np.asarray(pose, dtype=float), q0) is None:
            raise DeviceError(f"move_l: pose {np.round(pose, 4).tolist()} is out of reach")
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix([t0[:3, :3], t1[:3, :3]]))
        dist = float(np.linalg.norm(t1[:3, 3] - t0[:3, 3]))
        ang = float((Rotation.from_matrix(t0[:3, :3]).inv() * Rotation.from_matrix(t1[:3, :3])).magnitude())
        dur = max(0.05, 1.5 * max(dist / max(speed, 1e-3), ang / 1.0))
        # The joints on the straight line every LINE_SAMPLE_M (or LINE_SAMPLE_RAD of turn), solved as the
        # line is followed; a tick interpolates the joints between the two samples around it.
        n = max(2, math.ceil(dist / LINE_SAMPLE_M), math.ceil(ang / LINE_SAMPLE_RAD))
        samples: list[npt.NDArray[np.float64] | None] = [q0]
        flange = np.linalg.inv(self.cell.tool)

        def sample(j: int) -> npt.NDArray[np.float64] | None:
            while len(samples) <= j and samples[-1] is not None:
                a = len(samples) / n
                m = np.eye(4)
                m[:3, :3] = slerp(a).as_matrix()
                m[:3, 3] = t0[:3, 3] + (t1[:3, 3] - t0[:3, 3]) * a
                samples.append(kinematics.inverse(m @ flange, samples[-1], max_joint_step=0.5))
            return samples[j] if j < len(samples) else None

        def q_at(s: float) -> npt.NDArray[np.float64] | None:
            x = min_jerk(s) * n
            j = min(int(x), n - 1)
            qa, qb = sample(j), sample(j + 1)
            if qa is None or qb is None:
                return None
            return qa + (qb - qa) * (x - j)

        self._start(q_at, dur)

    @requires_connection
    def move_until_contact(self, velocity: npt.NDArray[np.float64], acceleration: float) -> None:
        v = np.asarray(velocity, dtype=float)[:3]
        speed = float(np.linalg.norm(v))
        if speed <= 0:
            raise DeviceError("move_until_contact: zero velocity")
        q0 = self.cell.joint_states()
        t0 = kinematics.forward(q0, self.cell.tool)
        max_travel = 0.3
        dur = max_travel / speed
        state = {"q": q0}

        def q_at(s: float) -> npt.NDArray[np.float64] | None:
            m = t0.copy()
            m[:3, 3] = t0[:3, 3] + v * dur * s
            q = kinematics.inverse(m @ np.linalg.inv(self.cell.tool), state["q"], max_joint_step=0.5)
            if q is not None:
                state["q"] = q
            return q

        def touched() -> bool:
            pos, rot = self.cell._cup_pose()
            res = self.cell.seal_test(pos, -rot[:, 2])
            return res.body >= 0 and float(np.dot(res.contact - pos, -rot[:, 2])) >= -0.001

        self._start(q_at, dur, until=touched, fail_at_end=True)

    def _start(self, q_at: Any, duration: float, until: Any = None, fail_at_end: bool = False) -> None:
        self.stop()
        self._cancel.clear()
        self._status = "moving"
        self._thread = threading.Thread(
            target=self._run, args=(q_at, duration, until, fail_at_end), name="sim-arm-motion", daemon=True
        )
        self._thread.start()

    def _run(self, q_at: Any, duration: float, until: Any, fail_at_end: bool) -> None:
        """The motion thread: one tick sets the twin and the cup, then steps physics with the lock held."""
        cell = self.cell
        ticks = max(1, int(math.ceil(duration / TICK_S)))
        steps = int(round(TICK_S / scene.TIMESTEP))
        wall0 = time.monotonic()
        carrying = bool(cell.holding)
        for k in range(1, ticks + 1):
            if self._cancel.is_set():
                return
            with cell.lock:
                q = q_at(k / ticks)
                if q is None:
                    self._status = "failed"
                    return
                cell._set_twin(q)
                cell._step(steps)
                self._t += TICK_S
                if until is not None and until():
                    self._status = "done"
                    return
                dropped = carrying and not cell.holding
            if dropped and cell.time_scale == 0:
                # As fast as possible has no wall time for a reaction: the arm waits at the tick where the
                # part dropped until its owner, who polls the gripper, stops it (the same heap on every run).
                if self._cancel.wait(timeout=DROP_WAIT_S):
                    return
                carrying = False
            if cell.time_scale > 0:
                lag = wall0 + k * TICK_S / cell.time_scale - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
        self._status = "failed" if fail_at_end else "done"


class SimGripper(InProcessDevice, VacuumGripper):
    """The suction cup at the twin's TCP. `grip`/`release`: the executor's thread; `state`: any thread."""

    def __init__(self, cell: SimCell) -> None:
        self.cell = cell
        self._active = False
        self._vacuum = False
        self._lost = False
        self.last_seal: SealResult | None = None

    @requires_connection
    def activate(self) -> None:
        self._active = True

    @requires_connection
    def state(self) -> GripperState:
        held = self.cell.holding
        if held:
            obj = "held"
        elif self._vacuum and self._lost:
            obj = "lost"
        else:
            obj = "none"
        extra: dict[str, Any] = {"object_id": held, "break_reason": self.cell.last_break}
        if self.last_seal is not None:
            extra["seal"] = round(self.last_seal.score, 3)
            extra["seal_reason"] = self.last_seal.reason
        why = self.cell.last_break if obj == "lost" else (self.last_seal.reason if self.last_seal else None)
        if why in IN_WORDS:
            extra["why"] = IN_WORDS[why]  # what the executor puts in a failed pick's reason
        kpa = self.cell.cfg.gripper.vacuum_kpa if held else (2.0 if self._vacuum else 0.0)
        return GripperState(self._active, self._vacuum, obj, kpa, 0, extra)  # type: ignore[arg-type]

    @requires_connection
    def grip(self) -> None:
        if not self._active:
            raise DeviceError("grip: the gripper is not activated")
        cell = self.cell
        with cell.lock:
            self._vacuum = True
            self._lost = False
            mujoco.mj_forward(cell.m, cell.d)
            pos, rot = cell._cup_pose()
            res = cell.seal_test(pos, -rot[:, 2])
            # The lip must touch the surface (within 3 mm) for the vacuum to build.
            touching = float(np.dot(res.contact - pos, -rot[:, 2])) >= -0.003
            self.last_seal = res
            if res.sealed and touching:
                cell._weld_on(res.body)

    @requires_connection
    def release(self) -> None:
        cell = self.cell
        with cell.lock:
            self._vacuum = False
            self._lost = False
            cell._weld_off()
            cell._settle(max_s=0.6, min_s=0.3)
