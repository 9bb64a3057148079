"""The AirPick vacuum gripper's variables, as the Robotiq URCap socket (port 63352) reports them.

`ACT` activates (`STA` 3 after 50 ms), `POS` below 100 with `GTO 1` grips, 100 and above releases. A grip
holds a part when the TCP is within the grip tolerance above its top surface (`OBJ` 1 or 2), otherwise `OBJ`
reads 0 while regulating and 3 after the grip timeout. A held part follows the cup until it is released or
lost (`lose_part`, the control channel's fault).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

import numpy as np

if TYPE_CHECKING:
    from robot.fake_ur.controller import Controller

ObjStatus = Literal[0, 1, 2, 3]


class VacuumGripper:
    """The AirPick's variables as the Robotiq URCap socket reports them (ticked by the controller)."""

    def __init__(self, ctl: Controller) -> None:
        """Thread use: the caller holds `ctl.lock` for every method (the Robotiq socket thread for `set`
        and `get`, the controller's tick thread for `tick`)."""
        self.ctl = ctl
        self.act = 0
        self.mod = 0
        self.gto = 0
        self.pr = 0
        """Requested pressure, kPa (below 100 grips, 100 and above releases)."""
        self.sta = 0
        self.obj: ObjStatus = 3
        self.flt = 0
        self.pressure = 100.0
        self.held: dict[str, Any] | None = None
        self._activate_at: float | None = None
        self._request_at: float | None = None
        self._held_offset = np.zeros(3)

    def set(self, var: str, value: int) -> None:
        """Apply one `SET VAR value` (Robotiq socket thread; the caller holds the lock)."""
        now = self.ctl.now()
        if var == "ACT":
            if value and not self.act:
                self.flt = 0
                self._activate_at = now + 0.05
            if not value:
                self.sta = 0
                self._drop("deactivated")
            self.act = int(bool(value))
        elif var == "MOD":
            self.mod = value
        elif var == "POS":
            self.pr = value
            if self.gto:
                self._new_request(now)
        elif var == "GTO":
            self.gto = int(bool(value))
            if self.gto:
                self._new_request(now)
        elif var in ("SPE", "FOR"):
            pass
        else:
            raise KeyError(var)

    def _new_request(self, now: float) -> None:
        """A grip or release request starts: OBJ reads 0 (regulating) until the vacuum settles."""
        self._request_at = now
        if self.sta == 3 and not (self.pr < 100 and self.held is not None):
            self.obj = 0

    def get(self, var: str) -> int:
        """The value `GET VAR` reports, or -1 for a variable the socket does not know."""
        if var == "POS":
            return int(round(self.pressure))
        values = {"PRE": self.pr, "ACT": self.act, "MOD": self.mod, "GTO": self.gto, "STA": self.sta}
        values.update(OBJ=self.obj, FLT=self.flt)
        return values.get(var, -1)

    def lose_part(self) -> bool:
        if self.held is None:
            return False
        self._drop("part lost (fault injection)")
        self._request_at = None
        self.obj = 3
        self.pressure = 100.0
        return True

    def _drop(self, why: str) -> None:
        if self.held is not None:
            self.ctl.log(f"gripper: object {self.held['id']} dropped: {why}")
            self.held = None

    def tick(self) -> None:
        now = self.ctl.now()
        if self._activate_at is not None and now >= self._activate_at:
            self._activate_at = None
            self.sta = 3
        if self.sta != 3:
            return
        if self.held is not None:
            tcp = self.ctl.tcp_pose()[:3]
            self.held["position"] = list(tcp - self._held_offset)
        if not self.gto or self._request_at is None:
            return
        age = now - self._request_at
        if self.pr < 100:  # grip request
            if self.held is not None:
                return
            if self.obj == 3 and age > self.ctl.config.grip_timeout_s:
                return
            obj = self.ctl.object_under_tcp(self.ctl.config.grip_tolerance_m)
            if obj is not None and age >= 0.05:
                self.held = obj
                self._held_offset = self.ctl.tcp_pose()[:3] - np.asarray(obj["position"])
                self.pressure = float(max(self.pr, 10))
                gap = float(np.linalg.norm(self._held_offset))
                self.obj = 2 if gap <= self.ctl.config.grip_tolerance_m / 2 else 1
                self.ctl.log(f"gripper: holding object {obj['id']} (OBJ {self.obj})")
            elif age > self.ctl.config.grip_timeout_s:
                self.obj = 3
                self.pressure = 98.0
                self.ctl.log("gripper: no object under the cup (OBJ 3)")
            else:
                self.obj = 0
                self.pressure = 98.0
        else:  # release request
            if self.held is not None:
                self._drop("released")
            if age >= 0.1:
                self.obj = 3
                self.pressure = 100.0
            else:
                self.obj = 0
