"""Pick planning: from the pipeline's (SP_opt, NV_opt) to a checked sequence of UR5e waypoints.

`plan_pick` turns one object of a ranked frame (`pipeline.ranking.Ranking`, world frame) into a
`PickPlan`: a straight lift to the carry height when the arm starts lower, a joint-space move at the carry
height to above the approach pose, a linear descent to the approach pose `approach_offset_m` out along the
surface normal NV_opt, a contact pose with the tool axis against the normal (its tilt from vertical limited
to `robot.max_tilt_deg`; `robot.contact_press_m` beyond the point along the tool axis), a slow final
approach at `robot.approach_speed`, with `robot.withdraw_m` a slow withdrawal back along the approach line,
a lift (at least `robot.lift_m`, and up to `robot.carry_height_m` so that the part hanging below the cup
clears the bin walls), a joint-space transfer at that height to above the `place` location of the object's
category (joint-space moves that sag below the carry height are refused), a linear descent to it, the
release and a retreat. Every waypoint carries its joint solution (the analytic UR5e inverse of
`robot.kinematics`, continuous along the linear segments) and speeds capped by the configuration.
`check_plan` re-checks a plan against the live arm (before the plan is offered and again just before
motion) and returns readable refusal reasons.

`plan_hover` (`kind == "hover"`) brings the TCP down into the bin as a pick's approach does, to hold it
just above a point (the calibration's check), with no part and no gripper.
`plan_move` makes the other kind of plan (`PickPlan.kind == "move"`): one joint-space move of the TCP to
a given pose, with no part and no gripper (a hand-eye calibration pose, the way back home), checked as a
pick is: reachable on the elbow-up branch within the joint limits, the TCP above `calibration.min_tcp_z_m`
(the bin's walls) at the target and all along the joint-space path, then by `check_plan` against the arm.

Frames: the pipeline's points are in the world frame (z up, origin at the bin floor's centre); waypoint
poses are TCP poses `[x, y, z, rx, ry, rz]` in the robot base frame, whose pose in the world is
`robot.base_in_world` (a position with the world's axes, or a full 4x4 transform). Heights (the carry
height, the tilt from vertical) are the world's. The TCP is `robot.tool_offset_m` along the flange's
z axis (the cup's lip). Plain functions: any thread may call them.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation, Slerp

from core.config import CellConfig
from pipeline.ranking import Ranking
from robot import kinematics
from robot.interfaces import Arm, Joints, Pose

WaypointName = Literal[
    "depart", "above", "approach", "contact", "withdraw", "lift", "transfer", "place", "retreat", "move"
]
PlanKind = Literal["pick", "move", "hover"]
Motion = Literal["move_j", "move_l"]

MOVED_TOL_RAD = 0.01
"""check_plan: the arm counts as moved since planning when a joint differs by more than this."""
IK_MATCH_TOL_RAD = 0.02
"""check_plan: the arm's own IK solution must agree with the planned joints within this, per joint."""
ELBOW_LIMIT = math.pi
"""The UR5e's elbow joint turns +-180 degrees (the other joints +-360)."""
LINEAR_SAMPLE_M = 0.02
"""Linear segments are followed through the inverse kinematics in steps of this length."""
LINEAR_STEP_RAD = 0.25
"""A linear segment whose joints jump more than this between two samples crosses a singularity."""
TILT_TOL_DEG = 0.05
"""Numerical slack of the tilt check."""
TRANSFER_DIP_M = 0.015
"""The joint-space transfer may sag at most this far below the carry height (else the plan is refused)."""

# The tool pointing straight down: tool z = -world z, tool x = world x.
_R_DOWN = Rotation.from_rotvec([math.pi, 0.0, 0.0])


@dataclass(frozen=True)
class Waypoint:
    """One motion of a pick."""

    name: WaypointName
    motion: Motion
    """move_j: joint-space move to `q`; move_l: linear TCP move to `pose`."""
    pose: Pose
    """TCP pose at the end of the motion, base frame, (6,)."""
    q: Joints
    """Joint solution at the end of the motion, (6,), radians."""
    speed: float
    """rad/s for move_j, m/s for move_l (already capped)."""
    acceleration: float
    """rad/s^2 for move_j, m/s^2 for move_l."""
    duration_s: float
    """Planned duration from the previous waypoint (trapezoidal profile); the executor's deadline is
    1.5 x this + 1 s."""

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "motion": self.motion,
            "pose": [round(float(x), 6) for x in self.pose],
            "q": [round(float(x), 6) for x in self.q],
            "speed": self.speed,
            "acceleration": self.acceleration,
            "duration_s": round(self.duration_s, 3),
        }


