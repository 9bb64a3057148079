"""Teaching the world frame: the bin's floor and axes measured in the robot base frame give T_world_base
(`robot.base_in_world` as a full pose, rotation included).

The world's convention (docs/cameras.md): z up, origin at the centre of the bin floor, metres; x along the
bin's length (the cell file's `workspace` box is longer in x), y = z cross x. "Up" is the base frame's +z
for a robot standing on a floor or table; a ceiling-mounted one passes `up=(0, 0, -1)`.

Two procedures, each taking its measurements in the BASE frame (a camera's are brought there by the caller
with `camera.T_base_camera`):

- `from_touched_points(p1, p2, p3)`: three corners of the bin floor touched with the TCP and read off the
  teach pendant. p1 is any floor corner, p2 the next corner along the bin's length (world x runs p1 -> p2),
  p3 the corner diagonally opposite p1; seen from above p1 -> p2 -> p3 turn left (counter-clockwise), so
  that p3 lies on the world's +y side. The origin is the midpoint of p1 and p3, z the normal of the plane
  through the three points.
- `from_floor_and_corners(plane_point, plane_normal, c1, c2, length_m, width_m)`: the floor plane (RANSAC
  on a cloud of the empty bin) and two diagonally opposite floor corners clicked in that cloud, with the
  floor's inner length (world x) and width (world y). Both clicks are projected onto the plane; the
  origin is their midpoint; x is the diagonal c1 -> c2 turned about z by atan(width / length), clockwise
  seen from above: c1 is the world's (-x, -y) corner and c2 the (+x, +y) one, so that standing at c1 and
  looking at c2, the long side leaving c1 runs to the right of the diagonal.

Each returns a `WorldFrame` (the transform and a report of how well the measurements fit a rectangle on a
level floor) or raises `UserError` with one line for measurements that cannot be a bin floor (coincident
or collinear points, a corner far from a right angle, corners off the plane, a floor facing down).

Plain numpy functions (any thread).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from core.errors import UserError

Vec = npt.NDArray[np.float64]

MIN_SIDE_M = 0.05
"""Measured corners closer together than this (metres) cannot give the axes."""
MAX_REACH_M = 3.0
"""A coordinate beyond this is not metres in any arm's base frame (a pendant shows millimetres)."""
MAX_CORNER_ERROR_DEG = 3.0
"""from_touched_points: the corner at p2 must be a right angle within this."""
MAX_TILT_DEG = 60.0
"""The floor's normal must lie within this of `up` (more: a wall, or the wrong `up`)."""
MAX_OFF_FLOOR_M = 0.02
"""from_floor_and_corners: a clicked corner farther than this from the floor plane is not on the floor."""
MAX_DIAGONAL_ERROR = 0.05
"""from_floor_and_corners: the clicked diagonal must match hypot(length, width) within this fraction."""


@dataclass(frozen=True)
class WorldFrame:
    """A taught world frame."""

    T_world_base: npt.NDArray[np.float64]  # noqa: N815 - a transform's name
    """The robot base's pose in the world, 4x4: the value of `robot.base_in_world`."""
    report: dict[str, float] = field(default_factory=dict)
    """How well the measurements fit (lengths in mm, angles in degrees); the keys depend on the procedure."""


