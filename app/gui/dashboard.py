"""The dashboard's viser server: the shared status panel, per-client controls by role, and scene clicks.

viser listens on 127.0.0.1 only (share button off); browsers reach it through the FastAPI pass-through
(`app.web`), which registers each websocket's `Principal` under a one-time nonce and connects upstream to
`/c/<nonce>`. `on_client_connect` reads that path back to know who the client is and builds its controls
(`Panel`) in `client.gui`: everybody gets every control so that they see the cell's values, but controls
above the client's role are disabled, and every callback checks the role on the server again (viser
accepts whatever a browser sends) through `Controller.submit`. A client that connects straight to the
loopback port without a nonce is a viewer.

Threads: `Panel` callbacks and `_on_click` run on viser's thread pool: they validate, then hand the action
to the controller thread (`Controller.submit`) and show its reply. `_on_snapshot` runs on the controller
thread (it redraws the scene and syncs the panels). The twin thread redraws the UR5e from joint states.
Setting a handle's value from Python runs its callback in the setting thread with `event.client is None`:
`Panel.sync` sets values with a per-thread guard so that syncing never re-submits.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import secrets
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
import viser.uplot

from app.auth import Principal, allowed
from app.controller import COMMAND_ROLES, MODES, Controller, Reply, Snapshot
from app.recording import RecordingCamera
from app.scene import COLOR_MODES, Scene, describe, overlay_image
from core.config import CellConfig

ANONYMOUS = Principal("anonymous", "viewer")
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
}
"""Commands whose success is confirmed with a notification (title)."""
ORDER_STATUS, ORDER_TABS, ORDER_VIEW, ORDER_CAMERA, ORDER_CHART = 1.0, 1e6, 1.5e6, 2e6, 3e6
"""Side-panel order of the shared folders and each client's tab group (viser's `order`)."""


class Dashboard:
    """The viser side of the dashboard. Construct on the main thread; see the module docstring."""

    def __init__(
        self,
        controller: Controller,
        cfg: CellConfig,
        joint_states: Callable[[], Any] | None = None,
        port: int = 0,
    ) -> None:
        self.controller = controller
        self.cfg = cfg
        # viser prints a banner with its loopback URL whatever `verbose` says; users must only see the
        # dashboard's login link (viser is reachable through the pass-through only), so it is swallowed.
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
        self.started_t = time.time()
        self.server.gui.configure_theme(show_share_button=False, control_width="large")
        self.scene = Scene(self.server, cfg)
        self.panels: dict[int, Panel] = {}
        self._principals: dict[str, Principal] = {}
        self._lock = threading.Lock()
        self._build_status()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.server.scene.on_click()(self._on_click)
        controller.add_listener(self._on_snapshot)
        self.joint_states = joint_states
        self._stop = threading.Event()
        self._twin = threading.Thread(target=self._twin_loop, name="twin", daemon=True)
        self._twin.start()

    @property
    def port(self) -> int:
        return self.server.get_port()

    def register(self, who: Principal) -> str:
        """A one-time nonce naming `who` for the pass-through's upstream path `/c/<nonce>` (any thread)."""
        nonce = secrets.token_urlsafe(16)
        with self._lock:
            self._principals[nonce] = who
        return nonce

    def principal_of(self, client: viser.ClientHandle) -> Principal:
        """Who a viser client is, from the path its (pass-through) websocket asked for."""
        conn = self.server._websock_server._live_connections.get(client.client_id)  # noqa: SLF001
        path = getattr(getattr(conn, "request", None), "path", "") or ""
        nonce = path.rsplit("/c/", 1)[-1] if "/c/" in path else ""
        with self._lock:
            return self._principals.pop(nonce, ANONYMOUS)

    def close(self) -> None:
        self._stop.set()
        self._twin.join(timeout=2)
        with contextlib.redirect_stdout(io.StringIO()):  # viser's "(viser) Server stopped"
            self.server.stop()

    # viser thread pool

    def add_panel(self, who: Principal, gui: Any, client: viser.ClientHandle | None = None) -> Panel:
        """Build `who`'s controls in `gui` (a client's, or the shared one in tests) and keep them synced."""
        panel = Panel(self, who, gui, client)
        with self._lock:
            self.panels[client.client_id if client is not None else -id(panel)] = panel
        snap = self.controller.submit("snapshot", None).data
        if snap is not None:
            panel.sync(snap)
        return panel

    def _on_connect(self, client: viser.ClientHandle) -> None:
        self.add_panel(self.principal_of(client), client.gui, client)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self.panels.pop(client.client_id, None)

    def _on_click(self, event: Any) -> None:
        with self._lock:
            panel = self.panels.get(event.client.client_id) if event.client is not None else None
        if panel is not None:
            panel.clicked(event.ray_origin, event.ray_direction)

    # controller thread

    def _on_snapshot(self, snap: Snapshot) -> None:
        self.scene.render(snap)
        self.scene.draw_places(self._places())
        self._update_status(snap)
        with self._lock:
            panels = list(self.panels.values())
        for p in panels:
            p.sync(snap)

    def _places(self) -> list[tuple[str, tuple[float, float, float]]]:
        voc = self.cfg.vocabulary
        out = [(c["name"], tuple(c["place"])) for c in self.controller.vocabulary_json()["categories"]]
        if voc.sort_unknown:
            out.append(("unknown", tuple(voc.unknown_place)))
        return out  # type: ignore[return-value]

    def _build_status(self) -> None:
        # Order in the side panel: the status text, then each client's tabs (plan, Approve, the clicked
        # object's info: what an operator needs without scrolling), then the camera image and the chart.
        gui = self.server.gui
        with gui.add_folder("Status", order=ORDER_STATUS):
            self.status_md = gui.add_markdown("Starting...")
        with gui.add_folder("Camera and masks", order=ORDER_CAMERA):
            self.image = gui.add_image(np.zeros((36, 40, 3), np.uint8), label=None, format="jpeg")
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

    def _update_status(self, snap: Snapshot) -> None:
        st = self.controller.status()
        if not st:
            return
        robot, grip, stats = st["robot"], st["gripper"], st["stats"]
        cam = self.controller.camera
        where = ""
        if isinstance(cam, RecordingCamera) and cam.frames:
            where = f" {cam.path.name} frame {cam.index + 1} of {len(cam.frames)}"
        lat = ", ".join(f"{k} {v:.0f}" for k, v in st.get("latency_ms", {}).items())
        lines = [
            f"**Mode** {st['mode']}{' (frozen)' if st['frozen'] else ''} | **frame** {st['frame_id']} | "
            f"**camera** {st['camera']['source']}{where} {st['camera']['fps']:.2f} fps",
            f"**Robot** {robot['backend']} {'connected' if robot['connected'] else 'DISCONNECTED'}, "
            f"{robot['state']}, link {robot.get('link', '?')} | **gripper** {grip.get('object', '?')}",
            f"**Latency ms** {lat}",
            f"**Picks** attempts {stats['attempts']}, successes {stats['successes']}, pr {stats['pr']:.2f}, "
            f"or {stats['or']:.2f}, {stats['picks_per_hour']:.0f}/h",
        ]
        if robot["state"] in ("stopped", "fault"):
            lines.insert(
                0,
                f"**ROBOT {robot['state'].upper()}**: nothing moves until an "
                "operator presses *Acknowledge fault* (Pick tab).",
            )
        if st.get("recording"):
            lines.append(f"**Recording** {st['recording']}")
        if st.get("error"):
            lines.append(f"**Last error** {st['error']}")
        self.status_md.content = "  \n".join(lines)
        self.chart.data = chart_data(list(self.controller.stats.history), self.started_t, time.time())
        if snap.changed in ("frame", "rerank", "plan") and snap.frame is not None and snap.result is not None:
            self.image.image = overlay_image(snap.frame, snap.result, snap.target)

    # twin thread

    def _twin_loop(self) -> None:
        last = None
        last_holding = False
        while not self._stop.wait(0.1):
            try:
                q = self._joints()
            except Exception:  # noqa: BLE001 - a lost link shows in the status, the twin just pauses
                continue
            if q is None:
                continue
            q = np.asarray(q, float)
            # The gripper as the controller last published it (a dict replaced whole: safe to read here).
            holding = (self.controller.status() or {}).get("gripper", {}).get("object") == "held"
            if last is None or np.max(np.abs(q - last)) > 1e-4 or holding != last_holding:
                self.scene.update_twin(q, holding)
                last, last_holding = q, holding

    def _joints(self) -> Any:
        if self.joint_states is not None:
            js = self.joint_states()
            return js.get("q") if isinstance(js, dict) else js
        arm = getattr(self.controller.executor, "arm", None)
        if arm is not None and arm.is_connected:
            return arm.state().q
        return None


