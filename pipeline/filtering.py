"""Mask filtering (Alg. 1): per mask, RANSAC for the largest planar area LP_i and the centroid C_i of its
inliers; the target T is then chosen by `pipeline.result.choose_target` (highest C_i along "up", the paper's
rule, or nearest to the camera, the authors' released code's rule).

RANSAC is vectorised over iterations and masks: every mask's `ransac_iterations` planes are drawn at once
(triples of points) and scored together against a subsample of each mask's points (one batched
(masks x points x planes) product); each best plane is refined by a least-squares fit to its inliers, and
its inliers among every point of the mask give C_i and the area (one pass over all masks' pixels).

A_T, the plane's area in square metres, is the sum of the inlier pixels' surface footprints: a pixel at
depth z seeing a plane with normal n covers z^3 / (fx fy |n . p|) square metres (p the point in the camera
frame; the obliquity is clipped at 84 degrees).

Arrays: instance ids (H, W) integer, 0 = none; points (H, W, 3) float32 metres in the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from scipy import ndimage

from core.config import FilteringConfig, WorkspaceConfig
from core.frame import Intrinsics

_SCORE_POINTS = 512
"""Points of a mask that score the RANSAC hypotheses (all of them when the mask is smaller)."""


@dataclass
class MaskPlane:
    """Alg. 1's result for one mask, in the camera frame."""

    centroid: npt.NDArray[np.float64]
    """C_i: centroid of the largest plane's inliers, (3,), metres."""
    normal: npt.NDArray[np.float64]
    """Unit normal of LP_i, (3,), toward the camera."""
    area_m2: float
    """Area of LP_i's inliers, square metres."""
    inliers: int
    """Number of inlier pixels."""


def ransac_planes(
    points: npt.NDArray[np.floating],
    groups: npt.NDArray[np.integer],
    n_groups: int,
    intrinsics: Intrinsics | None,
    cfg: FilteringConfig,
    rng: np.random.Generator,
) -> list[MaskPlane | None]:
    """RANSAC's largest plane of every group of points at once.

    `points` (n, 3) camera-frame metres, `groups` (n,) the group of each point in 0..n_groups-1. Returns
    one plane per group (None for a group with fewer than 3 points). Per group, `ransac_iterations`
    hypotheses are drawn from a random subsample of `_SCORE_POINTS` of its points and scored on it in one
    batched (groups x samples x hypotheses) product; the best is refined by a least-squares fit to its
    inliers; the final inliers, centroids and areas use every point (one pass over all groups, then
    per-group sums). Without `intrinsics` the areas are 0.
    """
    p = np.asarray(points, np.float32)
    g = np.asarray(groups, np.int64)
    counts = np.bincount(g, minlength=n_groups)[:n_groups]
    live = np.nonzero(counts >= 3)[0]
    out: list[MaskPlane | None] = [None] * n_groups
    if len(live) == 0:
        return out
    order = np.argsort(g, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)])[:-1]
    tol = np.float32(cfg.ransac_tolerance_m)
    k = max(1, int(cfg.ransac_iterations))

    # Hypotheses and their scores, all groups at once: samples (G, S, 3), planes (G, K, 3).
    c = counts[live][:, None]
    pick = starts[live][:, None] + np.minimum(
        (rng.random((len(live), _SCORE_POINTS)) * c).astype(np.int64), c - 1
    )
    sample = p[order[pick]]  # (G, S, 3)
    tri = rng.integers(0, _SCORE_POINTS, size=(len(live), k, 3))
    gi = np.arange(len(live))[:, None]
    a, b, cc = sample[gi, tri[..., 0]], sample[gi, tri[..., 1]], sample[gi, tri[..., 2]]
    normals = np.cross(b - a, cc - a)
    length = np.linalg.norm(normals, axis=2, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 1e-12)
    offsets = (normals * a).sum(axis=2)
    score = (np.abs(sample @ np.swapaxes(normals, 1, 2) - offsets[:, None, :]) <= tol).sum(axis=1)  # (G, K)
    score[length[..., 0] <= 1e-12] = -1  # a degenerate triple (repeated or collinear points) is no plane
    best = np.argmax(score, axis=1)
    bn = normals[np.arange(len(live)), best]  # (G, 3)
    bo = offsets[np.arange(len(live)), best]
    fit = (np.abs((sample @ bn[:, :, None])[..., 0] - bo[:, None]) <= tol).astype(np.float64)  # (G, S)

    # Least-squares refinement: the smallest principal axis of each best hypothesis's sample inliers.
    w = np.maximum(fit.sum(axis=1), 1.0)
    s64 = sample.astype(np.float64)
    mean = (fit[:, None, :] @ s64)[:, 0, :] / w[:, None]
    dev = (s64 - mean[:, None, :]) * fit[..., None]
    _, vecs = np.linalg.eigh(np.swapaxes(dev, 1, 2) @ dev)
    normal = vecs[:, :, 0]

    # Final inliers over every point: one pass, then per-group sums (bincount).
    slot = np.full(n_groups, -1)
    slot[live] = np.arange(len(live))
    sg = slot[g]
    has = sg >= 0
    sg = np.where(has, sg, 0)
    n32 = normal.astype(np.float32)
    o32 = (normal * mean).sum(axis=1).astype(np.float32)  # plane offsets n . mean
    px, py, pz = p[:, 0], p[:, 1], p[:, 2]
    along = n32[sg, 0] * px + n32[sg, 1] * py + n32[sg, 2] * pz  # n . p
    inl = (has & (np.abs(along - o32[sg]) <= tol)).astype(np.float32)
    n_in = np.bincount(g, weights=inl, minlength=n_groups)[:n_groups].round().astype(np.int64)
    centroid = np.stack(
        [np.bincount(g, weights=c * inl, minlength=n_groups)[:n_groups] for c in (px, py, pz)], 1
    )
    centroid /= np.maximum(n_in, 1)[:, None]
    area = np.zeros(n_groups)
    if intrinsics is not None:
        # Footprint of each inlier pixel on its plane: z^3 / (fx fy |n . p|), obliquity clipped at 84 deg
        # (|n . p| >= 0.1 z).
        facing = np.maximum(np.abs(along), np.float32(0.1) * pz)
        foot = pz**3 / (np.float32(intrinsics.fx * intrinsics.fy) * np.maximum(facing, np.float32(1e-12)))
        area = np.bincount(g, weights=foot * inl, minlength=n_groups)[:n_groups]
    for j, group in enumerate(live):
        nrm = normal[j]
        cen = centroid[group] if n_in[group] > 0 else mean[j]
        if nrm @ cen > 0:
            nrm = -nrm
        out[int(group)] = MaskPlane(cen, nrm, float(area[group]), int(n_in[group]))
    return out


