"""Emulation of ``ur_rtde``'s control script (``def rtde_control():``) register protocol.

The simulated controller does not interpret URScript. When the client uploads
its control program, the controller runs this emulation of the program's main
loop instead: it reads the command id from ``input_int_register_0`` (plus the
register offset the client injected), takes arguments from the input double
registers, and answers through the output registers exactly as the script does:

- ``output_int_register_0``: 1 = ready for a command, 2 = done with the command;
- ``output_int_register_1``: boolean results (``isSteady``, limit checks);
- ``output_int_register_2``: async progress word (bit 15 running, bits 16-23
  write counter, bits 24-30 operation id);
- ``output_double_register_0..5``: vector results (IK, FK, TCP offset, ...).

Main loop per control cycle: command 0 -> ``executing = False``, signal ready;
a new non-zero command while not executing -> process it (blocking commands
such as a synchronous ``moveJ`` hold the loop until they finish), then signal
done, except for 255 (stop script), which ends the program.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from service.sim.rtde_motion import Motion

if TYPE_CHECKING:
    from service.sim.controller import SimController

PROGRAM_NAME = "rtde_control"
REALTIME_COMMANDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
NO_EFFECT_COMMANDS = frozenset({7, 8, 13, 14, 15, 16, 17, 18, 19, 20, 21, 35, 42, 59, 65})
STOP_SCRIPT = 255
READY = 1
DONE = 2
PROGRAM_START_S = 0.05
"""Wall-clock time from the upload of the control program to the first
command its main loop reads. A real controller takes longer to compile the
~42 kB program; without this delay the emulation could read a command register
whose clear the client sent on the RTDE socket just before the upload (after
``stopScript()``, the stale 255 would stop the new program at once)."""

_OFFSET_RE = {
    "float": re.compile(r"# float register offset\n(\d+)"),
    "int": re.compile(r"# int register offset\n(\d+)"),
}


def is_control_program(program: str) -> bool:
    """True for the control script ``ur_rtde`` uploads."""
    return program.lstrip().startswith(f"def {PROGRAM_NAME}():")


def register_offsets(program: str) -> tuple[int, int]:
    """Integer and float register offsets injected into the control script (0 or 24)."""
    out = []
    for key in ("int", "float"):
        m = _OFFSET_RE[key].search(program)
        out.append(int(m.group(1)) if m else 0)
    return out[0], out[1]


@dataclass
class _Pending:
    """A command still holding the main loop: done when ``done(t)`` is true."""

    done: Callable[[float], bool]
    finish: Callable[[], None]


class ControlScript:
    """The running control program of one upload.

    Parameters
    ----------
    ctl : SimController
        The controller whose arm, safety state and registers the program uses.
    int_offset, float_offset : int
        Register offsets injected by the client (0, or 24 for the upper range).
    """

    def __init__(self, ctl: SimController, int_offset: int = 0, float_offset: int = 0) -> None:
        self.ctl = ctl
        self.int_offset = int_offset
        self.float_offset = float_offset
        self.executing = False
        self.pending: _Pending | None = None
        self.async_wr_count = 0
        self.async_op_id = 0
        self.async_motion: Motion | None = None
        self.stop_motion: Motion | None = None
        self.commands_processed = 0
        self.reads_from = ctl.now() + PROGRAM_START_S * ctl.time_scale
        self._write_async(-1)
        self._out_int(0, READY)

    # ------------------------------------------------------------ registers

    def _in_int(self, i: int) -> int:
        return int(self.ctl.regs[f"input_int_register_{i + self.int_offset}"])

    def _in_double(self, i: int) -> float:
        return float(self.ctl.regs[f"input_double_register_{i + self.float_offset}"])

    def _in_vector(self, i: int) -> np.ndarray:
        return np.array([self._in_double(i + k) for k in range(6)])

    def _out_int(self, i: int, value: int) -> None:
        self.ctl.write_register(f"output_int_register_{i + self.int_offset}", int(value))

    def _out_vector(self, values: np.ndarray) -> None:
        for k, v in enumerate(values):
            self.ctl.write_register(f"output_double_register_{k + self.float_offset}", float(v))

    def _write_async(self, value: int) -> None:
        self.async_wr_count = (self.async_wr_count + 1) % 128
        if value == 0:
            self.async_op_id = (self.async_op_id + 1) % 128
        word = self.async_wr_count * 65536 + self.async_op_id * 16777216
        if value >= 0:
            word += min(value, 32767) + 32768
        self._out_int(2, word)

    # ------------------------------------------------------------ main loop

    def tick(self, t: float) -> None:
        """Run the main loop up to sim time ``t`` (called on every input and sample)."""
        ctl = self.ctl
        if ctl.program is not self or t < self.reads_from:
            return
        self._advance_threads(t)
        if self.pending is not None:
            if not self.pending.done(t):
                return
            finish, self.pending = self.pending.finish, None
            finish()
            if ctl.program is not self:
                return
        cmd = self._in_int(0)
        if cmd in REALTIME_COMMANDS:
            self._process(cmd, t)
            if ctl.program is self:
                self._out_int(0, READY)
        elif cmd == 0:
            self.executing = False
            self._out_int(0, READY)
        elif not self.executing:
            self.executing = True
            self._process(cmd, t)

    def _advance_threads(self, t: float) -> None:
        motion = self.ctl.motion
        if self.async_motion is not None and (
            motion is not self.async_motion or self.async_motion.finished(t)
        ):
            self.async_motion = None
            self._write_async(-1)
        if self.stop_motion is not None and (
            motion is not self.stop_motion or self.stop_motion.finished(t)
        ):
            self.stop_motion = None
            self._write_async(-1)

    def _signal_done(self) -> None:
        delay = self.ctl.response_delay_sim()
        if delay > 0.0:
            t_ready = self.ctl.now() + delay
            self.pending = _Pending(lambda t: t >= t_ready, lambda: self._out_int(0, DONE))
        else:
            self._out_int(0, DONE)

    def _hold_until(self, motion: Motion, t: float) -> None:
        if motion.finished(t):
            self._signal_done()
            return
        self.pending = _Pending(
            lambda t: self.ctl.motion is not motion or motion.finished(t), self._signal_done
        )

    def _stop_async_move(self) -> None:
        if self.async_motion is not None:
            self.async_motion = None
            self._write_async(-1)

    # ------------------------------------------------------------- commands

    def _process(self, cmd: int, t: float) -> None:
        ctl = self.ctl
        self.commands_processed += 1
        if cmd == STOP_SCRIPT:
            ctl.end_program("stop script received")
            return
        handler = _HANDLERS.get(cmd)
        if handler is None:
            if cmd not in NO_EFFECT_COMMANDS:
                ctl.log(f"control script: command {cmd} is not emulated; acknowledged")
            if cmd not in REALTIME_COMMANDS:
                self._signal_done()
            return
        blocking = handler(self, t)
        if ctl.program is not self:
            return
        if blocking is not None:
            self._hold_until(blocking, t)
        elif cmd not in REALTIME_COMMANDS:
            self._signal_done()

    def _move(self, t: float, cmd: int) -> Motion | None:
        ctl = self.ctl
        v, a, asynchronous = self._in_double(6), self._in_double(7), self._in_int(1) == 1
        self._stop_async_move()
        target = self._in_vector(0)
        if cmd == 1:
            motion = ctl.start_movej(target, v, a, t)
        elif cmd == 2:
            q = ctl.inverse_kinematics(target, None)
            if q is None:
                ctl.runtime_error("movej: inverse kinematics failed for the target pose")
                return None
            motion = ctl.start_movej(q, v, a, t)
        elif cmd == 3:
            motion = ctl.start_movel(target, v, a, t)
        else:
            motion = ctl.start_movel(ctl.tcp_pose_of(target), v, a, t)
        if motion is None:
            return None
        if asynchronous:
            self.async_motion = motion
            self._write_async(0)
            return None
        return motion

    def _stop(self, t: float, cmd: int) -> Motion | None:
        decel, asynchronous = self._in_double(0), self._in_int(1) == 1
        stop_move = True
        if self.stop_motion is not None:
            stop_move = False
            self.stop_motion = None
            self._write_async(-1)
        if stop_move:
            self._stop_async_move()
        motion = self.ctl.stop_motion(decel, t, cartesian=cmd == 33)
        if asynchronous:
            self.stop_motion = motion
            self._write_async(0)
            return None
        return motion

    def _ik(self, t: float, cmd: int) -> None:
        ctl = self.ctl
        qnear = self._in_vector(6) if cmd in (30, 61) else None
        q = ctl.inverse_kinematics(self._in_vector(0), qnear)
        if cmd in (60, 61):
            self._out_int(1, 1 if q is not None else 0)
        elif q is None:
            ctl.runtime_error("get_inverse_kin: no solution for the pose")
        else:
            self._out_vector(q)

    def _fk(self, t: float, cmd: int) -> None:
        ctl = self.ctl
        if cmd == 43:
            self._out_vector(ctl.tcp_pose_of(ctl.actual_q(t)))
        else:
            self._out_vector(ctl.tcp_pose_of(self._in_vector(0), self._in_vector(6)))

    def _teach(self, on: bool) -> None:
        """``teach_mode()`` / ``end_teach_mode()``: freedrive while the program runs."""
        ctl = self.ctl
        with ctl.lock:
            if on:
                ctl._halt(ctl.now(), 10.0)
            ctl.freedrive = on
            ctl.log("freedrive (teach mode) " + ("on" if on else "off"))
            ctl._changed()

    def _set_watchdog(self, t: float) -> None:
        """``rtde_set_watchdog(input_int_register_<offset>, min_frequency, "stop")``."""
        from service.sim.states import Watchdog

        freq = self._in_double(0)
        if not freq > 0.0:
            self.ctl.runtime_error("rtde_set_watchdog: the minimum frequency must be positive")
            return
        register = f"input_int_register_{self.int_offset}"
        self.ctl.watchdog = Watchdog(register, float(freq), last_kick_sim=t)
        self.ctl.log(f"watchdog on {register} at {freq:g} Hz")

    def _bool_result(self, value: bool) -> None:
        self._out_int(1, 1 if value else 0)


def _h_move(cmd: int) -> Callable[[ControlScript, float], Motion | None]:
    return lambda s, t: s._move(t, cmd)


def _h_stop(cmd: int) -> Callable[[ControlScript, float], Motion | None]:
    return lambda s, t: s._stop(t, cmd)


def _h(fn: Callable[[ControlScript, float], object]) -> Callable[[ControlScript, float], None]:
    def run(s: ControlScript, t: float) -> None:
        fn(s, t)

    return run


_HANDLERS: dict[int, Callable[[ControlScript, float], Motion | None]] = {
    1: _h_move(1),
    2: _h_move(2),
    3: _h_move(3),
    4: _h_move(4),
    17: _h(lambda s, t: s.ctl.set_payload(s._in_double(0), [s._in_double(k) for k in (1, 2, 3)])),
    18: _h(lambda s, t: s._teach(True)),
    19: _h(lambda s, t: s._teach(False)),
    26: _h(lambda s, t: s.ctl.write_register(f"output_double_register_{s.float_offset}", 0.002)),
    28: _h(lambda s, t: s._out_vector(s.ctl.tcp_pose_of(s.ctl.motion.q_end))),
    29: _h(lambda s, t: s.ctl.set_tcp(s._in_vector(0))),
    30: _h(lambda s, t: s._ik(t, 30)),
    31: _h(lambda s, t: s.ctl.protective_stop("protective_stop() called by the program", t)),
    33: _h_stop(33),
    34: _h_stop(34),
    35: _h(lambda s, t: s._set_watchdog(t)),
    36: _h(
        lambda s, t: s._bool_result(s.ctl.inverse_kinematics(s._in_vector(0), None) is not None)
    ),
    37: _h(lambda s, t: s._bool_result(s.ctl.joints_within_limits(s._in_vector(0)))),
    38: _h(lambda s, t: s._out_vector(np.zeros(6))),
    39: _h(lambda s, t: s._out_vector(s.ctl.pose_trans(s._in_vector(0), s._in_vector(6)))),
    40: _h(lambda s, t: s._out_vector(s.ctl.tcp_offset)),
    43: _h(lambda s, t: s._fk(t, 43)),
    44: _h(lambda s, t: s._fk(t, 44)),
    46: _h(lambda s, t: s._ik(t, 46)),
    47: _h(lambda s, t: s._bool_result(s.ctl.is_steady(t))),
    52: _h(lambda s, t: s._teach(True)),  # freedriveMode (5.10+)
    53: _h(lambda s, t: s._teach(False)),  # endFreedriveMode
    54: _h(lambda s, t: s._out_int(1, 1 if s.ctl.freedrive else 0)),  # getFreedriveStatus
    58: _h(lambda s, t: s._out_vector(s.ctl.tcp_pose_of(s.ctl.actual_q(t), np.zeros(6)))),
    60: _h(lambda s, t: s._ik(t, 60)),
    61: _h(lambda s, t: s._ik(t, 61)),
}