@dataclass
class PickPlan:
    """A planned pick of one object, waiting for an operator's approval (single use, expires)."""

    id: str
    frame_id: int
    object_id: int
    created: float
    """Clock time at planning (the executor's clock, seconds)."""
    expires_at: float
    """An approval after this clock time is refused (created + executor.approval_ttl_s)."""
    category: str
    """The object's label; its `place` location is the transfer target."""
    point_world: npt.NDArray[np.float64]
    """SP_opt, (3,), world frame, metres."""
    normal_world: npt.NDArray[np.float64]
    """NV_opt, (3,), unit, out of the surface."""
    tilt_deg: float
    """Tilt of the tool axis from vertical at contact (at most robot.max_tilt_deg)."""
    score: float
    """FinalScore (Eq. 2) of the chosen candidate under the ranking's weights."""
    waypoints: list[Waypoint] = field(default_factory=list)
    q_start: Joints | None = None
    """The arm's joints the plan starts from, (6,); `check_plan` refuses when the arm has moved since."""
    frame_source: str = ""
    """Where the plan's frame came from (`PipelineResult.source`); the executor executes only plans on
    frames of this cell's live camera."""
    frame_age_s: float | None = None
    """How old the frame was when perception started on it (`PipelineResult.frame_age_s`)."""
    kind: PlanKind = "pick"
    """pick: the pick of `object_id`; move: a move of the TCP with no part (`plan_move`: `category` says
    what for, `point_world` is the target TCP position, `object_id` 0)."""

    def waypoint(self, name: WaypointName) -> Waypoint:
        return next(w for w in self.waypoints if w.name == name)

    @property
    def duration_s(self) -> float:
        return float(sum(w.duration_s for w in self.waypoints))

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "frame_id": self.frame_id,
            "object_id": self.object_id,
            "created": self.created,
            "expires_at": self.expires_at,
            "category": self.category,
            "point": [round(float(x), 5) for x in self.point_world],
            "normal": [round(float(x), 5) for x in self.normal_world],
            "tilt_deg": round(self.tilt_deg, 2),
            "score": round(self.score, 5),
            "duration_s": round(self.duration_s, 3),
            "frame_source": self.frame_source,
            "frame_age_s": None if self.frame_age_s is None else round(self.frame_age_s, 3),
            "waypoints": [w.to_json() for w in self.waypoints],
        }


@dataclass
class Refusal:
    """Why an object cannot be picked now: readable reasons ("no_ik: contact pose unreachable", ...)."""

    reasons: list[str]
    object_id: int
    frame_id: int
    plan_id: str | None = None
    """Set when a plan was made but failed its checks."""

    @property
    def reason(self) -> str:
        return "; ".join(self.reasons)

    def to_json(self) -> dict[str, Any]:
        return {
            "refused": True,
            "reasons": list(self.reasons),
            "object_id": self.object_id,
            "frame_id": self.frame_id,
            "plan_id": self.plan_id,
        }


def trapezoid_duration(distance: float, speed: float, acceleration: float) -> float:
    """Time of a rest-to-rest move over `distance` with a trapezoidal (or triangular) speed profile."""
    d = abs(distance)
    if d == 0.0:
        return 0.0
    if d >= speed * speed / acceleration:
        return d / speed + speed / acceleration
    return 2.0 * math.sqrt(d / acceleration)


def tilt_deg(pose: Pose, T_world_base: kinematics.Mat4 | None = None) -> float:  # noqa: N803
    """Angle between a TCP pose's tool axis (its z) and straight down (the world's, when the base pose
    `T_world_base` is given; else the base frame's), degrees."""
    z = Rotation.from_rotvec(np.asarray(pose[3:6], float)).as_matrix()[:, 2]
    if T_world_base is not None:
        z = T_world_base[:3, :3] @ z
    return math.degrees(math.acos(max(-1.0, min(1.0, -float(z[2])))))


