"""One browser's controls: a tab group built from one small piece per tab, synced with the controller.

`Panel` holds who the browser is, submits typed commands as that user (`act`), shows refusals, and keeps
every control in step with the controller's snapshots (`sync`) without echoing them back. The tabs are
small classes of their own (`PickTab`, `TuneTab`, `VocabularyTab`, `RecordTab`, and for integrators
`CalibrateTab`), each of which builds its
controls in `__init__`, wires them through `Panel.on` and shows a snapshot in `sync`.

Threads: callbacks run on viser's thread pool (or on the caller's thread when a test sets a value from
Python: viser then runs the callback synchronously with `event.client is None`); `sync` runs on the
controller thread. `Panel.on` guards each callback with a per-thread flag so that values set by `sync`
never re-submit.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import viser

from app.auth import Principal, allowed
from app.control import commands as cmds
from app.control.commands import Command, Invalid, Reply
from app.gui.calibrate import CalibrateTab
from app.gui.pick import PickTab
from app.gui.record import RecordTab, ViewFolder
from app.gui.tune import TuneTab
from app.gui.vocabulary import VocabularyTab

if TYPE_CHECKING:
    from app.control.controller import Snapshot
    from app.gui.dashboard import Dashboard

CONFIRMED = {
    "teach": "Taught",
    "reclassify": "Re-classified",
    "vocabulary": "Vocabulary saved",
    "profile_save": "Profile saved",
    "profile_load": "Profile loaded",
    "record_start": "Recording",
    "record_stop": "Recording stopped",
    "replay": "Replay",
    "live_camera": "Live camera",
    "acknowledge": "Acknowledged",
    "refill": "Bin refilled",
    "calibrate_accept": "Camera pose accepted",
    "calibrate_discard": "Calibration discarded",
}
"""Commands whose success is confirmed with a notification (title), by command name."""
ORDER_TABS, ORDER_VIEW = 1e6, 1.5e6
"""Side-panel order of each client's tab group and of its View folder (viser's `order`)."""


class Panel:
    """One client's controls (see the module docstring)."""

    def __init__(self, dash: Dashboard, who: Principal, gui: Any, client: viser.ClientHandle | None) -> None:
        self.dash = dash
        self.who = who
        self.client = client
        self.controller = dash.controller
        self.last_reply: Reply | None = None
        self._quiet = threading.local()
        """Per thread: set while the panel itself sets handle values (sync, revert): no re-submit."""
        self._shown: dict[int, Any] = {}
        """id(handle) -> the controller's value last shown in it (see `show`)."""
        tabs = gui.add_tab_group(order=ORDER_TABS)
        with tabs.add_tab("Pick"):
            self.pick = PickTab(self, gui)
        with tabs.add_tab("Tune"):
            self.tune = TuneTab(self, gui)
        with tabs.add_tab("Vocabulary"):
            self.vocabulary = VocabularyTab(self, gui)
        with tabs.add_tab("Record"):
            self.record = RecordTab(self, gui)
        self.calibrate: CalibrateTab | None = None
        if self.can(cmds.StartCalibration):  # integrators only: the tab moves the arm about the cell
            with tabs.add_tab("Calibrate"):
                self.calibrate = CalibrateTab(self, gui)
        with gui.add_folder("View", order=ORDER_VIEW):
            self.view = ViewFolder(self, gui)

    def can(self, command: type[Command]) -> bool:
        """Whether this panel's user may run `command` (controls above the role are disabled)."""
        return allowed(self.who.role, command.ROLE)

    # any thread

    def act(self, build: Callable[[], Command] | Command) -> Reply:
        """Build a command and submit it as this panel's user; show a refusal, or for the commands whose
        effect is not visible in the scene (CONFIRMED) the server's answer (viser pool thread)."""
        try:
            cmd = build if isinstance(build, Command) else build()
        except Invalid as e:
            reply = Reply(e.code, str(e))
            name = "input"
        else:
            reply = self.controller.submit(cmd, self.who)
            name = cmd.NAME
        self.last_reply = reply
        if self.client is not None:
            if not reply.ok:
                self.client.add_notification(
                    title=f"{name} refused", body=reply.message, auto_close_seconds=6.0, color="red"
                )
            elif name in CONFIRMED:
                self.client.add_notification(
                    title=CONFIRMED[name], body=reply.message or "done", auto_close_seconds=3.0, color="green"
                )
        return reply

    def refuse(self, what: str, why: str) -> None:
        """A refusal decided in the panel itself (nothing was submitted)."""
        self.last_reply = Reply(409, why)
        if self.client is not None:
            self.client.add_notification(
                title=f"{what} refused", body=why, auto_close_seconds=6.0, color="red"
            )

    def on(self, handle: Any, fn: Callable[[], Any]) -> None:
        """Run `fn` when the browser changes `handle` (not when `sync` does); a refused edit shows the
        controller's value again."""

        def cb(event: Any) -> None:
            if self.syncing():
                return
            before = self.last_reply
            fn()
            reply = self.last_reply
            if reply is not before and reply is not None and not reply.ok and id(handle) in self._shown:
                self.set_quietly(handle, self._shown[id(handle)])

        if isinstance(handle, viser.GuiButtonHandle):
            handle.on_click(cb)
        else:
            handle.on_update(cb)

    def syncing(self) -> bool:
        return bool(getattr(self._quiet, "on", False))

    def set_quietly(self, handle: Any, value: Any) -> None:
        """Set a handle's value without its callback submitting anything (any thread)."""
        prev = self.syncing()
        self._quiet.on = True
        try:
            handle.value = value
        finally:
            self._quiet.on = prev

    def clicked(self, ray_origin: Any, ray_direction: Any) -> None:
        """A click in the scene: the Pick tab inspects (and may target) it, the Vocabulary tab remembers
        it for teaching (viser pool)."""
        hit = self.dash.scene.pick_object(ray_origin, ray_direction)
        if self.calibrate is not None and self.calibrate.clicked(hit[1] if hit is not None else None):
            return  # the click was the hover check's
        snap = self.dash.scene.snapshot
        self.pick.clicked(hit, snap)
        if hit is not None and snap is not None and snap.ranking is not None and hit[0] > 0:
            self.vocabulary.clicked(hit[0], snap)

    # controller thread

    def show(self, handle: Any, value: Any, same: Callable[[Any, Any], bool]) -> None:
        """Show the controller's `value` in `handle` only when the controller's value changed since it
        was last shown: a browser's edit that is on its way to the controller (its callback has not read
        the handle yet) is not overwritten by a redraw of the old state (controller thread)."""
        key = id(handle)
        if key in self._shown and same(self._shown[key], value):
            return
        self._shown[key] = value
        if not same(handle.value, value):
            handle.value = value

    def forget_shown(self, handle: Any) -> None:
        """Show the next value in `handle` whatever was shown before (its options changed)."""
        self._shown.pop(id(handle), None)

    def sync(self, snap: Snapshot) -> None:
        """Show the controller's state in every tab without re-submitting anything."""
        self._quiet.on = True
        try:
            for part in (self.pick, self.tune, self.vocabulary, self.record, self.calibrate):
                if part is not None:
                    part.sync(snap)
        finally:
            self._quiet.on = False