def largest_plane(
    points: npt.NDArray[np.floating],
    intrinsics: Intrinsics | None,
    cfg: FilteringConfig,
    rng: np.random.Generator,
) -> MaskPlane | None:
    """RANSAC's largest plane among `points`, (n, 3) camera-frame metres; None with fewer than 3 points.
    Without `intrinsics` the plane's area is not computed (0). (`ransac_planes` for one group.)"""
    return ransac_planes(points, np.zeros(len(points), np.int64), 1, intrinsics, cfg, rng)[0]


def filter_masks(
    points_camera: npt.NDArray[np.float32],
    valid: npt.NDArray[np.bool_],
    labels: npt.NDArray[np.integer],
    intrinsics: Intrinsics,
    cfg: FilteringConfig,
) -> dict[int, MaskPlane | None]:
    """Alg. 1's largest plane of every instance in `labels` (H, W) by id, all masks in one batch; None for
    an instance with fewer than 3 depth readings. Deterministic (a fixed random seed)."""
    flat = labels.reshape(-1)
    idx = np.flatnonzero((flat > 0) & valid.reshape(-1))
    ids = np.flatnonzero(np.bincount(flat[idx]))
    if len(ids) == 0:
        return {}
    lut = np.zeros(int(ids.max()) + 1, np.int64)
    lut[ids] = np.arange(len(ids))
    planes = ransac_planes(
        points_camera.reshape(-1, 3)[idx],
        lut[flat[idx]],
        len(ids),
        intrinsics,
        cfg,
        np.random.default_rng(1000),
    )
    return {int(i): plane for i, plane in zip(ids, planes, strict=True)}


OCCLUSION_STEP_M = 0.005
"""A neighbouring object counts as lying over a mask's border when it is this much higher, metres."""
OCCLUSION_REACH_PX = 4
"""How far across a border (pixels) the neighbour is looked for: past the band of missing depth that
time-of-flight cameras leave along depth edges."""