def tool_rotation(normal: npt.ArrayLike, max_tilt_deg: float) -> tuple[Rotation, float]:
    """Tool orientation whose axis points against `normal`, tilted from vertical by at most `max_tilt_deg`.

    Returns the rotation (tool to base) and the tool's tilt in degrees. The tool is the straight-down
    orientation turned about the horizontal axis that brings its z onto -normal, so no needless twist.
    """
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(n[2])))))
    axis = np.cross([0.0, 0.0, 1.0], n)
    s = np.linalg.norm(axis)
    if s < 1e-9:
        return _R_DOWN, 0.0
    used = min(tilt, max_tilt_deg)
    turn = Rotation.from_rotvec(axis / s * math.radians(used))
    return turn * _R_DOWN, used


def _check_high(
    qa: Joints,
    qb: Joints,
    tool: kinematics.Mat4,
    z: float,
    T_world_base: kinematics.Mat4,
    what: str,  # noqa: N803
) -> None:
    """Refuse a joint-space move whose TCP sags more than TRANSFER_DIP_M below world height `z`."""
    low = _lowest_tcp_z(qa, qb, tool, T_world_base)
    if low < z - TRANSFER_DIP_M:
        raise _PlanError(f"transfer_low: {what} dips to z = {low:.3f} m (joint-space path)")


def _lowest_tcp_z(qa: Joints, qb: Joints, tool: kinematics.Mat4, T_world_base: kinematics.Mat4) -> float:  # noqa: N803
    """Lowest world TCP height along the joint-space line qa -> qb (what moveJ follows)."""
    return min(
        float((T_world_base @ kinematics.forward(qa + t * (qb - qa), tool))[2, 3])
        for t in np.linspace(0.0, 1.0, 21)
    )


def _pose(position: npt.ArrayLike, rot: Rotation) -> Pose:
    return np.concatenate([np.asarray(position, float), rot.as_rotvec()])


def _to_base(T_base_world: kinematics.Mat4, position: npt.ArrayLike, rot: Rotation) -> Pose:  # noqa: N803
    """A TCP pose given in the world (position, rotation) as a base-frame pose."""
    m = np.eye(4)
    m[:3, :3] = rot.as_matrix()
    m[:3, 3] = np.asarray(position, float)
    return kinematics.matrix_to_pose(T_base_world @ m)


class _PlanError(Exception):
    pass


def _ik(pose: Pose, q_near: Joints, tool: kinematics.Mat4, label: str) -> Joints:
    """The solution nearest `q_near` (for a linear segment's next sample)."""
    flange = kinematics.pose_to_matrix(pose) @ np.linalg.inv(tool)
    q = kinematics.inverse(flange, q_near)
    if q is None:
        raise _PlanError(f"no_ik: {label} pose unreachable")
    return q


def elbow_up(q: Joints) -> bool:
    """True when the elbow lies above the line from the shoulder to the wrist (the usual top-down picking
    posture, far from the elbow-down branch that reaches over the robot's back)."""
    frames = kinematics.link_frames(q)
    shoulder, elbow, wrist = frames[0][:3, 3], frames[1][:3, 3], frames[2][:3, 3]
    d = wrist - shoulder
    t = float(np.clip(np.dot(elbow - shoulder, d) / max(float(np.dot(d, d)), 1e-12), 0.0, 1.0))
    return bool(elbow[2] > shoulder[2] + t * d[2] and elbow[2] > 0.0)


def _nearest_turns(sols: npt.NDArray[np.float64], q_near: Joints) -> npt.NDArray[np.float64]:
    """Each joint of each solution (K, 6) moved by whole turns to the angle nearest `q_near` that stays
    within the joint limits (a wrist wound near -2 pi is not unwound past its limit)."""
    turns = 2 * math.pi * np.arange(-2, 3)
    options = sols[:, :, None] + turns  # (K, 6, 5)
    dist = np.abs(options - np.asarray(q_near, float)[None, :, None])
    dist[np.abs(options) > kinematics.JOINT_LIMIT] = np.inf
    return np.take_along_axis(options, np.argmin(dist, axis=2)[:, :, None], axis=2)[:, :, 0]


