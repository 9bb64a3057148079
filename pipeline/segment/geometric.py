"""The weight-free `geometric` segmenter: depth-only "concavity-edge" segmentation of the bin contents.

Steps (all vectorised image operations):

1. Image-space normals of the depth image (`pipeline.normals`).
2. The bin floor: RANSAC's largest plane (`pipeline.filtering.largest_plane`) among workspace points whose
   normal faces "up" (world +z with a pose; every valid point without one), and every point within
   `floor band` of it (0.75 x the depth-jump threshold at that depth) is floor, not an object.
3. Edges: depth jumps between 4-neighbours larger than `depth_jump_m` x (z / 0.5 m) (the jump threshold
   grows with depth like the pixel footprint), plus *concave* creases between normals 4 pixels apart: the
   pair (p, q) is concave when (n_p - n_q) . (x_p - x_q) < 0 (the LCCP convexity criterion) and the normals
   differ by more than `concave_angle_deg`. Pixels without a valid normal are edges too. Convex creases
   (the edges of a box, the ridge of a lying can) never split an object.
4. Regions: the foreground (inside the workspace, not floor) minus the edges, eroded by one pixel,
   split into 4-connected components; components smaller than a quarter of `min_area_px` are not seeds.
5. A marker watershed (`cv2.watershed`) over Eq. 1's inverted depth S'_D grows the seeds over the edge
   bands, stopping at the background; masks smaller than `min_area_px` are dropped.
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
from scipy import ndimage

from pipeline.config import FilteringConfig, SegmentationConfig, WorkspaceConfig
from pipeline.filtering import largest_plane
from pipeline.frame import Frame
from pipeline.fusion import inverted_depth
from pipeline.normals import estimate_normals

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
        normals, ok = estimate_normals(depth, valid, frame.intrinsics)
        return self.segment_with_normals(frame, valid, workspace, frame.points_camera(), normals, ok)

    def segment_with_normals(
        self,
        frame: Frame,
        valid: npt.NDArray[np.bool_],
        workspace: npt.NDArray[np.bool_],
        points_camera: npt.NDArray[np.float32],
        normals: npt.NDArray[np.float32],
        ok: npt.NDArray[np.bool_],
    ) -> npt.NDArray[np.uint16]:
        """`segment` reusing the caller's camera-frame cloud and normals ((H, W, 3) each) and normal
        validity (H, W), as `pipeline.normals.estimate_normals` gives them (the pipeline computes them
        once for segmentation and grasping)."""
        cfg = self.cfg
        depth = np.where(valid, frame.depth, 0).astype(np.float32)
        pose = frame.T_world_camera
        points = points_camera
        up_cam = (
            np.asarray(pose, np.float64)[:3, :3].T @ np.array([0.0, 0.0, 1.0]) if pose is not None else None
        )
        jump = (cfg.depth_jump_m / 0.5) * depth  # (H, W) threshold per pixel

        floor = self._floor(points, normals, ok, workspace, depth, jump, up_cam)
        edges = self._edges(depth, normals, ok, points, jump, valid)
        fg = workspace & ~floor
        interior = fg & ~edges
        interior = cv2.erode(interior.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        n_seeds, seeds, stats, _ = cv2.connectedComponentsWithStats(interior.astype(np.uint8), connectivity=4)
        small = stats[:, cv2.CC_STAT_AREA] < max(1, cfg.min_area_px // 4)
        small[0] = True
        keep = np.cumsum(~small) * (~small)  # new ids 1..K for kept seeds, 0 for dropped
        markers = keep[seeds].astype(np.int32)
        n_kept = int(keep.max())
        background = n_kept + 1
        markers[~fg] = background
        image = cv2.cvtColor((inverted_depth(depth, valid) * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
        cv2.watershed(image, markers)
        labels = np.where(fg & (markers > 0) & (markers < background), markers, 0)

        if pose is not None and self.workspace is not None:
            labels = self._drop_walls(labels, normals, ok, points, np.asarray(pose, np.float64))
        return _relabel(labels, cfg.min_area_px)

    def _floor(
        self,
        points: npt.NDArray[np.float32],
        normals: npt.NDArray[np.float32],
        ok: npt.NDArray[np.bool_],
        workspace: npt.NDArray[np.bool_],
        depth: npt.NDArray[np.float32],
        jump: npt.NDArray[np.float32],
        up_cam: npt.NDArray[np.float64] | None,
    ) -> npt.NDArray[np.bool_]:
        """Pixels on the bin floor: near RANSAC's largest up-facing plane, (H, W)."""
        cand = workspace & ok
        if up_cam is not None:
            cand &= normals @ up_cam.astype(np.float32) > math.cos(math.radians(20))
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
        dist = np.abs((points - plane.centroid.astype(np.float32)) @ plane.normal.astype(np.float32))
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
        s = _CREASE_PX
        for axis in (0, 1):
            a = (slice(None, -s), slice(None)) if axis == 0 else (slice(None), slice(None, -s))
            b = (slice(s, None), slice(None)) if axis == 0 else (slice(None), slice(s, None))
            na, nb = normals[a], normals[b]
            dn = na - nb
            dp = points[a] - points[b]
            concave = np.einsum("ijk,ijk->ij", dn, dp) < 0
            bent = np.einsum("ijk,ijk->ij", na, nb) < cos_max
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
        """Remove regions that are bin walls: mostly horizontal normals, within 2 cm of a side face."""
        assert self.workspace is not None
        lo = np.asarray(self.workspace.min)
        hi = np.asarray(self.workspace.max)
        up_cam = pose[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        out = labels.copy()
        for index, box in enumerate(ndimage.find_objects(labels)):
            if box is None:
                continue
            sel = (labels[box] == index + 1) & ok[box]
            if not np.any(sel):
                continue
            steep = np.mean(np.abs(normals[box][sel] @ up_cam) < math.sin(math.radians(30)))
            if steep < 0.7:
                continue
            world = points_camera[box][sel] @ pose[:3, :3].T + pose[:3, 3]
            near_side = (world[:, 0] < lo[0] + 0.02) | (world[:, 0] > hi[0] - 0.02)
            near_side |= (world[:, 1] < lo[1] + 0.02) | (world[:, 1] > hi[1] - 0.02)
            if np.mean(near_side) > 0.5:
                out[labels == index + 1] = 0
        return out


def _relabel(labels: npt.NDArray[np.integer], min_area: int) -> npt.NDArray[np.uint16]:
    """Drop regions smaller than `min_area` pixels and number the rest 1..K in raster order."""
    ids, first, counts = np.unique(labels.reshape(-1), return_index=True, return_counts=True)
    keep = (ids != 0) & (counts >= min_area)
    ids, first = ids[keep], first[keep]
    order = ids[np.argsort(first)]
    table = np.zeros(int(labels.max()) + 1, np.uint16)
    table[order] = np.arange(1, len(order) + 1, dtype=np.uint16)
    return table[labels]
