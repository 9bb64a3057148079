"""The RealSense backend through the real librealsense: frames injected into a software device, written by
the SDK's recorder, played back by `rs.pipeline` and read through the backend's normal pipeline code."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from core.config import CameraConfig, CellConfig
from robot.cameras import list_cameras, make_camera
from robot.cameras.realsense import RealSenseCamera, list_devices
from robot.cameras.recorder import Geometry, record, scene
from robot.interfaces import DeviceError, NotConnectedError


def playback(path, **kwargs) -> RealSenseCamera:
    return RealSenseCamera(CameraConfig(backend="realsense", playback_file=str(path), **kwargs))


def read_all(cam: RealSenseCamera) -> list:
    """Every frame the camera returns until the recording ends (capture() then raises DeviceError)."""
    frames = []
    while True:
        try:
            frames.append(cam.capture())
        except DeviceError:
            return frames


def consistent_with_injection(aligned: np.ndarray, injected: np.ndarray, g: Geometry) -> np.ndarray:
    """For every aligned pixel with a reading (both images in depth units): does its value equal the injected
    depth at the depth pixel it came from (colour pixel -> 3D at that depth -> minus the baseline -> depth
    pixel, within one pixel)? A boolean image, True where consistent (holes count as consistent)."""
    fx, fy, cx, cy = g.color_k
    dfx, dfy, dcx, dcy = g.depth_k
    v, u = np.mgrid[0 : g.height, 0 : g.width]
    z = np.where(aligned > 0, aligned * g.depth_units, 1.0)
    x = (u - cx) / fx * z - g.baseline_m  # colour camera -> depth camera (depth = colour - baseline)
    y = (v - cy) / fy * z
    ud, vd = np.round(dfx * x / z + dcx).astype(int), np.round(dfy * y / z + dcy).astype(int)
    ok = aligned == 0
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            uu, vv = np.clip(ud + du, 0, g.width - 1), np.clip(vd + dv, 0, g.height - 1)
            ok |= injected[vv, uu].astype(np.int64) == aligned
    return ok


def test_playback_returns_the_injected_frames(tmp_path):
    g = Geometry()
    depths, colors = scene(g, 6)
    rec = record(tmp_path / "six.db3", depths, colors, g, serial="SW4242")
    cam = playback(rec.path, frame_timeout_s=0.5, playback_real_time=False)
    cam.connect()
    try:
        frames = read_all(cam)
    finally:
        cam.disconnect()
    # The first set only sets the timestamp baseline. Played at the reader's pace (not in real time, where a
    # loaded machine misses sets as it would a live camera's); the SDK's colour-depth syncer may still drop
    # a set at the start on a loaded machine. A set is never repeated or reordered.
    numbers = [f.meta["frame_number"] for f in frames]
    assert len(numbers) >= 3 and numbers == sorted(set(numbers)) and set(numbers) <= {2, 3, 4, 5, 6}
    for f in frames:
        k = f.meta["frame_number"] - 1
        assert np.array_equal(f.color, colors[k])  # colour exact, RGB order kept
        assert f.intrinsics.fx == pytest.approx(g.color_k[0]) and f.intrinsics.cy == pytest.approx(
            g.color_k[3]
        )
        assert (f.intrinsics.width, f.intrinsics.height) == (g.width, g.height)
        depth_mm = np.round(f.depth.astype(np.float64) * 1000.0)
        assert np.allclose(f.depth * 1000.0, depth_mm, atol=1e-3)  # whole millimetres, no interpolation
        assert set(np.unique(depth_mm).astype(int)) <= set(np.unique(depths[k]).astype(int)) | {0}
        consistent = consistent_with_injection(depth_mm.astype(np.int64), depths[k], g)
        assert consistent.mean() > 0.999, (
            f"frame {k + 1}: {np.count_nonzero(~consistent)} inconsistent pixels"
        )
        assert np.count_nonzero(depth_mm) > 0.9 * np.count_nonzero(depths[k])  # few holes from alignment
        assert f.meta["source"] == "realsense-playback" and f.meta["serial"] == "SW4242"
        assert f.meta["timestamp_s"] == pytest.approx(rec.timestamps_ms[k] / 1000.0)
        assert f.meta["timestamp_domain"] == "hardware_clock"
        assert f.T_world_camera is None  # no camera pose configured
    # The near box, 0.55 m away, lands where the colour camera sees it (the depth is really aligned):
    f = frames[0]
    k = f.meta["frame_number"] - 1
    box = np.argwhere(np.round(f.depth * 1000) == 550)
    z = 0.55
    centre_depth_px = np.array([249.5, 129.5 + 5 * k])  # the box covers rows 100+5k..159+5k, columns 200..299
    x = (centre_depth_px[0] - g.depth_k[2]) / g.depth_k[0] * z + g.baseline_m
    y = (centre_depth_px[1] - g.depth_k[3]) / g.depth_k[1] * z
    predicted = np.array([g.color_k[0] * x / z + g.color_k[2], g.color_k[1] * y / z + g.color_k[3]])
    np.testing.assert_allclose(box[:, ::-1].mean(axis=0), predicted, atol=1.0)
    unaligned = np.argwhere(depths[k] == 550)[:, ::-1].mean(axis=0)
    assert np.linalg.norm(predicted - unaligned) > 10  # the alignment moved it: the check can fail


def test_the_depth_scale_is_honoured(tmp_path):
    g = Geometry(depth_units=0.0001)  # a D405's 0.1 mm units
    depths, colors = scene(g, 4)
    rec = record(tmp_path / "fine.db3", depths, colors, g)
    # At the reader's pace: at the recorded pace the four sets last a tenth of a second, and a clean clone's
    # loaded run opened the camera after they had all gone by (no frame within 1 s).
    cam = playback(rec.path, playback_real_time=False)
    cam.connect()
    try:
        f = cam.capture()
    finally:
        cam.disconnect()
    depth_units = np.round(f.depth.astype(np.float64) / g.depth_units)
    assert np.allclose(f.depth / g.depth_units, depth_units, atol=1e-2)  # whole units of 0.1 mm
    assert 0.70 < float(np.median(f.depth[f.depth > 0])) < 0.80  # metres, not units
    k = f.meta["frame_number"] - 1
    assert consistent_with_injection(depth_units.astype(np.int64), depths[k], g).mean() > 0.999


def test_a_stream_that_ends_is_lost_within_the_timeout_and_reconnects(tmp_path):
    g = Geometry()
    depths, colors = scene(g, 4)
    rec = record(tmp_path / "short.db3", depths, colors, g)
    cam = playback(rec.path, frame_timeout_s=0.5, playback_real_time=False)  # at the reader's pace, as above
    assert cam.health().status == "disconnected"
    with pytest.raises(NotConnectedError):
        cam.capture()
    cam.connect()
    try:
        first = cam.capture()
        assert first.meta["frame_number"] >= 2
        assert cam.health().status == "ok" and cam.health().frames == 1
        while True:  # to the end of the file: then no more frames
            t0 = time.monotonic()
            try:
                cam.capture()
            except DeviceError as e:
                assert str(e) == "camera lost: realsense SW0001: no frame within 0.5 s (reconnecting)"
                break
        assert time.monotonic() - t0 < 0.5 + 0.5
        h = cam.health()
        assert h.status == "lost" and h.reason == "no frame within 0.5 s" and cam.is_connected
        # Frames flow again (here: the file opens anew): the next capture reconnects by itself.
        assert cam.capture().meta["frame_number"] >= 2
        h = cam.health()
        assert h.status == "ok" and h.reconnects == 1 and h.age_s() is not None and h.age_s() < 1.0
    finally:
        cam.disconnect()
    assert cam.health().status == "disconnected"


def test_frozen_timestamps_are_a_lost_camera(tmp_path):
    g = Geometry()
    depths, colors = scene(g, 6)
    stamps = [1000.0, 1100.0, 1200.0, 1200.0, 1200.0, 1200.0]  # the clock stops after the third set
    rec = record(tmp_path / "frozen.db3", depths, colors, g, timestamps_ms=stamps)
    # At the reader's pace. Even so the pipeline's queue may drop a frame, so the baseline (the first frame
    # read after the open) may already be the third set and no frame is delivered before the camera is lost:
    # what must hold is that no frame with a frozen timestamp is ever delivered, and that it ends lost.
    cam = playback(rec.path, frame_timeout_s=0.4, playback_real_time=False)
    cam.connect()
    delivered = []
    try:
        with pytest.raises(DeviceError, match="timestamps stopped advancing"):
            while True:
                delivered.append(cam.capture().meta["frame_number"])
        assert set(delivered) <= {2, 3}, delivered  # never a frame with a frozen timestamp
        assert cam.health().status == "lost"
    finally:
        cam.disconnect()


def test_no_camera_is_said_at_once():
    assert list_devices() == []  # this machine has no RealSense camera
    found, _ = list_cameras()
    assert found == []
    cfg = CellConfig()
    cfg.camera = dataclasses.replace(cfg.camera, backend="realsense")
    cam = make_camera(cfg)
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="no RealSense camera connected"):
        cam.connect()
    assert time.monotonic() - t0 < 1.0  # devices are listed first: no 15 s pipeline start
    assert cam.health().status == "disconnected" and "no RealSense" in cam.health().reason
    missing = RealSenseCamera(CameraConfig(backend="realsense", playback_file="/nonexistent.db3"))
    with pytest.raises(DeviceError, match="no such file"):
        missing.connect()


def test_the_configured_pose_is_carried_by_every_frame(tmp_path):
    g = Geometry()
    depths, colors = scene(g, 4)
    rec = record(tmp_path / "pose.db3", depths, colors, g)
    cfg = CellConfig()
    t_bc = [[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.5], [0.0, 0.0, -1.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
    cfg.camera = dataclasses.replace(
        cfg.camera, backend="realsense", playback_file=str(rec.path), T_base_camera=t_bc
    )
    cam = make_camera(cfg)
    cam.connect()
    try:
        f = cam.capture()
    finally:
        cam.disconnect()
    assert f.T_world_camera is not None
    np.testing.assert_allclose(f.T_world_camera[:3, 3], [0.0, 0.0, 0.6])  # base at (0, -0.5, 0) in the world