def _ik_elbow_up(pose: Pose, q_near: Joints, tool: kinematics.Mat4, label: str) -> Joints:
    """For a joint-space move: the elbow-up solution nearest `q_near` (each joint on its nearest turn)."""
    flange = kinematics.pose_to_matrix(pose) @ np.linalg.inv(tool)
    qn = np.asarray(q_near, float)
    sols = _nearest_turns(kinematics.inverse_all(flange), qn)
    sols[:, 2] = (sols[:, 2] + math.pi) % (2 * math.pi) - math.pi  # the elbow turns +-180 deg only
    ok = [s for s in sols if elbow_up(s) and np.all(np.abs(s) <= kinematics.JOINT_LIMIT)]
    if not ok:
        raise _PlanError(f"no_ik: {label} pose unreachable")
    return min(ok, key=lambda s: float(np.abs(s - qn).max()))


def _linear_ik(start: Pose, end: Pose, q_start: Joints, tool: kinematics.Mat4, label: str) -> Joints:
    """Joints at the end of a straight TCP line, followed in LINEAR_SAMPLE_M steps to stay on one branch."""
    length = float(np.linalg.norm(end[:3] - start[:3]))
    steps = max(2, int(math.ceil(length / LINEAR_SAMPLE_M)))
    slerp = Slerp([0.0, 1.0], Rotation.from_rotvec([start[3:6], end[3:6]]))
    q = q_start
    for i in range(1, steps + 1):
        t = i / steps
        p = _pose(start[:3] + t * (end[:3] - start[:3]), slerp([t])[0])
        q_next = _ik(p, q, tool, label)
        if np.abs(q_next - q).max() > LINEAR_STEP_RAD:
            raise _PlanError(f"singular: the {label} line passes a singularity (joint jump)")
        if abs(q_next[2]) > ELBOW_LIMIT:
            raise _PlanError(f"elbow_limit: the {label} line needs the elbow beyond +-180 deg")
        q = q_next
    return q


