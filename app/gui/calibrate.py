"""The Calibrate tab (integrators only): the hand-eye calibration run from the dashboard, and the hover
check (`app.control.calibration` owns both; this tab shows its view and submits its commands).

What the integrator sees: the camera image with the board as detected drawn over it (renewed while a move
waits), the move that waits for an approval (*Approve move*, or *Approve this and the rest* of the run),
the residual so far, and at the end the residual of each pose used, the solvers compared and, in the
simulated cell, the error against the simulator's camera; *Accept* uses the camera pose and writes it to
the cell file, *Discard* drops it. *Click to hover* makes the next click in the cloud offer the move that
holds the TCP 10 mm above the clicked point.

Threads: callbacks and `clicked` run on viser's thread pool; `sync` on the controller thread.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from app.control import commands as cmds
from app.control.calibration import HOVER_M, CalibrationView
from app.drawing import md

if TYPE_CHECKING:
    from app.control.controller import Snapshot
    from app.gui.panel import Panel

INTRO = (
    "Hand-eye calibration, eye-to-hand: the tool holds the ChArUco board (`seg2grasp calibrate board` prints"
    " it; the simulated cell mounts one). Set **Mode** to manual, then *Start*: the arm visits poses in"
    " front of the camera, each move approved here and checked by the executor twice. Nothing is used or"
    " written until you *Accept*."
)


class CalibrateTab:
    """The Calibrate tab's controls (see the module docstring)."""

    def __init__(self, panel: Panel, gui: Any) -> None:
        self.panel = panel
        gui.add_markdown(INTRO)
        self.state_md = gui.add_markdown("Not started.")
        self.approve_all = gui.add_checkbox("Approve every move of the run", initial_value=False)
        self.start = gui.add_button("Start calibration", color="blue")
        self.image = gui.add_image(np.zeros((36, 48, 3), np.uint8), label="Camera", format="jpeg")
        self.move_md = gui.add_markdown("")
        self.approve = gui.add_button("Approve move", color="green", disabled=True)
        self.approve_rest = gui.add_button("Approve this and the rest", disabled=True)
        self.cancel = gui.add_button("Cancel calibration", disabled=True)
        self.result_md = gui.add_markdown("")
        self.accept = gui.add_button("Accept and write", color="green", disabled=True)
        self.discard = gui.add_button("Discard", disabled=True)
        self.hover = gui.add_checkbox(
            "Click to hover",
            initial_value=False,
            hint=f"The next click in the cloud offers a move: the TCP {HOVER_M * 1000:.0f} mm above it",
        )
        self.shown_plan_id: str | None = None
        self.image_seq = -1
        on, act = panel.on, panel.act
        on(self.start, lambda: act(lambda: cmds.StartCalibration(bool(self.approve_all.value))))
        on(self.approve, lambda: act(lambda: cmds.ApproveMove(self.shown_plan_id or "-")))
        on(self.approve_rest, lambda: act(lambda: cmds.ApproveMove(self.shown_plan_id or "-", rest=True)))
        on(self.cancel, lambda: act(cmds.CancelCalibration()))
        on(self.accept, lambda: act(cmds.AcceptCalibration()))
        on(self.discard, lambda: act(cmds.DiscardCalibration()))

    # viser pool

    def clicked(self, point: Any) -> bool:
        """A click in the cloud at world `point` (or None): offers the hover when armed; True when taken."""
        if not self.hover.value:
            return False
        self.panel.set_quietly(self.hover, False)
        if point is None:
            self.panel.refuse("hover", "the click hit no point of the cloud")
            return True
        self.panel.act(lambda: cmds.Hover(tuple(float(v) for v in point)))  # type: ignore[arg-type]
        return True

    # controller thread

    def sync(self, snap: Snapshot) -> None:
        v = snap.calibration
        if v is None:
            return
        running = v.state == "running"
        self.state_md.content = _state_text(v)
        self.start.disabled = running
        self.approve_all.disabled = running
        self.cancel.disabled = not running
        w = v.waiting
        self.shown_plan_id = w["plan_id"] if w is not None else None
        self.approve.disabled = w is None
        self.approve_rest.disabled = w is None or not running
        self.move_md.content = (
            f"**Waiting:** {md(w['label'])}: TCP to ({', '.join(f'{x:.3f}' for x in w['point_world'])}) m "
            f"in the world, {w['duration_s']:.1f} s."
            if w is not None
            else ""
        )
        if v.image is not None and v.image_seq != self.image_seq:
            self.image.image = v.image
            self.image_seq = v.image_seq
        self.result_md.content = _result_text(v)
        solved = v.state == "solved"
        self.accept.disabled = not solved
        self.discard.disabled = v.state not in ("solved", "failed")


def _state_text(v: CalibrationView) -> str:
    parts = [f"**{v.state}**: {md(v.message)}"]
    if v.poses:
        parts.append(f"pose {v.visited} of {v.poses}")
    if v.so_far is not None:
        s = v.so_far
        parts.append(
            f"residual so far {s['residual_mm']:.2f} mm / {s['residual_deg']:.3f} deg "
            f"({s['poses_used']} poses)"
        )
    if v.accepted:
        parts.append(f"last accepted: {md(v.accepted)}")
    return " · ".join(parts)


def _result_text(v: CalibrationView) -> str:
    r = v.result
    if r is None:
        return ""
    rows = ["| pose | mm | deg |", "| --- | --- | --- |"]
    rows += [f"| {p['pose']} | {p['mm']:.2f} | {p['deg']:.3f} |" for p in r["per_pose"]]
    rows += [f"| {p} (dropped) | | |" for p in r.get("dropped", [])]
    lines = [
        f"**Result** ({md(r['solver'])}): {r['residual_mm']:.2f} mm / {r['residual_deg']:.3f} deg over "
        f"{r['poses_used']} poses; {r['poses_without_board']} without the board, "
        f"{len(r['poses_refused'])} refused.",
    ]
    if "error_vs_truth_mm" in r:
        lines.append(
            f"Against the simulator's camera: {r['error_vs_truth_mm']:.2f} mm / "
            f"{r['error_vs_truth_deg']:.3f} deg."
        )
    solvers = ", ".join(f"{md(k)} {s['mm']:.2f} mm" for k, s in r["solvers"].items())
    lines += [
        "\n".join(rows),
        f"Solvers: {solvers}.",
        f"Accept writes to: `{v.config_path}`"
        if v.config_path
        else "Accept: this session only (serve has no --config file)",
    ]
    return "\n\n".join(lines)
