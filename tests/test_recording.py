"""Recordings survive a SIGKILL: every frame written before the kill replays, the log's complete lines
read back, and `seg2grasp rerun` runs over the recording."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.recording import RecordingCamera, frame_dirs, list_recordings, read_log
from core.frame import load_frame
from pipeline.ranking import rank
from pipeline.result import Weights
from pipeline.synthetic import synthetic_scene

W, H = 160, 144

WRITER = textwrap.dedent(
    f"""
    import sys
    from app.recording import Recorder
    from pipeline.synthetic import synthetic_scene
    rec = Recorder(sys.argv[1], "killed")
    i = 0
    while True:
        i += 1
        frame = synthetic_scene(3, seed=i, width={W}, height={H})
        rec.add_frame(frame, i)
        rec.log("detections", frame_id=i, target=None, objects=[])
        print(i, flush=True)
    """
)


def test_a_recording_killed_mid_way_replays_every_frame_written_before(tmp_path: Path):
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(tmp_path)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parent.parent,
    )
    try:
        reported = 0
        deadline = time.monotonic() + 120
        while reported < 4 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            reported = int(line)
        time.sleep(0.05)  # kill somewhere inside a later frame or log line
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
        proc.stdout.close()
    assert reported >= 4, "the writer did not get going"
    rec = tmp_path / "killed"
    dirs = frame_dirs(rec)
    log = read_log(rec)
    logged = [e["frame_id"] for e in log if e["kind"] == "frame"]
    # Every frame the writer had finished (and logged) is there, complete; no partial frame is listed.
    assert logged[:reported] == list(range(1, reported + 1))
    assert [int(d.name) for d in dirs][: len(logged)] == logged
    assert log[0]["kind"] == "start" and log[-1]["kind"] != "stop"
    cam = RecordingCamera(rec)
    cam.connect()
    for i in range(1, len(dirs) + 1):
        frame = cam.capture()
        want = synthetic_scene(3, seed=i, width=W, height=H)
        assert frame.meta["replay_frame"] == f"{i:06d}"
        assert np.array_equal(frame.color, want.color)
        assert np.abs(frame.depth - want.depth).max() <= 0.0006  # millimetre PNG quantisation
        assert np.allclose(frame.T_world_camera, want.T_world_camera)
    assert [r["complete"] for r in list_recordings(tmp_path)] == [False]


@pytest.mark.slow
def test_rerun_reports_where_the_choice_differs(tmp_path: Path, capsys):
    from app.recording import Recorder
    from core.config import load_config
    from pipeline.run import Pipeline

    cfg = load_config(None)
    rec = Recorder(tmp_path, "r")
    with Pipeline(cfg) as pipeline:
        for i in (1, 2):
            saved = rec.add_frame(synthetic_scene(6, seed=i), i)
            # What the dashboard saw, to the millimetre.
            doc = rank(pipeline.run(load_frame(saved)), Weights()).to_json()
            rec.log("detections", frame_id=i, alg1_target=doc["target"], **doc)
    rec.close()
    assert main(["rerun", str(rec.dir), "--json"]) == 0
    out = capsys.readouterr().out
    assert '"differ": 0' in out
    code = main(["rerun", str(rec.dir), "--weights", "0,0,1"])
    out = capsys.readouterr().out
    assert "frames differ" in out
    assert code in (0, 1)
    assert main(["rerun", str(tmp_path / "nothing")]) == 2
    assert main(["rerun", str(rec.dir), "--weights", "1,x,2"]) == 2


@pytest.mark.slow
def test_replay_command_serves_a_recording_as_the_camera(tmp_path: Path):
    import re

    import httpx
    from dashboard_helpers import wait_for

    from app.recording import Recorder

    rec = Recorder(tmp_path / "recordings", "r")
    for i in (1, 2, 3):
        rec.add_frame(synthetic_scene(4, seed=i), i)
    rec.close()
    assert main(["replay", str(tmp_path / "missing")]) == 2
    cfg = tmp_path / "cell.toml"
    cfg.write_text(
        f'[app]\nrecordings_dir = "{tmp_path / "out"}"\n'
        f'[classification]\nexemplar_file = "{tmp_path / "e.json"}"\n'
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "replay", str(rec.dir), "--config", str(cfg), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        m = None
        for _ in range(50):
            m = re.search(r"(http://127\.0\.0\.1:\d+)/\?token=(\S+)", proc.stdout.readline())
            if m:
                break
        assert m is not None
        c = httpx.Client(base_url=m.group(1), headers={"Authorization": f"Bearer {m.group(2)}"}, timeout=30)
        wait_for(lambda: c.get("/api/status").json()["frame_id"] >= 1, 60, "the first replayed frame")
        st = c.get("/api/status").json()
        assert st["camera"]["source"] == "replay"
        det = c.get("/api/detections/latest").json()
        assert det["coordinates"] == "world" and len(det["objects"]) >= 1
        # A replay is a dry run: the plan shows what would have been planned, and cannot be approved.
        assert det["plan"] is not None and det["plan"]["dry_run"] is True, det.get("refusal")
        r = c.post(f"/api/picks/{det['plan']['id']}/approve")
        assert r.status_code == 409 and "dry run" in r.json()["detail"]
        assert c.get("/api/status").json()["stats"]["attempts"] == 0
    finally:
        os.kill(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=30) in (0, 130)
        proc.stdout.close()


@pytest.mark.slow
def test_rerun_ranks_each_frame_with_the_failure_memory_the_cell_had(tmp_path: Path, capsys):
    """A frame ranked while a failure was remembered is compared under that memory (its `memory` line),
    so a rejected point is no difference; without the line the same frame would differ."""
    from app.recording import Recorder
    from core.config import load_config
    from pipeline.memory import FailureMemory
    from pipeline.run import Pipeline

    cfg = load_config(None)
    memory = FailureMemory()
    rec = Recorder(tmp_path, "m")
    with Pipeline(cfg) as pipeline:
        saved = rec.add_frame(synthetic_scene(6, seed=3), 1)
        result = pipeline.run(load_frame(saved))
        plain = rank(result, Weights())
        memory.record(plain.object(plain.target).point()[0], success=False, reason="part_lost")
        memory.record(plain.object(plain.target).point()[0], success=False, reason="part_lost")
        doc = rank(result, Weights(), memory).to_json()
        assert doc["target"] != plain.target  # the memory moved the cell on to another object
        rec.log("memory", frame_id=1, **memory.to_json())
        rec.log("detections", frame_id=1, alg1_target=doc["target"], **doc)
    rec.close()
    assert main(["rerun", str(rec.dir), "--json"]) == 0
    assert '"differ": 0' in capsys.readouterr().out
    log = (rec.dir / "log.jsonl").read_text().splitlines()
    (rec.dir / "log.jsonl").write_text("\n".join(x for x in log if '"kind": "memory"' not in x) + "\n")
    assert main(["rerun", str(rec.dir), "--json"]) == 1
