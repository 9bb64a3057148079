"""Suction grasping (Alg. 2 and Eq. 2), vectorised over every candidate of every object at once.

Candidates are the mask's pixels on a grid of stride `grasp.candidate_stride_px` that have a valid
image-space normal NV_T(p) (`pipeline.normals`). For each candidate p with normal n_p:

1. **Cup disc.** `DISC_SAMPLES` (37) points on a disc of radius r_suction in p's tangent plane (rings of
   1, 6, 12 and 18 at 0, r/3, 2r/3 and r), projected into the image with the camera intrinsics, so the
   disc's pixel size follows the depth. Sample j reads the measured point q_j and normal n_j under its pixel.
2. **Graspable points G** (Alg. 2's filter): sample j counts when its pixel lies on the same object's mask,
   has a valid normal, n_j is within phi of n_p, and q_j lies within r/2 of the disc sample (no step).
3. **Plane fit** per candidate over G: weighted mean and covariance C, and its smallest eigenvector (a
   batched shifted power iteration on tr(C) I - C from n_p); that plane normal N_plane, toward the camera,
   is the candidate's normal.
4. **Terms**, each in [0, 1] (docs/perception.md defines them):
   - S_theta = clip(1 - theta / (90 deg - delta), 0, 1), theta the angle between N_plane and "up";
   - S_d = clip(1 - d / R, 0, 1), d = |p - C_T| the distance to Alg. 1's centroid, R the largest such
     distance over the object's candidates (its radius seen from C_T);
   - S_g = |G| / 37, the supported fraction of the cup disc.
   FinalScore = w_theta S_theta + w_d S_d + w_g S_g (Eq. 2; `pipeline.result.Candidates.scores`).
5. **Rejections** (first that applies, codes of `pipeline.result.REASONS`): outside_workspace (p outside
   the workspace box), too_steep (the elevation of n_p or N_plane above the horizontal is <= delta),
   cup_off_surface (|G| < psi), near_wall (the disc, of half extent r sqrt(1 - n_x^2) along world x and
   likewise along y, crosses a side face of the workspace box moved in by `workspace.wall_margin_m`).
   Without a world pose the workspace tests are skipped (there is no world frame to hold the box in).
   With `grasp.max_com_offset_m` > 0 (not in the paper), off_centre: p lies farther than that,
   horizontally (across "up"), from the object's centroid C_T.

No per-point Python loop: one gather of (candidates x 37) samples, batched algebra, a loop over objects
only to slice results.

Arrays (`GraspScene`): the cloud (H, W, 3) float32 in result coordinates (world with a pose, else camera)
and in the camera frame, normals (H, W, 3) in the camera frame, normal_ok (H, W) bool, labels (H, W)
integer instance ids. Candidates come out in result coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from core.config import GraspConfig, WorkspaceConfig
from core.frame import Intrinsics
from pipeline.result import REASONS, Candidates


def _disc_pattern() -> npt.NDArray[np.float64]:
    rings = [(0.0, 1), (1 / 3, 6), (2 / 3, 12), (1.0, 18)]
    pts = []
    for radius, count in rings:
        for i in range(count):
            a = 2 * math.pi * (i + 0.5 * (count % 2 == 0)) / count
            pts.append((radius * math.cos(a), radius * math.sin(a)))
    return np.array(pts)


DISC = _disc_pattern()
"""Unit-disc sample offsets of the cup, (37, 2): rings of 1, 6, 12 and 18 at 0, r/3, 2r/3 and r."""
DISC_SAMPLES = len(DISC)
_RINGS = ((0, 1), (1, 7), (7, 19), (19, 37))
"""Index ranges of the disc's rings, centre first."""


def _disc_parents() -> npt.NDArray[np.intp]:
    """For each disc sample, its radial neighbour toward the centre: the nearest sample of the previous
    ring (the centre is its own parent), (37,)."""
    parent = np.zeros(DISC_SAMPLES, np.intp)
    for (lo0, hi0), (lo, hi) in zip(_RINGS[:-1], _RINGS[1:], strict=True):
        inner = DISC[lo0:hi0]
        for j in range(lo, hi):
            parent[j] = lo0 + int(np.argmin(((inner - DISC[j]) ** 2).sum(axis=1)))
    return parent


DISC_PARENT = _disc_parents()
"""Radial neighbour toward the centre of every disc sample, (37,) (`GraspConfig.curved_support`)."""

_POWER_STEPS = 12
"""Power-iteration steps of the per-candidate plane fit."""

_CODE = {name: i for i, name in enumerate(REASONS)}


