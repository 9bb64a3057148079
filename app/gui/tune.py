"""The Tune tab (integrator): Eq. 2's weights, Alg. 2's suction parameters, freezing the frame, profiles.

Threads: callbacks run on viser's thread pool; `sync` on the controller thread.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from app.control import commands as cmds
from app.drawing import md, score_table

if TYPE_CHECKING:
    from app.control.controller import Snapshot
    from app.gui.panel import Panel


HINTS = {
    "w_theta": "Weight of S_theta: how level the surface under the cup is (1 = facing straight up).",
    "w_d": "Weight of S_d: how near the point is to the object's centroid C_T (1 = at it).",
    "w_g": "Weight of S_g: the share of the cup's disc that lies on the surface (1 = all of it).",
    "cup": "r_suction: the radius of the cup's lip; the disc that must find a surface.",
    "phi": "phi: a disc point counts as graspable when its normal is within phi of the centre's.",
    "delta": "delta: a point is a candidate only when its surface rises more than delta above horizontal.",
    "psi": "psi: the fewest graspable points of the disc's 37 for a candidate (30 = about 80 %).",
}
"""A one-line explanation under each control (Alg. 2's and Eq. 2's names)."""


def _near(tol: float) -> Any:
    return lambda a, b: abs(float(a) - float(b)) <= tol


class TuneTab:
    """The Tune tab's controls (see the module docstring)."""

    def __init__(self, panel: Panel, gui: Any) -> None:
        self.panel = panel
        dis = not panel.can(cmds.SetWeights)
        tuning = panel.controller.tuning
        w, g = tuning.weights, tuning.grasp
        gui.add_markdown(
            "FinalScore = w<sub>θ</sub>·S<sub>θ</sub> + w<sub>d</sub>·S<sub>d</sub>"
            " + w<sub>g</sub>·S<sub>g</sub> (Eq. 2); the weights are kept summing to 1."
            " The target's point now:"
        )
        self.score_md = gui.add_markdown("No target.")
        self.w_theta = gui.add_slider(
            "w_theta", 0.0, 1.0, 0.01, round(w.w_theta, 2), disabled=dis, hint=HINTS["w_theta"]
        )
        self.w_d = gui.add_slider("w_d", 0.0, 1.0, 0.01, round(w.w_d, 2), disabled=dis, hint=HINTS["w_d"])
        self.w_g = gui.add_slider("w_g", 0.0, 1.0, 0.01, round(w.w_g, 2), disabled=dis, hint=HINTS["w_g"])
        self.cup = gui.add_slider(
            "cup radius (m)", 0.005, 0.05, 0.001, g.cup_radius_m, disabled=dis, hint=HINTS["cup"]
        )
        self.phi = gui.add_slider("phi (deg)", 1.0, 45.0, 0.5, g.phi_deg, disabled=dis, hint=HINTS["phi"])
        self.delta = gui.add_slider(
            "delta (deg)", 0.0, 89.0, 0.5, g.delta_deg, disabled=dis, hint=HINTS["delta"]
        )
        self.psi = gui.add_slider("psi", 0, 37, 1, g.psi, disabled=dis, hint=HINTS["psi"])
        self.freeze = gui.add_checkbox("Freeze frame", initial_value=False, disabled=dis)
        self.reset = gui.add_button("Reset to defaults", disabled=dis)
        self.profile_name = gui.add_text("Profile name", initial_value="default", disabled=dis)
        self.profile_save = gui.add_button("Save profile", disabled=dis)
        self.profile = gui.add_dropdown("Profile", ("-",), initial_value="-", disabled=dis)
        self.profile_load = gui.add_button("Load profile", disabled=dis)
        on, act = panel.on, panel.act
        for i, h in enumerate((self.w_theta, self.w_d, self.w_g)):
            on(h, lambda i=i: self._weight_changed(i))
        for h in (self.cup, self.phi, self.delta, self.psi):
            on(h, self._grasp_changed)
        on(self.freeze, lambda: act(lambda: cmds.Freeze(bool(self.freeze.value))))
        on(self.reset, lambda: act(cmds.ResetTuning()))
        on(self.profile_save, lambda: act(lambda: cmds.SaveProfile(self.profile_name.value)))
        on(self.profile_load, lambda: act(lambda: cmds.LoadProfile(self.profile.value)))

    # viser pool

    def _weight_changed(self, i: int) -> None:
        """Keep the three weights normalised: the moved one stays, the others share the rest."""
        v = float((self.w_theta, self.w_d, self.w_g)[i].value)
        w = self.panel.controller.tuning.weights.with_weight(i, v)
        self.panel.act(cmds.SetWeights(w.w_theta, w.w_d, w.w_g))

    def _grasp_changed(self) -> None:
        self.panel.act(
            lambda: cmds.SetGrasp(
                cup_radius_m=float(self.cup.value),
                phi_deg=float(self.phi.value),
                delta_deg=float(self.delta.value),
                psi=int(round(float(self.psi.value))),
            )
        )

    # controller thread

    def sync(self, snap: Snapshot) -> None:
        p = self.panel
        if snap.weights is not None:
            w = snap.weights
            for h, v in ((self.w_theta, w.w_theta), (self.w_d, w.w_d), (self.w_g, w.w_g)):
                p.show(h, round(v, 3), _near(1e-3))
        g = snap.grasp
        for h, v in (
            (self.cup, g.cup_radius_m),
            (self.phi, g.phi_deg),
            (self.delta, g.delta_deg),
            (self.psi, g.psi),
        ):
            p.show(h, v, _near(1e-9))
        p.show(self.freeze, snap.frozen, lambda a, b: a == b)
        o = snap.ranking.object(snap.target) if snap.ranking is not None else None
        if o is not None and o.pickable and snap.weights is not None:
            point = ", ".join(f"{x:+.3f}" for x in o.point()[0])
            self.score_md.content = f"Object {o.id} {md(o.label)}, point ({point}) m\n\n" + score_table(
                o.candidates.terms[o.best], snap.weights.as_array()
            )
        else:
            self.score_md.content = "No target on this frame."
        profiles = ("-",) + tuple(p.controller.tuning.profile_names)
        if tuple(self.profile.options) != profiles:
            self.profile.options = profiles
