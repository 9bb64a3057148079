"""Our re-implementation of the `rtde_control` program that ur_rtde uploads to port 30003.

The real program loops on `input_int_register_0` (plus the register offset the client injects): it signals
ready (`output_int_register_0 = 1`), runs the command whose id it reads, signals done (`= 2`) and waits for
the client to write 0 before it signals ready again. Results go to `output_double_register_0..5` and
`output_int_register_1`; asynchronous progress to `output_int_register_2` (bits 0-14 progress, bit 15
running, bits 16-22 a write counter, bits 24-30 the operation id). `ControlScript` runs that loop in its own
thread against a `Controller`; the command ids and argument layouts follow the 1.6.5 script text
(`SCRIPT_COMMANDS`; the canary test compares it with the installed client's script).
"""

from __future__ import annotations

import re
import threading

import numpy as np

from robot import kinematics as kin
from robot.fake_ur.controller import TICK_S, Controller, ControllerFault, MoveRecord

SCRIPT_COMMANDS: dict[int, str] = {
    1: "moveJ",
    2: "moveJ_IK",
    3: "moveL",
    4: "moveL_FK",
    6: "forceMode",
    7: "forceModeStop",
    8: "zeroFtSensor",
    9: "speedJ",
    10: "speedL",
    11: "servoJ",
    12: "servoC",
    15: "speedStop",
    16: "servoStop",
    17: "setPayload",
    18: "teachMode",
    19: "endTeachMode",
    20: "forceModeSetDamping",
    21: "forceModeSetGainScaling",
    24: "servoL",
    25: "toolContact",
    26: "getStepTime",
    27: "getActualJointPositionsHistory",
    28: "getTargetWaypoint",
    29: "setTcp",
    30: "getInverseKinematics(args)",
    31: "triggerProtectiveStop",
    33: "stopL",
    34: "stopJ",
    35: "setWatchdog",
    36: "isPoseWithinSafetyLimits",
    37: "isJointsWithinSafetyLimits",
    38: "getJointTorques",
    39: "poseTrans",
    40: "getTCPOffset",
    41: "jogStart",
    42: "jogStop",
    43: "getForwardKinematics(default)",
    44: "getForwardKinematics(args)",
    45: "movePath",
    46: "getInverseKinematics(default)",
    47: "isSteady",
    51: "moveUntilContact",
    52: "freedriveMode",
    53: "endFreedriveMode",
    54: "getFreedriveStatus",
    56: "ftRtdeInputEnable",
    57: "enableExternalFtSensor",
    58: "getActualToolFlangePose",
    59: "setGravity",
    60: "getInverseKinematicsHasSolution(default)",
    61: "getInverseKinematicsHasSolution(args)",
    62: "startContactDetection",
    63: "stopContactDetection",
    64: "readContactDetection",
    65: "setTargetPayload",
    66: "directTorque",
    67: "getMassMatrix",
    68: "getCoriolisAndCentrifugalTorques",
    69: "getTargetJointAccelerations",
    70: "getJacobian",
    71: "getJacobianTimeDerivative",
    254: "contact detected (internal)",
    255: "stop script",
}
"""Every command id the 1.6.5 `rtde_control` script dispatches on, with the client method behind it."""

REALTIME_COMMANDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
"""Ids the script runs and answers with `ready` at once, without the done/clear handshake."""

EMULATED_COMMANDS = frozenset(
    {1, 2, 3, 4, 8, 17, 29, 30, 31, 33, 34, 35, 36, 37, 39, 40, 43, 44, 46, 47, 51, 58, 60, 61, 65, 255}
)
"""Ids this emulator carries out. The rest are answered like the real script answers them (done, or ready
for the real-time ids) but do nothing, and each call is logged as `not emulated`."""

_CMD = re.compile(r"^\s*(?:el)?if cmd == (\d+):", re.MULTILINE)


def script_command_ids(script: str) -> set[int]:
    """The command ids a `rtde_control` script text dispatches on (inside its `process_cmd`)."""
    start = script.find("def process_cmd(cmd):")
    end = script.find("# HEADER_END", start)
    return {int(m) for m in _CMD.findall(script[start:end] if start >= 0 else "")}


def is_rtde_control(script: str) -> bool:
    """Whether an uploaded program is ur_rtde's control script."""
    return "def rtde_control():" in script and "def process_cmd(cmd):" in script


def register_offsets(script: str) -> tuple[int, int]:
    """(int offset, float offset) injected by the client: 0, or 24 with FLAG_UPPER_RANGE_REGISTERS."""

    def find(name: str) -> int:
        m = re.search(rf"global {name}\s*=\s*(\d+)", script)
        return int(m.group(1)) if m else 0

    return find("reg_offset_int"), find("reg_offset_float")


