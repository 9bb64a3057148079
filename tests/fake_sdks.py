"""Stand-ins for the two camera SDKs that cannot run here (no device, no software device): modules shaped as
pyorbbecsdk2 2.1.2 and pyk4a 1.5.0 hand their objects over (names and buffer layouts from their stubs and
sources), fed with synthetic images. Installed into `sys.modules` by the tests."""

from __future__ import annotations

import enum
import types
from collections.abc import Callable

import numpy as np


class Scene:
    """What the fake camera sees: colour (H, W, 3) RGB, depth (H, W) uint16, and a clock that can stop."""

    def __init__(self, width: int = 64, height: int = 48) -> None:
        rng = np.random.default_rng(3)
        self.rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        self.depth = rng.integers(400, 1500, (height, width)).astype(np.uint16)
        self.depth[:2] = 0
        self.timestamp_us = 1_000_000
        self.streaming = True
        self.frozen = False
        self.devices = 1

    def tick(self) -> int:
        if not self.frozen:
            self.timestamp_us += 33_333
        return self.timestamp_us


def fake_orbbec(scene: Scene, color_format: str = "BGR", depth_scale_mm: float = 1.0) -> types.ModuleType:
    """A `pyorbbecsdk` module whose one device streams `scene` (colour in `color_format`: RGB, BGR, MJPG)."""
    ob = types.ModuleType("pyorbbecsdk")
    ob.OBFormat = enum.Enum("OBFormat", "RGB BGR BGRA RGBA MJPG Y16")
    ob.OBSensorType = enum.Enum("OBSensorType", "COLOR_SENSOR DEPTH_SENSOR")
    ob.OBStreamType = enum.Enum("OBStreamType", "COLOR_STREAM DEPTH_STREAM")
    ob.OBPropertyID = enum.Enum(
        "OBPropertyID",
        "OB_PROP_DEPTH_AUTO_EXPOSURE_BOOL OB_PROP_DEPTH_EXPOSURE_INT OB_PROP_COLOR_AUTO_EXPOSURE_BOOL "
        "OB_PROP_COLOR_EXPOSURE_INT",
    )
    h, w = scene.depth.shape
    props: dict = {}
    ob.properties = props

    class Intrinsic:
        fx, fy, cx, cy, width, height = 50.0, 51.0, 31.5, 23.5, w, h

    class Distortion:
        k1, k2, k3, k4, k5, k6, p1, p2 = 0.1, -0.05, 0.0, 0.0, 0.0, 0.0, 0.001, 0.0
        model = "OBCameraDistortionModel.BROWN_CONRADY"

    class Profile:
        def __init__(self, fmt):
            self.fmt = fmt

        def get_intrinsic(self):
            return Intrinsic()

        def get_distortion(self):
            return Distortion()

    class ProfileList:
        def __init__(self, sensor):
            self.sensor = sensor

        def get_video_stream_profile(self, width, height, fmt, fps):
            if (width, height) != (w, h):
                raise RuntimeError(f"No matched video stream profile found {width}x{height}")
            return Profile(fmt)

        def get_default_video_stream_profile(self):
            return Profile(ob.OBFormat.Y16)

    class VideoFrame:
        def __init__(self, data: np.ndarray, fmt, ts: int, index: int) -> None:
            self._data, self._fmt, self._ts, self._index = data, fmt, ts, index

        def get_data(self):
            return self._data  # the SDK's flat uint8 buffer

        def get_format(self):
            return self._fmt

        def get_width(self):
            return w

        def get_height(self):
            return h

        def get_timestamp_us(self):
            return self._ts

        def get_index(self):
            return self._index

        def get_depth_scale(self):
            return depth_scale_mm

    class FrameSet:
        def __init__(self, color, depth):
            self.color, self.depth = color, depth

        def as_frame_set(self):
            return self

        def get_color_frame(self):
            return self.color

        def get_depth_frame(self):
            return self.depth

    class Pipeline:
        def __init__(self, device=None):
            if scene.devices == 0:
                raise RuntimeError("No device found")
            self.index = 0

        def get_stream_profile_list(self, sensor):
            return ProfileList(sensor)

        def enable_frame_sync(self):
            pass

        def start(self, config):
            pass

        def stop(self):
            pass

        def wait_for_frames(self, timeout_ms):
            if not scene.streaming:
                return None  # what the SDK answers on a timeout
            ts = scene.tick()
            self.index += 1
            if color_format == "MJPG":
                import cv2

                color = cv2.imencode(".png", scene.rgb[:, :, ::-1])[1].ravel()  # lossless stand-in for JPEG
            elif color_format == "BGR":
                color = np.ascontiguousarray(scene.rgb[:, :, ::-1]).ravel()
            else:
                color = scene.rgb.ravel().copy()
            depth = scene.depth.astype("<u2").view(np.uint8).ravel()
            fmt = getattr(ob.OBFormat, color_format)
            return FrameSet(
                VideoFrame(color, fmt, ts, self.index), VideoFrame(depth, ob.OBFormat.Y16, ts, self.index)
            )

    class Info:
        def get_name(self):
            return "Femto Bolt"

        def get_serial_number(self):
            return "CL8F0000001"

        def get_firmware_version(self):
            return "1.1.2"

    class Device:
        def get_device_info(self):
            return Info()

        def set_bool_property(self, prop, value):
            props[prop.name] = value

        def set_int_property(self, prop, value):
            props[prop.name] = value

    class DeviceList:
        def get_count(self):
            return scene.devices

        def get_device_serial_number_by_index(self, i):
            return "CL8F0000001"

        def get_device_name_by_index(self, i):
            return "Femto Bolt"

        def get_device_by_index(self, i):
            return Device()

        def get_device_by_serial_number(self, serial):
            return Device()

    class Context:
        def query_devices(self):
            return DeviceList()

    class Config:
        def enable_stream(self, profile):
            pass

    class AlignFilter:
        def __init__(self, align_to_stream):
            assert align_to_stream == ob.OBStreamType.COLOR_STREAM

        def process(self, frames):
            return frames  # the fake's depth is already in colour geometry

    for cls in (Context, Pipeline, Config, AlignFilter):
        setattr(ob, cls.__name__, cls)
    return ob