def from_touched_points(
    p1: npt.ArrayLike, p2: npt.ArrayLike, p3: npt.ArrayLike, up: npt.ArrayLike = (0.0, 0.0, 1.0)
) -> WorldFrame:
    """The world frame from three floor corners touched with the TCP, in the base frame (metres): p1 a
    corner, p2 the next one along the bin's length, p3 the one diagonally opposite p1 (counter-clockwise
    seen from above). Report: `floor_length_mm` (p1 -> p2), `floor_width_mm` (p2 -> p3), `corner_error_deg`
    (the angle at p2 minus 90 deg), `tilt_deg` (the floor's normal from `up`)."""
    a, b, c = (_point(p, name) for p, name in ((p1, "p1"), (p2, "p2"), (p3, "p3")))
    u = _unit(_point(up, "up", reach=False), "up")
    for (q, qn), (r, rn) in (((a, "p1"), (b, "p2")), ((b, "p2"), (c, "p3")), ((a, "p1"), (c, "p3"))):
        if (gap := float(np.linalg.norm(r - q))) < MIN_SIDE_M:
            raise UserError(
                f"{qn} and {rn} are {gap * 1000:.1f} mm apart: touch corners of the floor at least "
                f"{MIN_SIDE_M * 1000:.0f} mm apart"
            )
    length, diagonal = b - a, c - a
    normal = np.cross(length, diagonal)
    spread = math.degrees(math.asin(min(1.0, np.linalg.norm(normal) / (_norm(length) * _norm(diagonal)))))
    if spread < 5.0:
        raise UserError(
            f"p1, p2 and p3 lie on one line (p3 is {spread:.1f} deg off p1 -> p2): p3 is the corner "
            "diagonally opposite p1"
        )
    z = normal / np.linalg.norm(normal)
    tilt = _angle_deg(z, u)
    if tilt > 90.0:
        raise UserError(
            f"p1 -> p2 -> p3 turn clockwise seen from above (their floor faces down, {tilt:.0f} deg from "
            "up): p3 is the corner diagonally opposite p1 on the left of p1 -> p2"
        )
    _check_tilt(tilt)
    corner = _angle_deg(a - b, c - b)
    if abs(corner - 90.0) > MAX_CORNER_ERROR_DEG:
        raise UserError(
            f"the corner at p2 is {corner:.1f} deg, not 90 within {MAX_CORNER_ERROR_DEG:g}: p1 and p2 are "
            "neighbouring corners along the bin's length, p3 the corner diagonally opposite p1"
        )
    report = {
        "floor_length_mm": round(_norm(length) * 1000.0, 1),
        "floor_width_mm": round(_norm(c - b) * 1000.0, 1),
        "corner_error_deg": round(corner - 90.0, 3),
        "tilt_deg": round(tilt, 3),
    }
    return WorldFrame(_world_from_axes(length, z, (a + c) / 2.0), report)


def from_floor_and_corners(
    plane_point: npt.ArrayLike,
    plane_normal: npt.ArrayLike,
    c1: npt.ArrayLike,
    c2: npt.ArrayLike,
    length_m: float,
    width_m: float,
    up: npt.ArrayLike = (0.0, 0.0, 1.0),
) -> WorldFrame:
    """The world frame from the floor plane (a point on it and its normal, either sign) and two diagonally
    opposite floor corners, in the base frame (metres): c1 the world's (-x, -y) corner, c2 the (+x, +y)
    one; `length_m` and `width_m` the floor's inner size along world x and y. Report: `c1_off_floor_mm`,
    `c2_off_floor_mm` (the clicks' distances from the plane, before projection), `diagonal_mm` (c1 -> c2
    on the plane), `diagonal_error_mm` (that minus hypot(length, width)), `tilt_deg` (the floor's normal
    from `up`)."""
    p0 = _point(plane_point, "the floor plane's point")
    n = _unit(_point(plane_normal, "the floor plane's normal", reach=False), "the floor plane's normal")
    u = _unit(_point(up, "up", reach=False), "up")
    q1, q2 = _point(c1, "c1"), _point(c2, "c2")
    for size, name in ((length_m, "length"), (width_m, "width")):
        if not (math.isfinite(size) and MIN_SIDE_M <= size <= MAX_REACH_M):
            raise UserError(
                f"the floor's {name} {size:g} m: give metres, between {MIN_SIDE_M:g} and {MAX_REACH_M:g}"
            )
    if float(n @ u) < 0.0:
        n = -n  # RANSAC's normal has either sign: the floor faces up
    _check_tilt(tilt := _angle_deg(n, u))
    off = []
    for q, name in ((q1, "c1"), (q2, "c2")):
        height = float((q - p0) @ n)
        if abs(height) > MAX_OFF_FLOOR_M:
            raise UserError(
                f"{name} is {abs(height) * 1000:.0f} mm {'above' if height > 0 else 'below'} the floor plane "
                f"(more than {MAX_OFF_FLOOR_M * 1000:.0f}): click the floor's corner, not the rim's"
            )
        off.append(height)
    f1, f2 = q1 - off[0] * n, q2 - off[1] * n
    diagonal = f2 - f1
    measured, expected = _norm(diagonal), math.hypot(length_m, width_m)
    if abs(measured - expected) > MAX_DIAGONAL_ERROR * expected:
        raise UserError(
            f"c1 and c2 are {measured * 1000:.0f} mm apart on the floor, but a {length_m * 1000:.0f} x "
            f"{width_m * 1000:.0f} mm floor's diagonal is {expected * 1000:.0f} mm: click two diagonally "
            "opposite floor corners, or correct the floor's size"
        )
    turn = math.atan2(width_m, length_m)
    d = diagonal / measured
    x = d * math.cos(turn) - np.cross(n, d) * math.sin(turn)  # d turned by -turn about n
    report = {
        "c1_off_floor_mm": round(off[0] * 1000.0, 2),
        "c2_off_floor_mm": round(off[1] * 1000.0, 2),
        "diagonal_mm": round(measured * 1000.0, 1),
        "diagonal_error_mm": round((measured - expected) * 1000.0, 1),
        "tilt_deg": round(tilt, 3),
    }
    return WorldFrame(_world_from_axes(x, n, (f1 + f2) / 2.0), report)


