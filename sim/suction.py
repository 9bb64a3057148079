"""Suction as a gated weld with a break rule (../shared/docs/suction-sim.md).

Two cups (`gripper.cup`, `CUPS`):

- `spb1-30` (the default): a Schmalz SPB1 30 bellows cup (1.5 folds), modelled after Dex-Net 3.0's
  quasi-static spring model (`spring_seal`): the lip is a regular n-gon of the cup's radius, joined by
  perimeter springs (v_i - v_i+1), flexion springs (v_i - v_i+2) and cone springs to an apex h above the
  ring. Its vertices are projected along the approach onto the surface (the ring conforms); the perimeter
  springs follow the surface where the prism over the n-gon cuts it. The cup seals when every spring stays
  within `SPRING_STRAIN` (10 %) of its rest length, no point inside the ring lies above the cone's faces
  (`poke`), every ring and interior sample lies on the body under the centre (else `leak` or `two_bodies`).
  Its holding limits come from the datasheet: vacuum force V = dP A_eff (A_eff = the datasheet's suction
  force / 60 kPa), friction mu = lateral / suction force, bending limit = V times the lip radius.
- `spb1-40`: the SPB1 40, the same model with that size's datasheet figures (a larger face, a stronger hold).
- `rigid-ring`: the earlier rigid ring (SuctionNet-1Billion's analytic seal score, `seal_test`): a ring of
  `grasp.cup_radius_m` in `RING_BINS` angular bins (each bin tries radii r, r - 1 mm, r + 1 mm) and a grid
  of points inside the ring. No seal when a bin finds no point of the body under the cup's centre (an
  edge, a hole, or a second body: the leak the bare adhesion actuator misses), when a point inside the
  ring pokes more than `POKE_M` above the ring's plane, or when `seal = fit * deform < SEAL_THRESHOLD`;
  V = dP pi r^2, mu 0.5, bending limit pi r kappa / sqrt(2).

Then for both: a weld, a dormant weld equality switched on at the current cup-object pose (`sim.cell`), and
the break rule (Dex-Net 3.0's suction wrench limits) on the weld's wrench at the cup tip, cup frame (z along
the approach, f_z > 0 pushes into the object), with normal force N = f_z + V.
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

SPRING_STRAIN = 0.10
"""Dex-Net 3.0's seal limit: every spring of the cup's spring model within 10 % of its rest length."""
EDGE_SAMPLES = 3
"""Points sampled on each perimeter spring between its two vertices (where the prism's side face cuts the
surface), for its length along the surface and for leaks between the vertices."""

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


@dataclass(frozen=True)
class CupSpec:
    """A suction cup: geometry, its spring model and its holding limits (`CUPS`)."""

    name: str
    radius_m: float
    """Lip radius r (the ring of the spring model), metres."""
    model: Literal["spring", "rigid"]
    """spring: Dex-Net 3.0's spring model (`spring_seal`); rigid: the rigid ring (`seal_test`)."""
    effective_area_m2: float
    """Area the vacuum acts on: V = dP * this (the datasheet's suction force / its pressure)."""
    mu: float
    """Friction coefficient of the lip in Dex-Net's linearised limits."""
    bending_limit_nm: float | None = None
    """Largest tangent torque at dP = `rated_kpa` (scaled with the vacuum); None: pi r kappa / sqrt(2)."""
    rated_kpa: float = 60.0
    """Pressure difference of the datasheet's figures, kPa."""
    vertices: int = 8
    """n of the spring model's n-gon."""
    cone_height_m: float = 0.0
    """h of the spring model: the apex lies this far above the ring (the bellows' stroke)."""
    stroke_m: float = 0.0
    """How far the bellows compresses before the rigid fitting above it touches the part, metres."""
    outer_radius_m: float = 0.0
    """The bellows' outer radius (its collision cylinder above the stroke), metres."""


SPB1_30 = CupSpec(
    name="spb1-30",
    radius_m=0.0157,  # Ds 31.4 mm
    model="spring",
    effective_area_m2=20.7 / 60e3,  # suction force 20.7 N at -60 kPa: 3.45 cm2 (d_eff 21.0 mm; d2 20.0 mm)
    mu=15.5 / 20.7,  # lateral 15.5 N against 20.7 N suction force on a dry flat surface: 0.75
    bending_limit_nm=20.7 * 0.0157,  # the vacuum force's moment about the lip's edge: 0.33 N m at 60 kPa
    rated_kpa=60.0,
    vertices=8,
    cone_height_m=0.013,  # the stroke: the apex lies the bellows' travel above the lip
    stroke_m=0.013,
    outer_radius_m=0.0157,
)
"""Schmalz SPB1 30 ED-65 (1.5 folds): Ds 31.4 mm, d2 20.0 mm, stroke 13 mm, 8.0 cm3, min convex radius
25 mm; at -60 kPa on a dry flat surface, no safety factor: suction force 20.7 N, pull-off 30.6 N, lateral
15.5 N (../shared/docs/learning-and-suction.md section 2). The datasheet gives no torque: torsion follows
Dex-Net's r mu N, bending the vacuum force's moment about the lip's edge (V r)."""


