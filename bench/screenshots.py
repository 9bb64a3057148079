"""The dashboard's screenshots in docs/img/, taken in Debian's Chromium at the three layouts the dashboard
supports (a desktop 1280x800, a tablet 1024x768, a phone held upright 390x844), on the simulated cell
with the weight-free pipeline and the classifier taught as `seg2grasp serve` teaches it.

    .venv/bin/python -m bench.screenshots                  # docs/img/dashboard-<w>x<h>.png and -pick.png
    .venv/bin/python -m bench.screenshots --out /tmp/shots --level medium --seed 4

Signs in through the login page as an operator (a user made for the run), waits for the fitted first
view, closes the software-WebGL notice this machine's Chromium causes, and shoots. `--pick` (default on)
also approves the plan on the desktop layout and shoots the twin on its way; `--calibrate` (default on)
signs in as an integrator, runs the Calibrate tab's procedure (the first move approved by hand, then the
rest) and shoots the result (docs/img/calibrate-1280x800.png).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from bench.browser import VIEW, launch

LAYOUTS = [(1280, 800), (1024, 768), (390, 844)]
USER, PASSWORD = "olivia", "screenshots-only"
INTEGRATOR = "ines"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="docs/img", help="folder for the PNG files (default docs/img)")
    ap.add_argument("--level", default="easy")
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--no-pick", dest="pick", action="store_false", help="skip the pick screenshot")
    ap.add_argument(
        "--no-calibrate", dest="calibrate", action="store_false", help="skip the Calibrate tab's screenshot"
    )
    args = ap.parse_args(argv)

    from playwright.sync_api import sync_playwright

    from app.auth import hash_password
    from app.commands.serve import _teach_untaught_sim_classifier
    from app.server import DashboardServer, build_cell
    from core.config import User, load_config
    from pipeline.run import Pipeline

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="s2g-shots-"))
    cfg = load_config(None)
    cfg.app.recordings_dir = str(tmp / "recordings")
    cfg.classification.exemplar_file = str(tmp / "exemplars.json")
    cfg.app.users = [
        User(USER, "operator", hash_password(PASSWORD)),
        User(INTEGRATOR, "integrator", hash_password(PASSWORD)),
    ]
    cell = build_cell(cfg, level=args.level, seed=args.seed, time_scale=1.0)
    pipeline = Pipeline(cfg)
    _teach_untaught_sim_classifier(cfg, pipeline.classifier, None)
    server = DashboardServer(cfg, cell, port=0, pipeline=pipeline, camera_period_s=1e6)
    server.start()
    base = f"http://127.0.0.1:{server.port}"
    try:
        deadline = time.monotonic() + 120
        while server.controller.snapshot().plan is None and time.monotonic() < deadline:
            time.sleep(0.2)
        with sync_playwright() as p:
            browser = launch(p)
            for w, h in LAYOUTS:
                page = _signed_in(browser, base, w, h, cfg)
                path = out / f"dashboard-{w}x{h}.png"
                page.screenshot(path=str(path))
                print(f"wrote {path}")
                if args.pick and (w, h) == LAYOUTS[0] and server.controller.snapshot().plan is not None:
                    page.get_by_role("button", name="Approve pick").click()
                    _wait(lambda: server.controller.snapshot().executor.state == "transferring", 60)
                    time.sleep(1.0)
                    path = out / "dashboard-pick.png"
                    page.screenshot(path=str(path))
                    print(f"wrote {path}")
                    _wait(lambda: not server.controller.snapshot().executor.busy, 120)
                    _wait(lambda: server.controller.snapshot().plan is not None, 60)
                page.close()
            if args.calibrate:
                _calibrate(browser, base, cfg, server, out)
            browser.close()
    finally:
        server.close()
    return 0


def _calibrate(browser, base: str, cfg, server, out: Path) -> None:
    """The Calibrate tab at 1280x800: the procedure run, its result shown (not accepted)."""
    page = _signed_in(browser, base, *LAYOUTS[0], cfg, user=INTEGRATOR)
    page.get_by_role("tab", name="Calibrate").click()
    page.get_by_role("button", name="Start calibration").click()
    approve = page.get_by_role("button", name="Approve move", exact=True)
    approve.wait_for(state="visible")
    _wait(lambda: server.controller.calibration.view().waiting is not None, 120)
    page.wait_for_timeout(2500)  # the live image with the board
    path = out / "calibrate-waiting-1280x800.png"
    page.screenshot(path=str(path))
    print(f"wrote {path}")
    _wait(lambda: approve.is_enabled(), 30)
    approve.click()
    _wait(lambda: server.controller.calibration.view().visited >= 1, 120)
    rest = page.get_by_role("button", name="Approve this and the rest")
    _wait(lambda: rest.is_enabled(), 120)
    rest.click()
    _wait(lambda: server.controller.calibration.view().state != "running", 600)
    page.wait_for_timeout(1500)
    path = out / "calibrate-1280x800.png"
    page.screenshot(path=str(path), full_page=True)
    v = server.controller.calibration.view()
    print(f"wrote {path}: {v.message}")
    page.close()


def _signed_in(browser, base: str, w: int, h: int, cfg, user: str = USER):
    import numpy as np

    from app.scene import initial_view

    page = browser.new_page(viewport={"width": w, "height": h})
    t0 = time.monotonic()
    page.goto(f"{base}/login")
    page.fill("#name", user)
    page.fill("#password", PASSWORD)
    page.click("button[type=submit]")
    page.wait_for_function("() => window.__viserMutable?.nodeRefFromName['/cloud'] != null", timeout=120000)
    page.wait_for_function("() => document.getElementById('s2g-stop')?.dataset.ready === '1'", timeout=60000)
    t_cloud = time.monotonic() - t0
    while True:  # the server fits the first view to this canvas
        view = page.evaluate(VIEW)
        want, _ = initial_view(cfg, view["aspect"], np.deg2rad(view["fov"]), view["width"] <= 576)
        if np.allclose(view["at"], want, atol=2e-3):
            break
        if time.monotonic() - t0 > 120:
            raise SystemExit(f"error: the first view was not fitted at {w}x{h}")
        page.wait_for_timeout(100)
    print(f"{w}x{h}: cloud after {t_cloud:.1f} s, fitted view after {time.monotonic() - t0:.1f} s")
    page.wait_for_function(
        "() => getComputedStyle(window.__viserMutable.canvas).opacity === '1'", timeout=30000
    )
    page.wait_for_timeout(2000)  # the labels and the twin's meshes
    notice = page.locator(".mantine-Notification-root", has_text="Software WebGL")
    if notice.count():
        notice.locator("button").first.click()
        page.wait_for_timeout(500)
    return page


def _wait(pred, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise SystemExit("error: the dashboard did not get there in time")
        time.sleep(0.1)


if __name__ == "__main__":
    sys.exit(main())
