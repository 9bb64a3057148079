"""Suction as a gated weld with a break rule (../shared/docs/suction-sim.md).

1. Seal test (SuctionNet-1Billion's analytic seal score) on the true geometry, by ray casting: a ring of the
   cup's radius in `RING_BINS` angular bins (each bin tries radii r, r - 1 mm, r + 1 mm) and a grid of points
   inside the ring. No seal when a bin finds no point of the body under the cup's centre (an edge, a hole,
   or a second body: the leak the bare adhesion actuator misses), when a point inside the ring pokes more
   than `POKE_M` above the ring's plane, or when `seal = fit * deform < SEAL_THRESHOLD`.
2. Weld: a dormant weld equality switched on at the current cup-object pose (`sim.cell`).
3. Break rule (Dex-Net 3.0's suction wrench limits) on the weld's wrench at the cup tip, cup frame (z along
   the approach, f_z > 0 pushes into the object), with normal force N = f_z + V and vacuum force
   V = dP pi r^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
import numpy.typing as npt

RING_BINS = 24
RING_BAND_M = 0.001
POKE_M = 0.005
SEAL_THRESHOLD = 0.45
FIT_GAIN = 1e5
"""fit = exp(-FIT_GAIN * mean_j (z_j - mean z)^2), z in metres."""
RAY_START_M = 0.06
"""Rays start this far above the contact point along the normal."""
FRICTION_MU = 0.5
BENDING_KAPPA = 10.0
"""Bending stiffness kappa of the bellows: the limit is pi r kappa / sqrt(2) (0.33 N m at r = 15 mm)."""

SealReason = Literal["sealed", "no_object", "leak", "two_bodies", "poke", "poor_fit"]
BreakReason = Literal["friction", "torsion", "bending", "vacuum"]
IN_WORDS: dict[str, str] = {
    "no_object": "the cup found no part under it",
    "leak": "the cup did not seal: air leaks in past an edge or a hole",
    "two_bodies": "the cup sat across two parts and could not seal",
    "poke": "something pokes up inside the cup's rim",
    "poor_fit": "the surface is too uneven for the cup to seal",
    "friction": "the part slid sideways out of the cup (friction)",
    "torsion": "the part twisted in the cup (torsion)",
    "bending": "the part tipped off the cup (bending moment too large)",
    "vacuum": "the part is too heavy for the vacuum",
}
"""The seal and break reasons in words, as the dashboard shows a failed pick."""

_GEOMGROUP = np.array([1, 1, 0, 0, 0, 0], dtype=np.uint8)
"""Rays see groups 0 and 1 (environment and objects), never the cup or the arm twin (group 2)."""


@dataclass
class SealResult:
    """The outcome of one seal test."""

    score: float
    """fit * deform in [0, 1] (0 when the ring leaks or pokes)."""
    reason: SealReason
    body: int
    """MuJoCo body id under the cup's centre (-1: nothing)."""
    contact: npt.NDArray[np.float64]
    """Where the lip's centre stops along the approach line (first touch), world, (3,)."""
    fit: float = 0.0
    deform: float = 0.0

    @property
    def sealed(self) -> bool:
        return self.reason == "sealed"


def tangent_frame(n: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Two unit vectors (u, v) completing the unit normal n to a right-handed frame (u, v, n)."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _ray(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    start: npt.NDArray[np.float64],
    direction: npt.NDArray[np.float64],
    cutoff: float,
) -> tuple[float, int]:
    gid = np.zeros(1, np.int32)
    t = mujoco.mj_ray(m, d, start, direction, _GEOMGROUP, 1, -1, gid)
    if t < 0 or t > cutoff:
        return math.inf, -1
    return float(t), int(m.geom_bodyid[gid[0]])


