"""The dashboard's shared folders, the same in every browser: the cell's status, the camera image with the
masks, the History of picks, the Activity (who did what, who is connected), and the charts of picks and
of stage latencies over time. Every pick's outcome is also announced to every browser.

Threads: `update` runs on the controller thread (after each published snapshot); nothing else writes
these handles.
"""

from __future__ import annotations

import time
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
import viser.uplot

from app.drawing import md, overlay_image
from app.scene import initial_view

if TYPE_CHECKING:
    from app.control.controller import Controller, Snapshot
    from app.gui.dashboard import Dashboard

CHART_PERIOD_S = 10.0
"""Without a new outcome, the Picks chart is re-sent at most this often (its time axis runs on)."""
ORDER_STATUS, ORDER_CAMERA, ORDER_HISTORY, ORDER_ACTIVITY, ORDER_CHART, ORDER_LATENCY = (
    1.0,
    2e6,
    2.1e6,
    2.2e6,
    3e6,
    3.1e6,
)
"""Side-panel order of the shared folders (each client's tabs sit between them, `app.gui.panel`)."""
HISTORY_ROWS = 8
ACTIVITY_ROWS = 10
LATENCY_FRAMES = 120
LATENCY_SERIES = ("capture", "segmentation", "grasping", "total", "frame_to_scene")
NOTICE_OTHERS = {
    "approve": "approved a pick",
    "reject": "skipped an object",
    "stop": "stopped the arm",
    "acknowledge": "acknowledged",
    "mode": "changed the mode",
    "target": "set the target",
    "vocabulary": "edited the vocabulary",
    "teach": "taught an object",
    "record_start": "started a recording",
    "record_stop": "stopped the recording",
    "replay": "started a replay",
    "live_camera": "went back to the live camera",
    "profile_load": "loaded a tuning profile",
    "reset_tuning": "reset the tuning",
    "refill": "refilled the bin",
}
"""Actions announced to the other browsers (the chatty ones, weights and suction parameters, are only in
the Activity log)."""
SIGN_OUT_HTML = (
    '<form method="post" action="/logout" style="margin:0.25em 0">'
    '<button type="submit" style="padding:0.2em 0.8em;cursor:pointer">Sign out</button></form>'
)
"""A plain form at the end of the Status folder: the browser posts it to the dashboard's /logout, which
ends the session, closes its websockets and sends the browser to the sign-in page."""


