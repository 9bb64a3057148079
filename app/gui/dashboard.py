"""The dashboard's viser server: the shared folders (`app.gui.status`), per-client controls by role
(`app.gui.panel`), scene clicks and the UR5e twin.

viser listens on a private Unix socket that only the FastAPI pass-through (`app.web`) can open, and can
never open a share tunnel (`app.gui.guard`). The pass-through registers each websocket's `Principal` under
a one-time nonce and connects upstream to `/c/<nonce>`; `on_client_connect` reads that path back to know
who the client is (and remembers its viser client id under the nonce, `client_of`, for the pass-through's
check of GUI updates) and builds its controls (`Panel`) in `client.gui`: everybody gets every control so
that they see the cell's values, but controls above the client's role are disabled, and every callback
checks the role on the server again (through `Controller.submit`). The shared status area ends with a
*Sign out* form (a same-origin POST to `/logout`).

Threads: `Panel` callbacks and `_on_click` run on viser's thread pool: they build a typed command, hand it
to the controller thread (`Controller.submit`) and show its reply. `_on_snapshot` runs on the controller
thread (it redraws the scene and syncs the panels). The twin thread redraws the UR5e from joint states.
"""

from __future__ import annotations

import contextlib
import io
import secrets
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
import viser.uplot

from app.auth import Principal
from app.control.controller import Controller, Snapshot
from app.gui.guard import start_sealed_viser
from app.gui.panel import Panel
from app.gui.status import StatusPanels
from app.scene import PHONE_MAX_WIDTH_PX, Scene, initial_view
from core.config import CellConfig

ANONYMOUS = Principal("anonymous", "viewer")


