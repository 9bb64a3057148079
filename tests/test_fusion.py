"""Input preparation: the valid-depth mask, Eq. 1's fused input exactly, and the workspace mask."""

from __future__ import annotations

import numpy as np

from core.config import WorkspaceConfig
from core.frame import Frame, Intrinsics
from pipeline.fusion import fill_holes, fused_input, inverted_depth, prepare, valid_depth, workspace_mask


def test_valid_depth_excludes_zero_nan_and_inf():
    depth = np.array([[0.0, 0.5], [np.nan, np.inf]], np.float32)
    np.testing.assert_array_equal(valid_depth(depth), [[False, True], [False, False]])


def test_eq1_exactly():
    # Valid depths 0.4, 0.5, 0.8 (min 0.4, max 0.8); one pixel without a reading.
    depth = np.array([[0.4, 0.5], [0.8, 0.0]], np.float32)
    color = np.array([[[255, 0, 51], [100, 200, 255]], [[10, 20, 30], [255, 255, 255]]], np.uint8)
    valid = valid_depth(depth)
    s_d = 1.0 - (np.array([[0.4, 0.5], [0.8, 0.0]]) - 0.4) / (0.8 - 0.4)
    s_d[1, 1] = 0.0
    np.testing.assert_allclose(inverted_depth(depth, valid), s_d, atol=1e-6)
    expected = color / 255.0 * s_d[..., None]
    fused = fused_input(color, depth, valid)
    assert fused.dtype == np.float32 and fused.shape == (2, 2, 3)
    np.testing.assert_allclose(fused, expected, atol=1e-6)
    # The nearest pixel keeps its colour, the farthest and the hole are black.
    np.testing.assert_allclose(fused[0, 0], [1.0, 0.0, 0.2], atol=1e-6)
    assert not fused[1].any()


def test_eq1_min_max_ignore_invalid_pixels():
    # A NaN and a 0 must not become the minimum or maximum.
    depth = np.array([[np.nan, 1.0, 2.0, 0.0]], np.float32)
    inv = inverted_depth(depth, valid_depth(depth))
    np.testing.assert_allclose(inv, [[0.0, 1.0, 0.0, 0.0]])


def test_eq1_constant_depth_keeps_the_colour():
    depth = np.full((2, 2), 0.7, np.float32)
    color = np.full((2, 2, 3), 128, np.uint8)
    np.testing.assert_allclose(fused_input(color, depth), 128 / 255.0, atol=1e-6)


def _frame(pose: np.ndarray | None) -> Frame:
    # 3 x 1 image, camera 0.5 m above the floor looking down (camera z = world -z).
    depth = np.array([[0.5, 0.45, 0.1]], np.float32)  # floor, 5 cm above it, 40 cm above it
    k = Intrinsics(3, 1, 100.0, 100.0, 1.0, 0.0)
    return Frame(np.zeros((1, 3, 3), np.uint8), depth, k, pose)


def _look_down() -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
    t[2, 3] = 0.5
    return t


def test_workspace_mask_in_the_world_frame():
    ws = WorkspaceConfig(min=(-0.29, -0.19, -0.01), max=(0.29, 0.19, 0.30))
    prep = prepare(_frame(_look_down()), ws)
    np.testing.assert_allclose(prep.points[0, :, 2], [0.0, 0.05, 0.4], atol=1e-6)
    np.testing.assert_array_equal(prep.workspace, [[True, True, False]])  # 0.4 m is above the box
    assert prep.workspace_applies


def test_workspace_mask_without_a_pose_restricts_nothing():
    ws = WorkspaceConfig()
    frame = _frame(None)
    frame.depth[0, 0] = 0.0
    prep = prepare(frame, ws)
    assert not prep.workspace_applies
    np.testing.assert_array_equal(prep.workspace, [[False, True, True]])  # only the hole is out
    np.testing.assert_array_equal(workspace_mask(prep.points, prep.valid, ws, has_pose=False), prep.valid)


def _step_with_holes(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 60 x 60 depth map: a tilted plane at 0.5 m (left) and a part 3 cm nearer (right), 60 % of the
    part's pixels and a band along the step without readings (a dark part, a ToF camera's edge holes)."""
    rng = np.random.default_rng(seed)
    cols = np.arange(60, dtype=np.float32)[None, :].repeat(60, axis=0)
    truth = np.where(cols < 30, 0.5 + 0.0002 * cols, 0.47).astype(np.float32)
    depth = truth.copy()
    depth[(cols >= 30) & (rng.random(truth.shape) < 0.6)] = 0.0
    depth[:, 28:32] = 0.0
    return truth, depth, cols


def test_fill_holes_fills_a_dark_surface_and_never_bridges_a_step():
    truth, depth, cols = _step_with_holes()
    filled = fill_holes(depth, 7, 0.008)
    had = depth > 0
    np.testing.assert_array_equal(filled[had], depth[had])  # readings are never changed
    rows = np.arange(60)[:, None].repeat(60, axis=1)
    inner = (cols >= 36) & (cols < 57) & (rows >= 3) & (rows < 57)  # 3 pixels off the border: enclosed
    assert (filled[inner] > 0).all()  # the part's holes away from its border are filled ...
    np.testing.assert_allclose(filled[inner], 0.47, atol=1e-6)  # ... with its own depth
    # The band along the 3 cm step: a window there sees both sides, so no value between them appears.
    band = filled[:, 28:32]
    assert not ((band > 0.471) & (band < 0.5)).any()
    assert (band[:, :2] == 0).any()
    # A part's edge over a floor that lost its readings there (4 columns, wider than half the window): the
    # holes next to the part have readings only on the part's side, are not enclosed, and stay holes (else
    # the part would grow over the floor by the plane's extrapolation).
    edge = truth.copy()
    edge[:, 26:30] = 0.0
    np.testing.assert_array_equal(fill_holes(edge, 7, 0.008)[:, 26:30], 0.0)
    # An even window is the next odd one (a window centred on its pixel).
    np.testing.assert_array_equal(fill_holes(depth, 6, 0.008), filled)
    # Off (window < 2), and a frame without holes or without any reading: unchanged.
    np.testing.assert_array_equal(fill_holes(depth, 0, 0.008), depth)
    np.testing.assert_array_equal(fill_holes(truth, 7, 0.008), truth)
    np.testing.assert_array_equal(fill_holes(np.zeros((5, 5), np.float32), 7, 0.008), 0)
    # NaN holes stay NaN where nothing fills them.
    nan = np.full((9, 9), np.nan, np.float32)
    nan[4, 4] = 0.5
    assert np.isnan(fill_holes(nan, 3, 0.008)[0, 0])
