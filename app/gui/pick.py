"""The Pick tab: the offered plan, Approve / Skip / Acknowledge, the mode, the target override, and what is
under a click (with the planner's dry run for that object). Stop is not here: it is the page's own fixed
control (`app.stop_control`), which does not wait for viser's client and never moves.

Threads: callbacks and `clicked` run on viser's thread pool; `sync` on the controller thread.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from app.control import commands as cmds
from app.control.commands import MODES
from app.drawing import describe, md
from robot.planning import Refusal

if TYPE_CHECKING:
    from app.control.controller import Snapshot
    from app.gui.panel import Panel


class PickTab:
    """The Pick tab's controls (see the module docstring)."""

    def __init__(self, panel: Panel, gui: Any) -> None:
        self.panel = panel
        who = panel.who
        can = panel.can
        self.shown_plan_id: str | None = None
        gui.add_markdown(f"Signed in as **{md(_who_text(who.name))}** ({who.role})")
        self.plan_md = gui.add_markdown("No plan yet.")
        self.mode = gui.add_dropdown(
            "Mode", MODES, initial_value=panel.controller.picking.mode, disabled=not can(cmds.SetMode)
        )
        self.approve = gui.add_button("Approve pick", color="green", disabled=not can(cmds.Approve))
        self.skip = gui.add_button("Skip", disabled=not can(cmds.Reject))
        self.ack = gui.add_button("Acknowledge fault", disabled=not can(cmds.Acknowledge))
        self.capture = gui.add_button("New capture", disabled=not can(cmds.Capture))
        self.target = gui.add_dropdown(
            "Target", ("auto",), initial_value="auto", disabled=not can(cmds.SetTarget)
        )
        self.click_target = gui.add_checkbox(
            "Click sets target", initial_value=can(cmds.SetTarget), disabled=not can(cmds.SetTarget)
        )
        self.info = gui.add_markdown("Click an object or a candidate to inspect it.")
        self.info_frame: int | None = None
        """The frame the info text is about (it is cleared when the frame changes)."""
        on, act = panel.on, panel.act
        on(self.mode, lambda: act(lambda: cmds.SetMode(self.mode.value)))
        on(self.approve, lambda: act(lambda: cmds.Approve(self.shown_plan_id or "")))
        on(self.skip, lambda: act(lambda: cmds.Reject(self.shown_plan_id or "")))
        on(self.ack, lambda: act(cmds.Acknowledge()))
        on(self.capture, lambda: act(cmds.Capture()))
        on(self.target, self._target_changed)

    # viser pool

    def _target_changed(self) -> None:
        v = str(self.target.value)
        if v == "auto":
            self.panel.act(cmds.SetTarget(None))
            return
        try:
            oid = int(v.split(":")[0])
        except ValueError:
            self.panel.refuse("target", f"not an object: {v!r}")
            return
        self.panel.act(lambda: cmds.SetTarget(oid))

    def clicked(self, hit: tuple[int, Any] | None, snap: Snapshot | None) -> None:
        """Inspect what a click hit; set it as the target when asked to."""
        if hit is None or snap is None or snap.ranking is None:
            self.info.content = "Nothing under the pointer."
            return
        oid, point = hit
        self.info_frame = snap.frame_id
        text = f"Frame {snap.frame_id}: " + describe(snap.ranking, oid, point)
        o = snap.ranking.object(oid) if oid > 0 else None
        if o is None or not o.pickable:
            # Not pickable: the info says why; asking to make it the target would only be refused.
            self.info.content = text
            return
        text += "  \n" + self._planner_says(snap, oid)
        self.info.content = text
        if self.click_target.value and self.panel.can(cmds.SetTarget):
            if self.panel.act(cmds.SetTarget(oid)).ok:
                self.info.content = text + f"  \n**Target set to object {oid}** (frame {snap.frame_id})."

    def _planner_says(self, snap: Snapshot, oid: int) -> str:
        """Whether the planner could pick this object from the arm's joints now (the executor's dry run;
        it still plans and checks for real when it offers)."""
        ex = self.panel.controller.executor
        if not ex.arm.is_connected:
            return "Planner: the arm is not connected."
        assert snap.ranking is not None
        try:
            out = ex.preview(snap.ranking, oid, snap.frame_id)
        except Exception as e:  # noqa: BLE001 - an inspection must not fail the click
            return f"Planner: {type(e).__name__}: {md(e)}"
        if isinstance(out, Refusal):
            return f"Planner: **refused**: {md(out.reason)}"
        return f"Planner: pickable (tilt {out.tilt_deg:.0f} deg, {out.duration_s:.1f} s)"

    # controller thread

    def sync(self, snap: Snapshot) -> None:
        p = self.panel
        p.show(self.mode, snap.mode, lambda a, b: a == b)
        r = snap.ranking
        if r is not None:
            opts = ("auto",) + tuple(f"{o.id}: {o.label}" for o in r.objects if o.pickable)
            if tuple(self.target.options) != opts:
                self.target.options = opts
                p.forget_shown(self.target)  # new options: show the target again
            want = next(
                (o for o in opts if r.override is not None and o.startswith(f"{r.override}:")), "auto"
            )
            p.show(self.target, want, lambda a, b: a == b)
        self.shown_plan_id = snap.plan.id if snap.plan is not None else None
        self.plan_md.content = plan_text(snap)
        if self.info_frame is not None and self.info_frame != snap.frame_id:
            self.info.content = (
                f"Frame {snap.frame_id}: click an object to inspect it (the last click was on frame "
                f"{self.info_frame}, which is gone)."
            )
            self.info_frame = None
        # The controls offer what the server would accept now (it checks again when pressed).
        ex = snap.executor
        approvable = (
            snap.plan is not None and not snap.dry_run and ex.state == "planned" and not ex.stop_requested
        )
        self.approve.disabled = not (p.can(cmds.Approve) and approvable)
        self.skip.disabled = not (p.can(cmds.Reject) and approvable)
        self.ack.disabled = not (p.can(cmds.Acknowledge) and ex.state in ("fault", "stopped"))
        self.capture.disabled = not p.can(cmds.Capture) or ex.busy


def plan_text(snap: Snapshot) -> str:
    """The plan line of the Pick tab: the offered plan, why there is none, or the dry run's plan."""
    plan, r = snap.plan, snap.ranking
    if plan is not None:
        o = r.object(plan.object_id) if r is not None else None
        label = f"{md(o.label)} ({o.label_confidence:.2f})" if o is not None else "?"
        if snap.dry_run:
            return (
                f"**Dry run** (replay): would pick object {plan.object_id} {label}, frame {snap.frame_id}, "
                f"score {plan.score:.3f}; plans on replayed frames are never executed"
            )
        until = time.strftime("%H:%M:%S", time.localtime(float(plan.expires_at)))
        return (
            f"**Plan** `{plan.id}`: object {plan.object_id} {label}, frame {snap.frame_id}, "
            f"score {plan.score:.3f}, approvable until {until} (then offered afresh)"
        )
    if snap.refusal:
        return f"**No plan**: {md(snap.refusal)}"
    if r is not None and r.target is None:
        why = "; ".join(f"{o.id}: {md(o.rejected)}" for o in r.objects if o.rejected) or "no objects"
        return f"**No pickable object** ({why})"
    return "No plan."


def _who_text(name: str) -> str:
    return "the start-up link" if name == "token" else name
