"""The Calibrate tab (integrators only): the hand-eye calibration run from the dashboard, and the hover
check (`app.control.calibration` owns both; this tab shows its view and submits its commands).

What the integrator sees: the camera image with the board as detected drawn over it (renewed while a move
waits), the move that waits for an approval (*Approve move*, or *Approve this and the rest* of the run),
the residual so far, and at the end the residual of each pose used, the solvers compared and, in the
simulated cell, the error against the simulator's camera; *Accept* uses the camera pose and writes it to
the cell file, *Discard* drops it. *A click in the cloud*: `hover` makes the next click offer the move that
holds the TCP 10 mm above the clicked point; `c1` / `c2` take the bin floor's corners for *Teach world
frame* (`robot.world_frame.from_floor_and_corners`, with the floor's RANSAC plane), used and written
only after *Accept world frame*.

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

CLICKS = ("inspects it", "hover 10 mm above it", "is floor corner c1 (-x, -y)", "is floor corner c2 (+x, +y)")
"""What a click in the cloud does for this tab (the first: nothing here, the Pick tab inspects it)."""
WORLD_INTRO = (
    "**World frame** (after the camera's calibration is accepted): set *A click in the cloud* to c1 and click"
    " the bin floor's (-x, -y) corner, then the diagonally opposite (+x, +y) one; with the floor's inner"
    " length and width, *Teach world frame* fits the floor's plane between them. Nothing is used or written"
    " until you *Accept world frame*."
)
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
        self.use_taught = gui.add_checkbox(
            "Visit the taught poses",
            initial_value=False,
            hint="Instead of poses generated in a cone in front of the camera: the poses recorded below",
        )
        self.taught_md = gui.add_markdown("Taught poses: none")
        self.record_pose = gui.add_button(
            "Record the arm's pose", hint="Move the arm on the pendant (freedrive), then record its pose"
        )
        self.clear_poses = gui.add_button("Clear taught poses")
        self.start = gui.add_button("Start calibration", color="blue")
        self.image = gui.add_image(np.zeros((36, 48, 3), np.uint8), label="Camera", format="jpeg")
        self.move_md = gui.add_markdown("")
        self.approve = gui.add_button("Approve move", color="green", disabled=True)
        self.approve_rest = gui.add_button("Approve this and the rest", disabled=True)
        self.cancel = gui.add_button("Cancel calibration", disabled=True)
        self.result_md = gui.add_markdown("")
        self.accept = gui.add_button("Accept and write", color="green", disabled=True)
        self.discard = gui.add_button("Discard", disabled=True)
        self.click_does = gui.add_dropdown(
            "A click in the cloud",
            CLICKS,
            initial_value=CLICKS[0],
            hint=f"hover: the next click offers a move holding the TCP {HOVER_M * 1000:.0f} mm above it;"
            " c1 / c2: the floor's corners for the world frame",
        )
        ws = panel.dash.cfg.workspace
        gui.add_markdown(WORLD_INTRO)
        self.length_mm = gui.add_number(
            "Floor length x (mm)", round((ws.max[0] - ws.min[0]) * 1000), min=50, max=3000, step=1
        )
        self.width_mm = gui.add_number(
            "Floor width y (mm)", round((ws.max[1] - ws.min[1]) * 1000), min=50, max=3000, step=1
        )
        self.corners_md = gui.add_markdown("Corners: c1 -, c2 -")
        self.teach_world = gui.add_button("Teach world frame", disabled=True)
        self.world_md = gui.add_markdown("")
        self.accept_world = gui.add_button("Accept world frame", color="green", disabled=True)
        self.discard_world = gui.add_button("Discard world frame", disabled=True)
        self.corners: dict[str, Any] = {}
        self.shown_plan_id: str | None = None
        self.image_seq = -1
        on, act = panel.on, panel.act
        on(
            self.start,
            lambda: act(
                lambda: cmds.StartCalibration(bool(self.approve_all.value), bool(self.use_taught.value))
            ),
        )
        on(self.record_pose, lambda: act(cmds.RecordPose()))
        on(self.clear_poses, lambda: act(cmds.ClearPoses()))
        on(self.approve, lambda: act(lambda: cmds.ApproveMove(self.shown_plan_id or "-")))
        on(self.approve_rest, lambda: act(lambda: cmds.ApproveMove(self.shown_plan_id or "-", rest=True)))
        on(self.cancel, lambda: act(cmds.CancelCalibration()))
        on(self.accept, lambda: act(cmds.AcceptCalibration()))
        on(self.discard, lambda: act(cmds.DiscardCalibration()))
        on(self.teach_world, self._teach_world)
        on(self.accept_world, lambda: act(cmds.AcceptWorld()))
        on(self.discard_world, lambda: act(cmds.DiscardWorld()))

    # viser pool

    def clicked(self, point: Any) -> bool:
        """A click in the cloud at world `point` (or None), taken when *A click in the cloud* says so:
        offers the hover, or remembers a floor corner; True when taken."""
        what = self.click_does.value
        if what == CLICKS[0]:
            return False
        if point is None:
            self.panel.refuse("click", "the click hit no point of the cloud")
            return True
        p = tuple(round(float(v), 4) for v in point)
        if what == CLICKS[1]:
            self.panel.set_quietly(self.click_does, CLICKS[0])
            self.panel.act(lambda: cmds.Hover(p))  # type: ignore[arg-type]
            return True
        key = "c1" if what == CLICKS[2] else "c2"
        self.corners[key] = p
        self.panel.set_quietly(self.click_does, CLICKS[3] if key == "c1" else CLICKS[0])
        self.corners_md.content = "Corners: " + ", ".join(
            f"{k} ({', '.join(f'{x:.3f}' for x in self.corners[k])})" if k in self.corners else f"{k} -"
            for k in ("c1", "c2")
        )
        self.teach_world.disabled = len(self.corners) < 2
        return True

    def _teach_world(self) -> None:
        if len(self.corners) < 2:
            self.panel.refuse("teach world", "click the floor corners c1 and c2 first")
            return
        self.panel.act(
            lambda: cmds.TeachWorld(
                self.corners["c1"],
                self.corners["c2"],
                float(self.length_mm.value) / 1000,
                float(self.width_mm.value) / 1000,
            )
        )

    # controller thread

    def sync(self, snap: Snapshot) -> None:
        v = snap.calibration
        if v is None:
            return
        running = v.state == "running"
        self.state_md.content = _state_text(v)
        self.start.disabled = running
        self.approve_all.disabled = self.use_taught.disabled = running
        self.record_pose.disabled = self.clear_poses.disabled = running
        n = len(v.taught or [])
        self.taught_md.content = f"Taught poses: {n}" if n else "Taught poses: none"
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
        w = v.world
        self.accept_world.disabled = self.discard_world.disabled = w is None
        self.world_md.content = "" if w is None else _world_text(w)


def _world_text(w: dict[str, Any]) -> str:
    rows = "\n".join(f"| {md(k)} | {v} |" for k, v in w.items() if k != "T_world_base")
    return f"**Taught world frame** (accept to use it):\n\n| | |\n| --- | --- |\n{rows}"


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
