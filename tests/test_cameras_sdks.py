"""The orbbec and azure-kinect backends and the shared conversion: SDK-shaped synthetic buffers, a missing
SDK, no device, and a stream that stops or freezes (the SDKs cannot run here; tests/fake_sdks.py)."""

from __future__ import annotations

import dataclasses
import sys
import time

import cv2
import numpy as np
import pytest
from fake_sdks import Scene, fake_orbbec, fake_pyk4a

from app.cli import main
from core.config import CameraConfig, CellConfig
from robot.cameras import SdkMissingError, list_cameras, make_camera
from robot.cameras.azure_kinect import AzureKinectCamera
from robot.cameras.convert import color_to_rgb, depth_to_metres
from robot.cameras.orbbec import OrbbecCamera
from robot.interfaces import DeviceError


def cell(backend: str, **camera) -> CellConfig:
    cfg = CellConfig()
    cfg.camera = dataclasses.replace(cfg.camera, backend=backend, **camera)
    return cfg


# ---- shared conversion ---------------------------------------------------------------------------------
def test_colour_layouts_become_rgb():
    rgb = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    bgr, rgba = rgb[:, :, ::-1].copy(), np.dstack([rgb, np.full((4, 5), 9, np.uint8)])
    bgra = np.dstack([bgr, np.full((4, 5), 9, np.uint8)])
    for data, layout in ((rgb, "rgb"), (bgr.ravel(), "bgr"), (rgba, "rgba"), (bgra.ravel(), "bgra")):
        out = color_to_rgb(data, 5, 4, layout)
        assert out.shape == (4, 5, 3) and out.flags.c_contiguous and np.array_equal(out, rgb), layout
    png = cv2.imencode(".png", bgr)[1]  # an encoded image decodes like the SDKs' MJPG frames
    assert np.array_equal(color_to_rgb(png, 5, 4, "mjpg"), rgb)
    with pytest.raises(
        DeviceError, match=r"colour frame: 59 bytes do not make a 5x4 rgb image \(60 expected\)"
    ):
        color_to_rgb(rgb.ravel()[:-1], 5, 4, "rgb")
    with pytest.raises(DeviceError, match="unsupported layout 'yuyv'"):
        color_to_rgb(rgb, 5, 4, "yuyv")
    with pytest.raises(DeviceError, match="not a 6x4 MJPG image"):
        color_to_rgb(png, 6, 4, "mjpg")


def test_depth_units_become_metres():
    units = np.array([[0, 1, 1000], [65535, 7, 250]], dtype=np.uint16)
    as_bytes = units.astype("<u2").view(np.uint8).ravel()  # pyorbbecsdk2's get_data()
    for data in (units, as_bytes):
        m = depth_to_metres(data, 3, 2, 0.001)
        assert m.dtype == np.float32 and m.shape == (2, 3)
        assert np.array_equal(np.round(m.astype(np.float64) * 1000).astype(int), units.astype(int))
    np.testing.assert_allclose(depth_to_metres(units, 3, 2, 0.0001)[0, 2], 0.1)
    with pytest.raises(DeviceError, match="depth scale must be positive"):
        depth_to_metres(units, 3, 2, 0.0)
    with pytest.raises(DeviceError, match="11 bytes do not make a 3x2 16-bit image"):
        depth_to_metres(as_bytes[:-1], 3, 2, 0.001)
    with pytest.raises(DeviceError, match="expected 4x2 uint16 values"):
        depth_to_metres(units, 4, 2, 0.001)


