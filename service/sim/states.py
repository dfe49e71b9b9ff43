"""Controller states of the simulated UR controller that a pre-flight check must catch.

Set over the control channel (``{"cmd": "set_state", ...}``, see
:func:`apply_state`) or from a simulated cell's config (``sim.faults.controller``):

- ``remote_control`` (bool): False is the pendant's *Local* mode: the dashboard
  answers ``false`` to ``is in remote control``, scripts sent to the script
  ports are refused and so are the dashboard commands that take control;
- ``speed_slider`` (0..1]: the pendant's speed slider (``target_speed_fraction``);
  moves take ``1 / slider`` times as long (see :mod:`planner.motion`);
- ``payload_kg``, ``payload_cog_m``: the payload set in the installation;
- ``protective_stop`` (true): a protective stop now;
- ``safety_fault`` (true): safety mode FAULT, arm powered off, program stopped;
- ``teach_mode`` (bool): the pendant's freedrive button held (robot status
  bit 2); moves are refused and the arm can be pushed (``hand_guide``);
- ``foreign_program`` (str or null): a PolyScope program (e.g. ``"pick.urp"``)
  playing on the controller instead of ``rtde_control``.

Also here: the control-script watchdog (``rtde_set_watchdog`` emulation), which
stops the program, and so the arm, when the client stops writing its input
register for longer than ``1 / min_frequency`` (wall-clock seconds: the kick
rate is a property of the client process, not of simulated time).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from service.sim.controller import SimController

STATE_KEYS = (
    "remote_control", "speed_slider", "payload_kg", "payload_cog_m", "protective_stop",
    "safety_fault", "teach_mode", "foreign_program",
)  # fmt: skip
FAULT = 9


@dataclass
class Watchdog:
    """The RTDE watchdog armed by the control script (``setWatchdog``).

    Attributes
    ----------
    register : str
        The input register whose updates count as kicks.
    min_frequency_hz : float
        Kicks needed per second; after ``1 / min_frequency_hz`` wall seconds
        without one the program is stopped.
    last_kick_wall, last_kick_sim : float
        When the register was last written (monotonic wall clock, sim time).
    """

    register: str
    min_frequency_hz: float
    last_kick_wall: float = field(default_factory=time.monotonic)
    last_kick_sim: float = 0.0

    @property
    def timeout_s(self) -> float:
        return 1.0 / self.min_frequency_hz

    def expired(self, wall: float) -> bool:
        return wall - self.last_kick_wall > self.timeout_s


def apply_state(ctl: SimController, request: dict[str, Any]) -> dict[str, Any]:
    """Apply the state keys of ``request`` (others are refused); returns the new state.

    Raises
    ------
    ValueError
        For an unknown key or a value out of range (nothing is changed then).
    """
    params = {k: v for k, v in request.items() if k != "cmd"}
    unknown = sorted(set(params) - set(STATE_KEYS))
    if unknown:
        raise ValueError(f"unknown state keys {unknown}; known: {', '.join(STATE_KEYS)}")
    if "speed_slider" in params:
        f = float(params["speed_slider"])
        if not (math.isfinite(f) and 0.0 < f <= 1.0):
            raise ValueError("speed_slider must be in (0, 1]")
    if "payload_kg" in params and not 0.0 <= float(params["payload_kg"]) <= 50.0:
        raise ValueError("payload_kg must be in 0..50")
    if "payload_cog_m" in params and np.asarray(params["payload_cog_m"], float).shape != (3,):
        raise ValueError("payload_cog_m must be 3 numbers [m]")
    with ctl.lock:
        if "remote_control" in params:
            ctl.remote_control = bool(params["remote_control"])
        if "speed_slider" in params:
            ctl.speed_slider = float(params["speed_slider"])
        if "payload_kg" in params:
            ctl.payload_kg = float(params["payload_kg"])
        if "payload_cog_m" in params:
            ctl.payload_cog = [float(x) for x in params["payload_cog_m"]]
        if params.get("protective_stop"):
            ctl.protective_stop("set_state: protective stop")
        if params.get("safety_fault"):
            safety_fault(ctl, "set_state: safety fault (C204A3 joint encoder mismatch)")
        if "teach_mode" in params:
            ctl.teach_button = bool(params["teach_mode"])
            if ctl.teach_button:
                ctl._halt(ctl.now(), 10.0)
        if "foreign_program" in params:
            set_foreign_program(ctl, params["foreign_program"])
        ctl._changed()
        return state_of(ctl)


def safety_fault(ctl: SimController, reason: str) -> None:
    """Safety mode FAULT: the arm halts, powers off and the program stops."""
    with ctl.lock:
        ctl._halt(ctl.now(), 10.0)
        ctl.safety_mode = FAULT
        ctl.robot_mode = 3  # POWER_OFF
        ctl.log(f"safety fault: {reason}")
        ctl.end_program("safety fault", halt=False)


def set_foreign_program(ctl: SimController, name: Any) -> None:
    """A PolyScope program playing (``name``), or none (None)."""
    with ctl.lock:
        if name:
            ctl.end_program("replaced by a program started on the pendant")
            ctl.foreign_program = str(name)
            ctl.runtime_state = 2  # PLAYING
        else:
            ctl.foreign_program = None
            if ctl.program is None:
                ctl.runtime_state = 1  # STOPPED


def state_of(ctl: SimController) -> dict[str, Any]:
    """The settable states and what the controller recorded (uploads, TCP, payload)."""
    with ctl.lock:
        wd = ctl.watchdog
        return {
            "remote_control": ctl.remote_control,
            "speed_slider": ctl.speed_slider,
            "payload_kg": ctl.payload_kg,
            "payload_cog_m": list(ctl.payload_cog),
            "teach_mode": ctl.teach_button or ctl.freedrive,
            "teach_button": ctl.teach_button,
            "freedrive": ctl.freedrive,
            "foreign_program": ctl.foreign_program,
            "tcp_offset": [float(x) for x in ctl.tcp_offset],
            "program_uploads": ctl.program_uploads,
            "last_other_script": (ctl.last_other_script or "")[:2000],
            "tcp_sets": [list(map(float, p)) for p in ctl.tcp_sets],
            "payload_sets": [dict(p) for p in ctl.payload_sets],
            "watchdog": None if wd is None else {
                "register": wd.register, "min_frequency_hz": wd.min_frequency_hz,
            },
            "watchdog_stops": list(ctl.watchdog_stops),
            "moves": [dict(m) for m in ctl.move_log],
            "arm_time_s": float(sum(m["duration_s"] for m in ctl.move_log)),
        }


def check_watchdog(ctl: SimController, t: float) -> None:
    """Stop the program when the watchdog's register went unwritten for too long.

    The real control script runs in the controller's real-time loop, so the
    stop begins exactly one timeout after the last kick: the stop is started at
    that instant of simulated time even when this process noticed it late.
    """
    wd = ctl.watchdog
    if wd is None or ctl.program is None:
        return
    wall = time.monotonic()
    if not wd.expired(wall):
        return
    t_fire = min(t, wd.last_kick_sim + wd.timeout_s * ctl.time_scale)
    t_fire = max(t_fire, ctl.motion.t_start)
    moving = not ctl.motion.finished(t_fire)
    if moving:
        ctl.stop_motion(4.0, t_fire)
    ctl.watchdog_stops.append({
        "t_fire_s": t_fire, "last_kick_s": wd.last_kick_sim, "t_stopped_s": ctl.motion.t_end,
        "was_moving": moving,
    })  # fmt: skip
    ctl.log(f"watchdog: no kick for {wall - wd.last_kick_wall:.3f} s; program stopped")
    ctl.watchdog = None
    ctl.end_program("RTDE watchdog: the client stopped kicking", halt=False)


def kick(ctl: SimController, names: Any) -> None:
    """Record a kick when an input package writes the watchdog's register."""
    wd = ctl.watchdog
    if wd is not None and wd.register in names:
        wd.last_kick_wall = time.monotonic()
        wd.last_kick_sim = ctl.now()
