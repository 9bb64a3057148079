"""The JSON documents the API serves, built from the controller's latest snapshot.

- `detections_doc`: `GET /api/detections/latest`, the `detect --json` document of the current frame plus
  `"frame_id"`, the effective `"target"`, Alg. 1's `"alg1_target"`, the `"override"`, the offered `"plan"`
  (`{"id", "object_id", "expires_at"}` or null; a replayed frame's dry-run plan is marked `"dry_run"`), the
  planning `"refusal"` and the `"weights"`.
- `status_doc`: `GET /api/status`, `{"mode", "robot": {"backend", "connected", "state", ...}, "gripper",
  "camera": {"fps", "source", "state", "lost"}, "frame_id", "frozen", "recording", "latency_ms", "stats",
  "error"}`; the camera's "state" is "ok" or "lost" (CAMERA LOST), "lost" the reason (or null).

Thread: called by the controller thread, which publishes the results (replaced whole, read by any thread).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.control.controller import Controller, Snapshot


def detections_doc(snap: Snapshot, override: int | None) -> dict[str, Any]:
    r = snap.ranking
    doc: dict[str, Any] = r.to_json() if r is not None else {"objects": [], "target": None}
    doc["alg1_target"] = r.alg1_target if r is not None else None
    doc["override"] = override
    doc["frame_id"] = snap.frame_id
    p = snap.plan
    doc["plan"] = (
        {"id": p.id, "object_id": p.object_id, "expires_at": p.expires_at, "dry_run": snap.dry_run}
        if p is not None
        else None
    )
    doc["refusal"] = snap.refusal
    doc["weights"] = r.weights.to_json() if r is not None else None
    return doc


def status_doc(c: Controller, snap: Snapshot) -> dict[str, Any]:
    ex = snap.executor
    robot: dict[str, Any] = {"backend": c.backend, "connected": False, "state": ex.state}
    gripper: dict[str, Any] = {"connected": False}
    arm, grip = c.executor.arm, c.executor.gripper
    try:
        robot["connected"] = bool(arm.is_connected)
        if arm.is_connected:
            st = arm.state()
            robot.update(link=st.link, safety_mode=st.safety_mode, protective_stop=st.protective_stop)
        gripper["connected"] = bool(grip.is_connected)
        if grip.is_connected:
            gs = grip.state()
            gripper.update(object=gs.object, vacuum_on=gs.vacuum_on, pressure_kpa=gs.pressure_kpa)
    except Exception as e:  # noqa: BLE001 - the status must be answerable even with a broken device
        robot["error"] = str(e)
    return {
        "mode": snap.mode,
        "robot": robot,
        "gripper": gripper,
        "camera": {
            "fps": round(c.fps, 2),
            "source": "replay" if snap.dry_run else "cell",
            "state": "lost" if c.camera_lost is not None else "ok",
            "lost": c.camera_lost,
        },
        "frame_id": snap.frame_id,
        "frozen": snap.frozen,
        "recording": c.recordings.recorder.name if c.recordings.recorder is not None else None,
        "latency_ms": {k: round(v, 2) for k, v in c.latency_ms.items()},
        "stats": c.stats.to_json(),
        "calibration": (
            {"state": snap.calibration.state, "message": snap.calibration.message}
            if snap.calibration is not None
            else None
        ),
        "error": c.last_error,
    }