def plan_pick(
    ranking: Ranking,
    object_id: int,
    frame_id: int,
    cfg: CellConfig,
    q_now: Joints,
    clock: Callable[[], float],
) -> PickPlan | Refusal:
    """Plan the pick of `object_id` from the arm's current joints `q_now` (6,), or say why not."""

    def refuse(*reasons: str) -> Refusal:
        return Refusal(list(reasons), object_id, frame_id)

    if ranking.coordinates != "world":
        return refuse("not_world: the result is in camera coordinates (the camera has no calibrated pose)")
    obj = ranking.object(object_id)
    if obj is None:
        return refuse(f"unknown_object: frame {frame_id} has no object {object_id}")
    if obj.best is None:
        return refuse(f"no_suction_point: {obj.rejected or 'no valid candidate'}")
    rc = cfg.robot
    point, normal = obj.point()
    norm = float(np.linalg.norm(normal))
    if not np.all(np.isfinite(point)) or not math.isfinite(norm) or norm < 1e-6:
        return refuse("bad_candidate: suction point or normal is not finite")
    normal = normal / norm
    reasons: list[str] = []
    lo, hi = np.array(cfg.workspace.min), np.array(cfg.workspace.max)
    if np.any(point < lo) or np.any(point > hi):
        reasons.append(f"outside_workspace: suction point {np.round(point, 3).tolist()} is outside the box")
    surface_tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(normal[2])))))
    if surface_tilt - rc.max_tilt_deg > rc.max_misalignment_deg:
        reasons.append(
            f"tilt_limit: the surface is {surface_tilt:.1f} deg from horizontal; the tool tilts at most "
            f"{rc.max_tilt_deg:.0f} deg and the cup seals within {rc.max_misalignment_deg:.0f} deg more"
        )
    place_world = cfg.vocabulary.place_of(obj.label)
    if place_world is None:
        reasons.append(f"no_place: label {obj.label!r} has no place location in the vocabulary")
    if reasons:
        return refuse(*reasons)
    assert place_world is not None

    T_wb = rc.T_world_base()
    T_bw = np.linalg.inv(T_wb)
    tool = kinematics.tool_matrix(rc.tool_offset_m)
    rot, used_tilt = tool_rotation(normal, rc.max_tilt_deg)
    # Positions and heights in the world; each pose is then expressed in the base frame.
    approach_w = point + rc.approach_offset_m * normal
    # The transfer runs at the carry height, so that the part hanging below the cup clears the bin walls.
    carry_z = max(float(point[2]) + rc.lift_m, rc.carry_height_m)
    place_w = np.array(place_world, float)
    # The cup presses `contact_press_m` into the part along the tool axis (its z, into the surface).
    contact = _to_base(T_bw, point + rc.contact_press_m * rot.apply([0.0, 0.0, 1.0]), rot)
    approach = _to_base(T_bw, approach_w, rot)
    # With withdraw_m the part is first drawn back slowly along the approach line (or straight up), then
    # lifted straight up.
    withdraw_dir = normal if rc.withdraw_direction == "normal" else np.array([0.0, 0.0, 1.0])
    withdrawn_w = point + rc.withdraw_m * withdraw_dir
    withdraw = _to_base(T_bw, withdrawn_w, rot)
    lift = _to_base(T_bw, [withdrawn_w[0], withdrawn_w[1], max(carry_z, float(withdrawn_w[2]))], rot)
    transfer = _to_base(T_bw, [place_w[0], place_w[1], max(carry_z, place_w[2])], _R_DOWN)
    release = _to_base(T_bw, place_w, _R_DOWN)
    retreat = _to_base(T_bw, place_w + [0.0, 0.0, rc.approach_offset_m], _R_DOWN)

    # Into the bin: joint-space only at the carry height (above the approach point), then straight down.
    above = _to_base(T_bw, [approach_w[0], approach_w[1], max(carry_z, approach_w[2])], rot)

    vj, aj = rc.max_joint_speed, rc.joint_acceleration
    vl, al = rc.max_linear_speed, rc.linear_acceleration
    va = min(rc.approach_speed, rc.max_linear_speed)
    q0 = np.asarray(q_now, float)
    tcp0_w = T_wb @ kinematics.forward(q0, tool)
    tcp0 = kinematics.matrix_to_pose(T_bw @ tcp0_w)

    def jdur(qa: Joints, qb: Joints) -> float:
        return trapezoid_duration(float(np.abs(qb - qa).max()), vj, aj)

    def ldur(pa: Pose, pb: Pose, v: float) -> float:
        return trapezoid_duration(float(np.linalg.norm(pb[:3] - pa[:3])), v, al)

    waypoints: list[Waypoint] = []
    try:
        q_start, z_start = q0, float(tcp0_w[2, 3])
        if z_start < carry_z - TRANSFER_DIP_M:  # start low (inside the bin, or after a release): go up first
            up = tcp0_w[:3, 3].copy()
            up[2] = carry_z
            depart = _to_base(T_bw, up, Rotation.from_matrix(tcp0_w[:3, :3]))
            q_dep = _linear_ik(tcp0, depart, q0, tool, "depart")
            waypoints.append(Waypoint("depart", "move_l", depart, q_dep, vl, al, ldur(tcp0, depart, vl)))
            q_start, z_start = q_dep, carry_z
        q_above = _ik_elbow_up(above, q_start, tool, "above")
        _check_high(q_start, q_above, tool, min(carry_z, z_start), T_wb, "the move into position")
        q_app = _linear_ik(above, approach, q_above, tool, "approach")
        q_con = _linear_ik(approach, contact, q_app, tool, "contact")
        q_wd = _linear_ik(contact, withdraw, q_con, tool, "withdraw") if rc.withdraw_m > 0 else q_con
        q_lift = _linear_ik(withdraw if rc.withdraw_m > 0 else contact, lift, q_wd, tool, "lift")
        q_tr = _ik_elbow_up(transfer, q_lift, tool, "transfer")
        _check_high(q_lift, q_tr, tool, carry_z, T_wb, "the transfer")
        q_rel = _linear_ik(transfer, release, q_tr, tool, "place")
        q_ret = _linear_ik(release, retreat, q_rel, tool, "retreat")
    except _PlanError as e:
        return refuse(str(e))

    waypoints += [
        Waypoint("above", "move_j", above, q_above, vj, aj, jdur(q_start, q_above)),
        Waypoint("approach", "move_l", approach, q_app, vl, al, ldur(above, approach, vl)),
        Waypoint("contact", "move_l", contact, q_con, va, al, ldur(approach, contact, va)),
    ]
    if rc.withdraw_m > 0:
        waypoints.append(Waypoint("withdraw", "move_l", withdraw, q_wd, va, al, ldur(contact, withdraw, va)))
    waypoints += [
        Waypoint(
            "lift", "move_l", lift, q_lift, vl, al, ldur(withdraw if rc.withdraw_m > 0 else contact, lift, vl)
        ),
        Waypoint("transfer", "move_j", transfer, q_tr, vj, aj, jdur(q_lift, q_tr)),
        Waypoint("place", "move_l", release, q_rel, vl, al, ldur(transfer, release, vl)),
        Waypoint("retreat", "move_l", retreat, q_ret, vl, al, ldur(release, retreat, vl)),
    ]
    now = clock()
    return PickPlan(
        id=uuid.uuid4().hex[:12],
        frame_id=frame_id,
        object_id=object_id,
        created=now,
        expires_at=now + cfg.executor.approval_ttl_s,
        category=obj.label,
        point_world=point,
        normal_world=normal,
        tilt_deg=used_tilt,
        score=float(obj.score(ranking.weights) or 0.0),
        waypoints=waypoints,
        q_start=q0,
        frame_source=ranking.result.source,
        frame_age_s=ranking.result.frame_age_s,
    )