def occluded_fractions(
    labels: npt.NDArray[np.integer],
    height: npt.NDArray[np.floating],
    valid: npt.NDArray[np.bool_],
    step_m: float = OCCLUSION_STEP_M,
    reach_px: int = OCCLUSION_REACH_PX,
) -> dict[int, float]:
    """Per object id, the fraction of its border pixels next to another object that is higher by more
    than `step_m` (something lies on it, or leans over it): 0 for a free part on top of the heap, large
    for a part pinned under others. labels (H, W) ids (0 none), height (H, W) metres along "up", valid
    (H, W). A pixel is on the border when a pixel `reach_px` away in one of 8 directions has another id
    (or none); it is occluded when such a pixel has another object's id with a valid, higher reading."""
    lab = np.asarray(labels, np.int64)
    h, w = lab.shape
    ok = valid & (lab > 0)
    border = np.zeros((h, w), bool)
    under = np.zeros((h, w), bool)
    k = int(reach_px)
    for dy, dx in ((-k, 0), (k, 0), (0, -k), (0, k), (-k, -k), (-k, k), (k, -k), (k, k)):
        ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
        xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
        a, b = lab[ys, xs], lab[yd, xd]
        differs = (a > 0) & (b != a)
        border[ys, xs] |= differs
        under[ys, xs] |= (
            differs & (b > 0) & ok[yd, xd] & ok[ys, xs] & (height[yd, xd] > height[ys, xs] + step_m)
        )
    ids = lab[border]
    if ids.size == 0:
        return {}
    n_border = np.bincount(ids)
    n_under = np.bincount(lab[border & under], minlength=len(n_border))
    return {int(i): float(n_under[i] / n_border[i]) for i in np.nonzero(n_border)[0] if i > 0}


OVERHANG_BAND_M = 0.01
"""Width of the band around a mask in which `overhangs` looks for neighbours higher than the part, metres."""


def overhangs(
    labels: npt.NDArray[np.integer],
    height: npt.NDArray[np.floating],
    valid: npt.NDArray[np.bool_],
    depth: npt.NDArray[np.floating],
    fx: float,
    band_m: float = OVERHANG_BAND_M,
    step_m: float = OCCLUSION_STEP_M,
) -> dict[int, float]:
    """Per object id, the fraction of the valid pixels in a band `band_m` wide around its mask that belong
    to another object standing more than `step_m` higher than the object's own top (its 95th-percentile
    height): such a neighbour overlaps or leans over the part, which catches on it when lifted (the
    `filtering.max_overhang` preference). Unlike `occluded_fractions` (a higher neighbour right at the
    border, compared pixel to pixel), this compares the neighbours with the part's highest face, so a part
    lying lower than the objects around it counts even where its border is steep. labels (H, W) ids (0
    none), height (H, W) metres along "up", valid (H, W), depth (H, W) metres along the camera axis (sets
    the band's width in pixels), fx the focal length, pixels."""
    lab = np.asarray(labels, np.int64)
    ok = valid & (lab > 0)
    out: dict[int, float] = {}
    slices = ndimage.find_objects(np.where(ok, lab, 0))
    h, w = lab.shape
    for i, sl in enumerate(slices, start=1):
        if sl is None:
            continue
        own = ok[sl] & (lab[sl] == i)
        z_cam = float(np.median(depth[sl][own]))
        r = max(1, round(band_m * fx / max(z_cam, 1e-3)))
        y0, y1 = max(0, sl[0].start - r), min(h, sl[0].stop + r)
        x0, x1 = max(0, sl[1].start - r), min(w, sl[1].stop + r)
        mine = lab[y0:y1, x0:x1] == i
        grown = cv2.dilate(mine.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)).astype(bool)
        band = grown & ~mine & valid[y0:y1, x0:x1]
        n = int(np.count_nonzero(band))
        if n == 0:
            out[i] = 0.0
            continue
        top = float(np.percentile(height[sl][own], 95))
        other = ok[y0:y1, x0:x1] & ~mine & (height[y0:y1, x0:x1] > top + step_m)
        out[i] = float(np.count_nonzero(band & other) / n)
    return out


def wall_gaps(
    labels: npt.NDArray[np.integer],
    points: npt.NDArray[np.floating],
    valid: npt.NDArray[np.bool_],
    workspace: WorkspaceConfig,
) -> dict[int, float]:
    """Per object id, the smallest horizontal distance (m) from its valid world points to the side faces of
    the workspace box (x and y; negative outside it): about 0 for a part lying against the bin's wall
    (`filtering.wall_clearance_m`). labels (H, W) ids (0 none), points (H, W, 3) world, valid (H, W)."""
    own = np.where(valid, labels, 0)
    ids = [int(i) for i in np.flatnonzero(np.bincount(own.ravel())) if i > 0]
    if not ids:
        return {}
    (x0, y0), (x1, y1) = workspace.min[:2], workspace.max[:2]
    x, y = points[..., 0], points[..., 1]
    gap = np.minimum(np.minimum(x - x0, x1 - x), np.minimum(y - y0, y1 - y))
    found = ndimage.minimum(gap, own, ids)
    return {i: float(g) for i, g in zip(ids, np.atleast_1d(found), strict=True)}
