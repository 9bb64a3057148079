"""Configuration of the hardware and motion layer (`robot/`): the arm and its calibration, the vacuum
gripper, the camera, its hand-eye calibration and the pick executor.

Part of the typed cell configuration (`core.config`); every field's docstring is its documentation in
`cell.toml`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from core.config.perception import Vec3
from core.transforms import translation

Matrix4 = list[list[float]]
"""A 4x4 rigid transform written as four rows of four numbers."""


@dataclass
class RobotConfig:
    """The arm, its calibration in the world and the application's speed caps."""

    backend: Literal["sim", "ur5e"] = "sim"
    """sim: the simulated cell's UR5e twin; ur5e: a real UR5e (or the fake-ur emulator) through ur_rtde."""
    host: str = "127.0.0.1"
    """Controller address for ur5e."""
    base_in_world: Vec3 | Matrix4 = (0.0, -0.50, 0.0)
    """Pose of the robot base in the world frame: [x, y, z] (metres, base axes aligned with the world's) or a
    4x4 rigid transform T_world_base (rows; rotation included), as taught for the bin."""
    tool_offset_m: float = 0.12
    """Distance from the flange to the cup's lip along the tool z axis, metres."""
    max_joint_speed: float = 1.0
    """Joint-space speed cap, rad/s."""
    max_linear_speed: float = 0.25
    """Cartesian speed cap, m/s."""
    approach_speed: float = 0.05
    """Final approach speed cap, m/s."""
    joint_acceleration: float = 1.4
    """Joint-space acceleration of every moveJ, rad/s^2."""
    linear_acceleration: float = 0.5
    """Cartesian acceleration of every moveL, m/s^2."""
    max_tilt_deg: float = 35.0
    """Largest allowed tilt of the tool axis from vertical at contact."""
    max_misalignment_deg: float = 15.0
    """Largest angle between the tilt-limited tool axis and the surface normal at contact; a steeper
    surface is refused (the cup's bellows cannot seal further off its axis)."""
    approach_offset_m: float = 0.08
    """The approach pose lies this far from the contact point along the surface normal."""
    contact_press_m: float = 0.0
    """The contact pose lies this far beyond the suction point along the tool axis: the cup presses into the
    part by this much (a bellows cup takes it up within its stroke, 13 mm for the SPB1 30), so a point
    perceived a few millimetres above the true surface still brings the lip onto it. 0: at the point."""
    withdraw_m: float = 0.0
    """After the grip the cup first backs out this far along the approach line (the surface normal: a part
    on a tilted face peels off its neighbours along it), then lifts straight up. 0: straight up at once."""
    withdraw_direction: Literal["normal", "up"] = "normal"
    """Which way the slow withdrawal of `withdraw_m` goes: "normal", back along the approach line; "up",
    straight up (at the approach speed, a slow start of the lift: a part near a wall is not drawn into
    it)."""
    lift_m: float = 0.15
    """Lift height after the grip, metres."""
    carry_height_m: float = 0.35
    """World z of the cup's lip during the transfer (the lift goes at least lift_m above the contact and
    at least this high): a part hanging up to carry_height_m minus the bin's wall height below the cup clears
    the walls."""
    home_q: tuple[float, float, float, float, float, float] = (1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
    """Joint configuration the arm returns to between picks, radians."""

    def T_world_base(self) -> npt.NDArray[np.float64]:  # noqa: N802 - a transform's name
        """`base_in_world` as a 4x4 transform (a bare position has the world's axes)."""
        b = np.asarray(self.base_in_world, dtype=np.float64)
        return b.copy() if b.shape == (4, 4) else translation(b)


@dataclass
class GripperConfig:
    """The vacuum gripper."""

    backend: Literal["sim", "robotiq"] = "sim"
    """sim: the simulated suction cup; robotiq: an AirPick over the URCap socket (port 63352)."""
    host: str = "127.0.0.1"
    """Address of the Robotiq socket."""
    grip_timeout_s: float = 2.0
    """A grip not confirmed (OBJ 1 or 2) within this time fails."""
    vacuum_kpa: float = 50.0
    """Pressure difference of the vacuum, kPa (the simulated cell's holding force uses it)."""
    cup: Literal["spb1-30", "spb1-40", "rigid-ring"] = "spb1-30"
    """The simulated cell's suction cup: spb1-30, a Schmalz SPB1 30 bellows cup (Dex-Net 3.0's spring model,
    its datasheet's holding figures; docs/sim.md); spb1-40, the SPB1 40 (the same model, 41 mm, 1.7 times the
    force; set grasp.cup_radius_m = 0.0207 with it); rigid-ring, the earlier rigid ring of grasp.cup_radius_m
    (V = vacuum_kpa pi r^2, mu 0.5)."""


@dataclass
class CameraConfig:
    """The RGB-D frame source (docs/cameras.md)."""

    backend: Literal["sim", "replay", "realsense", "orbbec", "azure-kinect"] = "sim"
    """sim: the simulated cell's camera; replay: frames of a recording; realsense (pyrealsense2), orbbec
    (the `orbbec` extra, pyorbbecsdk2) or azure-kinect (the `azure-kinect` extra, pyk4a): a real camera."""
    height_m: float = 0.5
    """Simulated camera height above the bin floor, metres (the paper's 0.5 / 1.0 / 1.5)."""
    serial: str = ""
    """Real cameras: the serial number of the camera to open ("": the first one found)."""
    width: int = 1280
    """Real cameras: colour image width, pixels; depth is aligned to the colour image."""
    height: int = 720
    """Real cameras: colour image height, pixels."""
    fps: int = 30
    """Real cameras: frame rate of both streams."""
    depth_width: int = 0
    """Real cameras: depth stream width (0: realsense the colour size, orbbec the device's default,
    azure-kinect 640); azure-kinect and Femto depth modes by size: 640x576 NFOV unbinned, 320x288 NFOV
    binned, 512x512 WFOV binned, 1024x1024 WFOV unbinned."""
    depth_height: int = 0
    """Real cameras: depth stream height (0: with depth_width, the backend's default)."""
    preset: Literal["", "default", "hand", "high_accuracy", "high_density", "medium_density"] = ""
    """realsense: the D400 visual preset to load ("": leave the camera's own)."""
    depth_exposure_us: int = 0
    """Real cameras: depth (stereo / IR) exposure in microseconds (0: auto exposure)."""
    color_exposure_us: int = 0
    """Real cameras: colour exposure in microseconds (0: auto exposure)."""
    fill_holes_px: int = 0
    """Input preparation, any backend: fill a pixel without a depth reading from the readings in a window of
    this many pixels around it (odd; an even size is taken as the next), where enough of them exist and they
    do not straddle a depth step (`pipeline.fusion.fill_holes`; dark parts lose most of their readings on a
    ToF or stereo camera). The frame itself (and a recording of it) keeps the camera's depth. 0: off (the
    paper does none)."""
    frame_timeout_s: float = 1.0
    """Real cameras: capture() raises DeviceError ("camera lost") when no frame with advancing timestamps
    arrives within this; the next capture() reconnects."""
    max_frame_age_s: float = 0.5
    """A frame received longer ago than this is too old to act on (calibration refuses it; no plan is made on
    it)."""
    playback_file: str = ""
    """realsense: play this .db3 / .bag recording through librealsense instead of opening a live camera."""
    playback_real_time: bool = True
    """realsense playback: at the recorded pace, dropping sets a slow reader misses, as a camera does
    (true); or every set in turn, waiting for the reader (false: tests and offline checks)."""
    T_base_camera: Matrix4 = field(default_factory=list)
    """Camera pose in the robot base frame, 4x4 rows (OpenCV camera axes), as `seg2grasp calibrate --write`
    stores it; frames then carry T_world_camera = T_world_base T_base_camera. Empty: the simulator's true
    pose (sim), none for a real camera (results stay in the camera frame and no pick is planned)."""
    T_tool_camera: Matrix4 = field(default_factory=list)
    """eye-in-hand (`calibration.mode`): the wrist camera's pose in the tool (TCP) frame, 4x4 rows (OpenCV
    camera axes), as `seg2grasp calibrate --write` stores it; a rough value (a tape measure's) aims the
    calibration poses. Empty: the simulator's true mount (sim), none for a real camera."""


@dataclass
class ExecutorConfig:
    """The pick executor: approvals and picking mode."""

    approval_ttl_s: float = 60.0
    """An approval of a plan expires after this many seconds."""
    mode: Literal["manual", "automatic", "exception"] = "manual"
    """manual-approve, automatic, or approve-by-exception."""
    exception_min_score: float = 0.6
    """approve-by-exception: automatic only while the target's score is at least this."""
    exception_min_confidence: float = 0.6
    """approve-by-exception: and its label confidence is at least this."""
    clear_view_after_failure: bool = False
    """After a failed grip the arm goes back along the planned path to where the plan started (above the last
    place location) instead of waiting at the approach pose; after a part lost during the lift or the
    transfer it completes the planned move to above the place location (without descending): either way it
    ends out of the camera's view of the bin, so the next frame sees the heap (the bench sets it)."""
    forget_failures: Literal["after-attempts", "on-change"] = "after-attempts"
    """When the failure memory (`pipeline.memory`) forgets a failed point: "after-attempts", 8 attempts
    later; "on-change", once the heap around it has changed (a neighbour taken away, the part moved: the
    heights within 5 cm of the point differ from the first frame after the failure), so a part that failed
    twice stays skipped while nothing around it moves, and is tried again when something has."""


@dataclass
class CalibrationConfig:
    """Hand-eye calibration with a ChArUco board (docs/cameras.md)."""

    mode: Literal["eye-to-hand", "eye-in-hand"] = "eye-to-hand"
    """eye-to-hand: a fixed camera, the board held by the tool; eye-in-hand: the camera on the wrist, the
    board on the bin floor (the simulated cell then carries its camera on the tool)."""
    board_squares: tuple[int, int] = (7, 5)
    """ChArUco squares along x and y (7 x 5: 24 inner corners)."""
    square_m: float = 0.04
    """Side of one chessboard square as printed (measure it), metres."""
    marker_m: float = 0.03
    """Side of one ArUco marker as printed, metres."""
    dictionary: str = "DICT_5X5_100"
    """The ArUco dictionary (a cv2.aruco DICT_* name)."""
    board_in_tool: Vec3 = (0.0, -0.28, 0.01)
    """eye-to-hand: where the board's centre sits in the tool (TCP) frame, its face looking back along -z of
    the tool (up when the tool points down), metres; a rough value (only the pose generator uses it). The
    default holds it on a bracket 28 cm out, so that the wrist does not hide it from a camera above."""
    poses: int = 15
    """How many robot poses to visit (15 to 25 give about 1 mm)."""
    cone_deg: float = 30.0
    """Largest angle between the board's normal and the camera's line of sight (eye-in-hand: between the
    camera's line of sight and vertical)."""
    distance_m: float = 0.33
    """Camera to board centre distance of the generated poses, metres."""
    roll_deg: float = 45.0
    """The board (eye-in-hand: the camera) turns about the line of sight within +-this."""
    min_corners: int = 8
    """A view with fewer detected ChArUco corners is not used."""
    outlier_factor: float = 3.0
    """A pose whose residual exceeds this many times the median residual (and 1 mm / 0.2 deg) is dropped."""
    min_tcp_z_m: float = 0.15
    """No calibration move takes the TCP below this world height, at its target or along its joint-space
    path (the bin's walls, 0.12 m in the simulated cell, plus a margin), metres."""