SPB1_40 = CupSpec(
    name="spb1-40",
    radius_m=0.0207,  # Ds 41.4 mm
    model="spring",
    effective_area_m2=35.9 / 60e3,  # suction force 35.9 N at -60 kPa: 5.98 cm2 (d_eff 27.6 mm; d2 26.1 mm)
    mu=24.8 / 35.9,  # lateral 24.8 N against 35.9 N suction force: 0.69
    bending_limit_nm=35.9 * 0.0207,  # V r: 0.74 N m at 60 kPa
    rated_kpa=60.0,
    vertices=8,
    cone_height_m=0.016,  # the stroke
    stroke_m=0.016,
    outer_radius_m=0.0207,
)
"""Schmalz SPB1 40 ED-65 (1.5 folds), the same family one size up: Ds 41.4 mm, d2 26.1 mm, stroke 16 mm,
18.4 cm3, min convex radius 40 mm; at -60 kPa: suction force 35.9 N, pull-off 46.8 N, lateral 24.8 N
(../shared/docs/learning-and-suction.md section 2). It holds 1.7 times the SPB1 30's force but needs a
larger face: `grasp.cup_radius_m` must be its lip radius, 0.0207 (`examples/deep-heap.toml`)."""


def rigid_ring(radius_m: float) -> CupSpec:
    """The earlier rigid ring of `grasp.cup_radius_m`: V = dP pi r^2, mu 0.5, kappa 10; its collision
    cylinder starts 3 mm above the lip (the grip's contact tolerance)."""
    return CupSpec(
        "rigid-ring",
        radius_m,
        "rigid",
        math.pi * radius_m**2,
        FRICTION_MU,
        stroke_m=0.003,
        outer_radius_m=radius_m,
    )


CUPS = ("spb1-30", "spb1-40", "rigid-ring")


def cup_spec(name: str, cup_radius_m: float) -> CupSpec:
    """The cup called `name` (`gripper.cup`); the rigid ring takes the pipeline's cup radius."""
    if name == "spb1-30":
        return SPB1_30
    if name == "spb1-40":
        return SPB1_40
    if name == "rigid-ring":
        return rigid_ring(cup_radius_m)
    raise ValueError(f"unknown cup {name!r} (known: {', '.join(CUPS)})")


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


def cup_seal(
    m: mujoco.MjModel, d: mujoco.MjData, point: npt.ArrayLike, normal: npt.ArrayLike, cup: CupSpec
) -> SealResult:
    """The seal test of `cup` (its spring model or the rigid ring). The caller holds the cell's lock."""
    if cup.model == "spring":
        return spring_seal(m, d, point, normal, cup)
    return seal_test(m, d, point, normal, cup.radius_m)


