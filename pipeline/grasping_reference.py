"""A straightforward reference implementation of Alg. 2, used only by `seg2grasp bench-perception`.

It does the work of `pipeline.grasping` the way the paper's pseudo-code reads: a k-d tree over the
object's points P_T, then a Python loop over the candidates; for each one, the points within r_suction
(a ball query), those whose normal is within phi of the candidate's, the count test, a plane fit by an
eigen decomposition and the three terms. It reads the same candidates (the pixel grid over the mask),
the same image-space normals and the same centroid C_T, so the two can be timed against each other.

Its S_g is the supported fraction of the points a flat, fully supported cup disc would hold at that depth
(pi r^2 over the pixel footprint (z / fx)^2), and a candidate passes the count test when that fraction is
at least psi / 37 (the vectorised version's threshold on its 37 disc samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from core.config import GraspConfig, WorkspaceConfig
from pipeline.grasping import DISC_SAMPLES


@dataclass
class ReferenceResult:
    """The reference's answer for one object."""

    candidates: int
    """Candidates evaluated."""
    valid: int
    """Candidates that passed every test."""
    best_point: np.ndarray | None
    """SP_opt, (3,), or None."""
    best_normal: np.ndarray | None
    """NV_opt, (3,), or None."""


def reference_grasp(
    points: np.ndarray,
    normals: np.ndarray,
    normal_ok: np.ndarray,
    labels: np.ndarray,
    object_id: int,
    centroid: np.ndarray,
    camera_position: np.ndarray,
    fx: float,
    up: np.ndarray,
    cfg: GraspConfig,
    workspace: WorkspaceConfig | None,
) -> ReferenceResult:
    """Alg. 2 for one object with a per-candidate loop over a k-d tree. Arrays as in `pipeline.grasping`."""
    mask = (labels == object_id) & normal_ok
    pts = points[mask].astype(np.float64)
    nrm = normals[mask].astype(np.float64)
    if len(pts) == 0:
        return ReferenceResult(0, 0, None, None)
    tree = cKDTree(pts)
    stride = max(1, cfg.candidate_stride_px)
    grid = np.zeros(mask.shape, bool)
    grid[::stride, ::stride] = True
    rows, cols = np.nonzero(grid & mask)
    r = cfg.cup_radius_m
    cos_phi = math.cos(math.radians(cfg.phi_deg))
    sin_delta = math.sin(math.radians(cfg.delta_deg))
    w = np.array([cfg.w_theta, cfg.w_d, cfg.w_g], float)
    w /= w.sum()
    kept: list[tuple[float, np.ndarray, np.ndarray, float, float]] = []
    distances = []
    for row, col in zip(rows, cols, strict=True):
        p = points[row, col].astype(np.float64)
        n = normals[row, col].astype(np.float64)
        distances.append(float(np.linalg.norm(p - centroid)))
        if n @ up <= sin_delta:
            continue
        near = tree.query_ball_point(p, r)
        aligned = [j for j in near if nrm[j] @ n >= cos_phi]
        depth = float(np.linalg.norm(p - camera_position))
        expected = math.pi * r * r / (depth / fx) ** 2
        support = len(aligned) / expected
        if support < cfg.psi / DISC_SAMPLES or len(aligned) < 3:
            continue
        q = pts[aligned]
        vals, vecs = np.linalg.eigh(np.cov((q - q.mean(axis=0)).T))
        plane = vecs[:, 0]
        if plane @ (camera_position - p) < 0:
            plane = -plane
        if plane @ up <= sin_delta:
            continue
        if workspace is not None:
            lo, hi = np.asarray(workspace.min), np.asarray(workspace.max)
            if np.any(p < lo) or np.any(p > hi):
                continue
            reach = r * np.sqrt(np.clip(1 - plane[:2] ** 2, 0, 1))
            m = workspace.wall_margin_m
            if np.any(p[:2] - reach < lo[:2] + m) or np.any(p[:2] + reach > hi[:2] - m):
                continue
        theta = math.degrees(math.acos(min(1.0, max(-1.0, float(plane @ up)))))
        s_theta = min(1.0, max(0.0, 1 - theta / (90 - cfg.delta_deg)))
        kept.append((s_theta, p, plane, min(1.0, support), float(np.linalg.norm(p - centroid))))
    if not kept:
        return ReferenceResult(len(rows), 0, None, None)
    radius = max(distances) if distances else 1.0
    best = max(
        kept, key=lambda k: w[0] * k[0] + w[1] * (1 - k[4] / radius if radius > 0 else 1.0) + w[2] * k[3]
    )
    return ReferenceResult(len(rows), len(kept), best[1], best[2])