@dataclass
class GraspScene:
    """What Alg. 2 reads from one frame; built once per frame and reused by `regrasp`.

    Read-only once built (its flat per-channel copies are made on first use); use one per thread.
    """

    points: npt.NDArray[np.float32]
    """Organised cloud in result coordinates, (H, W, 3), metres."""
    points_camera: npt.NDArray[np.float32]
    """The filtered cloud in the camera frame (`pipeline.normals.smoothed_cloud`), (H, W, 3): what the
    cup-disc samples read (Alg. 2's "filter P_T"; its noise is a few times lower than the raw cloud's)."""
    normals_camera: npt.NDArray[np.float32]
    """Unit normals in the camera frame toward the camera, (H, W, 3); 0 where invalid."""
    normal_ok: npt.NDArray[np.bool_]
    """Pixels with a valid normal, (H, W)."""
    labels: npt.NDArray[np.integer]
    """Instance ids, (H, W), 0 = none."""
    intrinsics: Intrinsics
    T_camera_result: npt.NDArray[np.float64]
    """4x4 transform from result coordinates to the camera frame (identity without a pose)."""
    up: npt.NDArray[np.float64]
    """Unit "up" in result coordinates, (3,)."""
    workspace_applies: bool
    """Whether the workspace box's tests apply (the frame has a world pose)."""
    _flat: tuple[npt.NDArray[np.float32], ...] | None = field(default=None, repr=False)
    _own: npt.NDArray[np.int32] | None = field(default=None, repr=False)

    def flat_channels(self) -> tuple[tuple[npt.NDArray[np.float32], ...], npt.NDArray[np.int32]]:
        """Camera-frame x, y, z of the points and of the normals as six flat (H*W,) arrays, and the
        instance id of every pixel with a valid normal (0 elsewhere), (H*W,): what cup samples gather."""
        if self._flat is None or self._own is None:
            pc = self.points_camera.reshape(-1, 3)
            nc = self.normals_camera.reshape(-1, 3)
            self._flat = tuple(np.ascontiguousarray(a[:, i], np.float32) for a in (pc, nc) for i in range(3))
            self._own = np.where(self.normal_ok, self.labels, 0).astype(np.int32).reshape(-1)
        return self._flat, self._own


def grasp_objects(
    scene: GraspScene,
    objects: dict[int, npt.NDArray[np.float64]],
    cfg: GraspConfig,
    workspace: WorkspaceConfig,
) -> dict[int, Candidates]:
    """Alg. 2's candidates of every object, by id. `objects` maps id -> Alg. 1's centroid C_T, (3,)."""
    ids = np.array(sorted(objects), dtype=np.int64)
    stride = max(1, int(cfg.candidate_stride_px))
    grid_labels = scene.labels[::stride, ::stride]
    sel = scene.normal_ok[::stride, ::stride] & np.isin(grid_labels, ids)
    rows, cols = np.nonzero(sel)
    cand_ids = grid_labels[rows, cols].astype(np.int64)
    rows, cols = rows * stride, cols * stride
    result = evaluate(scene, rows, cols, cand_ids, objects, cfg, workspace)
    order = np.argsort(cand_ids, kind="stable")
    bounds = (
        np.searchsorted(cand_ids[order], ids, side="left"),
        np.searchsorted(cand_ids[order], ids, "right"),
    )
    out: dict[int, Candidates] = {}
    for object_id, lo, hi in zip(ids, bounds[0], bounds[1], strict=True):
        idx = order[lo:hi]
        out[int(object_id)] = Candidates(
            points=result.points[idx],
            normals=result.normals[idx],
            pixels=result.pixels[idx],
            terms=result.terms[idx],
            reason=result.reason[idx],
        )
    return out