def plan_move(
    pose: Pose,
    label: str,
    frame_id: int,
    cfg: CellConfig,
    q_now: Joints,
    clock: Callable[[], float],
    q_target: Joints | None = None,
) -> PickPlan | Refusal:
    """A move of the TCP to `pose` (base frame) from the arm's joints `q_now` (6,), or why not (see the module
    docstring). The target joints are the elbow-up solution nearest `q_now`, or `q_target` (6,) when given
    (its pose must be `pose`). `label` names the move in events and refusals ("calibration pose 3 of 15")."""

    def refuse(*reasons: str) -> Refusal:
        return Refusal([f"{r} ({label})" for r in reasons], 0, frame_id)

    rc = cfg.robot
    T_wb = rc.T_world_base()
    tool = kinematics.tool_matrix(rc.tool_offset_m)
    pose = np.asarray(pose, float)
    q0 = np.asarray(q_now, float)
    min_z = cfg.calibration.min_tcp_z_m
    if not np.all(np.isfinite(pose)):
        return refuse("bad_pose: the target pose is not finite")
    target_w = T_wb @ kinematics.pose_to_matrix(pose)
    if target_w[2, 3] < min_z:
        return refuse(
            f"walls: the target puts the TCP at z = {target_w[2, 3]:.3f} m, below calibration.min_tcp_z_m "
            f"= {min_z:g} m (the bin's walls)"
        )
    vj, aj = rc.max_joint_speed, rc.joint_acceleration
    waypoints: list[Waypoint] = []
    try:
        q_start = q0
        depart = _depart(q0, max(rc.carry_height_m, min_z + TRANSFER_DIP_M), cfg, below_z=min_z)
        if depart is not None:  # the TCP is in the bin (after a hover): straight up first
            waypoints.append(depart)
            q_start = depart.q
        if q_target is None:
            q = _ik_elbow_up(pose, q_start, tool, "target")
        else:
            q = np.asarray(q_target, float)
            reached = kinematics.matrix_to_pose(kinematics.forward(q, tool))
            if not np.allclose(reached[:3], pose[:3], atol=1e-4):
                raise _PlanError("bad_target: the joint target does not reach the target pose")
            if np.any(np.abs(q) > kinematics.JOINT_LIMIT) or abs(q[2]) > ELBOW_LIMIT:
                raise _PlanError("joint_limit: the joint target is beyond the joint limits")
        _check_high(q_start, q, tool, min_z + TRANSFER_DIP_M, T_wb, "the move")
    except _PlanError as e:
        msg = str(e).replace("transfer_low: ", "walls: ")
        return refuse(msg)
    duration = trapezoid_duration(float(np.abs(q - q_start).max()), vj, aj)
    waypoints.append(Waypoint("move", "move_j", pose, q, vj, aj, duration))
    now = clock()
    tilt = tilt_deg(pose, T_wb)
    return PickPlan(
        id=uuid.uuid4().hex[:12],
        frame_id=frame_id,
        object_id=0,
        created=now,
        expires_at=now + cfg.executor.approval_ttl_s,
        category=label,
        point_world=target_w[:3, 3].copy(),
        normal_world=-target_w[:3, 2],
        tilt_deg=tilt,
        score=0.0,
        waypoints=waypoints,
        q_start=q0,
        kind="move",
    )


