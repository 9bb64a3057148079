"""What every real camera backend shares: device descriptions, health, and the capture loop that notices a
camera that stopped delivering and reconnects it.

A backend subclasses `StreamingCamera` and implements three SDK calls: `_open()` (find the device, start
its streams; raise DeviceError fast when it is absent: list devices first, never let an SDK block),
`_read(timeout_s)` (the next `RawCapture`, or None when none arrived in time) and `_close()`.

`capture()` returns only a frame whose colour and depth timestamps both advanced over the previous frame's:
a camera that stops sending, or keeps sending frames with frozen timestamps, makes `capture()` raise
`DeviceError` ("camera lost: ...") once `camera.frame_timeout_s` passes, and the streams are closed. The next
`capture()` opens them again (listing devices first, so it fails at once while the camera is away) and
returns a frame as soon as timestamps advance again: a caller that keeps calling `capture()` reconnects by
doing nothing else. After every (re)open the first frame only sets the timestamp baseline.

Threads: `capture()`, `connect()` and `disconnect()` are serialised by one lock (one capturing thread at a
time; the dashboard's controller thread); `health()` and `info` may be read from any thread at any time.
"""

from __future__ import annotations

import abc
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, ClassVar, NoReturn

import numpy as np
import numpy.typing as npt

from core.config import CameraConfig
from core.errors import ConfigError
from core.frame import Frame
from robot.cameras.convert import RawCapture, to_frame
from robot.interfaces import Camera, CameraHealth, DeviceError, NotConnectedError


class SdkMissingError(ConfigError):
    """The camera backend's SDK is not installed: the message says what to install."""


@dataclass(frozen=True)
class CameraInfo:
    """One connected camera, as `seg2grasp cameras` lists it."""

    backend: str
    model: str
    serial: str
    firmware: str


class StreamingCamera(Camera):
    """A real RGB-D camera behind an SDK (see the module docstring for the capture rules and threads)."""

    backend: ClassVar[str]
    """The `camera.backend` name."""

    def __init__(
        self,
        cfg: CameraConfig,
        T_world_camera: npt.NDArray[np.float64] | None = None,  # noqa: N803
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """`T_world_camera`: the configured pose each frame carries (None: uncalibrated)."""
        self.cfg = cfg
        self.T_world_camera = T_world_camera
        self.clock = clock
        self.info: CameraInfo | None = None
        """The opened device (set by `_open`)."""
        self._lock = threading.Lock()
        self._wanted = False
        self._open_now = False
        self._last: tuple[float, float] | None = None
        self._health = CameraHealth("disconnected")

    # ---- the SDK calls a backend implements (capture thread, lock held) -----------------------------------
    @abc.abstractmethod
    def _open(self) -> CameraInfo:
        """Find the device (by `cfg.serial` when set) and start its streams; DeviceError when absent."""

    @abc.abstractmethod
    def _read(self, timeout_s: float) -> RawCapture | None:
        """The next capture, or None when none arrived within `timeout_s`; DeviceError on an SDK error."""

    @abc.abstractmethod
    def _close(self) -> None:
        """Stop the streams (must not raise)."""

    def _source(self) -> str:
        """`Frame.meta["source"]`: the backend name (a playback says so)."""
        return self.backend

    # ---- the Device and Camera interface ------------------------------------------------------------------
    def connect(self) -> None:
        """Open the camera; DeviceError (one line) when it is not there."""
        with self._lock:
            self._wanted = True
            self._start(reconnect=False)

    def disconnect(self) -> None:
        with self._lock:
            self._wanted = False
            self._stop()
            self._health = CameraHealth("disconnected", frames=self._health.frames)

    @property
    def is_connected(self) -> bool:
        """True between connect() and disconnect(), also while the camera is lost and reconnecting."""
        return self._wanted

    def health(self) -> CameraHealth:
        """The stream's state now (any thread)."""
        return self._health

    def capture(self) -> Frame:
        """The next frame with advancing timestamps; DeviceError when the camera is lost (see module doc)."""
        with self._lock:
            if not self._wanted:
                raise NotConnectedError(f"{type(self).__name__}.capture: device is not connected")
            if not self._open_now:
                self._start(reconnect=True)
            timeout = self.cfg.frame_timeout_s
            deadline = self.clock() + timeout
            stale = 0
            while True:
                remaining = deadline - self.clock()
                if remaining <= 0:
                    why = (
                        f"timestamps stopped advancing ({stale} frames repeated the last one)"
                        if stale
                        else "no frame"
                    )
                    self._lose(f"{why} within {timeout:g} s")
                try:
                    raw = self._read(remaining)
                except DeviceError as e:
                    self._lose(str(e))
                if raw is None:
                    continue
                stamps = (raw.color_timestamp_s, raw.depth_timestamp_s)
                if self._last is None:  # the first frame after an open sets the baseline
                    self._last = stamps
                    continue
                if stamps[0] <= self._last[0] or stamps[1] <= self._last[1]:
                    stale += 1
                    continue
                self._last = stamps
                break
            received = self.clock()
            info = self.info
            assert info is not None
            meta: dict[str, Any] = {
                "source": self._source(),
                "serial": info.serial,
                "model": info.model,
                "timestamp_s": raw.color_timestamp_s,
                "depth_timestamp_s": raw.depth_timestamp_s,
                "frame_number": raw.frame_number,
                "received_monotonic": received,
                "received_unix": time.time(),
            }
            frame = to_frame(raw, self.T_world_camera, meta)
            self._health = replace(
                self._health,
                status="ok",
                reason="",
                last_frame_monotonic=received,
                frames=self._health.frames + 1,
            )
            return frame

    # ---- internals (lock held) ----------------------------------------------------------------------------
    def _start(self, reconnect: bool) -> None:
        try:
            self.info = self._open()
        except DeviceError as e:
            self._health = replace(
                self._health, status="lost" if reconnect else "disconnected", reason=str(e)
            )
            if reconnect:
                raise DeviceError(f"camera lost: {e} (reconnecting)") from None
            raise
        self._open_now = True
        self._last = None
        if reconnect:
            self._health = replace(self._health, reconnects=self._health.reconnects + 1)

    def _stop(self) -> None:
        if self._open_now:
            self._close()
        self._open_now = False

    def _lose(self, reason: str) -> NoReturn:
        self._stop()
        name = self.info.serial if self.info else self.backend
        self._health = replace(self._health, status="lost", reason=reason)
        raise DeviceError(f"camera lost: {self.backend} {name}: {reason} (reconnecting)")