class Panel:
    """One client's controls. Callbacks run on viser's thread pool (or on the caller's thread when a test
    sets a value from Python); `sync` runs on the controller thread."""

    def __init__(self, dash: Dashboard, who: Principal, gui: Any, client: viser.ClientHandle | None) -> None:
        self.dash = dash
        self.who = who
        self.client = client
        self.controller = dash.controller
        self.last_reply: Reply | None = None
        self.shown_plan_id: str | None = None
        self.clicked_object: int | None = None
        self._quiet = threading.local()
        """Per thread: set while the panel itself sets handle values (sync, revert): no re-submit."""
        self._shown: dict[int, Any] = {}
        """id(handle) -> the controller's value last shown in it (see `_show`)."""
        self._result: Any = None
        g = dash.cfg.grasp

        def can(cmd: str) -> bool:
            return allowed(who.role, COMMAND_ROLES[cmd])

        tabs = gui.add_tab_group(order=ORDER_TABS)
        with tabs.add_tab("Pick"):
            gui.add_markdown(f"Signed in as **{_who_text(who)}** ({who.role})")
            self.plan_md = gui.add_markdown("No plan yet.")
            self.mode = gui.add_dropdown(
                "Mode", MODES, initial_value=dash.controller.mode, disabled=not can("mode")
            )
            self.approve = gui.add_button("Approve pick", color="green", disabled=not can("approve"))
            self.skip = gui.add_button("Skip", disabled=not can("reject"))
            self.stop = gui.add_button("Stop", color="red", disabled=not can("stop"))
            self.ack = gui.add_button("Acknowledge fault", disabled=not can("acknowledge"))
            self.capture = gui.add_button("New capture", disabled=not can("capture"))
            self.target = gui.add_dropdown(
                "Target", ("auto",), initial_value="auto", disabled=not can("target")
            )
            self.click_target = gui.add_checkbox(
                "Click sets target", initial_value=can("target"), disabled=not can("target")
            )
            self.info = gui.add_markdown("Click an object or a candidate to inspect it.")
        with tabs.add_tab("Tune"):
            dis = not can("weights")
            w = dash.controller.weights
            self.w_theta = gui.add_slider("w_theta", 0.0, 1.0, 0.01, round(w.w_theta, 2), disabled=dis)
            self.w_d = gui.add_slider("w_d", 0.0, 1.0, 0.01, round(w.w_d, 2), disabled=dis)
            self.w_g = gui.add_slider("w_g", 0.0, 1.0, 0.01, round(w.w_g, 2), disabled=dis)
            self.cup = gui.add_slider("cup radius (m)", 0.005, 0.05, 0.001, g.cup_radius_m, disabled=dis)
            self.phi = gui.add_slider("phi (deg)", 1.0, 45.0, 0.5, g.phi_deg, disabled=dis)
            self.delta = gui.add_slider("delta (deg)", 0.0, 89.0, 0.5, g.delta_deg, disabled=dis)
            self.psi = gui.add_slider("psi", 1, 200, 1, g.psi, disabled=dis)
            self.freeze = gui.add_checkbox("Freeze frame", initial_value=False, disabled=dis)
            self.reset = gui.add_button("Reset to defaults", disabled=dis)
            self.profile_name = gui.add_text("Profile name", initial_value="default", disabled=dis)
            self.profile_save = gui.add_button("Save profile", disabled=dis)
            self.profile = gui.add_dropdown("Profile", ("-",), initial_value="-", disabled=dis)
            self.profile_load = gui.add_button("Load profile", disabled=dis)
        with tabs.add_tab("Vocabulary"):
            dis = not can("vocabulary")
            self.vocab_md = gui.add_markdown("")
            self.clicked_md = gui.add_markdown("Clicked object: none (click one in the scene to teach it).")
            self.category = gui.add_dropdown("Category", ("(new)",), initial_value="(new)", disabled=dis)
            self.cat_name = gui.add_text("Name", initial_value="", disabled=dis)
            self.cat_prompts = gui.add_text("Prompts (; separated)", initial_value="", disabled=dis)
            self.cat_place = gui.add_vector3("Place (m)", (0.0, -0.45, 0.15), step=0.01, disabled=dis)
            self.cat_save = gui.add_button("Save category", disabled=dis)
            self.cat_remove = gui.add_button("Remove category", disabled=dis)
            self.teach = gui.add_button("Teach clicked object as category", disabled=dis)
            self.reclassify = gui.add_button("Re-classify now", disabled=dis)
        with gui.add_folder("View", order=ORDER_VIEW):
            # The cloud's colouring is shared by every browser (one scene): operators may change it, a
            # viewer only looks.
            self.color_mode = gui.add_dropdown(
                "Colour by", COLOR_MODES, initial_value=dash.scene.color_mode, disabled=not can("capture")
            )
        with tabs.add_tab("Record"):
            dis = not can("record_start")
            self.rec_start = gui.add_button("Start recording", disabled=dis)
            self.rec_stop = gui.add_button("Stop recording", disabled=dis)
            self.recording = gui.add_dropdown("Recording", ("-",), initial_value="-", disabled=dis)
            self.replay = gui.add_button("Replay as camera", disabled=dis)
            self.step_back = gui.add_button("Step back", disabled=dis)
            self.step_fwd = gui.add_button("Step forward", disabled=dis)
            self.live = gui.add_button("Live camera", disabled=dis)
        self._wire()

    # helpers

    def _syncing(self) -> bool:
        return bool(getattr(self._quiet, "on", False))

    def _set_quietly(self, handle: Any, value: Any) -> None:
        """Set a handle's value without its callback submitting anything (any thread)."""
        prev = self._syncing()
        self._quiet.on = True
        try:
            handle.value = value
        finally:
            self._quiet.on = prev

    def _show(self, handle: Any, value: Any, same: Callable[[Any, Any], bool]) -> None:
        """Show the controller's `value` in `handle` only when the controller's value changed since it
        was last shown: a browser's edit that is on its way to the controller (its callback has not read
        the handle yet) is not overwritten by a redraw of the old state (controller thread)."""
        key = id(handle)
        if key in self._shown and same(self._shown[key], value):
            return
        self._shown[key] = value
        if not same(handle.value, value):
            handle.value = value

    def act(self, command: str, **args: Any) -> Reply:
        """Submit a command as this panel's user and show a refusal, or for the commands whose effect
        is not visible in the scene (CONFIRMED) the server's answer (viser pool thread)."""
        reply = self.controller.submit(command, self.who, **args)
        self.last_reply = reply
        if self.client is not None:
            if not reply.ok:
                self.client.add_notification(
                    title=f"{command} refused", body=reply.message, auto_close_seconds=6.0, color="red"
                )
            elif command in CONFIRMED:
                self.client.add_notification(
                    title=CONFIRMED[command],
                    body=reply.message or "done",
                    auto_close_seconds=3.0,
                    color="green",
                )
        return reply

    def _on(self, handle: Any, fn: Callable[[], Any]) -> None:
        def cb(event: Any) -> None:
            if self._syncing():
                return
            before = self.last_reply
            fn()
            # A refused edit shows the controller's value again.
            reply = self.last_reply
            if reply is not before and reply is not None and not reply.ok and id(handle) in self._shown:
                self._set_quietly(handle, self._shown[id(handle)])

        if isinstance(handle, viser.GuiButtonHandle):
            handle.on_click(cb)
        else:
            handle.on_update(cb)

    def _wire(self) -> None:
        on = self._on
        on(self.mode, lambda: self.act("mode", mode=self.mode.value))
        on(self.approve, lambda: self.act("approve", plan_id=self.shown_plan_id or ""))
        on(self.skip, lambda: self.act("reject", plan_id=self.shown_plan_id or ""))
        on(self.stop, lambda: self.act("stop"))
        on(self.ack, lambda: self.act("acknowledge"))
        on(self.capture, lambda: self.act("capture"))
        on(self.target, self._target_changed)
        on(self.color_mode, self._color_mode_changed)
        for i, h in enumerate((self.w_theta, self.w_d, self.w_g)):
            on(h, lambda i=i: self._weight_changed(i))
        for h in (self.cup, self.phi, self.delta, self.psi):
            on(h, self._grasp_changed)
        on(self.freeze, lambda: self.act("freeze", frozen=bool(self.freeze.value)))
        on(self.reset, lambda: self.act("reset_tuning"))
        on(self.profile_save, lambda: self.act("profile_save", name=self.profile_name.value))
        on(self.profile_load, lambda: self.act("profile_load", name=self.profile.value))
        on(self.category, self._category_selected)
        on(self.cat_save, self._category_save)
        on(self.cat_remove, self._category_remove)
        on(self.teach, self._teach)
        on(self.reclassify, lambda: self.act("reclassify"))
        on(self.rec_start, lambda: self.act("record_start"))
        on(self.rec_stop, self._record_stop)
        on(self.replay, self._replay)
        on(self.step_back, lambda: self.act("step", n=-1))
        on(self.step_fwd, lambda: self.act("step", n=1))
        on(self.live, lambda: self.act("live_camera"))

    # callbacks (viser pool)

    def _weight_changed(self, i: int) -> None:
        """Keep the three weights normalised: the moved one stays, the others share the rest."""
        v = float((self.w_theta, self.w_d, self.w_g)[i].value)
        self.act("weights", **self.controller.weights.with_weight(i, v).to_json())

    def _grasp_changed(self) -> None:
        self.act(
            "grasp",
            cup_radius_m=float(self.cup.value),
            phi_deg=float(self.phi.value),
            delta_deg=float(self.delta.value),
            psi=int(round(float(self.psi.value))),
        )

    def _target_changed(self) -> None:
        v = str(self.target.value)
        if v == "auto":
            self.act("target", object_id=None)
            return
        try:
            oid = int(v.split(":")[0])
        except ValueError:
            self.last_reply = Reply(422, f"not an object: {v!r}")
            return
        self.act("target", object_id=oid)

    def _vocab(self) -> list[dict[str, Any]]:
        return self.controller.vocabulary_json()["categories"]

    def _category_selected(self) -> None:
        sel = self.category.value
        for c in self._vocab():
            if c["name"] == sel:
                self.cat_name.value = c["name"]
                self.cat_prompts.value = "; ".join(c["prompts"])
                self.cat_place.value = tuple(c["place"])

    def _category_save(self) -> None:
        cats = self._vocab()
        entry = {
            "name": str(self.cat_name.value).strip(),
            "prompts": [p.strip() for p in str(self.cat_prompts.value).split(";") if p.strip()],
            "place": list(self.cat_place.value),
        }
        sel = self.category.value
        idx = next((i for i, c in enumerate(cats) if c["name"] == sel), None)
        renames = None
        if idx is None:
            cats.append(entry)
        else:
            cats[idx] = entry  # edit in place; a new name renames (its taught examples follow)
            if entry["name"] != sel:
                renames = {sel: entry["name"]}
        if self.act("vocabulary", categories=cats, renames=renames).ok:
            self._select_category(entry["name"])  # the saved one stays selected: a second save edits it

    def _category_remove(self) -> None:
        if self.category.value == "(new)":
            self._refuse("remove", "choose a category to remove first")
            return
        cats = [c for c in self._vocab() if c["name"] != self.category.value]
        if self.act("vocabulary", categories=cats).ok:
            self._select_category("(new)")

    def _select_category(self, name: str) -> None:
        """Select `name` in the Category dropdown and show its fields ("(new)": empty fields)."""
        if name not in self.category.options:
            self.category.options = (*self.category.options, name)
        self.category.value = name
        if name == "(new)":
            self.cat_name.value = ""
            self.cat_prompts.value = ""
            self.cat_place.value = (0.0, -0.45, 0.15)
        else:
            self._category_selected()

    def _refuse(self, what: str, why: str) -> None:
        """A refusal decided in the panel itself (nothing was submitted)."""
        self.last_reply = Reply(409, why)
        if self.client is not None:
            self.client.add_notification(
                title=f"{what} refused", body=why, auto_close_seconds=6.0, color="red"
            )

    def _color_mode_changed(self) -> None:
        """Colour by changed in this browser. Showing the scene's mode (below and in `show_color_mode`)
        sets the value to what the scene already has, which returns at the first test: no guard needed."""
        scene = self.dash.scene
        mode = str(self.color_mode.value)
        if mode == scene.color_mode:
            return
        if not allowed(self.who.role, COMMAND_ROLES["capture"]):
            self._refuse("colour", f"a {self.who.role} cannot change the view of the other browsers")
        else:
            try:
                scene.set_color_mode(mode)
            except ValueError as e:
                self._refuse("colour", str(e))
        with self.dash._lock:  # noqa: SLF001 - every browser shows the shared mode
            panels = list(self.dash.panels.values())
        for p in {*panels, self}:
            p.show_color_mode(scene.color_mode)

    def show_color_mode(self, mode: str) -> None:
        """Show the shared colour mode (any thread)."""
        if self.color_mode.value != mode:
            self.color_mode.value = mode

    def _record_stop(self) -> None:
        reply = self.act("record_stop")
        name = (reply.data or {}).get("name") if reply.ok else None
        if name and name in self.recording.options:
            self.recording.value = name  # ready for "Replay as camera"

    def _replay(self) -> None:
        if self.recording.value == "-":
            self._refuse("replay", "choose a recording in the Recording dropdown first")
            return
        self.act("replay", name=self.recording.value)

    def _teach(self) -> None:
        if self.clicked_object is None:
            self._refuse("teach", "click an object in the scene first")
            return
        if self.category.value == "(new)":
            self._refuse("teach", "choose the category to teach in the Category dropdown first")
            return
        self.act("teach", object_id=self.clicked_object, category=self.category.value)

    def clicked(self, ray_origin: Any, ray_direction: Any) -> None:
        """A click in the scene: inspect what is there; set it as the target when asked to (viser pool)."""
        hit = self.dash.scene.pick_object(ray_origin, ray_direction)
        snap = self.dash.scene.snapshot
        if hit is None or snap is None or snap.result is None:
            self.info.content = "Nothing under the pointer."
            return
        oid, point = hit
        text = describe(snap.result, snap.weights, oid, point)
        if oid <= 0:
            self.info.content = text
            return
        self.clicked_object = oid
        o = snap.result.object(oid)
        if o is not None:
            self.clicked_md.content = (
                f"Clicked object: **{oid}** ({o.label} {o.label_confidence:.2f}, frame {snap.frame_id})"
            )
        if o is None or o.best is None:
            # Not pickable: the info says why; asking to make it the target would only be refused.
            self.info.content = text
            return
        text += "  \n" + self._planner_says(snap, oid)
        self.info.content = text
        if self.click_target.value and allowed(self.who.role, COMMAND_ROLES["target"]):
            reply = self.act("target", object_id=oid)
            if reply.ok:
                self.info.content = text + f"  \n**Target set to object {oid}.**"

    def _planner_says(self, snap: Snapshot, oid: int) -> str:
        """Whether the planner could pick this object from the arm's joints now (a dry run: pure
        computation on the snapshot, viser pool thread; the executor still plans and checks for real)."""
        from robot.planning import Refusal, plan_pick

        arm = getattr(self.controller.executor, "arm", None)
        if arm is None or not arm.is_connected:
            return "Planner: the arm is not connected."
        try:
            out = plan_pick(snap.result, oid, snap.frame_id, self.dash.cfg, arm.state().q, time.time)
        except Exception as e:  # noqa: BLE001 - an inspection must not fail the click
            return f"Planner: {type(e).__name__}: {e}"
        if isinstance(out, Refusal):
            return f"Planner: **refused**: {out.reason}"
        return f"Planner: pickable (tilt {out.tilt_deg:.0f} deg, {out.duration_s:.1f} s)"

    # controller thread

    def sync(self, snap: Snapshot) -> None:
        """Show the controller's state in this panel without re-submitting anything."""
        self._quiet.on = True
        try:
            self._sync(snap)
        finally:
            self._quiet.on = False

    def _sync(self, snap: Snapshot) -> None:
        w = snap.weights
        near3 = lambda a, b: abs(float(a) - float(b)) <= 1e-3  # noqa: E731
        near9 = lambda a, b: abs(float(a) - float(b)) <= 1e-9  # noqa: E731
        equal = lambda a, b: a == b  # noqa: E731
        for h, v in ((self.w_theta, w.w_theta), (self.w_d, w.w_d), (self.w_g, w.w_g)):
            self._show(h, round(v, 3), near3)
        g = snap.grasp
        for h, v in (
            (self.cup, g.cup_radius_m),
            (self.phi, g.phi_deg),
            (self.delta, g.delta_deg),
            (self.psi, g.psi),
        ):
            self._show(h, v, near9)
        self._show(self.mode, snap.mode, equal)
        self._show(self.freeze, snap.frozen, equal)
        r = snap.result
        if r is not None:
            opts = ("auto",) + tuple(f"{o.id}: {o.label}" for o in r.objects if o.best is not None)
            if tuple(self.target.options) != opts:
                self.target.options = opts
                self._shown.pop(id(self.target), None)  # new options: show the target again
            want = next(
                (o for o in opts if snap.override is not None and o.startswith(f"{snap.override}:")), "auto"
            )
            self._show(self.target, want, equal)
        plan = snap.plan
        self.shown_plan_id = plan.id if plan is not None else None
        self.plan_md.content = _plan_text(snap)
        names = tuple(c["name"] for c in self._vocab())
        if tuple(self.category.options) != ("(new)",) + names:
            self.category.options = ("(new)",) + names
        self.vocab_md.content = "  \n".join(
            f"**{c['name']}** -> place {tuple(round(x, 2) for x in c['place'])}; "
            f"prompts: {', '.join(c['prompts']) or '-'}"
            for c in self._vocab()
        )
        profiles = ("-",) + tuple(sorted(self.controller.profiles))
        if tuple(self.profile.options) != profiles:
            self.profile.options = profiles
        recs = ("-",) + tuple(self.controller.recording_names)
        if tuple(self.recording.options) != recs:
            self.recording.options = recs


def _plan_text(snap: Snapshot) -> str:
    plan = snap.plan
    r = snap.result
    if plan is not None:
        o = r.object(plan.object_id) if r is not None else None
        label = f"{o.label} ({o.label_confidence:.2f})" if o is not None else "?"
        until = time.strftime("%H:%M:%S", time.localtime(float(plan.expires_at)))
        return (
            f"**Plan** `{plan.id}`: object {plan.object_id} {label}, frame {snap.frame_id}, "
            f"score {getattr(plan, 'score', 0.0):.3f}, approvable until {until} (then offered afresh)"
        )
    if snap.refusal:
        return f"**No plan**: {snap.refusal}"
    if r is not None and snap.target is None:
        why = "; ".join(f"{o.id}: {o.rejected}" for o in r.objects if o.rejected) or "no objects"
        return f"**No pickable object** ({why})"
    return "No plan."


def weights_of(snap: Snapshot) -> dict[str, float]:
    """The snapshot's weights as a dict (tests, API)."""
    return dataclasses.asdict(snap.weights)


def _who_text(who: Principal) -> str:
    return "the start-up link" if who.name == "token" else who.name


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
