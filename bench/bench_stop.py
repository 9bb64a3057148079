"""The web Stop's latency in Debian's Chromium (software WebGL), while a pick runs at real speed and the
scene streams: from the press (the page's fixed STOP, or Esc) to the executor's "stop requested".

    .venv/bin/python -m bench.bench_stop            # 6 stops, alternating the button and Esc
    .venv/bin/python -m bench.bench_stop --stops 10

The target is 200 ms; docs/dashboard.md holds the figures of the last run with the machine's load.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

from playwright.sync_api import sync_playwright  # noqa: E402

from app.control import commands as cmds  # noqa: E402
from app.server import DashboardServer, build_cell  # noqa: E402
from bench.browser import launch  # noqa: E402
from core.config import load_config  # noqa: E402
from sim.teaching import teach_from_heaps  # noqa: E402


def wait(pred, timeout: float) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise SystemExit("timed out")
        time.sleep(0.02)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stops", type=int, default=6)
    args = ap.parse_args()
    d = Path(tempfile.mkdtemp(prefix="bench-stop-"))
    cfg = load_config(None)
    cfg.app.recordings_dir = str(d / "recordings")
    cfg.app.cloud_voxel_m = 0.007
    cfg.classification.exemplar_file = str(d / "exemplars.json")
    cell = build_cell(cfg, level="easy", seed=2, n_objects=6, time_scale=1.0)
    server = DashboardServer(cfg, cell, port=0, camera_period_s=1e6, ground_truth_masks=True)
    teach_from_heaps(cfg, server.pipeline.classifier)
    server.start()
    c = server.controller
    ms: list[float] = []
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(server.login_link)
            page.wait_for_function("() => document.getElementById('s2g-stop')?.dataset.ready === '1'")
            page.wait_for_function("(n) => window.__viserMutable?.nodeRefFromName[n] != null", arg="/cloud")
            box = page.locator("#s2g-stop-button").bounding_box()
            assert box is not None
            x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2  # it never moves
            for i in range(args.stops):
                c.submit(cmds.Capture(), None)
                wait(lambda: c.snapshot().plan is not None and not c.executor.status().busy, 60)
                if c.submit(cmds.Approve(c.snapshot().plan.id), None).code != 202:
                    continue
                wait(lambda: c.executor.state == "moving", 30)
                time.sleep(0.5)
                seq = c.executor.events()[-1].seq
                t = time.time()
                if i % 2:
                    page.keyboard.press("Escape")
                else:
                    page.mouse.click(x, y)  # one press where the button is, as a hand does
                wait(lambda s=seq: any(e.reason == "stop requested" for e in c.executor.events(s)), 60)
                ev = next(e for e in c.executor.events(seq) if e.reason == "stop requested")
                ms.append((ev.timestamp - t) * 1e3)
                wait(lambda: c.executor.state == "stopped", 10)
                c.submit(cmds.Acknowledge(), None)
            browser.close()
    finally:
        server.close()
    load = os.getloadavg()[0]
    med = statistics.median(ms)
    print(
        f"web Stop, press -> executor, {len(ms)} stops (load {load:.1f}): median {med:.0f} ms, "
        f"max {max(ms):.0f} ms; all: {', '.join(f'{v:.0f}' for v in ms)}"
    )
    sys.exit(0)


if __name__ == "__main__":
    main()
