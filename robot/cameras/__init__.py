"""Real RGB-D cameras behind `robot.interfaces.Camera`, one module per SDK (docs/cameras.md):

- `realsense`: pyrealsense2 (a dependency; the reference backend), also librealsense recordings;
- `orbbec`: pyorbbecsdk2 (the optional `orbbec` extra, installed without its declared dependencies);
- `azure-kinect`: pyk4a (the optional `azure-kinect` extra, on Microsoft's libk4a).

`base` holds what they share (the capture loop that notices a lost camera and reconnects, `health()`),
`convert` the conversion of SDK buffers into a `Frame`. Modules are imported only when their backend is used.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from core.config import CellConfig
from core.errors import ConfigError, one_line
from robot.cameras.base import CameraInfo, SdkMissingError, StreamingCamera

BACKENDS: dict[str, tuple[str, str]] = {
    "realsense": ("robot.cameras.realsense", "RealSenseCamera"),
    "orbbec": ("robot.cameras.orbbec", "OrbbecCamera"),
    "azure-kinect": ("robot.cameras.azure_kinect", "AzureKinectCamera"),
}
"""camera.backend -> (module, class) of the real cameras."""


def _module(backend: str) -> ModuleType:
    if backend not in BACKENDS:
        raise ConfigError(f"camera.backend: {backend!r} is not a real camera ({', '.join(BACKENDS)})")
    module = importlib.import_module(BACKENDS[backend][0])
    if hasattr(module, "sdk"):  # an optional extra: say what to install before anything else
        module.sdk()
    return module


def make_camera(cfg: CellConfig) -> StreamingCamera:
    """The unconnected camera of `camera.backend` (a real one), carrying the configured pose. Raises
    SdkMissingError (one line naming what to install) when the backend's SDK is absent."""
    module = _module(cfg.camera.backend)
    cls = getattr(module, BACKENDS[cfg.camera.backend][1])
    return cls(cfg.camera, cfg.T_world_camera())  # type: ignore[no-any-return]


def list_cameras() -> tuple[list[CameraInfo], list[str]]:
    """Every camera connected now, over all backends, and one note per backend that could not look (its SDK
    is missing or failed). Never blocks on a missing device."""
    found: list[CameraInfo] = []
    notes: list[str] = []
    for backend in BACKENDS:
        try:
            found += _module(backend).list_devices()
        except SdkMissingError as e:
            notes.append(f"{backend}: not looked for: {e}")
        except RuntimeError as e:  # the SDK itself failed (DeviceError is one)
            notes.append(f"{backend}: {one_line(e)}")
    return found, notes


__all__ = ["BACKENDS", "CameraInfo", "SdkMissingError", "StreamingCamera", "list_cameras", "make_camera"]