class StatusPanels:
    """The shared folders (see the module docstring)."""

    def __init__(self, dash: Dashboard) -> None:
        self.dash = dash
        self.controller: Controller = dash.controller
        gui = dash.server.gui
        self.started_t = time.time()
        self._chart_points, self._chart_t = -1, 0.0
        self._outcome_seen: str | None = None
        self._history_rows = -1
        self._bus_seq = self.controller.bus.last_seq
        self._activity: deque[str] = deque(maxlen=ACTIVITY_ROWS)
        self._latency: deque[tuple[float, ...]] = deque(maxlen=LATENCY_FRAMES)
        self._latency_frame = -1
        pos, look = initial_view(dash.cfg)
        self._view_forward = np.subtract(look, pos)
        """The first 3-D view's forward direction: the camera image is turned to match it."""
        with gui.add_folder("Status", order=ORDER_STATUS):
            self.status_md = gui.add_markdown("Starting...")
            gui.add_html(SIGN_OUT_HTML)
        with gui.add_folder("Camera and masks", order=ORDER_CAMERA):
            self.image = gui.add_image(np.zeros((36, 40, 3), np.uint8), label=None, format="jpeg")
            gui.add_markdown(
                "Turned as the first 3-D view looks at the bin; every mask tinted and outlined in its"
                " colour, the target in red; numbers are object ids."
            )
        with gui.add_folder("History", order=ORDER_HISTORY):
            self.history_md = gui.add_markdown("No pick yet.")
        with gui.add_folder("Activity", order=ORDER_ACTIVITY, expand_by_default=False):
            self.users_md = gui.add_markdown("")
            self.activity_md = gui.add_markdown("Nothing yet.")
        with gui.add_folder("Picks over time", order=ORDER_CHART):
            self.chart = gui.add_uplot(
                chart_data([], self.started_t, self.started_t),
                (
                    viser.uplot.Series(label="time"),
                    viser.uplot.Series(label="attempts", stroke="blue", width=2),
                    viser.uplot.Series(label="successes", stroke="green", width=2),
                ),
                scales={"x": viser.uplot.Scale(time=True, auto=True), "y": viser.uplot.Scale(auto=True)},
                title="Picks (attempts, successes)",
                aspect=2.0,
            )
        with gui.add_folder("Stage latencies", order=ORDER_LATENCY, expand_by_default=False):
            colors = ("gray", "blue", "orange", "black", "red")
            self.latency = gui.add_uplot(
                tuple(np.zeros(1) for _ in range(len(LATENCY_SERIES) + 1)),
                (
                    viser.uplot.Series(label="time"),
                    *(
                        viser.uplot.Series(label=n, stroke=c, width=1.5)
                        for n, c in zip(LATENCY_SERIES, colors, strict=True)
                    ),
                ),
                scales={"x": viser.uplot.Scale(time=True, auto=True), "y": viser.uplot.Scale(auto=True)},
                title="ms per frame",
                aspect=2.0,
            )

    def update(self, snap: Snapshot) -> None:
        """Show the snapshot's state (controller thread)."""
        st = self.controller.status()
        if not st:
            return
        self.status_md.content = status_text(st, snap)
        self._chart()
        if (
            snap.changed in ("frame", "rerank", "plan")
            and snap.frame is not None
            and snap.ranking is not None
        ):
            self.image.image = overlay_image(
                snap.frame, snap.ranking.result, snap.target, view_forward=self._view_forward
            )
        if snap.changed == "frame" and snap.frame_id != self._latency_frame:
            lat = st.get("latency_ms", {})
            self._latency.append((time.time(), *(float(lat.get(k, np.nan)) for k in LATENCY_SERIES)))
            self._latency_frame = snap.frame_id
            cols = np.array(self._latency, np.float64).T
            self.latency.data = tuple(cols)
        self._announce_outcome(snap)
        self._history_update()
        self._activity_update()

    def _chart(self) -> None:
        history = list(self.controller.stats.history)
        if len(history) != self._chart_points or time.time() - self._chart_t > CHART_PERIOD_S:
            # The chart steps at outcomes; between them only its time axis runs on, so it is re-sent at
            # an outcome or every CHART_PERIOD_S, not at every status change of a pick.
            self.chart.data = chart_data(history, self.started_t, time.time())
            self._chart_points, self._chart_t = len(history), time.time()

    def _announce_outcome(self, snap: Snapshot) -> None:
        """Every browser hears how each pick ended, with the reason in words."""
        out = snap.executor.last_outcome
        if out is None or out.plan_id == self._outcome_seen:
            return
        self._outcome_seen = out.plan_id
        if self.dash.controller.calibration.owns(out.plan_id):  # a calibration or hover move, not a pick
            if out.success:
                return  # the Calibrate tab shows the progress
            title = f"Move {out.kind}: {out.label}"
            body, color = out.reason, "red" if out.kind in ("failed", "fault") else "yellow"
        elif out.success:
            title, body, color = f"Picked object {out.object_id} ({out.label})", "", "green"
        else:
            title = f"Pick of object {out.object_id} ({out.label}) {out.kind}"
            body, color = out.reason, "red" if out.kind in ("grasp", "failed", "fault") else "yellow"
        for p in self.dash.panel_list():
            if p.client is not None:
                p.client.add_notification(
                    title=title, body=body or "done", auto_close_seconds=8.0, color=color
                )

    def _history_update(self) -> None:
        """The History table, redrawn when the controller has recorded another outcome (which can be a
        snapshot after the one that first carried the executor's outcome)."""
        rows = len(self.controller.stats.history)
        if rows != self._history_rows:
            self._history_rows = rows
            self.history_md.content = history_text(self.controller.stats.recent()[:HISTORY_ROWS])

    def _activity_update(self) -> None:
        """The audit lines since the last update, who is connected, and a notice to the others."""
        events = self.controller.bus.since(self._bus_seq)
        if events:
            self._bus_seq = events[-1]["seq"]
        for ev in events:
            if ev["kind"] != "action":
                continue
            when = time.strftime("%H:%M:%S", time.localtime(ev["t"]))
            ok = "" if ev["code"] < 400 else f" (refused: {md(ev['message'])})"
            self._activity.appendleft(f"{when} **{md(ev['who'])}** {md(ev['what'])}{ok}")
            words = NOTICE_OTHERS.get(ev["what"])
            if words and ev["code"] < 400 and ev["who"] not in ("system", "auto"):
                for p in self.dash.panel_list():
                    if p.client is not None and p.who.name != ev["who"]:
                        p.client.add_notification(
                            title=f"{ev['who']} {words}", body=ev["message"] or "", auto_close_seconds=4.0
                        )
        if self._activity:
            self.activity_md.content = "  \n".join(self._activity)
        users = sorted(
            {f"{md(p.who.name)} ({p.who.role})" for p in self.dash.panel_list() if p.client is not None}
        )
        self.users_md.content = "**Connected:** " + (", ".join(users) if users else "nobody")


