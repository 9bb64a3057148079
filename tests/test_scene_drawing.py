"""What the 3-D scene and the camera image draw, without a browser: labels kept apart on screen, the first
view framing the whole bin on a desktop and on a phone held upright, the camera image turned as the 3-D view
looks and every mask outlined with its id, candidate colours clear of the bin's yellow."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from scipy.ndimage import binary_erosion

from app.drawing import LABEL_PX, declutter, image_turns, overlay_image, project, score_colors
from app.scene import DESK_ASPECT, PORTRAIT_BAND, initial_view
from core.config import load_config


def boxes(points, texts, eye, look):
    xy = project(points, eye, look, np.deg2rad(75.0), 800.0)
    half_w = np.array([(LABEL_PX[0] * len(t) + 8.0) / 2.0 for t in texts])
    return np.c_[xy[:, 0] - half_w, xy[:, 1] - 9.0, xy[:, 0] + half_w, xy[:, 1] + 9.0]


def overlaps(a, b) -> bool:
    return not (a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1])


def test_labels_that_would_cover_each_other_are_lifted_apart():
    eye, look = (0.0, 0.6, 0.6), (0.0, -0.1, 0.0)
    anchors = [(0.0, 0.0, 0.05), (0.01, 0.005, 0.05), (0.02, -0.01, 0.06), (0.3, 0.0, 0.05)]
    texts = ["TARGET 6: can 1.00", "3: can 1.00", "4: ball 0.80", "9: box 1.00"]
    tray = [((0.02, 0.0, 0.07), "tray: toy")]
    before = boxes(np.array(anchors), texts, eye, look)
    assert overlaps(before[0], before[1]) and overlaps(before[0], before[2])
    at = declutter(anchors, texts, eye, look, fixed=tray)
    b = boxes(at, texts, eye, look)
    fixed = boxes(np.array([tray[0][0]]), [tray[0][1]], eye, look)[0]
    for i in range(len(texts)):
        assert not overlaps(b[i], fixed)
        for j in range(i):
            assert not overlaps(b[i], b[j]), (texts[i], texts[j])
    assert np.allclose(at[:, :2], np.array(anchors)[:, :2])  # only lifted, never moved sideways
    assert np.all(at[:, 2] >= np.array(anchors)[:, 2])
    assert at[3, 2] == anchors[3][2]  # a label clear of the others stays where it was


def corners_on_screen(cfg, aspect, fov_y=np.deg2rad(75.0)):
    eye, look = initial_view(cfg, aspect, fov_y)
    lo, hi = np.asarray(cfg.workspace.min), np.asarray(cfg.workspace.max)
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    h = 800.0
    xy = project(c, eye, look, fov_y, h)
    return xy[:, 0] / (h * aspect / 2.0), (xy[:, 1] + h / 2.0) / h  # x in [-1, 1], y from the top in [0, 1]


def test_the_first_view_frames_the_whole_bin_on_a_desktop_and_above_a_phones_panel():
    cfg = load_config(None)
    for aspect in (1.6, DESK_ASPECT, 1024 / 768):
        x, y = corners_on_screen(cfg, aspect)
        assert np.all(np.abs(x) < 1.0) and np.all((y > 0.0) & (y < 1.0))
    x, y = corners_on_screen(cfg, 390 / 844)
    assert np.all(np.abs(x) < 1.0)
    assert np.all(y >= PORTRAIT_BAND[0] - 1e-6) and np.all(y <= PORTRAIT_BAND[1] + 1e-6)


def frame_with_masks(T_world_camera):
    color = np.full((120, 160, 3), 200, np.uint8)
    masks = []
    for r, c in ((20, 20), (60, 100), (80, 30)):
        m = np.zeros((120, 160), bool)
        m[r : r + 25, c : c + 35] = True
        masks.append(m)
    objects = tuple(SimpleNamespace(id=i + 1, mask=m) for i, m in enumerate(masks))
    frame = SimpleNamespace(color=color, T_world_camera=T_world_camera)
    return frame, SimpleNamespace(objects=objects), masks


def test_the_camera_image_is_turned_as_the_3d_view_looks():
    forward = np.array([0.0, -1.0, -1.0])  # the first view looks towards -y
    down = np.diag([1.0, -1.0, -1.0])  # a camera looking down, image up (-v) along world +y
    T = np.eye(4)
    T[:3, :3] = down
    assert image_turns(T, forward) == 2  # upside down from the viewer's side: half a turn
    T[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # the same camera turned about its axis: image up is -y
    assert image_turns(T, forward) == 0
    T[:3, :3] = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # image up along -x
    k = image_turns(T, forward)
    ups = [-T[:3, 1], T[:3, 0], T[:3, 1], -T[:3, 0]]
    assert np.allclose(ups[k], (0.0, -1.0, 0.0))
    assert image_turns(None, forward) == 0


def test_every_mask_is_outlined_in_its_colour_and_numbered_the_target_in_red():
    frame, result, masks = frame_with_masks(None)
    out = overlay_image(frame, result, target=2, width=160)
    red = (out[..., 0] > 200) & (out[..., 1] < 40) & (out[..., 2] < 40)
    ring = masks[1] & ~binary_erosion(masks[1], iterations=2)  # the target's border band
    assert red[ring].mean() > 0.6 and not red[masks[0] | masks[2]].any()
    for m in (masks[0], masks[2]):
        edge = m & ~binary_erosion(m)
        inside = binary_erosion(m, iterations=4)
        # The outline differs from the tinted inside, and each mask carries white text (its id).
        assert np.abs(out[edge].astype(int).mean(0) - out[inside].astype(int).mean(0)).sum() > 20
        assert ((out[m] > 245).all(-1)).any()
    turned = overlay_image(frame, result, target=2, width=160, view_forward=(0, -1, -1))
    assert turned.shape == out.shape  # no pose: not turned


def test_candidate_colours_keep_clear_of_the_bins_yellow():
    c = score_colors(np.linspace(0.0, 1.0, 50)).astype(int)
    yellow = np.array([230, 220, 40])
    assert np.min(np.abs(c - yellow).sum(-1)) > 150
    assert c[0, 0] > c[0, 1] and c[-1, 2] > 200 and c[-1, 1] > 200  # purple to cyan
