"""The allowed range of every number of the cell configuration, in one table.

`RANGES` maps a field's dotted name (`grasp.psi`, `vocabulary.categories.place`) to its `Range`; a tuple,
list or matrix field gives the range of each of its numbers. `core.config.cell.validate` checks every
number of a loaded file against it once (booleans never count as numbers: the loader refuses them), and
the dashboard's commands (`app.control.commands`) check the values an operator sends against the same
ranges, so the API and the cell file agree. `tests/test_config.py` fails when a numeric field has no range.

Thread: read-only data, any thread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Range:
    """A closed or half-open interval of allowed values; `why` is said after a refusal."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    why: str = ""

    def contains(self, x: float) -> bool:
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return math.isfinite(x) and above and below

    def describe(self) -> str:
        """The range as a person reads it: "positive and at most 0.1", "in [0, 37]"."""
        if self.lo == 0 and self.lo_open:
            return f"positive and {'below' if self.hi_open else 'at most'} {self.hi:g}"
        return f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"

    def problem(self, name: str, x: float) -> str:
        """'' when `x` is allowed, else one line naming `name`: "grasp.psi must lie in [0, 37], got 99"."""
        if self.contains(x):
            return ""
        verb = "must be" if self.lo == 0 and self.lo_open else "must lie"
        why = f" ({self.why})" if self.why else ""
        return f"{name} {verb} {self.describe()}, got {x:g}{why}"


def _r(lo: float, hi: float, why: str = "") -> Range:
    return Range(lo, hi, why=why)


def _pos(hi: float, why: str = "") -> Range:
    """(0, hi]: a size or a time that must not be zero."""
    return Range(0.0, hi, lo_open=True, why=why)


TWO_PI = 2 * math.pi
RANGES: dict[str, Range] = {
    # perception
    "workspace.min": _r(-5.0, 5.0),
    "workspace.max": _r(-5.0, 5.0),
    "workspace.wall_margin_m": _r(0.0, 0.2),
    "segmentation.min_area_px": _r(1, 10_000_000),
    "segmentation.depth_jump_m": _pos(1.0),
    "segmentation.concave_angle_deg": _pos(180.0),
    "segmentation.mask2former_score_threshold": _r(0.0, 1.0),
    "segmentation.cpu_threads": _r(0, 256, "0 keeps torch's own setting"),
    "filtering.hold_tilt_deg": _pos(90.0, "90 is off"),
    "filtering.wall_clearance_m": _r(0.0, 1.0, "0 turns the preference off"),
    "filtering.max_overhang": _r(0.0, 1.0, "1 turns the preference off"),
    "filtering.ransac_iterations": _r(1, 100_000),
    "filtering.ransac_tolerance_m": _pos(0.1),
    "grasp.w_theta": _r(0.0, 1000.0),
    "grasp.w_d": _r(0.0, 1000.0),
    "grasp.w_g": _r(0.0, 1000.0),
    "grasp.cup_radius_m": _r(0.003, 0.1),
    "grasp.phi_deg": _pos(90.0),
    "grasp.psi": _r(0, 37, "the cup disc has 37 samples"),
    "grasp.delta_deg": _r(0.0, 89.0),
    "grasp.candidate_stride_px": _r(1, 64),
    "grasp.max_com_offset_m": _r(0.0, 1.0, "0 turns the limit off"),
    "classification.exemplar_weight": _r(0.0, 1.0),
    "classification.min_confidence": _r(0.0, 1.0),
    "classification.top_k": _r(1, 100),
    "classification.threads": _r(1, 64),
    "classification.sim_teach_heaps": _r(1, 100),
    "vocabulary.categories.place": _r(-3.0, 3.0),
    "vocabulary.unknown_place": _r(-3.0, 3.0),
    # robot
    "camera.height_m": _pos(5.0),
    "camera.width": _r(1, 16384),
    "camera.height": _r(1, 16384),
    "camera.fps": _r(1, 1000),
    "camera.depth_width": _r(0, 16384),
    "camera.depth_height": _r(0, 16384),
    "camera.depth_exposure_us": _r(0, 10_000_000, "0 is auto exposure"),
    "camera.color_exposure_us": _r(0, 10_000_000, "0 is auto exposure"),
    "camera.fill_holes_px": _r(0, 31, "0 turns it off"),
    "camera.frame_timeout_s": _pos(60.0),
    "camera.max_frame_age_s": _pos(60.0),
    "camera.T_base_camera": _r(-10.0, 10.0),
    "camera.T_tool_camera": _r(-1.0, 1.0, "a wrist camera within 1 m of the TCP, metres"),
    "calibration.board_squares": _r(2, 50),
    "calibration.square_m": _pos(1.0),
    "calibration.marker_m": _pos(1.0),
    "calibration.board_in_tool": _r(-1.0, 1.0),
    "calibration.poses": _r(3, 200, "hand-eye solvers need 3 motions"),
    "calibration.cone_deg": Range(0.0, 80.0, hi_open=True),
    "calibration.distance_m": _pos(3.0),
    "calibration.roll_deg": _r(0.0, 180.0),
    "calibration.min_corners": _r(4, 1000),
    "calibration.outlier_factor": Range(1.0, 100.0, lo_open=True),
    "calibration.min_tcp_z_m": _r(-1.0, 3.0),
    "robot.base_in_world": _r(-10.0, 10.0),
    "robot.tool_offset_m": _r(0.0, 1.0),
    "robot.max_joint_speed": _pos(math.pi, "a UR5e joint turns at most 180 deg/s"),
    "robot.max_linear_speed": _pos(1.0, "a UR5e's tool moves at most 1 m/s"),
    "robot.approach_speed": _pos(1.0),
    "robot.joint_acceleration": _pos(40.0),
    "robot.linear_acceleration": _pos(10.0),
    "robot.max_tilt_deg": _r(0.0, 90.0),
    "robot.max_misalignment_deg": _r(0.0, 90.0),
    "robot.approach_offset_m": _r(0.0, 0.5),
    "robot.contact_press_m": _r(0.0, 0.03, "within a bellows' stroke"),
    "robot.withdraw_m": _r(0.0, 0.5, "at most robot.approach_offset_m"),
    "robot.lift_m": _r(0.0, 1.0),
    "robot.carry_height_m": _r(0.0, 2.0),
    "robot.home_q": _r(-TWO_PI, TWO_PI),
    "gripper.grip_timeout_s": _pos(60.0),
    "gripper.vacuum_kpa": _pos(100.0),
    "executor.approval_ttl_s": _pos(86400.0),
    "executor.exception_min_score": _r(0.0, 1.0),
    "executor.exception_min_confidence": _r(0.0, 1.0),
    # app
    "app.port": _r(0, 65535, "0 picks a free port"),
    "app.cloud_voxel_m": _r(0.001, 0.1),
    "app.token_ttl_s": _r(60.0, 30 * 86400.0),
    "app.login_free_attempts": _r(1, 100),
    "app.login_backoff_s": _pos(3600.0),
    "app.login_backoff_max_s": _pos(86400.0),
}