class ControlScript(threading.Thread):
    """One run of the uploaded control program (its own daemon thread).

    It ends when the program is stopped (dashboard `stop`, protective or emergency stop, the watchdog, a
    newer upload), on command 255, or on a runtime error (no inverse kinematics solution), as the real
    program does; the client must then upload it again.
    """

    def __init__(self, ctl: Controller, script: str) -> None:
        super().__init__(daemon=True, name="rtde_control")
        self.ctl = ctl
        self.off_i, self.off_f = register_offsets(script)
        self.generation = 0
        self.async_record: MoveRecord | None = None
        self.async_wr_count = 0
        self.async_op_id = 0
        self.prev_cmd = 0
        missing = script_command_ids(script) ^ set(SCRIPT_COMMANDS)
        if missing:
            ctl.log(
                f"warning: the uploaded script's command ids differ from the emulator's: {sorted(missing)}"
            )

    # ----- registers (caller holds no lock; Controller lists are only replaced element-wise) ----
    def rd_i(self, i: int) -> int:
        return self.ctl.in_int[i + self.off_i]

    def rd_f(self, i: int) -> float:
        return self.ctl.in_double[i + self.off_f]

    def rd_vec(self, i: int) -> np.ndarray:
        return np.array([self.rd_f(i + k) for k in range(6)])

    def wr_i(self, i: int, v: int) -> None:
        self.ctl.out_int[i + self.off_i] = int(v)

    def wr_vec(self, i: int, v: np.ndarray) -> None:
        for k in range(6):
            self.ctl.out_double[i + k + self.off_f] = float(v[k])

    def write_async_progress(self, value: int) -> None:
        self.async_wr_count = 0 if self.async_wr_count >= 127 else self.async_wr_count + 1
        if value == 0:
            self.async_op_id = 0 if self.async_op_id >= 127 else self.async_op_id + 1
        reg = self.async_wr_count * 65536 + self.async_op_id * 16777216
        if value >= 0:
            reg += min(value, 32767) + 32768
        self.wr_i(2, reg)

    # ----- the loop -------------------------------------------------------------------------------
    def start(self) -> None:
        generation = self.ctl.start_program("rtde_control")
        if generation is not None:
            self.generation = generation
            super().start()

    def run(self) -> None:
        ctl = self.ctl
        with ctl.lock:
            self.write_async_progress(-1)
            self.wr_i(0, 1)
        executing = False
        keep_running = True
        try:
            while keep_running and ctl.program_alive(self.generation):
                with ctl.lock:
                    if ctl.hang:
                        ctl.changed.wait(TICK_S)
                        continue
                    self._watch_async()
                    cmd = self.rd_i(0)
                if cmd in REALTIME_COMMANDS:
                    keep_running = self.process(cmd)
                    self.wr_i(0, 1)
                    self.prev_cmd = cmd
                elif cmd == 0:
                    executing = False
                    self.prev_cmd = 0
                    self.wr_i(0, 1)
                else:
                    if not executing:
                        keep_running = self.process(cmd)
                    executing = True
                with ctl.lock:
                    ctl.changed.wait(TICK_S)
        except ControllerFault as e:
            ctl.log(f"runtime error in rtde_control: {e}")
        finally:
            with ctl.lock:
                if ctl.program_alive(self.generation):
                    ctl.stop_program("rtde_control terminated")

    def _watch_async(self) -> None:
        rec = self.async_record
        if rec is not None and rec.result != "running":
            self.async_record = None
            self.write_async_progress(-1)

    def _stop_async_move(self) -> None:
        if self.async_record is not None:
            self.async_record = None
            self.write_async_progress(-1)

    def _wait_motion(self, rec: MoveRecord) -> bool:
        """Block like a URScript move; False when the program was stopped meanwhile."""
        ctl = self.ctl
        with ctl.lock:
            while rec.result == "running" and ctl.program_alive(self.generation):
                ctl.changed.wait(0.05)
            return ctl.program_alive(self.generation)

    def _move(self, kind: str, linear: bool, q_or_pose: np.ndarray, target: np.ndarray) -> bool:
        """Start a move (joints for a joint move, a TCP pose for a linear one); block unless asynchronous."""
        v, a, asynchronous = self.rd_f(6), self.rd_f(7), self.rd_i(1) == 1
        ctl = self.ctl
        with ctl.lock:
            self._stop_async_move()
            start = ctl.start_move_l if linear else ctl.start_move_j
            rec = start(kind, q_or_pose, target, v, a, asynchronous)
            if asynchronous:
                self.async_record = rec
                self.write_async_progress(0)
                return True
        return self._wait_motion(rec)

    def process(self, cmd: int) -> bool:
        """Run one command; False ends the program (command 255, or the program was stopped)."""
        ctl = self.ctl
        if cmd == 255:
            ctl.log("rtde_control: stop script received")
            return False
        if cmd not in EMULATED_COMMANDS:
            if cmd != self.prev_cmd:  # real-time ids repeat every cycle while the client streams them
                ctl.log(f"command {cmd} ({SCRIPT_COMMANDS.get(cmd, 'unknown')}) is not emulated")
        elif not self._run(cmd):
            return False
        if cmd not in REALTIME_COMMANDS:
            self.wr_i(0, 2)
        return True

    def _run(self, cmd: int) -> bool:
        ctl = self.ctl
        if cmd == 1:
            q = self.rd_vec(0)
            return self._move("moveJ", False, q, q)
        if cmd == 2:
            pose = self.rd_vec(0)
            q = ctl.ik(pose)
            if q is None:
                raise ControllerFault("moveJ_IK: no inverse kinematics solution")
            return self._move("moveJ_IK", False, q, pose)
        if cmd == 3:
            pose = self.rd_vec(0)
            return self._move("moveL", True, pose, pose)
        if cmd == 4:
            q = self.rd_vec(0)
            return self._move("moveL_FK", True, ctl.tcp_pose(q), q)
        if cmd == 51:
            xd = self.rd_vec(0)
            with ctl.lock:
                self._stop_async_move()
                rec = ctl.start_speed_until_contact(xd, self.rd_f(12))
            return self._wait_motion(rec)
        if cmd in (33, 34):
            decel = self.rd_f(0)
            with ctl.lock:
                self._stop_async_move()
                ctl.stop_motion(decel)
                while ctl.motion_active() and ctl.program_alive(self.generation):
                    ctl.changed.wait(0.05)
            return ctl.program_alive(self.generation)
        with ctl.lock:
            self._query(cmd)
        return True

    def _query(self, cmd: int) -> None:
        """The commands that finish at once (the caller holds the lock)."""
        ctl = self.ctl
        if cmd == 8:
            ctl.log("zero_ftsensor (no F/T sensor in the emulator)")
        elif cmd == 17:
            ctl.payload_mass = self.rd_f(0)
            cog = [self.rd_f(1), self.rd_f(2), self.rd_f(3)]
            if any(cog):
                ctl.payload_cog = cog
            ctl.log(f"set_payload {ctl.payload_mass:g} kg cog {ctl.payload_cog}")
        elif cmd == 65:
            ctl.payload_mass = self.rd_f(0)
            ctl.payload_cog = [self.rd_f(1), self.rd_f(2), self.rd_f(3)]
            ctl.log(f"set_target_payload {ctl.payload_mass:g} kg cog {ctl.payload_cog}")
        elif cmd == 29:
            ctl.tcp_offset = self.rd_vec(0)
            ctl.log(f"set_tcp {np.round(ctl.tcp_offset, 4).tolist()}")
        elif cmd in (30, 46):
            q_near = self.rd_vec(6) if cmd == 30 else ctl.q
            q = ctl.ik(self.rd_vec(0), q_near)
            if q is None:
                raise ControllerFault("get_inverse_kin: no solution")
            self.wr_vec(0, q)
        elif cmd in (60, 61):
            q_near = self.rd_vec(6) if cmd == 61 else ctl.q
            self.wr_i(1, int(ctl.ik(self.rd_vec(0), q_near) is not None))
        elif cmd == 31:
            ctl.protective_stop("triggerProtectiveStop")
        elif cmd == 35:
            freq = self.rd_f(0)
            ctl.watchdog_register = f"input_int_register_{24 if self.off_i == 24 else 0}"
            ctl.watchdog_period = 1.0 / freq if freq > 0 else None
            ctl.watchdog_last_kick = ctl.now()
            ctl.log(f"rtde_set_watchdog({ctl.watchdog_register}, {freq:g} Hz, stop)")
        elif cmd == 36:
            q = ctl.ik(self.rd_vec(0))
            self.wr_i(1, int(q is not None and ctl.above_safety_plane(q)))
        elif cmd == 37:
            q = self.rd_vec(0)
            ok = bool(np.all(np.abs(q) <= kin.JOINT_LIMIT)) and ctl.above_safety_plane(q)
            self.wr_i(1, int(ok))
        elif cmd == 39:
            m = kin.pose_to_matrix(self.rd_vec(0)) @ kin.pose_to_matrix(self.rd_vec(6))
            self.wr_vec(0, kin.matrix_to_pose(m))
        elif cmd == 40:
            self.wr_vec(0, ctl.tcp_offset)
        elif cmd == 43:
            self.wr_vec(0, ctl.tcp_pose())
        elif cmd == 44:
            self.wr_vec(0, ctl.tcp_pose(self.rd_vec(0), self.rd_vec(6)))
        elif cmd == 47:
            self.wr_i(1, int(ctl.is_steady()))
        elif cmd == 58:
            self.wr_vec(0, kin.matrix_to_pose(kin.forward(ctl.q)))
