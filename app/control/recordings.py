"""Recording the cell and replaying a recording as its camera.

`Recordings` owns the `Recorder` of the running recording (`app.recording`: atomic frames plus a flushed
JSON-lines log) and the replay camera. While a recording is replayed, its frames are the camera's: the
dashboard shows what would have been planned on them, and the executor refuses to execute those plans
(a replayed frame is not the bin as it is now).

Thread: controller thread only; `names` may be read from any thread (a list replaced whole).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from app.control.commands import Invalid, Replay, Reply
from app.recording import Recorder, RecordingCamera, list_recordings
from core.config import CellConfig
from core.frame import Frame


class Recordings:
    """The running recording and the replay source (see the module docstring)."""

    def __init__(self, cfg: CellConfig) -> None:
        self.root = Path(cfg.app.recordings_dir)
        self.recorder: Recorder | None = None
        self.replay: RecordingCamera | None = None
        self.names: list[str] = []
        """Names of the recordings on disk, refreshed by `list()` and when a recording stops."""
        self.list()

    def log(self, kind: str, /, **fields: Any) -> None:
        """Append to the running recording's log, if one runs."""
        if self.recorder is not None:
            self.recorder.log(kind, **fields)

    def list(self) -> list[dict[str, Any]]:
        """Recordings on disk (reads the directory only)."""
        recs = list_recordings(self.root)
        self.names = [r["name"] for r in recs]
        return recs

    def start(self, who: str, frame: Frame | None, frame_id: int, detections: dict[str, Any]) -> Reply:
        if self.recorder is not None:
            raise Invalid(f"already recording {self.recorder.name}", 409)
        self.recorder = Recorder(self.root)
        self.recorder.log("action", who=who, what="record_start")
        if frame is not None:
            self.recorder.add_frame(frame, frame_id)
            self.recorder.log("detections", **detections)
        return Reply(200, f"recording {self.recorder.name}", {"name": self.recorder.name})

    def stop(self) -> Reply:
        if self.recorder is None:
            raise Invalid("not recording", 409)
        name, frames = self.recorder.name, self.recorder.frames
        self.close()
        self.list()
        return Reply(200, f"recording {name} stopped ({frames} frames)", {"name": name, "frames": frames})

    def open_replay(self, cmd: Replay) -> RecordingCamera:
        path = self.root / cmd.name
        if not path.is_dir():
            raise Invalid(f"no recording named {cmd.name!r}", 404)
        cam = RecordingCamera(path)
        cam.connect()
        cam.auto_advance = False
        self.replay = cam
        return cam

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