def evaluate(
    scene: GraspScene,
    rows: npt.NDArray[np.integer],
    cols: npt.NDArray[np.integer],
    cand_ids: npt.NDArray[np.integer],
    centroids: dict[int, npt.NDArray[np.float64]],
    cfg: GraspConfig,
    workspace: WorkspaceConfig,
) -> Candidates:
    """Evaluate the candidates at pixels (rows, cols), (N,), of objects `cand_ids`, (N,): one packed set."""
    n = len(rows)
    if n == 0:
        return Candidates.empty()
    r = float(cfg.cup_radius_m)
    p = scene.points[rows, cols].astype(np.float32)  # (N, 3)
    rot = scene.T_camera_result[:3, :3].astype(np.float32)
    n_p = scene.normals_camera[rows, cols] @ rot  # (N, 3), camera -> result: R^T n
    up = scene.up.astype(np.float32)
    sin_delta = math.sin(math.radians(cfg.delta_deg))
    # Alg. 2 evaluates the cup only where the point's own normal rises above delta (the rest: too_steep).
    steep_p = n_p @ up <= sin_delta
    e = np.nonzero(~steep_p)[0]
    count = np.zeros(n, np.int64)
    n_plane = n_p.astype(np.float64)
    if len(e):
        count[e], n_plane[e] = _cup_support(scene, rows[e], cols[e], cand_ids[e], cfg)

    # 4. The normalised terms.
    p = p.astype(np.float64)
    up = scene.up
    cos_theta = np.clip(n_plane @ up, -1.0, 1.0)
    theta = np.degrees(np.arccos(cos_theta))
    span = max(90.0 - float(cfg.delta_deg), 1e-6)
    s_theta = np.clip(1.0 - theta / span, 0.0, 1.0)
    table = np.zeros((int(cand_ids.max()) + 1, 3))
    for object_id, centroid in centroids.items():
        if object_id < len(table):
            table[object_id] = centroid
    d = np.linalg.norm(p - table[cand_ids], axis=1)
    radius = np.zeros(int(cand_ids.max()) + 1)
    np.maximum.at(radius, cand_ids, d)
    obj_r = radius[cand_ids]
    s_d = np.where(obj_r > 0, np.clip(1.0 - d / np.where(obj_r > 0, obj_r, 1.0), 0.0, 1.0), 1.0)
    s_g = count / DISC_SAMPLES

    # 5. Rejections, the first that applies.
    steep = steep_p | (cos_theta <= sin_delta)
    off_surface = count < int(cfg.psi)
    off_centre = np.zeros(n, bool)
    if cfg.max_com_offset_m > 0:
        rel = p - table[cand_ids]
        lever = np.linalg.norm(rel - np.outer(rel @ up, up), axis=1)  # horizontal: across "up"
        off_centre = lever > float(cfg.max_com_offset_m)
    reason = np.zeros(n, np.int8)
    if scene.workspace_applies:
        lo = np.asarray(workspace.min, float)
        hi = np.asarray(workspace.max, float)
        outside = np.any((p < lo) | (p > hi), axis=1)
        reach = r * np.sqrt(np.clip(1.0 - n_plane[:, :2] ** 2, 0.0, 1.0))  # disc half extent along x, y
        m = float(workspace.wall_margin_m)
        wall = np.any((p[:, :2] - reach < lo[:2] + m) | (p[:, :2] + reach > hi[:2] - m), axis=1)
    else:
        outside = np.zeros(n, bool)
        wall = np.zeros(n, bool)
    for name, hit in (
        ("off_centre", off_centre),
        ("near_wall", wall),
        ("cup_off_surface", off_surface),
        ("too_steep", steep),
        ("outside_workspace", outside),
    ):
        reason[hit] = _CODE[name]

    return Candidates(
        points=p.astype(np.float32),
        normals=n_plane.astype(np.float32),
        pixels=np.stack([rows, cols], axis=1).astype(np.int32),
        terms=np.stack([s_theta, s_d, s_g], axis=1).astype(np.float32),
        reason=reason,
    )


