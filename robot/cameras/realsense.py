"""The RealSense backend (pyrealsense2, the reference backend): D400-series cameras, or a librealsense
recording (`camera.playback_file`, .db3 / .bag) read through the same pipeline code.

Colour (`rgb8`) and depth (`z16`) stream at `camera.width` x `height` (depth at `depth_width` x
`depth_height` when set) and `fps`; `rs.align` maps depth into the colour image; the intrinsics are the
colour stream profile's, the depth scale the depth sensor's. Devices are listed before a pipeline starts
(`rs.pipeline.start()` blocks 15 s when no camera is there). Threads: see `robot.cameras.base`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyrealsense2 as rs

from core.errors import one_line
from core.frame import Intrinsics
from robot.cameras.base import CameraInfo, StreamingCamera
from robot.cameras.convert import RawCapture, color_to_rgb, depth_to_metres
from robot.interfaces import DeviceError

_LAYOUTS = {rs.format.rgb8: "rgb", rs.format.bgr8: "bgr", rs.format.rgba8: "rgba", rs.format.bgra8: "bgra"}


def _info(dev: Any, key: Any) -> str:
    return str(dev.get_info(key)) if dev.supports(key) else "unknown"


def _describe(dev: Any) -> CameraInfo:
    return CameraInfo(
        "realsense",
        _info(dev, rs.camera_info.name),
        _info(dev, rs.camera_info.serial_number),
        _info(dev, rs.camera_info.firmware_version),
    )


def list_devices() -> list[CameraInfo]:
    """The RealSense cameras connected now (about 1 ms; never blocks)."""
    return [_describe(dev) for dev in rs.context().query_devices()]


def _enum_name(value: Any) -> str:
    return str(value).rsplit(".", 1)[-1]


class RealSenseCamera(StreamingCamera):
    """A RealSense camera, or a librealsense recording, as a `Camera`."""

    backend = "realsense"

    def _source(self) -> str:
        return "realsense-playback" if self.cfg.playback_file else "realsense"

    def _open(self) -> CameraInfo:
        c = self.cfg
        config = rs.config()
        if c.playback_file:
            path = Path(c.playback_file)
            if not path.is_file():
                raise DeviceError(f"camera.playback_file {path}: no such file")
            config.enable_device_from_file(str(path), repeat_playback=False)
        else:
            devices = list_devices()
            if not devices:
                raise DeviceError(
                    "no RealSense camera connected (plugged in? librealsense's udev rules installed?)"
                )
            serials = [d.serial for d in devices]
            if c.serial and c.serial not in serials:
                raise DeviceError(
                    f"no RealSense camera with serial {c.serial} (connected: {', '.join(serials)})"
                )
            config.enable_device(c.serial or serials[0])
            dw, dh = (c.depth_width, c.depth_height) if c.depth_width else (c.width, c.height)
            config.enable_stream(rs.stream.depth, dw, dh, rs.format.z16, c.fps)
            config.enable_stream(rs.stream.color, c.width, c.height, rs.format.rgb8, c.fps)
        pipe = rs.pipeline()
        if not config.can_resolve(rs.pipeline_wrapper(pipe)):
            raise DeviceError(
                f"the RealSense camera offers no {c.width}x{c.height} rgb8 colour and "
                f"{c.depth_width or c.width}x{c.depth_height or c.height} z16 depth at {c.fps} fps"
            )
        try:
            profile = pipe.start(config)
        except RuntimeError as e:
            raise DeviceError(f"RealSense: {one_line(e)}") from None
        try:
            dev = profile.get_device()
            if c.playback_file:
                dev.as_playback().set_real_time(bool(c.playback_real_time))
            else:
                self._apply_options(dev)
            self._scale = float(dev.first_depth_sensor().get_depth_scale())
            intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        except RuntimeError as e:  # DeviceError included
            pipe.stop()
            raise DeviceError(e if isinstance(e, DeviceError) else f"RealSense: {one_line(e)}") from None
        self._intrinsics = Intrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy)
        self._distortion = {
            "distortion_model": _enum_name(intr.model),
            "distortion_coeffs": [float(x) for x in intr.coeffs],
        }
        self._align = rs.align(rs.stream.color)
        self._pipe = pipe
        return _describe(dev)

    def _apply_options(self, dev: Any) -> None:
        """The visual preset and the exposures of `camera` (auto when 0), guarded by `supports()`."""
        c = self.cfg
        depth = dev.first_depth_sensor()
        if c.preset:
            if not depth.supports(rs.option.visual_preset):
                raise DeviceError(
                    f"camera.preset: this {_info(dev, rs.camera_info.name)} has no visual presets"
                )
            depth.set_option(rs.option.visual_preset, float(int(getattr(rs.rs400_visual_preset, c.preset))))
        color = dev.first_color_sensor()
        for sensor, us, what in (
            (depth, c.depth_exposure_us, "depth"),
            (color, c.color_exposure_us, "color"),
        ):
            if sensor.supports(rs.option.enable_auto_exposure):
                sensor.set_option(rs.option.enable_auto_exposure, 0.0 if us else 1.0)
            if us:
                if not sensor.supports(rs.option.exposure):
                    raise DeviceError(f"camera.{what}_exposure_us: the {what} sensor has no exposure setting")
                sensor.set_option(rs.option.exposure, float(us))

    def _read(self, timeout_s: float) -> RawCapture | None:
        try:
            ok, frames = self._pipe.try_wait_for_frames(max(1, int(timeout_s * 1000)))
            if not ok:
                return None
            aligned = self._align.process(frames)
            depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
            if not depth or not color:
                return None
            layout = _LAYOUTS.get(color.get_profile().format())
            if layout is None:
                raise DeviceError(f"RealSense colour format {color.get_profile().format()} is not RGB / BGR")
            w, h = color.get_width(), color.get_height()
            rgb = color_to_rgb(np.asanyarray(color.get_data()), w, h, layout)
            depth_m = depth_to_metres(np.asanyarray(depth.get_data()), w, h, self._scale)
            return RawCapture(
                rgb,
                depth_m,
                self._intrinsics,
                color.get_timestamp() / 1000.0,
                depth.get_timestamp() / 1000.0,
                int(color.get_frame_number()),
                {"timestamp_domain": _enum_name(color.get_frame_timestamp_domain()), **self._distortion},
            )
        except RuntimeError as e:
            raise DeviceError(f"RealSense: {one_line(e)}") from None

    def _close(self) -> None:
        try:
            self._pipe.stop()
        except RuntimeError:
            pass
