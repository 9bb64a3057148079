"""The weight-free `geometric` segmenter: depth-only "concavity-edge" segmentation of the bin contents.

Steps (all vectorised image operations):

1. Image-space normals of the depth image (`pipeline.normals`, smoothed more beyond 0.8 m: `scale_for`).
2. The bin floor: RANSAC's largest plane (`pipeline.filtering.largest_plane`) among workspace points whose
   normal faces "up" (world +z with a pose; every valid point without one), and every point within
   `floor band` of it (0.75 x the depth-jump threshold at that depth) is floor, not an object.
3. Edges: depth jumps between 4-neighbours of the 5 x 5 median-filtered depth (steps stay sharp, noise
   drops) larger than `depth_jump_m` x (z / 0.5 m) (the threshold grows with depth like the pixel
   footprint), plus *concave* creases between normals 4 pixels apart: the pair (p, q) is concave when
   (n_p - n_q) . (x_p - x_q) < 0 (the LCCP convexity criterion) and the normals differ by more than
   `concave_angle_deg`. Pixels without a valid normal are edges too. Convex creases
   (the edges of a box, the ridge of a lying can) never split an object.
4. Regions: the foreground (inside the workspace, not floor) minus the edges, eroded by one pixel,
   split into 4-connected components; components smaller than a quarter of `min_area_px` are not seeds.
5. A marker watershed (`cv2.watershed`) over Eq. 1's inverted depth S'_D grows the seeds over the edge
   bands; the background floods only what no seed reaches (its front costs more than any step inside
   the foreground), and the watershed's one-pixel ridges go to a neighbouring object; masks smaller
   than `min_area_px` are dropped.
6. Bin walls inside the workspace box (with a pose): a region whose normals are mostly within 30 degrees
   of horizontal and which lies within 2 cm of a side face of the box is a wall, not an object.

Limits: objects that touch side by side at the same height with parallel faces merge (there is no
depth edge between them); dense heaps over-merge or fragment (see docs/perception.md for measured rates).
Threads: `segment` may be called from any thread; an instance holds no per-frame state.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from core.config import FilteringConfig, SegmentationConfig, WorkspaceConfig
from core.frame import Frame
from pipeline.filtering import largest_plane
from pipeline.fusion import inverted_depth
from pipeline.normals import estimate_normals, scale_for

_CREASE_PX = 4
"""Pixel distance between the two normals compared by the concavity test."""
_FLOOR_SAMPLES = 4000
"""Points that RANSAC fits the floor plane to."""


class GeometricSegmenter:
    """Depth-only instance segmentation; implements `pipeline.segment.Segmenter`."""

    def __init__(self, cfg: SegmentationConfig, workspace: WorkspaceConfig | None = None) -> None:
        self.cfg = cfg
        self.workspace = workspace

    def segment(
        self,
        frame: Frame,
        fused: npt.NDArray[np.float32],
        valid: npt.NDArray[np.bool_],
        workspace: npt.NDArray[np.bool_],
    ) -> npt.NDArray[np.uint16]:
        """Instance ids, (H, W) uint16, 0 = background, restricted to `workspace`."""
        depth = np.where(valid, frame.depth, 0).astype(np.float32)
        normals, ok = estimate_normals(depth, valid, frame.intrinsics, *scale_for(depth, valid))
        points = frame.points_camera()
        points[~valid] = 0.0  # NaN depth gives NaN points
        return self.segment_reusing_normals(frame, fused, valid, workspace, points, normals, ok)

    def segment_reusing_normals(
        self,
        frame: Frame,
        fused: npt.NDArray[np.float32],
        valid: npt.NDArray[np.bool_],
        workspace: npt.NDArray[np.bool_],
        points_camera: npt.NDArray[np.float32],
        normals: npt.NDArray[np.float32],
        ok: npt.NDArray[np.bool_],
    ) -> npt.NDArray[np.uint16]:
        """`segment` reusing the caller's camera-frame cloud and normals ((H, W, 3) each) and normal
        validity (H, W), as `pipeline.normals.estimate_normals` gives them (the pipeline computes them
        once for segmentation and grasping; `pipeline.segment.ReusesNormals`). `fused` is not used."""
        cfg = self.cfg
        depth = np.where(valid, frame.depth, 0).astype(np.float32)
        pose = frame.T_world_camera
        points = points_camera
        up_cam = (
            np.asarray(pose, np.float64)[:3, :3].T @ np.array([0.0, 0.0, 1.0]) if pose is not None else None
        )
        jump = (cfg.depth_jump_m / 0.5) * depth  # (H, W) threshold per pixel

        # Depth jumps are looked for in a 5 x 5 median of the depth: it keeps steps sharp and cuts the
        # per-pixel noise (which grows with z^2) about four times.
        median = cv2.medianBlur(depth, 5)
        stepped = np.where(valid & (median > 0), median, depth)
        floor = self._floor(points, normals, ok, workspace, jump, up_cam)
        edges = self._edges(stepped, normals, ok, points, jump, valid)
        fg = workspace & ~floor
        interior = fg & ~edges
        interior = cv2.erode(interior.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        _, seeds, stats, _ = cv2.connectedComponentsWithStats(interior.astype(np.uint8), connectivity=4)
        small = stats[:, cv2.CC_STAT_AREA] < max(1, cfg.min_area_px // 4)
        small[0] = True
        keep = np.cumsum(~small) * (~small)  # new ids 1..K for kept seeds, 0 for dropped
        markers = keep[seeds].astype(np.int32)
        n_kept = int(keep.max())
        background = n_kept + 1
        markers[~fg] = background
        # The flooding image: Eq. 1's S'_D over the foreground, rescaled to 64..255, and 0 elsewhere, so
        # that the background's front (a step of at least 64 levels) only floods what no seed reaches.
        inv = inverted_depth(depth, fg)
        gray = np.where(fg, np.float32(64) + np.float32(191) * inv, 0).astype(np.uint8)
        image = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
        cv2.watershed(image, markers)
        objects = np.where((markers > 0) & (markers < background), markers, 0).astype(np.uint16)
        # cv2.watershed marks a one-pixel boundary (-1) wherever two fronts meet, also between an object
        # and the background: give those foreground pixels to a neighbouring object.
        ridge = fg & (markers == -1)
        labels = np.where(ridge, cv2.dilate(objects, np.ones((3, 3), np.uint8)), objects)
        labels = np.where(fg, labels, 0)

        if pose is not None and self.workspace is not None:
            labels = self._drop_walls(labels, normals, ok, points, np.asarray(pose, np.float64))
        return _relabel(labels, cfg.min_area_px)

    def _floor(
        self,
        points: npt.NDArray[np.float32],
        normals: npt.NDArray[np.float32],
        ok: npt.NDArray[np.bool_],
        workspace: npt.NDArray[np.bool_],
        jump: npt.NDArray[np.float32],
        up_cam: npt.NDArray[np.float64] | None,
    ) -> npt.NDArray[np.bool_]:
        """Pixels on the bin floor: near RANSAC's largest up-facing plane, (H, W)."""
        cand = workspace & ok
        if up_cam is not None:
            cand &= _dot(normals, up_cam) > math.cos(math.radians(20))
        idx = np.flatnonzero(cand)
        if len(idx) < 3:
            return np.zeros(cand.shape, bool)
        rng = np.random.default_rng(7)
        if len(idx) > _FLOOR_SAMPLES:
            idx = rng.choice(idx, _FLOOR_SAMPLES, replace=False)
        pts = points.reshape(-1, 3)[idx]
        band_mid = 0.75 * float(np.median(jump.reshape(-1)[idx]))
        plane = largest_plane(
            pts, None, FilteringConfig(ransac_iterations=96, ransac_tolerance_m=band_mid), rng
        )
        if plane is None:
            return np.zeros(cand.shape, bool)
        dist = np.abs(_dot(points, plane.normal) - np.float32(plane.normal @ plane.centroid))
        return workspace & (dist < 0.75 * jump)

    def _edges(
        self,
        depth: npt.NDArray[np.float32],
        normals: npt.NDArray[np.float32],
        ok: npt.NDArray[np.bool_],
        points: npt.NDArray[np.float32],
        jump: npt.NDArray[np.float32],
        valid: npt.NDArray[np.bool_],
    ) -> npt.NDArray[np.bool_]:
        """Depth-jump edges, concave creases and pixels without a valid normal, (H, W)."""
        edges = ~ok | ~valid
        dx = np.abs(depth[:, 1:] - depth[:, :-1]) > np.minimum(jump[:, 1:], jump[:, :-1])
        dy = np.abs(depth[1:, :] - depth[:-1, :]) > np.minimum(jump[1:, :], jump[:-1, :])
        edges[:, 1:] |= dx
        edges[:, :-1] |= dx
        edges[1:, :] |= dy
        edges[:-1, :] |= dy
        cos_max = np.float32(math.cos(math.radians(self.cfg.concave_angle_deg)))
        n_ch = [np.ascontiguousarray(normals[..., i]) for i in range(3)]
        p_ch = [np.ascontiguousarray(points[..., i]) for i in range(3)]
        s = _CREASE_PX
        for axis in (0, 1):
            a = (slice(None, -s), slice(None)) if axis == 0 else (slice(None), slice(None, -s))
            b = (slice(s, None), slice(None)) if axis == 0 else (slice(None), slice(s, None))
            na, nb = [c[a] for c in n_ch], [c[b] for c in n_ch]
            pa, pb = [c[a] for c in p_ch], [c[b] for c in p_ch]
            concave = sum((na[i] - nb[i]) * (pa[i] - pb[i]) for i in range(3)) < 0
            bent = na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2] < cos_max
            crease = concave & bent & ok[a] & ok[b]
            edges[a] |= crease
            edges[b] |= crease
        return edges

    def _drop_walls(
        self,
        labels: npt.NDArray[np.integer],
        normals: npt.NDArray[np.float32],
        ok: npt.NDArray[np.bool_],
        points_camera: npt.NDArray[np.float32],
        pose: npt.NDArray[np.float64],
    ) -> npt.NDArray[np.integer]:
        """Remove regions that are bin walls: at least 70 % of their normals within 30 degrees of
        horizontal and more than half of their points within 2 cm of a side face (per-region sums)."""
        assert self.workspace is not None
        lo = np.asarray(self.workspace.min)
        hi = np.asarray(self.workspace.max)
        up_cam = pose[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        flat = labels.reshape(-1)
        idx = np.flatnonzero(flat)  # only the regions' pixels
        lab = flat[idx]
        okf = ok.reshape(-1)[idx]
        nrm = normals.reshape(-1, 3)[idx]
        pts = points_camera.reshape(-1, 3)[idx]
        steep = okf & (np.abs(nrm @ up_cam.astype(np.float32)) < math.sin(math.radians(30)))
        wx = pts @ pose[0, :3].astype(np.float32) + np.float32(pose[0, 3])
        wy = pts @ pose[1, :3].astype(np.float32) + np.float32(pose[1, 3])
        near = okf & ((wx < lo[0] + 0.02) | (wx > hi[0] - 0.02) | (wy < lo[1] + 0.02) | (wy > hi[1] - 0.02))
        n = int(flat.max()) + 1
        n_ok = np.bincount(lab, weights=okf, minlength=n)
        n_steep = np.bincount(lab, weights=steep, minlength=n)
        n_near = np.bincount(lab, weights=near, minlength=n)
        wall = (n_ok > 0) & (n_steep >= 0.7 * n_ok) & (n_near > 0.5 * n_ok)
        wall[0] = False
        return np.where(wall[labels], 0, labels) if wall.any() else labels


def _dot(a: npt.NDArray[np.float32], v: npt.NDArray[np.floating]) -> npt.NDArray[np.float32]:
    """a . v per pixel for an (H, W, 3) array and a 3-vector, one coordinate plane at a time, (H, W)."""
    v32 = np.asarray(v, np.float32)
    return a[..., 0] * v32[0] + a[..., 1] * v32[1] + a[..., 2] * v32[2]


def _relabel(labels: npt.NDArray[np.integer], min_area: int) -> npt.NDArray[np.uint16]:
    """Drop regions smaller than `min_area` pixels and number the rest 1..K in their seeds' order (the
    raster order of each seed's first pixel)."""
    counts = np.bincount(labels.reshape(-1))
    keep = counts >= min_area
    keep[0] = False
    table = (np.cumsum(keep) * keep).astype(np.uint16)
    return table[labels]
