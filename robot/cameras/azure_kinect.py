"""The Azure Kinect backend (pyk4a, the paper's camera): the optional `azure-kinect` extra.

pyk4a needs Microsoft's Azure Kinect Sensor SDK (libk4a 1.4 and its depth engine) installed first, then
`make extra-azure-kinect` (pyk4a builds against the SDK's headers; docs/cameras.md). Without the
library its import fails, and the backend says what to install. Colour (BGRA) at the resolution named by
`camera.height` (720, 1080, 1440, 1536, 2160, 3072), depth mode by `depth_width` x `depth_height`,
depth in colour geometry (`transformed_depth`, millimetres), intrinsics from the device calibration.
Threads: see `robot.cameras.base`.
"""

from __future__ import annotations

from typing import Any

from core.errors import one_line
from core.frame import Intrinsics
from robot.cameras.base import CameraInfo, SdkMissingError, StreamingCamera
from robot.cameras.convert import RawCapture, color_to_rgb, depth_to_metres
from robot.interfaces import DeviceError

INSTALL = "Microsoft's Azure Kinect Sensor SDK 1.4 (libk4a1.4, libk4a1.4-dev), then `make extra-azure-kinect`"
COLOR_MODES = {
    720: ("RES_720P", 1280),
    1080: ("RES_1080P", 1920),
    1440: ("RES_1440P", 2560),
    1536: ("RES_1536P", 2048),
    2160: ("RES_2160P", 3840),
    3072: ("RES_3072P", 4096),
}
"""Colour resolutions by image height: (pyk4a ColorResolution name, image width)."""
DEPTH_MODES = {
    (0, 0): "NFOV_UNBINNED",
    (640, 576): "NFOV_UNBINNED",
    (320, 288): "NFOV_2X2BINNED",
    (512, 512): "WFOV_2X2BINNED",
    (1024, 1024): "WFOV_UNBINNED",
}
FPS = {5: "FPS_5", 15: "FPS_15", 30: "FPS_30"}


def sdk() -> Any:
    """The `pyk4a` module; SdkMissingError (one line naming what to install) when it or libk4a is absent."""
    try:
        import pyk4a
    except ImportError as e:
        raise SdkMissingError(
            f'camera.backend = "azure-kinect" needs pyk4a ({one_line(e, 120)}): install {INSTALL} '
            "(docs/cameras.md)"
        ) from None
    return pyk4a


def list_devices() -> list[CameraInfo]:
    """The Azure Kinects connected now."""
    k4a = sdk()
    out = []
    for i in range(k4a.connected_device_count()):
        dev = k4a.PyK4A(device_id=i)
        try:
            dev.open()
            out.append(CameraInfo("azure-kinect", "Azure Kinect", str(dev.serial), "unknown"))
        except k4a.K4AException:
            out.append(CameraInfo("azure-kinect", "Azure Kinect", f"device {i} (in use)", "unknown"))
        finally:
            dev.close()
    return out


def k4a_config(k4a: Any, cfg: Any) -> Any:
    """The pyk4a `Config` of a `CameraConfig`; DeviceError naming the field that has no Azure Kinect mode."""
    if cfg.height not in COLOR_MODES or cfg.width != COLOR_MODES[cfg.height][1]:
        sizes = ", ".join(f"{w}x{h}" for h, (_, w) in COLOR_MODES.items())
        raise DeviceError(
            f"camera.width x height {cfg.width}x{cfg.height}: the Azure Kinect's colour sizes are {sizes}"
        )
    if (cfg.depth_width, cfg.depth_height) not in DEPTH_MODES:
        raise DeviceError(
            f"camera.depth_width x depth_height {cfg.depth_width}x{cfg.depth_height} is no depth mode: "
            "640x576 (NFOV unbinned), 320x288 (NFOV binned), 512x512 (WFOV binned), 1024x1024 (WFOV unbinned)"
        )
    if cfg.fps not in FPS:
        raise DeviceError(f"camera.fps {cfg.fps}: the Azure Kinect runs at 5, 15 or 30 fps")
    return k4a.Config(
        color_resolution=getattr(k4a.ColorResolution, COLOR_MODES[cfg.height][0]),
        color_format=k4a.ImageFormat.COLOR_BGRA32,
        depth_mode=getattr(k4a.DepthMode, DEPTH_MODES[(cfg.depth_width, cfg.depth_height)]),
        camera_fps=getattr(k4a.FPS, FPS[cfg.fps]),
        synchronized_images_only=True,
    )


class AzureKinectCamera(StreamingCamera):
    """An Azure Kinect as a `Camera`."""

    backend = "azure-kinect"

    def _open(self) -> CameraInfo:
        k4a = sdk()
        c = self.cfg
        config = k4a_config(k4a, c)
        count = k4a.connected_device_count()
        if count == 0:
            raise DeviceError("no Azure Kinect connected (plugged in? the SDK's udev rules installed?)")
        for i in range(count):
            dev = k4a.PyK4A(config=config, device_id=i)
            try:
                dev.start()
            except k4a.K4AException as e:
                if not c.serial:
                    raise DeviceError(
                        f"Azure Kinect {i}: {one_line(e) or 'cannot start (in use?)'}"
                    ) from None
                continue
            if not c.serial or str(dev.serial) == c.serial:
                break
            dev.stop()
        else:
            raise DeviceError(f"no Azure Kinect with serial {c.serial} among {count} connected")
        try:
            if c.color_exposure_us:
                dev.exposure_mode_auto = False
                dev.exposure = int(c.color_exposure_us)
            calib = dev.calibration
            m = calib.get_camera_matrix(k4a.CalibrationType.COLOR)
            dist = calib.get_distortion_coefficients(k4a.CalibrationType.COLOR)
        except k4a.K4AException as e:
            dev.stop()
            raise DeviceError(f"Azure Kinect: {one_line(e)}") from None
        w, h = COLOR_MODES[c.height][1], c.height
        self._intrinsics = Intrinsics(w, h, float(m[0, 0]), float(m[1, 1]), float(m[0, 2]), float(m[1, 2]))
        self._distortion = {
            "distortion_model": "brown_conrady",
            "distortion_coeffs": [float(x) for x in dist],
        }
        self._timeout = k4a.K4ATimeoutException
        self._error = k4a.K4AException
        self._dev = dev
        return CameraInfo("azure-kinect", "Azure Kinect", str(dev.serial), "unknown")

    def _read(self, timeout_s: float) -> RawCapture | None:
        try:
            cap = self._dev.get_capture(timeout=max(1, int(timeout_s * 1000)))
        except self._timeout:
            return None
        except self._error as e:
            raise DeviceError(f"Azure Kinect: {one_line(e) or 'capture failed'}") from None
        color, depth = cap.color, cap.transformed_depth
        if color is None or depth is None:
            return None
        k = self._intrinsics
        return RawCapture(
            color_to_rgb(color, k.width, k.height, "bgra"),
            depth_to_metres(depth, k.width, k.height, 0.001),
            k,
            cap.color_timestamp_usec / 1e6,
            cap.depth_timestamp_usec / 1e6,
            0,
            {"timestamp_domain": "device_us", **self._distortion},
        )

    def _close(self) -> None:
        try:
            self._dev.stop()
        except self._error:
            pass
