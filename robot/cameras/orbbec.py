"""The Orbbec backend (pyorbbecsdk2: Femto Bolt / Mega, Gemini): the optional `orbbec` extra.

pyorbbecsdk2 declares dependencies that downgrade numpy and add a second OpenCV, so it is installed without
them: `make extra-orbbec` (pip install --no-deps, at the version of pyproject.toml's `orbbec` extra).
Its module is `pyorbbecsdk`.
Colour (RGB) at `camera.width` x `height` and `fps`, depth (Y16) at `depth_width` x `depth_height` or the
device's default profile, aligned to colour by the SDK's `AlignFilter`; intrinsics from the colour stream
profile; `DepthFrame.get_depth_scale()` is millimetres per unit. Threads: see `robot.cameras.base`.
"""

from __future__ import annotations

from typing import Any

from core.errors import one_line
from core.frame import Intrinsics
from robot.cameras.base import CameraInfo, SdkMissingError, StreamingCamera
from robot.cameras.convert import RawCapture, color_to_rgb, depth_to_metres
from robot.interfaces import DeviceError

INSTALL = "make extra-orbbec"


def sdk() -> Any:
    """The `pyorbbecsdk` module; SdkMissingError (one line naming what to install) when absent."""
    try:
        import pyorbbecsdk
    except ImportError as e:
        raise SdkMissingError(
            f'camera.backend = "orbbec" needs pyorbbecsdk2 ({one_line(e)}): `{INSTALL}` installs it without '
            "its declared dependencies (docs/cameras.md)"
        ) from None
    return pyorbbecsdk


def list_devices() -> list[CameraInfo]:
    """The Orbbec cameras connected now (the SDK's first context takes about 1 s)."""
    ob = sdk()
    devices = ob.Context().query_devices()
    out = []
    for i in range(devices.get_count()):
        try:
            info = devices.get_device_by_index(i).get_device_info()
            out.append(
                CameraInfo("orbbec", info.get_name(), info.get_serial_number(), info.get_firmware_version())
            )
        except RuntimeError:  # in use by another process: still listed, without what opening would tell
            out.append(
                CameraInfo(
                    "orbbec",
                    devices.get_device_name_by_index(i),
                    devices.get_device_serial_number_by_index(i),
                    "unknown (in use)",
                )
            )
    return out


class OrbbecCamera(StreamingCamera):
    """An Orbbec camera as a `Camera`."""

    backend = "orbbec"

    def _open(self) -> CameraInfo:
        ob = sdk()
        c = self.cfg
        try:
            devices = ob.Context().query_devices()
            serials = [devices.get_device_serial_number_by_index(i) for i in range(devices.get_count())]
            if not serials:
                raise DeviceError("no Orbbec camera connected (plugged in? the SDK's udev rules installed?)")
            if c.serial and c.serial not in serials:
                raise DeviceError(
                    f"no Orbbec camera with serial {c.serial} (connected: {', '.join(serials)})"
                )
            dev = devices.get_device_by_serial_number(c.serial or serials[0])
            info = dev.get_device_info()
            pipe = ob.Pipeline(dev)
            colors = pipe.get_stream_profile_list(ob.OBSensorType.COLOR_SENSOR)
            color = colors.get_video_stream_profile(c.width, c.height, ob.OBFormat.RGB, c.fps)
            depths = pipe.get_stream_profile_list(ob.OBSensorType.DEPTH_SENSOR)
            if c.depth_width:
                depth = depths.get_video_stream_profile(c.depth_width, c.depth_height, ob.OBFormat.Y16, c.fps)
            else:
                depth = depths.get_default_video_stream_profile()
            config = ob.Config()
            config.enable_stream(color)
            config.enable_stream(depth)
            self._apply_options(ob, dev)
            pipe.enable_frame_sync()
            pipe.start(config)
        except DeviceError:
            raise
        except RuntimeError as e:
            raise DeviceError(f"Orbbec: {one_line(e)}") from None
        k = color.get_intrinsic()
        dist = color.get_distortion()
        self._intrinsics = Intrinsics(int(k.width), int(k.height), k.fx, k.fy, k.cx, k.cy)
        self._distortion = {
            "distortion_model": str(dist.model).rsplit(".", 1)[-1],
            "distortion_coeffs": [
                float(getattr(dist, n)) for n in ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
            ],
        }
        self._layouts = {
            ob.OBFormat.RGB: "rgb",
            ob.OBFormat.BGR: "bgr",
            ob.OBFormat.BGRA: "bgra",
            ob.OBFormat.RGBA: "rgba",
            ob.OBFormat.MJPG: "mjpg",
        }
        self._align = ob.AlignFilter(align_to_stream=ob.OBStreamType.COLOR_STREAM)
        self._pipe = pipe
        return CameraInfo("orbbec", info.get_name(), info.get_serial_number(), info.get_firmware_version())

    def _apply_options(self, ob: Any, dev: Any) -> None:
        """The exposures of `camera` (auto when 0), in the SDK's exposure property units."""
        p = ob.OBPropertyID
        for us, auto, value in (
            (self.cfg.depth_exposure_us, p.OB_PROP_DEPTH_AUTO_EXPOSURE_BOOL, p.OB_PROP_DEPTH_EXPOSURE_INT),
            (self.cfg.color_exposure_us, p.OB_PROP_COLOR_AUTO_EXPOSURE_BOOL, p.OB_PROP_COLOR_EXPOSURE_INT),
        ):
            dev.set_bool_property(auto, not us)
            if us:
                dev.set_int_property(value, int(us))

    def _read(self, timeout_s: float) -> RawCapture | None:
        try:
            frames = self._pipe.wait_for_frames(max(1, int(timeout_s * 1000)))
            if not frames:
                return None
            aligned = self._align.process(frames)
            if not aligned:
                return None
            aligned = aligned.as_frame_set()
            color, depth = aligned.get_color_frame(), aligned.get_depth_frame()
            if not color or not depth:
                return None
            layout = self._layouts.get(color.get_format())
            if layout is None:
                raise DeviceError(f"Orbbec colour format {color.get_format()} is not RGB / BGR / MJPG")
            w, h = color.get_width(), color.get_height()
            rgb = color_to_rgb(color.get_data(), w, h, layout)
            depth_m = depth_to_metres(
                depth.get_data(), depth.get_width(), depth.get_height(), depth.get_depth_scale() * 0.001
            )
            return RawCapture(
                rgb,
                depth_m,
                self._intrinsics,
                color.get_timestamp_us() / 1e6,
                depth.get_timestamp_us() / 1e6,
                int(color.get_index()),
                {"timestamp_domain": "device_us", **self._distortion},
            )
        except RuntimeError as e:
            raise DeviceError(f"Orbbec: {one_line(e)}") from None

    def _close(self) -> None:
        try:
            self._pipe.stop()
        except RuntimeError:
            pass
