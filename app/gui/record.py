"""The Record tab (operator): recording, replaying a recording as the camera, stepping through it; and the
View folder (the shared colouring of the cloud).

Threads: callbacks run on viser's thread pool; `sync` on the controller thread.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from app.control import commands as cmds
from app.scene import COLOR_MODES

if TYPE_CHECKING:
    from app.control.controller import Snapshot
    from app.gui.panel import Panel


_RAMP = "purple (0) → blue → cyan (1); grey: no candidate near"
LEGENDS = {
    "image": "The camera's colours. Candidates: purple (low score) → cyan (high); rejected ones by reason: "
    "grey too steep, orange cup off the surface, magenta near the wall, brown outside the workspace, red "
    "failed before, olive off the centre.",
    "instance": "One colour per segmented object (the masks); the rest darkened.",
    "S_theta": f"Each object by S<sub>θ</sub> (level surface) of its nearest candidate: {_RAMP}.",
    "S_d": f"Each object by S<sub>d</sub> (near the centroid) of its nearest candidate: {_RAMP}.",
    "S_g": f"Each object by S<sub>g</sub> (cup on the surface) of its nearest candidate: {_RAMP}.",
}
"""What each Colour by mode shows."""


class RecordTab:
    """The Record tab's controls (see the module docstring)."""

    def __init__(self, panel: Panel, gui: Any) -> None:
        self.panel = panel
        dis = not panel.can(cmds.StartRecording)
        self.rec_start = gui.add_button("Start recording", disabled=dis)
        self.rec_stop = gui.add_button("Stop recording", disabled=dis)
        self.recording = gui.add_dropdown("Recording", ("-",), initial_value="-", disabled=dis)
        self.replay = gui.add_button("Replay as camera", disabled=dis)
        self.step_back = gui.add_button("Step back", disabled=dis)
        self.step_fwd = gui.add_button("Step forward", disabled=dis)
        self.live = gui.add_button("Live camera", disabled=dis)
        on, act = panel.on, panel.act
        on(self.rec_start, lambda: act(cmds.StartRecording()))
        on(self.rec_stop, self._record_stop)
        on(self.replay, self._replay)
        on(self.step_back, lambda: act(cmds.Step(-1)))
        on(self.step_fwd, lambda: act(cmds.Step(1)))
        on(self.live, lambda: act(cmds.LiveCamera()))

    # viser pool

    def _record_stop(self) -> None:
        reply = self.panel.act(cmds.StopRecording())
        name = (reply.data or {}).get("name") if reply.ok else None
        if name and name in self.recording.options:
            self.recording.value = name  # ready for "Replay as camera"

    def _replay(self) -> None:
        if self.recording.value == "-":
            self.panel.refuse("replay", "choose a recording in the Recording dropdown first")
            return
        self.panel.act(lambda: cmds.Replay(self.recording.value))

    # controller thread

    def sync(self, snap: Snapshot) -> None:
        recs = ("-",) + tuple(self.panel.controller.recordings.names)
        if tuple(self.recording.options) != recs:
            self.recording.options = recs


class ViewFolder:
    """How the cloud is coloured: shared by every browser (one scene), changed by operators only."""

    def __init__(self, panel: Panel, gui: Any) -> None:
        self.panel = panel
        scene = panel.dash.scene
        self.color_mode = gui.add_dropdown(
            "Colour by", COLOR_MODES, initial_value=scene.color_mode, disabled=not panel.can(cmds.Capture)
        )
        self.legend = gui.add_markdown(LEGENDS[scene.color_mode])
        panel.on(self.color_mode, self._color_mode_changed)

    def _color_mode_changed(self) -> None:
        """Colour by changed in this browser. Showing the scene's mode (below and in `show`) sets the value
        to what the scene already has, which returns at the first test: no guard needed (viser pool)."""
        dash = self.panel.dash
        mode = str(self.color_mode.value)
        if mode == dash.scene.color_mode:
            return
        if not self.panel.can(cmds.Capture):
            self.panel.refuse(
                "colour", f"a {self.panel.who.role} cannot change the view of the other browsers"
            )
        else:
            try:
                dash.scene.set_color_mode(mode)
            except ValueError as e:
                self.panel.refuse("colour", str(e))
        for p in {*dash.panel_list(), self.panel}:
            p.view.show(dash.scene.color_mode)

    def show(self, mode: str) -> None:
        """Show the shared colour mode and its legend (any thread)."""
        if self.color_mode.value != mode:
            self.color_mode.value = mode
        self.legend.content = LEGENDS[mode]