def _world_from_axes(x: Vec, z: Vec, origin: Vec) -> npt.NDArray[np.float64]:
    """T_world_base for a world whose z axis is `z`, whose x axis is `x` made normal to z, and whose origin
    is `origin`, all in the base frame."""
    z = z / np.linalg.norm(z)
    x = x - (x @ z) * z
    x = x / np.linalg.norm(x)
    t_base_world = np.eye(4)
    t_base_world[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    t_base_world[:3, 3] = origin
    t_world_base = np.eye(4)
    t_world_base[:3, :3] = t_base_world[:3, :3].T
    t_world_base[:3, 3] = -t_base_world[:3, :3].T @ origin
    return t_world_base


def _point(p: npt.ArrayLike, name: str, reach: bool = True) -> Vec:
    """A finite 3-vector (metres within MAX_REACH_M when `reach`), else a UserError naming it."""
    try:
        v = np.asarray(p, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise UserError(f"{name}: expected three numbers (x y z)") from None
    if v.shape != (3,):
        raise UserError(f"{name}: expected three numbers (x y z), got {v.size}")
    if not np.all(np.isfinite(v)):
        raise UserError(f"{name}: expected finite numbers, got {', '.join(f'{c:g}' for c in v)}")
    if reach and np.abs(v).max() > MAX_REACH_M:
        raise UserError(
            f"{name} ({', '.join(f'{c:g}' for c in v)}): farther than {MAX_REACH_M:g} m from the base: give "
            "metres (a pendant shows millimetres: divide by 1000)"
        )
    return v


def _unit(v: Vec, name: str) -> Vec:
    norm = float(np.linalg.norm(v))
    if norm < 1e-9:
        raise UserError(f"{name} must not be zero")
    return v / norm


def _norm(v: Vec) -> float:
    return float(np.linalg.norm(v))


def _angle_deg(a: Vec, b: Vec) -> float:
    cos = float(a @ b) / (_norm(a) * _norm(b))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def _check_tilt(tilt: float) -> None:
    if tilt > MAX_TILT_DEG:
        raise UserError(
            f"the floor is {tilt:.0f} deg from level (more than {MAX_TILT_DEG:g}): a wall, not the floor? "
            "(a ceiling-mounted arm gives up = 0 0 -1)"
        )