def _depart(q0: Joints, up_to_z: float, cfg: CellConfig, below_z: float | None = None) -> Waypoint | None:
    """A linear move straight up (world z) from joints `q0` to the world height `up_to_z`, keeping the
    tool's orientation, or None when the TCP is already at `below_z` or above (default: within
    TRANSFER_DIP_M of `up_to_z`)."""
    rc = cfg.robot
    T_wb = rc.T_world_base()
    tool = kinematics.tool_matrix(rc.tool_offset_m)
    tcp_w = T_wb @ kinematics.forward(q0, tool)
    if float(tcp_w[2, 3]) >= (up_to_z - TRANSFER_DIP_M if below_z is None else below_z):
        return None
    T_bw = np.linalg.inv(T_wb)
    start = kinematics.matrix_to_pose(T_bw @ tcp_w)
    up = tcp_w[:3, 3].copy()
    up[2] = up_to_z
    pose = _to_base(T_bw, up, Rotation.from_matrix(tcp_w[:3, :3]))
    q = _linear_ik(start, pose, q0, tool, "depart")
    vl, al = rc.max_linear_speed, rc.linear_acceleration
    dur = trapezoid_duration(float(np.linalg.norm(pose[:3] - start[:3])), vl, al)
    return Waypoint("depart", "move_l", pose, q, vl, al, dur)


