"""Dashboard latency and bandwidth on the simulated cell with the weight-free pipeline (server-side clocks).

    .venv/bin/python -m bench.bench_dashboard [--frames 10] [--reranks 20] [--level easy]

Measures, with one websocket client connected through the FastAPI pass-through (so viser really sends):
- frame captured -> scene updated: from the end of `camera.capture()` through the pipeline, the plan
  offer and the scene redraw to `server.flush()` (target < 300 ms); the capture itself is shown apart;
- weight change -> re-rank + redraw (target < 100 ms);
- bytes per point-cloud update: the cloud's float16 positions + uint8 colours (target <= 1.5 MB), and
  the websocket bytes the client received per captured frame (everything that changed, not only the cloud).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import httpx  # noqa: E402
import viser  # noqa: E402
import websockets.sync.client  # noqa: E402

from app.control import commands as cmds
from app.server import DashboardServer, build_cell  # noqa: E402
from core.config import load_config  # noqa: E402


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--reranks", type=int, default=20)
    ap.add_argument("--level", default="easy")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="bench-dashboard-"))
    cfg = load_config(None)
    cfg.app.recordings_dir = str(tmp / "recordings")
    cfg.classification.exemplar_file = str(tmp / "exemplars.json")
    cell = build_cell(cfg, level=args.level, seed=args.seed)
    server = DashboardServer(cfg, cell, host="127.0.0.1", port=0, camera_period_s=1e6)
    server.start()
    c = server.controller
    try:
        deadline = time.monotonic() + 60
        while c.frame_id < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        # One websocket client through the pass-through, counting what it receives.
        r = httpx.get(server.login_link, follow_redirects=False)
        cookie = r.headers["set-cookie"].split(";")[0]
        received = [0]
        stop = threading.Event()

        def pump() -> None:
            with websockets.sync.client.connect(
                f"ws://127.0.0.1:{server.port}/",
                additional_headers={"Cookie": cookie},
                subprotocols=[f"viser-v{viser.__version__}"],
                max_size=None,
            ) as ws:
                while not stop.is_set():
                    try:
                        msg = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    received[0] += len(msg)

        t = threading.Thread(target=pump, daemon=True)
        t.start()
        time.sleep(2.0)

        frame_ms, capture_ms, pipeline_ms, scene_ms, wire = [], [], [], [], []
        for _ in range(args.frames):
            b0 = received[0]
            reply = c.submit(cmds.Capture(), None, timeout=60)
            assert reply.ok, reply
            lat = dict(c.latency_ms)
            frame_ms.append(lat["frame_to_scene"])
            capture_ms.append(lat["capture"])
            pipeline_ms.append(lat.get("total", 0.0))
            scene_ms.append(lat["scene"])
            time.sleep(0.6)
            wire.append(received[0] - b0)
        cloud_bytes = server.dashboard.scene.cloud_bytes
        n_points = len(server.dashboard.scene.cloud.points)

        rerank_ms = []
        for i in range(args.reranks):
            w = (0.5, 0.2, 0.3) if i % 2 else (0.2, 0.3, 0.5)
            assert c.submit(cmds.SetWeights(*w), None).ok
            rerank_ms.append(c.latency_ms["rerank_to_scene"])
        stop.set()
        t.join(timeout=5)

        def row(name: str, xs: list[float], unit: str = "ms") -> None:
            print(f"{name:44s} median {statistics.median(xs):8.1f} {unit}   p90 {pct(xs, 0.9):8.1f} {unit}")

        print(f"simulated cell level {args.level}, {len(c.result.objects)} objects, {args.frames} frames")
        row("capture (MuJoCo render, not in the target)", capture_ms)
        row("pipeline total", pipeline_ms)
        row("scene redraw", scene_ms)
        row("frame captured -> scene updated (< 300)", frame_ms)
        row("weight change -> re-rank + redraw (< 100)", rerank_ms)
        print(
            f"{'point-cloud update (<= 1.5 MB)':44s} {cloud_bytes / 1e6:.3f} MB ({n_points} points, voxel "
            f"{cfg.app.cloud_voxel_m * 1000:.0f} mm)"
        )
        print(f"{'websocket bytes per captured frame':44s} median {statistics.median(wire) / 1e6:.3f} MB")
    finally:
        server.close()


if __name__ == "__main__":
    main()
