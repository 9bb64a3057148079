"""Tuning of a live cell: Eq. 2's weights, Alg. 2's suction parameters, the frozen frame, saved profiles.

Profiles live in `<app.recordings_dir>/profiles.json` (`{name: {"weights": {w_theta, w_d, w_g}, "grasp":
{cup_radius_m, phi_deg, delta_deg, psi}}}`), written atomically. Profiles saved before the weights took the
paper's names (`angle`, `distance`, `count`) still load.

Thread: controller thread only (the controller calls these handlers from its dispatch and then re-ranks
or re-grasps the current frame); `profile_names` may be read from any thread.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from app.control.commands import Invalid, LoadProfile, Reply, SaveProfile, SetGrasp, SetWeights
from core.config import CellConfig, GraspConfig
from pipeline.result import Weights

_WEIGHT_KEYS = (("w_theta", "angle"), ("w_d", "distance"), ("w_g", "count"))
GRASP_PARAMS = ("cup_radius_m", "phi_deg", "delta_deg", "psi")


class Tuning:
    """The tuning state and its command handlers (see the module docstring)."""

    def __init__(self, cfg: CellConfig) -> None:
        self.cfg = cfg
        self.weights = Weights.from_config(cfg.grasp)
        self.grasp: GraspConfig = dataclasses.replace(cfg.grasp)
        self.frozen = False
        self.profiles_path = Path(cfg.app.recordings_dir) / "profiles.json"
        self.profiles: dict[str, dict[str, Any]] = self._read_profiles()

    @property
    def profile_names(self) -> list[str]:
        return sorted(self.profiles)

    def set_weights(self, cmd: SetWeights) -> Reply:
        self.weights = cmd.weights()
        return Reply(200, "re-ranked", self.weights.to_json())

    def set_grasp(self, cmd: SetGrasp) -> Reply:
        self.grasp = dataclasses.replace(self.grasp, **cmd.changes())
        return Reply(200, "re-grasped", {k: getattr(self.grasp, k) for k in GRASP_PARAMS})

    def reset(self) -> Reply:
        self.weights = Weights.from_config(self.cfg.grasp)
        self.grasp = dataclasses.replace(self.cfg.grasp)
        return Reply(200, "defaults restored")

    def save_profile(self, cmd: SaveProfile) -> Reply:
        self.profiles[cmd.name] = {
            "weights": self.weights.to_json(),
            "grasp": {k: getattr(self.grasp, k) for k in GRASP_PARAMS},
        }
        self._write_profiles()
        return Reply(200, f"profile {cmd.name} saved", self.profile_names)

    def load_profile(self, cmd: LoadProfile) -> Reply:
        p = self.profiles.get(cmd.name)
        if p is None:
            raise Invalid(f"no profile named {cmd.name!r}", 404)
        try:
            w = p["weights"]
            self.weights = Weights.normalised(*(w[k] if k in w else w[old] for k, old in _WEIGHT_KEYS))
            grasp = SetGrasp(**{k: v for k, v in p["grasp"].items() if k in GRASP_PARAMS})
        except (KeyError, TypeError, ValueError) as e:
            raise Invalid(f"profile {cmd.name!r} in {self.profiles_path} is damaged: {e}", 409) from None
        self.grasp = dataclasses.replace(self.grasp, **grasp.changes())
        return Reply(200, f"profile {cmd.name} loaded", p)

    def _read_profiles(self) -> dict[str, dict[str, Any]]:
        try:
            data = json.loads(self.profiles_path.read_text(encoding="utf-8"))
            return data if isinstance(data, dict) else {}
        except (OSError, ValueError):
            return {}

    def _write_profiles(self) -> None:
        self.profiles_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.profiles_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.profiles, indent=1), encoding="utf-8")
        tmp.replace(self.profiles_path)