def plan_hover(
    point_world: npt.ArrayLike,
    height_m: float,
    frame_id: int,
    cfg: CellConfig,
    q_now: Joints,
    clock: Callable[[], float],
) -> PickPlan | Refusal:
    """A move that brings the TCP, pointing straight down, to `height_m` above `point_world` (a point of the
    cloud: the calibration's check, docs/cameras.md) and leaves it there: up out of the bin first when the
    TCP is low, joint-space to above the point at the carry height, then straight down, as a pick
    approaches (the same checks; no part, no gripper). Any thread."""
    label = f"hover {height_m * 1000:.0f} mm above a point"

    def refuse(*reasons: str) -> Refusal:
        return Refusal([f"{r} ({label})" for r in reasons], 0, frame_id)

    p = np.asarray(point_world, float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        return refuse("bad_point: the point is not three finite numbers")
    lo, hi = np.array(cfg.workspace.min), np.array(cfg.workspace.max)
    if np.any(p < lo) or np.any(p > hi):
        return refuse(f"outside_workspace: point {np.round(p, 3).tolist()} is outside the workspace box")
    rc = cfg.robot
    T_wb = rc.T_world_base()
    T_bw = np.linalg.inv(T_wb)
    tool = kinematics.tool_matrix(rc.tool_offset_m)
    hover_w = p + [0.0, 0.0, height_m]
    carry_z = max(float(hover_w[2]) + rc.approach_offset_m, rc.carry_height_m)
    above = _to_base(T_bw, [hover_w[0], hover_w[1], carry_z], _R_DOWN)
    hover = _to_base(T_bw, hover_w, _R_DOWN)
    vj, aj = rc.max_joint_speed, rc.joint_acceleration
    al = rc.linear_acceleration
    va = min(rc.approach_speed, rc.max_linear_speed)
    q0 = np.asarray(q_now, float)
    waypoints: list[Waypoint] = []
    try:
        q_start = q0
        depart = _depart(q0, carry_z, cfg)
        if depart is not None:
            waypoints.append(depart)
            q_start = depart.q
        z_start = float((T_wb @ kinematics.forward(q_start, tool))[2, 3])
        q_above = _ik_elbow_up(above, q_start, tool, "above")
        _check_high(q_start, q_above, tool, min(carry_z, z_start), T_wb, "the move into position")
        q_hover = _linear_ik(above, hover, q_above, tool, "approach")
    except _PlanError as e:
        return refuse(str(e))
    waypoints += [
        Waypoint(
            "above",
            "move_j",
            above,
            q_above,
            vj,
            aj,
            trapezoid_duration(float(np.abs(q_above - q_start).max()), vj, aj),
        ),
        Waypoint(
            "approach",
            "move_l",
            hover,
            q_hover,
            va,
            al,
            trapezoid_duration(float(np.linalg.norm(hover[:3] - above[:3])), va, al),
        ),
    ]
    now = clock()
    return PickPlan(
        id=uuid.uuid4().hex[:12],
        frame_id=frame_id,
        object_id=0,
        created=now,
        expires_at=now + cfg.executor.approval_ttl_s,
        category=label,
        point_world=p.copy(),
        normal_world=np.array([0.0, 0.0, 1.0]),
        tilt_deg=0.0,
        score=0.0,
        waypoints=waypoints,
        q_start=q0,
        kind="hover",
    )


def check_plan(plan: PickPlan, arm: Arm, cfg: CellConfig) -> list[str]:
    """Refusal reasons for executing `plan` on `arm` now (empty: go).

    Checks: link up, robot mode running, safety mode normal, no protective or emergency stop, the contact
    point inside the workspace box, the contact tilt within the limit, every waypoint within the
    controller's safety limits (`isPoseWithinSafetyLimits`) and reachable by the arm's own IK near the
    previous joints (the current joints for the first), agreeing with the planned joints on the linear
    segments. Called from the executor thread (and from `Executor.offer`'s caller thread).
    """
    reasons: list[str] = []
    st = arm.state()
    if st.link != "up":
        return [f"link_{st.link}: the arm's controller link is {st.link}"]
    if st.emergency_stop:
        reasons.append("emergency_stop: the emergency stop is engaged")
    if st.protective_stop:
        reasons.append("protective_stop: the robot is protectively stopped")
    if st.safety_mode != 1:
        reasons.append(f"safety_mode: {st.safety_mode}, not normal (1)")
    if st.robot_mode != 7:
        reasons.append(f"robot_mode: {st.robot_mode}, not running (7)")
    if reasons:
        return reasons
    T_wb = cfg.robot.T_world_base()
    if plan.kind == "move":
        for w in plan.waypoints:
            z = float((T_wb @ kinematics.pose_to_matrix(w.pose))[2, 3])
            if z < cfg.calibration.min_tcp_z_m - 1e-9:
                reasons.append(f"walls: the {w.name} target puts the TCP at z = {z:.3f} m, below the walls")
    else:  # a pick's contact, or the point a hover holds the TCP at
        contact = plan.waypoint("contact") if plan.kind == "pick" else plan.waypoints[-1]
        point = (T_wb @ kinematics.pose_to_matrix(contact.pose))[:3, 3]
        lo, hi = np.array(cfg.workspace.min), np.array(cfg.workspace.max)
        if np.any(point < lo - 1e-9) or np.any(point > hi + 1e-9):
            reasons.append(
                f"outside_workspace: contact point {np.round(point, 3).tolist()} is outside the box"
            )
        t = tilt_deg(contact.pose, T_wb)
        if t > cfg.robot.max_tilt_deg + TILT_TOL_DEG:
            reasons.append(
                f"tilt_limit: the tool tilts {t:.1f} deg from vertical (limit {cfg.robot.max_tilt_deg})"
            )
    q_now = np.asarray(st.q, float)
    if plan.q_start is not None and np.abs(q_now - plan.q_start).max() > MOVED_TOL_RAD:
        reasons.append("moved: the arm is no longer where the plan starts; plan again")
    q_prev = q_now
    for w in plan.waypoints:
        if not arm.is_pose_within_safety_limits(w.pose):
            reasons.append(f"safety_limits: {w.name} pose is outside the controller's safety limits")
        # A joint-space target keeps its planned branch (elbow up); a linear one follows the previous joints.
        q = arm.inverse_kinematics(w.pose, w.q if w.motion == "move_j" else q_prev)
        if q is None:
            reasons.append(f"no_ik: {w.name} pose unreachable")
        elif np.abs(np.asarray(q) - w.q).max() > IK_MATCH_TOL_RAD:
            reasons.append(f"ik_branch: {w.name} needs a different joint solution than planned")
        q_prev = w.q
    return reasons
