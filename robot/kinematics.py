"""UR5e kinematics from Universal Robots' published DH parameters (standard DH, metres).

Used by the pick planner, the UR controller emulator and the simulated cell's twin, so all three agree.
Poses are `[x, y, z, rx, ry, rz]` (rotation vector) of the flange or TCP in the base frame.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

D = np.array([0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996])
A = np.array([0.0, -0.425, -0.3922, 0.0, 0.0, 0.0])
ALPHA = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])
JOINT_LIMIT = 2 * math.pi
"""Every UR5e joint turns +-360 degrees."""
MAX_JOINT_SPEED = math.pi
"""180 deg/s."""

Mat4 = npt.NDArray[np.float64]


def _dh(theta: float, i: int) -> Mat4:
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(ALPHA[i]), math.sin(ALPHA[i])
    return np.array(
        [
            [ct, -st * ca, st * sa, A[i] * ct],
            [st, ct * ca, -ct * sa, A[i] * st],
            [0.0, sa, ca, D[i]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def link_frames(q: npt.ArrayLike) -> list[Mat4]:
    """Base-frame poses of the frames 1..6 (6 = flange) for joints q, (6,): a list of six 4x4 matrices."""
    qa = np.asarray(q, dtype=float)
    t = np.eye(4)
    out = []
    for i in range(6):
        t = t @ _dh(float(qa[i]), i)
        out.append(t)
    return out


def forward(q: npt.ArrayLike, tool: Mat4 | None = None) -> Mat4:
    """Flange (or TCP, with a 4x4 `tool` offset) pose in the base frame, 4x4."""
    t = link_frames(q)[-1]
    return t if tool is None else t @ tool


def pose_to_matrix(pose: npt.ArrayLike) -> Mat4:
    """[x, y, z, rx, ry, rz] to a 4x4 matrix."""
    p = np.asarray(pose, dtype=float)
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(p[3:6]).as_matrix()
    m[:3, 3] = p[:3]
    return m


def matrix_to_pose(m: Mat4) -> npt.NDArray[np.float64]:
    """A 4x4 matrix to [x, y, z, rx, ry, rz]."""
    return np.concatenate([m[:3, 3], Rotation.from_matrix(m[:3, :3]).as_rotvec()])


def tool_matrix(offset_m: float) -> Mat4:
    """A tool whose centre point lies `offset_m` along the flange's z axis."""
    m = np.eye(4)
    m[2, 3] = offset_m
    return m


def inverse_all(target: Mat4) -> npt.NDArray[np.float64]:
    """Every analytic solution (up to 8) for a flange pose, (K, 6), angles wrapped to [-pi, pi]."""
    sols: list[list[float]] = []
    p05 = target @ np.array([0.0, 0.0, -D[5], 1.0])
    r = math.hypot(p05[0], p05[1])
    if r < 1e-9 or abs(D[3] / r) > 1.0:
        return np.zeros((0, 6))
    psi = math.atan2(p05[1], p05[0])
    phi = math.acos(D[3] / r)
    for t1 in (psi + phi + math.pi / 2, psi - phi + math.pi / 2):
        s1, c1 = math.sin(t1), math.cos(t1)
        c5 = (target[0, 3] * s1 - target[1, 3] * c1 - D[3]) / D[5]
        if abs(c5) > 1.0 + 1e-9:
            continue
        c5 = max(-1.0, min(1.0, c5))
        for t5 in (math.acos(c5), -math.acos(c5)):
            s5 = math.sin(t5)
            inv = np.linalg.inv(target)
            if abs(s5) < 1e-9:
                t6 = 0.0
            else:
                t6 = math.atan2(
                    (-inv[1, 0] * s1 + inv[1, 1] * c1) / s5, (inv[0, 0] * s1 - inv[0, 1] * c1) / s5
                )
            t14 = np.linalg.inv(_dh(t1, 0)) @ target @ np.linalg.inv(_dh(t6, 5)) @ np.linalg.inv(_dh(t5, 4))
            p14 = t14[:3, 3]
            l2 = p14[0] ** 2 + p14[1] ** 2
            c3 = (l2 - A[1] ** 2 - A[2] ** 2) / (2 * A[1] * A[2])
            if abs(c3) > 1.0 + 1e-9:
                continue
            c3 = max(-1.0, min(1.0, c3))
            for t3 in (math.acos(c3), -math.acos(c3)):
                t2 = math.atan2(p14[1], p14[0]) - math.atan2(A[2] * math.sin(t3), A[1] + A[2] * math.cos(t3))
                t34 = np.linalg.inv(_dh(t3, 2)) @ np.linalg.inv(_dh(t2, 1)) @ t14
                t4 = math.atan2(t34[1, 0], t34[0, 0])
                sols.append([t1, t2, t3, t4, t5, t6])
    if not sols:
        return np.zeros((0, 6))
    out = (np.array(sols) + math.pi) % (2 * math.pi) - math.pi
    good = [s for s in out if np.allclose(forward(s), target, atol=1e-6)]
    return np.array(good) if good else np.zeros((0, 6))


def inverse(
    target: Mat4, q_near: npt.ArrayLike, max_joint_step: float = math.inf
) -> npt.NDArray[np.float64] | None:
    """The solution nearest to `q_near` (each joint unwrapped to the nearest turn), or None.

    `target` is the flange pose; `max_joint_step` rejects solutions whose largest joint change exceeds it.
    """
    sols = inverse_all(target)
    if len(sols) == 0:
        return None
    qn = np.asarray(q_near, dtype=float)
    # Unwrap each joint to the turn nearest q_near (UR joints turn +-2 pi).
    sols = sols + np.round((qn - sols) / (2 * math.pi)) * 2 * math.pi
    sols = sols[np.all(np.abs(sols) <= JOINT_LIMIT + 1e-9, axis=1)]
    if len(sols) == 0:
        return None
    dist = np.abs(sols - qn).max(axis=1)
    best = int(np.argmin(dist))
    if dist[best] > max_joint_step:
        return None
    return sols[best]
