"""Recordings: every frame in the frame format plus one append-only JSON-lines log.

Layout of one recording directory (`<app.recordings_dir>/<YYYYmmdd-HHMMSS>/`):

- `frames/<frame id, 6 digits>/`: a frame directory written atomically by `core.frame.save_frame`
  (a temporary sibling, then one rename), so a process killed at any moment leaves no partial frame.
- `log.jsonl`: one JSON object per line, flushed as it is written: `{"t": unix time, "kind": ..., ...}`
  with kind `start`, `frame` (after its directory is in place), `detections` (the `detect --json`
  document + `frame_id`), `action` (who did what), `plan`, `approval`, `executor` (every transition),
  `outcome` (a pick's success or failure reason), `stop`. A kill loses at most the line being written;
  `read_log` skips such a torn last line.

`RecordingCamera` replays a recording as the cell's camera (`seg2grasp replay DIR`).

Thread ownership: a `Recorder` is written by the controller thread only. `RecordingCamera.capture` and
`step` are called by the controller thread only.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import UserError
from core.frame import Frame, load_frame, save_frame
from robot.interfaces import Camera, InProcessDevice, requires_connection

LOG_NAME = "log.jsonl"
FRAMES_DIR = "frames"


def _plain(value: Any) -> Any:
    """JSON-compatible form of numpy scalars and arrays."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


class Recorder:
    """Writes one recording. Controller thread only."""

    def __init__(self, root: str | Path, name: str | None = None) -> None:
        name = name or time.strftime("%Y%m%d-%H%M%S")
        self.dir = Path(root) / name
        n = 1
        while self.dir.exists():
            n += 1
            self.dir = Path(root) / f"{name}-{n}"
        (self.dir / FRAMES_DIR).mkdir(parents=True)
        self._log = open(self.dir / LOG_NAME, "a", encoding="utf-8")  # noqa: SIM115 - lives until close()
        self.frames = 0
        self.log("start", dir=str(self.dir))

    @property
    def name(self) -> str:
        return self.dir.name

    def log(self, kind: str, /, **fields: Any) -> None:
        """Append one line and flush it to the operating system at once."""
        line = json.dumps({"t": round(time.time(), 4), "kind": kind, **fields}, default=_plain)
        self._log.write(line + "\n")
        self._log.flush()

    def add_frame(self, frame: Frame, frame_id: int) -> Path:
        """Write the frame atomically, then log it."""
        path = save_frame(frame, self.dir / FRAMES_DIR / f"{frame_id:06d}")
        self.frames += 1
        self.log("frame", frame_id=frame_id, dir=f"{FRAMES_DIR}/{path.name}")
        return path

    def close(self) -> None:
        if not self._log.closed:
            self.log("stop", frames=self.frames)
            self._log.close()


def frame_dirs(recording: str | Path) -> list[Path]:
    """The complete frame directories of a recording, in capture order (temporary ones skipped)."""
    d = Path(recording)
    if not (d / FRAMES_DIR).is_dir():
        raise UserError(f"{d}: not a recording (no {FRAMES_DIR}/ directory)")
    return sorted(p for p in (d / FRAMES_DIR).iterdir() if p.is_dir() and not p.name.startswith("."))


def read_log(recording: str | Path) -> list[dict[str, Any]]:
    """Every complete line of a recording's log (a torn last line from a kill is skipped, even one cut
    inside a multi-byte character, and so is any line that is not UTF-8 JSON)."""
    p = Path(recording) / LOG_NAME
    if not p.is_file():
        raise UserError(f"{recording}: not a recording (no {LOG_NAME})")
    out = []
    for line in p.read_bytes().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:  # JSONDecodeError and UnicodeDecodeError
            continue
    return out


def list_recordings(root: str | Path) -> list[dict[str, Any]]:
    """Summary of every recording under `root`: name, frames, whether it was stopped cleanly."""
    r = Path(root)
    if not r.is_dir():
        return []
    out = []
    for d in sorted(r.iterdir()):
        if not (d / LOG_NAME).is_file():
            continue
        log = read_log(d)
        out.append(
            {
                "name": d.name,
                "frames": len(frame_dirs(d)),
                "started": log[0]["t"] if log else None,
                "complete": bool(log) and log[-1].get("kind") == "stop",
            }
        )
    return out


class RecordingCamera(InProcessDevice, Camera):
    """A recording's frames served as the camera: each `capture` returns the current frame and advances,
    wrapping at the end; `step(n)` moves the cursor (stepping through the frames). Controller thread only."""

    def __init__(self, recording: str | Path) -> None:
        self.path = Path(recording)
        self.frames = frame_dirs(self.path)
        if not self.frames:
            raise UserError(f"{self.path}: the recording holds no frames")
        self.index = 0
        self.auto_advance = True
        self._lock = threading.Lock()

    def position(self) -> str:
        """Where the replay stands, e.g. "20261216-101500 frame 3 of 12" (the frame the next capture gives
        when stepping; the one after the last captured when auto-advancing)."""
        return f"{self.path.name} frame {self.index + 1} of {len(self.frames)}"

    def step(self, n: int) -> int:
        """Move the cursor by `n` frames (clamped); returns the new index."""
        with self._lock:
            self.index = max(0, min(len(self.frames) - 1, self.index + n))
            return self.index

    @requires_connection
    def capture(self) -> Frame:
        with self._lock:
            path = self.frames[self.index]
            if self.auto_advance:
                self.index = (self.index + 1) % len(self.frames)
        frame = load_frame(path)
        frame.meta.update({"source": "replay", "recording": str(self.path), "replay_frame": path.name})
        return frame