# ---- SDK missing ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("backend", "module", "install"),
    [
        ("orbbec", "pyorbbecsdk", "make extra-orbbec"),
        ("azure-kinect", "pyk4a", "Azure Kinect Sensor SDK"),
    ],
)
def test_a_missing_sdk_says_what_to_install(monkeypatch, tmp_path, capsys, backend, module, install):
    monkeypatch.setitem(sys.modules, module, None)  # import fails as when the extra is not installed
    with pytest.raises(SdkMissingError, match=install):
        make_camera(cell(backend))
    toml = tmp_path / "cell.toml"
    toml.write_text(f'[camera]\nbackend = "{backend}"\n')
    assert main(["capture", "--config", str(toml), "--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and install in err[0]
    _, notes = list_cameras()
    assert any(n.startswith(f"{backend}: not looked for") for n in notes)


# ---- orbbec ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("color_format", ["RGB", "BGR", "MJPG"])
def test_orbbec_frames_convert_exactly(monkeypatch, color_format):
    scene = Scene()
    monkeypatch.setitem(sys.modules, "pyorbbecsdk", fake_orbbec(scene, color_format))
    cam = make_camera(cell("orbbec", width=64, height=48, color_exposure_us=8000))
    assert isinstance(cam, OrbbecCamera)
    cam.connect()
    try:
        f = cam.capture()
    finally:
        cam.disconnect()
    assert np.array_equal(f.color, scene.rgb)
    assert np.array_equal(np.round(f.depth.astype(np.float64) * 1000).astype(int), scene.depth.astype(int))
    assert (f.intrinsics.fx, f.intrinsics.cy, f.intrinsics.width) == (50.0, 23.5, 64)
    assert (
        f.meta["source"] == "orbbec" and f.meta["serial"] == "CL8F0000001" and f.meta["model"] == "Femto Bolt"
    )
    assert f.meta["timestamp_s"] == pytest.approx(scene.timestamp_us / 1e6)
    assert f.meta["distortion_coeffs"][:2] == [0.1, -0.05]
    props = sys.modules["pyorbbecsdk"].properties
    assert props["OB_PROP_COLOR_AUTO_EXPOSURE_BOOL"] is False and props["OB_PROP_COLOR_EXPOSURE_INT"] == 8000
    assert props["OB_PROP_DEPTH_AUTO_EXPOSURE_BOOL"] is True


def test_orbbec_depth_scale_is_millimetres_per_unit(monkeypatch):
    scene = Scene()
    monkeypatch.setitem(sys.modules, "pyorbbecsdk", fake_orbbec(scene, "RGB", depth_scale_mm=0.25))
    cam = make_camera(cell("orbbec", width=64, height=48))
    cam.connect()
    f = cam.capture()
    cam.disconnect()
    np.testing.assert_allclose(f.depth, scene.depth * 0.25e-3, rtol=1e-6)


def test_orbbec_no_device_and_wrong_profile(monkeypatch):
    scene = Scene()
    monkeypatch.setitem(sys.modules, "pyorbbecsdk", fake_orbbec(scene))
    cam = make_camera(cell("orbbec", width=64, height=48, serial="OTHER"))
    with pytest.raises(DeviceError, match=r"no Orbbec camera with serial OTHER \(connected: CL8F0000001\)"):
        cam.connect()
    with pytest.raises(DeviceError, match="No matched video stream profile found 1280x720"):
        make_camera(cell("orbbec")).connect()
    scene.devices = 0
    assert list_cameras()[0] == []
    with pytest.raises(DeviceError, match="no Orbbec camera connected"):
        make_camera(cell("orbbec", width=64, height=48)).connect()


def test_orbbec_lost_frozen_and_back(monkeypatch):
    scene = Scene()
    monkeypatch.setitem(sys.modules, "pyorbbecsdk", fake_orbbec(scene))
    cam = make_camera(cell("orbbec", width=64, height=48, frame_timeout_s=0.3))
    cam.connect()
    try:
        cam.capture()
        scene.frozen = True  # frames keep coming, their timestamps do not move
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match=r"timestamps stopped advancing \(\d+ frames repeated"):
            cam.capture()
        assert time.monotonic() - t0 == pytest.approx(0.3, abs=0.25)
        assert cam.health().status == "lost"
        scene.frozen, scene.devices = False, 0  # unplugged: reconnecting fails at once, says so
        with pytest.raises(DeviceError, match=r"camera lost: no Orbbec camera connected .* \(reconnecting\)"):
            cam.capture()
        scene.devices = 1  # plugged in again: the next capture reconnects
        f = cam.capture()
        assert f.meta["timestamp_s"] == pytest.approx(scene.timestamp_us / 1e6)
        assert cam.health().status == "ok" and cam.health().reconnects == 1
        scene.streaming = False  # no frames at all
        with pytest.raises(DeviceError, match="no frame within 0.3 s"):
            cam.capture()
    finally:
        cam.disconnect()


# ---- azure-kinect ----------------------------------------------------------------------------------------
def test_azure_kinect_frames_convert_exactly(monkeypatch):
    scene = Scene(1280, 720)
    k4a = fake_pyk4a(scene)
    monkeypatch.setitem(sys.modules, "pyk4a", k4a)
    cam = make_camera(cell("azure-kinect", depth_width=320, depth_height=288, fps=15))
    assert isinstance(cam, AzureKinectCamera)
    cam.connect()
    try:
        f = cam.capture()
    finally:
        cam.disconnect()
    assert np.array_equal(f.color, scene.rgb)  # BGRA32 -> RGB
    assert np.array_equal(np.round(f.depth.astype(np.float64) * 1000).astype(int), scene.depth.astype(int))
    assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx) == (600.0, 601.0, 639.5)
    assert f.meta["source"] == "azure-kinect" and f.meta["serial"] == "000123456712"
    config = k4a.configs[-1]
    assert config["depth_mode"] == k4a.DepthMode.NFOV_2X2BINNED and config["camera_fps"] == k4a.FPS.FPS_15
    assert config["color_resolution"] == k4a.ColorResolution.RES_720P and config["synchronized_images_only"]


def test_azure_kinect_modes_and_no_device(monkeypatch):
    scene = Scene(1280, 720)
    monkeypatch.setitem(sys.modules, "pyk4a", fake_pyk4a(scene))
    with pytest.raises(DeviceError, match="camera.width x height 1280x800: the Azure Kinect's colour sizes"):
        AzureKinectCamera(CameraConfig(backend="azure-kinect", height=800)).connect()
    with pytest.raises(DeviceError, match="depth_height 640x480 is no depth mode"):
        AzureKinectCamera(CameraConfig(backend="azure-kinect", depth_width=640, depth_height=480)).connect()
    with pytest.raises(DeviceError, match="runs at 5, 15 or 30 fps"):
        AzureKinectCamera(CameraConfig(backend="azure-kinect", fps=60)).connect()
    scene.devices = 0
    with pytest.raises(DeviceError, match="no Azure Kinect connected"):
        make_camera(cell("azure-kinect")).connect()


def test_azure_kinect_timeouts_are_a_lost_camera(monkeypatch):
    scene = Scene(1280, 720)
    monkeypatch.setitem(sys.modules, "pyk4a", fake_pyk4a(scene))
    cam = make_camera(cell("azure-kinect", frame_timeout_s=0.2))
    cam.connect()
    try:
        cam.capture()
        scene.streaming = False
        with pytest.raises(DeviceError, match="no frame within 0.2 s"):
            cam.capture()
        scene.streaming = True
        cam.capture()
        assert cam.health().reconnects == 1
    finally:
        cam.disconnect()
