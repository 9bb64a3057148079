"""Mask filtering (Alg. 1): per mask, RANSAC for the largest planar area LP_i and the centroid C_i of its
inliers; the target T is then chosen by `pipeline.result.choose_target` (highest C_i along "up", the paper's
rule, or nearest to the camera, the authors' released code's rule).

RANSAC is vectorised: all iterations' planes are drawn at once (`ransac_iterations` triples of points),
scored together against a subsample of the mask's points (one (points x planes) distance matrix); the
best plane is refined by a least-squares fit to its inliers, and its inliers among every point of the
mask give C_i and the area.

A_T, the plane's area in square metres, is the sum of the inlier pixels' surface footprints: a pixel at
depth z seeing a plane with normal n covers z^3 / (fx fy |n . p|) square metres (p the point in the camera
frame; the obliquity is clipped at 84 degrees).

Arrays: instance ids (H, W) integer, 0 = none; points (H, W, 3) float32 metres in the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from pipeline.config import FilteringConfig
from pipeline.frame import Intrinsics

_SCORE_POINTS = 1024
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


def largest_plane(
    points: npt.NDArray[np.floating],
    intrinsics: Intrinsics | None,
    cfg: FilteringConfig,
    rng: np.random.Generator,
) -> MaskPlane | None:
    """RANSAC's largest plane among `points`, (n, 3) camera-frame metres; None with fewer than 3 points.

    Hypotheses are drawn from and scored on a random subsample of at most 1024 points; the best one is
    refined by a least-squares fit to its subsample inliers, and the final inliers, centroid and area use
    every point. Without `intrinsics` the plane's area is not computed (0).
    """
    n = len(points)
    if n < 3:
        return None
    p = np.asarray(points, np.float32)
    tol = float(cfg.ransac_tolerance_m)
    k = max(1, int(cfg.ransac_iterations))
    sample = p if n <= _SCORE_POINTS else p[rng.integers(0, n, _SCORE_POINTS)]
    sample = sample.astype(np.float64)
    tri = rng.integers(0, len(sample), size=(k, 3))
    a, b, c = sample[tri[:, 0]], sample[tri[:, 1]], sample[tri[:, 2]]
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1)
    good = length > 1e-12
    if np.any(good):
        normals = normals[good] / length[good, None]
        offsets = np.einsum("ij,ij->i", normals, a[good])
        counts = (np.abs(sample @ normals.T - offsets) <= tol).sum(axis=0)
        best = int(np.argmax(counts))
        fit = sample[np.abs(sample @ normals[best] - offsets[best]) <= tol]
    else:
        fit = sample
    # Least-squares refinement: the smallest principal axis of the best hypothesis's inliers.
    mean = fit.mean(axis=0)
    if len(fit) >= 3:
        _, vecs = np.linalg.eigh((fit - mean).T @ (fit - mean))
        normal = vecs[:, 0]
    else:
        normal = -mean / max(float(np.linalg.norm(mean)), 1e-12)
    inliers = np.abs((p - mean.astype(np.float32)) @ normal.astype(np.float32)) <= tol
    q = p[inliers] if np.any(inliers) else p
    centroid = q.mean(axis=0, dtype=np.float64)
    if normal @ centroid > 0:
        normal = -normal
    area = 0.0
    if intrinsics is not None:
        # Footprint of each inlier pixel on the plane: z^3 / (fx fy |n . p|), obliquity clipped at 84 deg.
        q64 = q.astype(np.float64)
        facing = np.maximum(np.abs(q64 @ normal), 0.1 * np.linalg.norm(q64, axis=1))
        area = float(np.sum(q64[:, 2] ** 3 / (intrinsics.fx * intrinsics.fy * np.maximum(facing, 1e-12))))
    return MaskPlane(centroid, normal, area, int(len(q)))


def filter_masks(
    points_camera: npt.NDArray[np.float32],
    valid: npt.NDArray[np.bool_],
    labels: npt.NDArray[np.integer],
    intrinsics: Intrinsics,
    cfg: FilteringConfig,
) -> dict[int, MaskPlane | None]:
    """Alg. 1's largest plane of every instance in `labels` (H, W) by id; None for an instance with fewer
    than 3 depth readings. Deterministic: each mask's RANSAC draws from a generator seeded by its id."""
    out: dict[int, MaskPlane | None] = {}
    for index, box in enumerate(ndimage.find_objects(labels)):
        if box is None:
            continue
        object_id = index + 1
        sel = (labels[box] == object_id) & valid[box]
        out[object_id] = largest_plane(
            points_camera[box][sel], intrinsics, cfg, np.random.default_rng(1000 + object_id)
        )
    return out