def status_text(st: dict[str, Any], snap: Snapshot) -> str:
    """The Status folder's lines from the `/api/status` document."""
    robot, grip, stats = st["robot"], st["gripper"], st["stats"]
    fps = st["camera"]["fps"]
    rate = f"{fps:.1f} frames/s" if fps >= 0.1 else "on demand"
    where = f" ({snap.source})" if snap.dry_run else ""
    pph = f", {stats['picks_per_hour']:.0f}/h" if stats["picks_per_hour"] > 0 else ""
    lines = [
        f"**Mode** {st['mode']}{' (frozen)' if st['frozen'] else ''} | **frame** {st['frame_id']} | "
        f"**camera** {st['camera']['source']}{where}, {rate}",
        f"**Robot** {robot['backend']} {'connected' if robot['connected'] else 'DISCONNECTED'}, "
        f"{robot['state']}, link {robot.get('link', '?')} | **gripper** {grip.get('object', '?')}",
        f"**Picks** {stats['successes']} of {stats['attempts']} attempts, pr {stats['pr']:.2f}, "
        f"or {stats['or']:.2f}{pph}",
    ]
    if robot["state"] in ("stopped", "fault"):
        lines.insert(
            0,
            f"**ROBOT {robot['state'].upper()}**: nothing moves until an operator presses *Acknowledge* "
            "(Pick tab).",
        )
    if snap.dry_run:
        lines.insert(0, "**DRY RUN**: the frames are replayed from a recording; no plan is executed.")
    if snap.calibration is not None and snap.calibration.state == "running":
        lines.insert(
            0, "**CALIBRATING**: picking pauses until the hand-eye calibration ends (Calibrate tab)."
        )
    if st["camera"].get("lost"):
        lines.insert(
            0,
            f"**CAMERA LOST**: {md(st['camera']['lost'])}. No plan is offered and no approval accepted until "
            "frames flow again.",
        )
    if st.get("recording"):
        lines.append(f"**Recording** {md(st['recording'])}")
    if st.get("error"):
        lines.append(f"**Last error** {md(st['error'])}")
    return "  \n".join(lines)


def history_text(rows: list[dict[str, Any]]) -> str:
    """The History folder: the latest picks, newest first (the rows of `GET /api/picks`)."""
    if not rows:
        return "No pick yet."
    out = ["| time | object | score | outcome | s | frame |", "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        when = time.strftime("%H:%M:%S", time.localtime(r["time"]))
        outcome = r["outcome"] if not r["reason"] else f"{r['outcome']}: {md(r['reason'])}"
        frame = "-" if r["frame"] is None else str(r["frame"])
        obj = f"{r['object']} {md(r['label'])}"
        out.append(f"| {when} | {obj} | {r['score']:.2f} | {outcome} | {r['duration_s']:.1f} | {frame} |")
    return "\n".join(out)


def chart_data(
    history: list[tuple[float, int, int]], start_t: float, now: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The "Picks" chart's series: time (seconds since the epoch, what uPlot's time axis expects), the
    cumulative attempts and successes. Starts at 0 at the session's start, steps up at each outcome of
    `history` ((time, attempts, successes) rows) and runs on to `now`, so the axis always spans the
    session in local clock time. Returns three (N,) float64 arrays."""
    t, a, s = [start_t], [0.0], [0.0]
    for ht, ha, hs in history:
        # Counters step at an outcome: the old value up to its time, then the new one (no ramps).
        t += [float(ht), float(ht)]
        a += [a[-1], float(ha)]
        s += [s[-1], float(hs)]
    t.append(max(float(now), t[-1]))
    a.append(a[-1])
    s.append(s[-1])
    return np.array(t), np.array(a), np.array(s)
