"""Image-space normals: exact on planes, toward the camera, no NaN, invalid at holes and depth jumps."""

from __future__ import annotations

import numpy as np

from core.frame import Intrinsics
from pipeline.fusion import valid_depth
from pipeline.normals import estimate_normals, rotate_normals

K = Intrinsics(80, 60, 500.0, 500.0, 39.5, 29.5)


def plane_depth(n: np.ndarray, d: float) -> np.ndarray:
    """Depth of the plane n . X = d seen by K: Z = d / (n . ((u - cx) / fx, (v - cy) / fy, 1))."""
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    ray = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)], axis=-1)
    return (d / (ray @ n)).astype(np.float32)


def test_tilted_plane_normal_is_exact_and_faces_the_camera():
    n_true = np.array([0.3, -0.2, -1.0])
    n_true /= np.linalg.norm(n_true)  # facing the camera (negative z)
    depth = plane_depth(-n_true, 0.5)
    normals, ok = estimate_normals(depth, valid_depth(depth), K)
    assert ok[5:-5, 5:-5].all()
    np.testing.assert_allclose(normals[ok], np.broadcast_to(n_true, normals[ok].shape), atol=2e-3)


def test_holes_and_jumps_are_invalid_never_nan():
    depth = plane_depth(np.array([0.0, 0.0, 1.0]), 0.6)
    depth[20:26, 30:36] = np.nan
    depth[40, 10] = 0.0
    depth[:, 60:] -= 0.2  # a 20 cm step: a depth jump at column 60
    normals, ok = estimate_normals(depth, valid_depth(depth), K)
    assert np.isfinite(normals).all()
    assert not ok[20:26, 30:36].any() and not ok[40, 10]
    assert not ok[30, 58:62].any()  # across the jump
    assert ok[30, 45] and ok[30, 70]
    np.testing.assert_array_equal(normals[~ok], 0.0)
    np.testing.assert_allclose(normals[30, 70], [0.0, 0.0, -1.0], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(normals[ok], axis=1), 1.0, atol=1e-5)


def test_rotate_normals_keeps_zero_normals_zero():
    normals = np.zeros((2, 2, 3), np.float32)
    normals[0, 0] = [0.0, 0.0, -1.0]
    r = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # camera looking down
    out = rotate_normals(normals, r)
    np.testing.assert_allclose(out[0, 0], [0.0, 0.0, 1.0])  # toward the camera = world up
    np.testing.assert_array_equal(out[1, 1], 0.0)
    assert rotate_normals(normals, None) is normals