def _cup_support(
    scene: GraspScene,
    rows: npt.NDArray[np.integer],
    cols: npt.NDArray[np.integer],
    cand_ids: npt.NDArray[np.integer],
    cfg: GraspConfig,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Steps 1-3 of Alg. 2 for K candidates at pixels (rows, cols): |G| (K,) and N_plane (K, 3) in result
    coordinates. Works in the camera frame (distances and angles do not depend on the frame), on one
    (K, 37) array per coordinate."""
    h, w = scene.labels.shape
    (px_, py_, pz_, nx_, ny_, nz_), own_ids = scene.flat_channels()
    r = np.float32(cfg.cup_radius_m)
    centre = rows * w + cols
    p = np.stack([px_[centre], py_[centre], pz_[centre]], axis=1)  # (K, 3)
    n_p = np.stack([nx_[centre], ny_[centre], nz_[centre]], axis=1)
    # 1. The cup disc in each candidate's tangent plane, projected into the image.
    helper = np.where(np.abs(n_p[:, :1]) < 0.9, np.float32([[1, 0, 0]]), np.float32([[0, 1, 0]]))
    u = np.cross(n_p, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n_p, u)
    a = (r * DISC[:, 0]).astype(np.float32)[None, :]
    b = (r * DISC[:, 1]).astype(np.float32)[None, :]
    off = [a * u[:, i : i + 1] + b * v[:, i : i + 1] for i in range(3)]  # disc offsets, 3 x (K, M)
    z = p[:, 2:3] + off[2]
    k = scene.intrinsics
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = np.float32(1.0) / z
        col = np.rint(np.float32(k.fx) * (p[:, 0:1] + off[0]) * inv_z + np.float32(k.cx))
        row = np.rint(np.float32(k.fy) * (p[:, 1:2] + off[1]) * inv_z + np.float32(k.cy))
    inside = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    flat = np.where(inside, row * w + col, 0).astype(np.intp)

    # 2. Graspable points G: same object with a valid normal, within phi of n_p, no step.
    g = inside & (np.take(own_ids, flat) == cand_ids[:, None])
    cos_phi = np.float32(math.cos(math.radians(cfg.phi_deg)))
    sn = [np.take(ch, flat) for ch in (nx_, ny_, nz_)]  # sample normals, 3 x (K, M)
    cos_c = sn[0] * n_p[:, 0:1] + sn[1] * n_p[:, 1:2] + sn[2] * n_p[:, 2:3]
    d = [np.take(ch, flat) - p[:, i : i + 1] for i, ch in enumerate((px_, py_, pz_))]  # q - p, 3 x (K, M)
    step = (d[0] - off[0]) ** 2 + (d[1] - off[1]) ** 2 + (d[2] - off[2]) ** 2
    g &= step <= (0.5 * r) ** 2
    if cfg.curved_support:
        # A smooth surface: every radial step turns the normal by at most phi, the whole disc by at most
        # 2 phi, and the sample sags at most r/3 below the centre's tangent plane (no crease, no step).
        cos_pp = sn[0] * sn[0][:, DISC_PARENT] + sn[1] * sn[1][:, DISC_PARENT] + sn[2] * sn[2][:, DISC_PARENT]
        sag = -(d[0] * n_p[:, 0:1] + d[1] * n_p[:, 1:2] + d[2] * n_p[:, 2:3])
        cos_2phi = np.float32(math.cos(math.radians(min(2.0 * cfg.phi_deg, 89.0))))
        smooth = g & (cos_pp >= cos_phi) & (cos_c >= cos_2phi) & (sag <= r / 3)
        chain = smooth[:, :1] & (cos_c[:, :1] >= cos_phi)
        rings = [chain]
        for lo, hi in _RINGS[1:]:
            ok = smooth[:, lo:hi] & np.concatenate(rings, axis=1)[:, DISC_PARENT[lo:hi]]
            rings.append(ok)
        g = (g & (cos_c >= cos_phi)) | np.concatenate(rings, axis=1)
    else:
        g &= cos_c >= cos_phi
    count = g.sum(axis=1)

    # 3. A plane per candidate: weighted covariance C of G (its six entries), and its smallest
    # eigenvector by a shifted power iteration on tr(C) I - C started at n_p (batched over candidates;
    # the disc's two large eigenvalues make it converge in a few steps, about 0.5^k).
    gw = g.astype(np.float32)
    cnt = np.maximum(count, 1).astype(np.float32)
    dw = [x * gw for x in d]
    mean = [x.sum(axis=1) / cnt for x in dw]
    c = {(i, j): (dw[i] * d[j]).sum(axis=1) / cnt - mean[i] * mean[j] for i in range(3) for j in range(i, 3)}
    trace = c[0, 0] + c[1, 1] + c[2, 2]
    s00, s11, s22 = trace - c[0, 0], trace - c[1, 1], trace - c[2, 2]
    s01, s02, s12 = -c[0, 1], -c[0, 2], -c[1, 2]
    x, y, zz = n_p[:, 0].copy(), n_p[:, 1].copy(), n_p[:, 2].copy()
    for _ in range(_POWER_STEPS):
        x, y, zz = s00 * x + s01 * y + s02 * zz, s01 * x + s11 * y + s12 * zz, s02 * x + s12 * y + s22 * zz
        norm = np.maximum(np.sqrt(x * x + y * y + zz * zz), np.float32(1e-20))
        x, y, zz = x / norm, y / norm, zz / norm
    n_plane = np.stack([x, y, zz], axis=1).astype(np.float64)
    # Toward the camera (the camera frame's origin): n . p < 0.
    n_plane *= np.where(np.einsum("nk,nk->n", n_plane, p) > 0, -1.0, 1.0)[:, None]
    n_plane = np.where((count >= 3)[:, None], n_plane, n_p.astype(np.float64))
    rot = scene.T_camera_result[:3, :3]
    return count, n_plane @ rot  # camera -> result: R^T n, row-wise n @ R
