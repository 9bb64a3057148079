"""Alg. 1's largest plane per mask: the project's batched RANSAC against Open3D's `segment_plane`.

    .venv/bin/python -m bench.bench_ransac              # 5 synthetic 640x576 bins of 20 objects
    .venv/bin/python -m bench.bench_ransac --scenes 10 --objects 30

For every ground-truth mask of each scene, both find the largest plane with the same tolerance
(`filtering.ransac_tolerance_m`) and the same number of hypotheses (`filtering.ransac_iterations`). Quality is
the share of the mask's points within the tolerance of the final plane (higher is better; both are scored by
the same count here) and time is per frame (all masks): the project's routine does every mask in one batch,
Open3D one call per mask. Prints the medians; docs/perception.md holds the figures of the last run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import open3d as o3d

from core.config import FilteringConfig
from pipeline.filtering import filter_masks
from pipeline.synthetic import synthetic_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=5)
    ap.add_argument("--objects", type=int, default=20)
    args = ap.parse_args()
    cfg = FilteringConfig()
    tol = cfg.ransac_tolerance_m
    ours_ms, o3d_ms, ours_q, o3d_q = [], [], [], []
    o3d.utility.random.seed(0)
    for seed in range(args.scenes):
        frame = synthetic_scene(args.objects, seed)
        assert frame.gt_masks is not None
        pts, valid, labels = frame.points_camera(), frame.valid, frame.gt_masks
        t0 = time.perf_counter()
        planes = filter_masks(pts, valid, labels, frame.intrinsics, cfg)
        ours_ms.append((time.perf_counter() - t0) * 1e3)
        clouds = {i: pts[(labels == i) & valid].astype(np.float64) for i in planes}
        t0 = time.perf_counter()
        fitted = {}
        for i, p in clouds.items():
            if len(p) < 3:
                continue
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
            fitted[i], _ = pc.segment_plane(tol, 3, cfg.ransac_iterations)
        o3d_ms.append((time.perf_counter() - t0) * 1e3)
        for i, plane in planes.items():
            p = clouds[i]
            if plane is None or i not in fitted or len(p) < 50:
                continue
            ours_q.append(float(np.mean(np.abs((p - plane.centroid) @ plane.normal) <= tol)))
            a, b, c, d = fitted[i]
            o3d_q.append(float(np.mean(np.abs(p @ np.array([a, b, c]) + d) <= tol)))
    print(
        f"{args.scenes} scenes x {args.objects} objects, tolerance {tol * 1e3:.1f} mm, "
        f"{cfg.ransac_iterations} hypotheses per mask"
    )
    print(
        f"project (batched): {statistics.median(ours_ms):6.1f} ms per frame, "
        f"median inlier share {statistics.median(ours_q):.3f}"
    )
    print(
        f"open3d segment_plane: {statistics.median(o3d_ms):6.1f} ms per frame, "
        f"median inlier share {statistics.median(o3d_q):.3f}"
    )


if __name__ == "__main__":
    main()