def fake_pyk4a(scene: Scene, on_start: Callable[[], None] | None = None) -> types.ModuleType:
    """A `pyk4a` module whose one Azure Kinect streams `scene` (colour BGRA32, depth in millimetres)."""
    k4a = types.ModuleType("pyk4a")
    h, w = scene.depth.shape

    class K4AException(Exception):
        pass

    class K4ATimeoutException(K4AException):
        pass

    k4a.K4AException, k4a.K4ATimeoutException = K4AException, K4ATimeoutException
    k4a.ColorResolution = enum.Enum(
        "ColorResolution", "RES_720P RES_1080P RES_1440P RES_1536P RES_2160P RES_3072P"
    )
    k4a.DepthMode = enum.Enum("DepthMode", "NFOV_UNBINNED NFOV_2X2BINNED WFOV_2X2BINNED WFOV_UNBINNED")
    k4a.FPS = enum.Enum("FPS", "FPS_5 FPS_15 FPS_30")
    k4a.ImageFormat = enum.Enum("ImageFormat", "COLOR_BGRA32 COLOR_MJPG")
    k4a.CalibrationType = enum.Enum("CalibrationType", "DEPTH COLOR")
    k4a.configs = []

    def Config(**kwargs):  # noqa: N802 - pyk4a's class name
        k4a.configs.append(kwargs)
        return kwargs

    class Calibration:
        def get_camera_matrix(self, which):
            assert which == k4a.CalibrationType.COLOR
            return np.array([[600.0, 0.0, 639.5], [0.0, 601.0, 359.5], [0.0, 0.0, 1.0]])

        def get_distortion_coefficients(self, which):
            return np.array([0.5, -2.6, 0.0, 0.0, 1.5, 0.4, -2.4, 1.4])

    class Capture:
        def __init__(self, ts):
            bgra = np.concatenate([scene.rgb[:, :, ::-1], np.full((h, w, 1), 255, np.uint8)], axis=2)
            self.color, self.transformed_depth = bgra, scene.depth.copy()
            self.color_timestamp_usec = self.depth_timestamp_usec = ts

    class PyK4A:
        def __init__(self, config=None, device_id=0):
            self.serial = "000123456712"
            self.calibration = Calibration()

        def open(self):
            pass

        def close(self):
            pass

        def start(self):
            if on_start:
                on_start()

        def stop(self):
            pass

        def get_capture(self, timeout=-1):
            if not scene.streaming:
                raise K4ATimeoutException()
            return Capture(scene.tick())

    k4a.Config, k4a.PyK4A = Config, PyK4A
    k4a.connected_device_count = lambda: scene.devices
    return k4a