def seal_test(
    m: mujoco.MjModel, d: mujoco.MjData, point: npt.ArrayLike, normal: npt.ArrayLike, radius: float
) -> SealResult:
    """The analytic seal test for a cup of `radius` approaching `point` (world, (3,)) along -`normal`.

    The caller holds the cell's lock (reads `d` only).
    """
    p = np.asarray(point, dtype=float)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    u, v = tangent_frame(n)
    down = -n
    cutoff = RAY_START_M + 0.08

    def height(offset: npt.NDArray[np.float64]) -> tuple[float, int]:
        t, body = _ray(m, d, p + offset + n * RAY_START_M, down, cutoff)
        return RAY_START_M - t, body

    z0, body = height(np.zeros(3))
    ring_z, ring_p = [], []
    inner = [
        rho * (math.cos(a) * u + math.sin(a) * v)
        for rho in (0.4 * radius, 0.75 * radius)
        for a in np.linspace(0, 2 * math.pi, 8, endpoint=False)
    ]
    inner_z = [z0] + [height(o)[0] for o in inner]
    for j in range(RING_BINS):
        a = 2 * math.pi * (j + 0.5) / RING_BINS
        e = math.cos(a) * u + math.sin(a) * v
        found = None
        for rho in (radius, radius - RING_BAND_M, radius + RING_BAND_M):
            z, b = height(rho * e)
            if b == body and body >= 0:
                found = (z, p + rho * e + n * z)
                break
        if found is None:
            ring_z.append(math.nan)
        else:
            ring_z.append(found[0])
            ring_p.append(found[1])
    zs = np.array(ring_z)
    finite_inner = np.array([z for z in inner_z if math.isfinite(z)])
    top = max(
        float(np.max(finite_inner)) if len(finite_inner) else -math.inf,
        float(np.nanmax(zs)) if np.any(np.isfinite(zs)) else -math.inf,
    )
    contact = p + n * (top if math.isfinite(top) else 0.0)
    if body < 0 or m.body_dofnum[body] == 0 or not math.isfinite(z0):
        return SealResult(0.0, "no_object", body, contact)
    if np.any(np.isnan(zs)):
        # A bin with no point of this body: an edge (leak) or a second body under the ring.
        _, other = _ray_ring_bodies(m, d, p, n, u, v, radius, body)
        return SealResult(0.0, "two_bodies" if other else "leak", body, contact)
    plane = float(zs.mean())
    if float(np.max(finite_inner)) > plane + POKE_M:
        return SealResult(0.0, "poke", body, contact)
    pts = np.array(ring_p)
    l_ideal = 2 * radius * math.sin(math.pi / RING_BINS)
    l_real = np.linalg.norm(pts - np.roll(pts, -1, axis=0), axis=1)
    deform = float(min(1.0, np.min(l_ideal / np.maximum(l_real, 1e-9))))
    fit = float(math.exp(-FIT_GAIN * float(np.mean((zs - plane) ** 2))))
    score = fit * deform
    contact = p + n * max(plane, float(np.max(finite_inner)))
    return SealResult(score, "sealed" if score >= SEAL_THRESHOLD else "poor_fit", body, contact, fit, deform)


def _ray_ring_bodies(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    p: npt.NDArray[np.float64],
    n: npt.NDArray[np.float64],
    u: npt.NDArray[np.float64],
    v: npt.NDArray[np.float64],
    radius: float,
    body: int,
) -> tuple[set[int], bool]:
    """Bodies under the ring, and whether another movable body is among them."""
    bodies = set()
    for j in range(RING_BINS):
        a = 2 * math.pi * (j + 0.5) / RING_BINS
        t, b = _ray(
            m, d, p + radius * (math.cos(a) * u + math.sin(a) * v) + n * RAY_START_M, -n, RAY_START_M + 0.08
        )
        if b >= 0:
            bodies.add(b)
    return bodies, any(b != body and m.body_dofnum[b] > 0 for b in bodies)


@dataclass(frozen=True)
class BreakRule:
    """Dex-Net 3.0's suction wrench limits for a cup of radius r under a vacuum dP."""

    radius_m: float
    vacuum_kpa: float
    mu: float = FRICTION_MU
    kappa: float = BENDING_KAPPA

    @property
    def vacuum_force(self) -> float:
        """V = dP pi r^2, newtons."""
        return self.vacuum_kpa * 1000.0 * math.pi * self.radius_m**2

    def violated(self, wrench: npt.NDArray[np.float64]) -> BreakReason | None:
        """The first limit the cup-frame wrench (f_x, f_y, f_z, tau_x, tau_y, tau_z) violates, or None."""
        fx, fy, fz, tx, ty, tz = (float(w) for w in wrench)
        big_v = self.vacuum_force
        if fz < -big_v:
            return "vacuum"
        normal = fz + big_v
        s3, s2 = math.sqrt(3.0), math.sqrt(2.0)
        if s3 * abs(fx) > self.mu * normal or s3 * abs(fy) > self.mu * normal:
            return "friction"
        if s3 * abs(tz) > self.radius_m * self.mu * normal:
            return "torsion"
        if s2 * max(abs(tx), abs(ty)) > math.pi * self.radius_m * self.kappa:
            return "bending"
        return None
