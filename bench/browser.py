"""How the benchmarks and the browser tests start Chromium: Debian's own, with software WebGL."""

from __future__ import annotations

from typing import Any

CHROMIUM = "/usr/bin/chromium"
"""Debian's Chromium: nothing here ever runs `playwright install`."""
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=swiftshader-webgl",
    "--enable-unsafe-swiftshader",
]
"""Software WebGL (SwiftShader through ANGLE): these machines have no GPU."""

VIEW = """() => { const m = window.__viserMutable; const c = m.camera;
  const b = m.canvas.getBoundingClientRect();
  const p = c.position.clone(); m.nodeRefFromName["/cloud"].parent.worldToLocal(p);
  return {aspect: b.width / b.height, width: b.width, fov: c.fov, at: [p.x, p.y, p.z]}; }"""
"""The browser's camera in the scene's world frame, with its canvas's aspect and field of view."""


def launch(playwright: Any) -> Any:
    """A headless Chromium from a `sync_playwright()` context."""
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