class Dashboard:
    """The viser side of the dashboard. Construct on the main thread; see the module docstring."""

    def __init__(
        self,
        controller: Controller,
        cfg: CellConfig,
        joint_states: Callable[[], Any] | None = None,
    ) -> None:
        self.controller = controller
        self.cfg = cfg
        self.server, self.upstream = start_sealed_viser()
        self.server.gui.configure_theme(show_share_button=False, control_width="large")
        self.server.gui.main_panel.dock_right()  # the canvas (and the bin in its middle) is what is left
        self.scene = Scene(self.server, cfg)
        self.panels: dict[int, Panel] = {}
        self._principals: dict[str, Principal] = {}
        self._client_ids: dict[str, int] = {}
        self._lock = threading.Lock()
        self.status = StatusPanels(self)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.server.scene.on_click()(self._on_click)
        controller.add_listener(self._on_snapshot)
        self.joint_states = joint_states
        self._stop = threading.Event()
        self._twin = threading.Thread(target=self._twin_loop, name="twin", daemon=True)
        self._twin.start()

    def register(self, who: Principal) -> str:
        """A one-time nonce naming `who` for the pass-through's upstream path `/c/<nonce>` (any thread)."""
        nonce = secrets.token_urlsafe(16)
        with self._lock:
            self._principals[nonce] = who
        return nonce

    def principal_of(self, client: viser.ClientHandle) -> Principal:
        """Who a viser client is, from the path its (pass-through) websocket asked for (viser's pool)."""
        conn = self.server._websock_server._live_connections.get(client.client_id)  # noqa: SLF001
        path = getattr(getattr(conn, "request", None), "path", "") or ""
        nonce = path.rsplit("/c/", 1)[-1] if "/c/" in path else ""
        with self._lock:
            if nonce in self._principals:
                self._client_ids[nonce] = client.client_id
            return self._principals.pop(nonce, ANONYMOUS)

    def client_of(self, nonce: str) -> int | None:
        """The viser client id of the connection registered under `nonce`, once viser knows it (any
        thread)."""
        with self._lock:
            return self._client_ids.get(nonce)

    def forget(self, nonce: str) -> None:
        """The pass-through's connection for `nonce` closed (any thread)."""
        with self._lock:
            self._principals.pop(nonce, None)
            self._client_ids.pop(nonce, None)

    def close(self) -> None:
        self._stop.set()
        self._twin.join(timeout=2)
        with contextlib.redirect_stdout(io.StringIO()):  # viser's "(viser) Server stopped"
            self.server.stop()
        self.upstream.remove()

    # viser thread pool

    def add_panel(self, who: Principal, gui: Any, client: viser.ClientHandle | None = None) -> Panel:
        """Build `who`'s controls in `gui` (a client's, or the shared one in tests) and keep them synced."""
        panel = Panel(self, who, gui, client)
        with self._lock:
            self.panels[client.client_id if client is not None else -id(panel)] = panel
        panel.sync(self.controller.snapshot())
        return panel

    def panel_list(self) -> list[Panel]:
        """The panels of the connected browsers (any thread)."""
        with self._lock:
            return list(self.panels.values())

    def _on_connect(self, client: viser.ClientHandle) -> None:
        self.add_panel(self.principal_of(client), client.gui, client)
        fitted: dict[str, Any] = {}

        def fit(camera: Any) -> None:
            """Frame the bin for this browser's canvas (a phone held upright gets a farther view with the
            bin above its panel): at its first camera report, and again when the canvas changes size (the
            panel docked, the phone turned) while the camera is still where the last fit put it. Never
            fights the operator's own orbit."""
            if not camera.image_height:
                return
            size = (camera.image_width, camera.image_height)
            if fitted.get("size") == size:
                return
            here = np.asarray(camera.position, float)
            # A report can still carry the position from before the last fit (the browser had not applied
            # it yet): only a position that is neither is the operator's.
            ours = [p for p in (fitted.get("at"), fitted.get("before")) if p is not None]
            if ours and min(np.linalg.norm(here - p) for p in ours) > 1e-3:
                fitted["size"] = size  # moved by the operator: left alone
                return
            sheet = camera.image_width <= PHONE_MAX_WIDTH_PX  # a phone: the panel over the canvas
            pos, look = initial_view(self.cfg, camera.aspect, camera.fov, sheet)
            if fitted.get("at") is None or np.linalg.norm(here - fitted["at"]) > 1e-3:
                fitted["before"] = here
            fitted.update(size=size, at=np.asarray(pos, float))
            with client.atomic():
                camera.position = pos  # (moves the look-at along with it)
                camera.look_at = look

        client.camera.on_update(fit)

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
        if snap.changed != "calibration" or snap.calibration is None or snap.calibration.state != "running":
            # (while a calibration runs, its progress changes only its tab and the Status line)
            self.scene.draw_places(self._places())  # first: object labels keep clear of the trays'
            self.scene.render(snap)
        self.status.update(snap)
        for p in self.panel_list():
            p.sync(snap)

    def _places(self) -> list[tuple[str, tuple[float, float, float]]]:
        voc = self.cfg.vocabulary
        out = [
            (c["name"], tuple(c["place"])) for c in self.controller.vocabulary.vocabulary_json()["categories"]
        ]
        if voc.sort_unknown:
            out.append(("unknown", tuple(voc.unknown_place)))
        return out  # type: ignore[return-value]

    # twin thread

    def _twin_loop(self) -> None:
        last = None
        last_holding = False
        last_base = np.eye(4)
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
            base = self.cfg.robot.T_world_base()  # changes when a taught world frame is accepted
            moved = last is None or np.max(np.abs(q - last)) > 1e-4 or not np.allclose(base, last_base)
            if moved or holding != last_holding:
                self.scene.update_twin(q, holding, self.controller.tuning.grasp.cup_radius_m)
                last, last_holding, last_base = q, holding, base

    def _joints(self) -> Any:
        if self.joint_states is not None:
            js = self.joint_states()
            return js.get("q") if isinstance(js, dict) else js
        arm = self.controller.executor.arm
        return arm.state().q if arm.is_connected else None