def spring_seal(
    m: mujoco.MjModel, d: mujoco.MjData, point: npt.ArrayLike, normal: npt.ArrayLike, cup: CupSpec
) -> SealResult:
    """Dex-Net 3.0's spring-model seal of `cup` approaching `point` (world, (3,)) along -`normal`.

    Depths are measured along the approach from `point`. The n ring vertices and `EDGE_SAMPLES` points on
    each perimeter spring are projected along the approach onto the surface (a ray each); so are the centre
    and 16 points inside the ring (at 0.4 r and 0.75 r). Reasons: `no_object` (the centre is on no movable
    body), `two_bodies` / `leak` (a ring or interior sample on another movable body / on nothing or a fixed
    one: an edge, a hole), `poke` (an interior point above the cone's faces: the surface pushes into the
    bellows), `poor_fit` (a spring stretched or compressed beyond `SPRING_STRAIN`). `score` is
    1 - strain / SPRING_STRAIN (clipped at 0), `fit` the largest strain. The caller holds the cell's lock.
    """
    p = np.asarray(point, dtype=float)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    u, v = tangent_frame(n)
    a = -n
    r, h, k = cup.radius_m, cup.cone_height_m, cup.vertices
    cutoff = RAY_START_M + 0.08

    def depth(offset: npt.NDArray[np.float64]) -> tuple[float, int]:
        t, body = _ray(m, d, p + offset + n * RAY_START_M, a, cutoff)
        return t - RAY_START_M, body

    d0, body = depth(np.zeros(3))
    if body < 0 or m.body_dofnum[body] == 0 or not math.isfinite(d0):
        return SealResult(0.0, "no_object", body, p + a * (d0 if math.isfinite(d0) else 0.0))
    # The ring: vertex j at angle 2 pi j / k, then EDGE_SAMPLES points on the chord to vertex j + 1.
    corners = [r * (math.cos(2 * math.pi * j / k) * u + math.sin(2 * math.pi * j / k) * v) for j in range(k)]
    ring_xy: list[npt.NDArray[np.float64]] = []
    for j in range(k):
        c0, c1 = corners[j], corners[(j + 1) % k]
        ring_xy += [c0 + (c1 - c0) * t for t in np.linspace(0.0, 1.0, EDGE_SAMPLES + 2)[:-1]]
    inner_xy = [
        rho * (math.cos(t) * u + math.sin(t) * v)
        for rho in (0.4 * r, 0.75 * r)
        for t in np.linspace(0, 2 * math.pi, 8, endpoint=False)
    ]
    ring = [depth(o) for o in ring_xy]
    inner = [depth(o) for o in inner_xy]
    first = min([dz for dz, _ in ring + inner if math.isfinite(dz)] + [d0])
    contact = p + a * first
    for dz, b in ring + inner:
        if b != body or not math.isfinite(dz):
            other = b >= 0 and m.body_dofnum[b] > 0
            return SealResult(0.0, "two_bodies" if other else "leak", body, contact)
    zs = np.array([dz for dz, _ in ring])
    pts = np.array([p + o + a * dz for o, (dz, _) in zip(ring_xy, ring, strict=True)])
    verts = pts[:: EDGE_SAMPLES + 1]
    # Perimeter springs along the surface, flexion springs straight across two vertices, cone springs to the
    # apex, which lies h above the ring's mean depth.
    seg = np.linalg.norm(pts - np.roll(pts, -1, axis=0), axis=1).reshape(k, EDGE_SAMPLES + 1).sum(axis=1)
    flex = np.linalg.norm(verts - np.roll(verts, -2, axis=0), axis=1)
    mean_depth = float(zs[:: EDGE_SAMPLES + 1].mean())
    apex = p + a * (mean_depth - h)
    cone = np.linalg.norm(verts - apex, axis=1)
    strain = max(
        float(np.max(np.abs(seg / (2 * r * math.sin(math.pi / k)) - 1.0))),
        float(np.max(np.abs(flex / (2 * r * math.sin(2 * math.pi / k)) - 1.0))),
        float(np.max(np.abs(cone / math.hypot(r, h) - 1.0))),
    )
    # The cone's faces run from the apex to the ring: at radius rho towards a ring point of depth z_ring
    # they lie at depth apex + (rho / r) (z_ring - apex); the surface must stay below them.
    ring_angle = np.array([math.atan2(float(o @ v), float(o @ u)) for o in ring_xy])
    for o, (dz, _) in zip(inner_xy, inner, strict=True):
        rho = float(np.linalg.norm(o))
        gap = np.angle(np.exp(1j * (ring_angle - math.atan2(float(o @ v), float(o @ u)))))
        z_ring = float(zs[int(np.argmin(np.abs(gap)))])
        apex_depth = mean_depth - h
        if dz < apex_depth + rho / r * (z_ring - apex_depth) - 1e-4:
            return SealResult(0.0, "poke", body, contact, strain)
    if d0 < mean_depth - h - 1e-4:
        return SealResult(0.0, "poke", body, contact, strain)
    score = max(0.0, 1.0 - strain / SPRING_STRAIN)
    reason: SealReason = "sealed" if strain <= SPRING_STRAIN else "poor_fit"
    return SealResult(score, reason, body, contact, strain, 1.0)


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
    """Dex-Net 3.0's suction wrench limits for `cup` under a vacuum dP (`vacuum_kpa`)."""

    cup: CupSpec
    vacuum_kpa: float
    kappa: float = BENDING_KAPPA

    @property
    def radius_m(self) -> float:
        return self.cup.radius_m

    @property
    def mu(self) -> float:
        return self.cup.mu

    @property
    def vacuum_force(self) -> float:
        """V = dP A_eff, newtons."""
        return self.vacuum_kpa * 1000.0 * self.cup.effective_area_m2

    @property
    def bending_limit(self) -> float:
        """The largest tangent torque |tau_x|, |tau_y|, N m."""
        if self.cup.bending_limit_nm is not None:
            return self.cup.bending_limit_nm * self.vacuum_kpa / self.cup.rated_kpa
        return math.pi * self.radius_m * self.kappa / math.sqrt(2.0)

    def violated(self, wrench: npt.NDArray[np.float64]) -> BreakReason | None:
        """The first limit the cup-frame wrench (f_x, f_y, f_z, tau_x, tau_y, tau_z) violates, or None."""
        fx, fy, fz, tx, ty, tz = (float(w) for w in wrench)
        big_v = self.vacuum_force
        if fz < -big_v:
            return "vacuum"
        normal = fz + big_v
        s3 = math.sqrt(3.0)
        if s3 * abs(fx) > self.mu * normal or s3 * abs(fy) > self.mu * normal:
            return "friction"
        if s3 * abs(tz) > self.radius_m * self.mu * normal:
            return "torsion"
        if max(abs(tx), abs(ty)) > self.bending_limit:
            return "bending"
        return None
