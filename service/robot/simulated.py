"""A light in-process simulated arm for fast sequencer tests (no sockets, no processes).

Same contract as :class:`service.robot.ur.URRobot`: the same target checks
(joint limits, envelope ``pose_check``, speed scaling), the same errors, and
fault injection (:meth:`SimulatedRobot.inject_fault`). Motion is instantaneous
by default, or takes the trapezoidal move time divided by ``time_scale``
(then :meth:`SimulatedRobot.stop` from another thread interrupts it).

Frames and units: joints in radians, ``T_base_flange`` 4x4 in metres. The
reported pose is ``FK(q)`` under the controller's kinematics (the nominal model,
or with ``arm`` and ``served_kinematics: calibrated`` the calibrated values the
simulated controller process serves); :meth:`SimulatedRobot.true_flange_pose`
gives the physical flange pose of the error model (see :mod:`service.sim.arm`):
the config's ``sim.arm`` when given (as the simulated controller process takes it),
else ``reported_error``'s, identical to the reported one with ``"none"``.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from planner.kinematics import fk
from planner.models import get_model
from service.robot.base import ProtectiveStop, Robot, RobotConnectionError, RobotError, RobotState
from service.robot.ur import SafetyLimits, check_target, move_duration_s, scaled_motion
from service.sim.arm import ErrorModel

HOME_Q = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
FAULT_KINDS = ("protective_stop", "emergency_stop", "drop_connection")


class SimulatedRobot(Robot):
    """In-process simulated UR arm.

    Parameters
    ----------
    model_name : str
        UR model, e.g. ``"ur5e"``.
    limits : SafetyLimits, optional
        Defaults to the model's joint range, 1.05 rad/s, 1.4 rad/s^2.
    q_start : array (6,), optional
        Initial joint angles [rad].
    time_scale : float
        0 = moves are instantaneous; otherwise a move takes its trapezoidal
        duration divided by ``time_scale`` of wall time.
    settle_s : float
        Default settle time of :meth:`wait_until_steady` after moves [s].
    reported_error : {"none", "realistic"}
        Error model of the reported pose against :meth:`true_flange_pose`; not used
        when ``arm`` is given.
    seed : int
        Seed of the error model (with ``arm``: of its drawn calibration residual and its
        encoder noise).
    arm : dict, optional
        The physical arm given explicitly (``sim.arm`` of the config, as
        :meth:`service.sim.arm.ErrorModel.from_spec` takes it): DH errors, joint offsets,
        joint stiffness and payload, encoder noise, the controller's kinematics.
    """

    def __init__(
        self,
        model_name: str = "ur5e",
        limits: SafetyLimits | None = None,
        q_start: np.ndarray | None = None,
        time_scale: float = 0.0,
        settle_s: float = 0.0,
        reported_error: str = "none",
        seed: int = 0,
        arm: dict | None = None,
    ) -> None:
        self.model_name = model_name
        self.model = get_model(model_name)
        self.limits = limits if limits is not None else SafetyLimits.for_model(self.model)
        self.time_scale = time_scale
        self.settle_s = settle_s
        self._rng = np.random.default_rng(seed)
        if arm is not None:
            self.errors = ErrorModel.from_spec(self.model, arm, self._rng)
        elif reported_error == "realistic":
            self.errors = ErrorModel.realistic(self.model, self._rng)
        elif reported_error == "none":
            self.errors = ErrorModel.exact(self.model)
        else:
            raise ValueError(f"unknown reported error {reported_error!r}")
        # the controller's own kinematics, which the reported poses go through (the run's
        # arm model, self.model, is what the target checks use)
        self.kinematics = self.errors.served_model or self.model
        self._q = np.array(HOME_Q if q_start is None else q_start, dtype=float)
        self._encoder_error = self.errors.encoder_error(self._rng)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.connected = False
        self.protective = False
        self.emergency = False
        self.link_down = False
        self._pending: list[tuple[str, int]] = []
        self.moves: list[np.ndarray] = []

    # ------------------------------------------------------------ test hooks

    def inject_fault(self, kind: str, at_move: int | None = None) -> None:
        """Make a fault happen now, or halfway through the ``at_move``-th move from now.

        ``protective_stop`` and ``emergency_stop`` stop the arm; ``drop_connection``
        makes every call raise :class:`RobotConnectionError` until :meth:`clear_faults`
        (a driver that could not reconnect).
        """
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
        with self._lock:
            if at_move is None:
                self._apply(kind)
            else:
                if at_move < 1:
                    raise ValueError("at_move counts moves from now and starts at 1")
                self._pending.append((kind, at_move))

    def clear_faults(self) -> None:
        """Cancel pending faults, release the emergency stop, restore the connection."""
        with self._lock:
            self._pending.clear()
            self.emergency = False
            self.link_down = False

    def true_flange_pose(self) -> np.ndarray:
        """Physical ``T_base_flange`` (4x4, m) of the error model."""
        with self._lock:
            return self.errors.true_flange(self._q + self._encoder_error)

    def _apply(self, kind: str) -> None:
        if kind == "protective_stop":
            self.protective = True
        elif kind == "emergency_stop":
            self.emergency = True
        else:
            self.link_down = True

    # ------------------------------------------------------------ Robot API

    def _require(self) -> None:
        if self.link_down:
            raise RobotConnectionError("lost the connection to the simulated robot controller")
        if not self.connected:
            raise RobotConnectionError("not connected to the simulated robot controller")

    def _raise_for_safety(self, context: str) -> None:
        if self.emergency:
            raise RobotError(
                f"{context}: the emergency stop is engaged; release it, then power the arm on "
                "and release the brakes on the teach pendant"
            )
        if self.protective:
            raise ProtectiveStop(
                f"{context}: the robot is in a protective stop; check the cell, then clear it"
            )

    def connect(self) -> None:
        if self.link_down:
            raise RobotConnectionError("cannot connect to the simulated robot controller")
        self.connected = True

    def joints(self) -> np.ndarray:
        with self._lock:
            self._require()
            return self._q.copy()

    def flange_pose(self) -> np.ndarray:
        with self._lock:
            self._require()
            return fk(self.kinematics, self._q)

    def move_joints(self, q: np.ndarray, speed_rad_s: float, accel_rad_s2: float) -> None:
        self._stop.clear()
        q = check_target(self.model, self.limits, q)
        speed, accel = scaled_motion(self.limits, speed_rad_s, accel_rad_s2)
        with self._lock:
            self._require()
            self._raise_for_safety("cannot move")
            q_from = self._q.copy()
            self.moves.append(q.copy())
            faults = [kind for kind, left in self._pending if left <= 1]
            self._pending = [(kind, left - 1) for kind, left in self._pending if left > 1]
            self._encoder_error = self.errors.encoder_error(self._rng)
        duration = move_duration_s(q_from, q, speed, accel)
        stopped_at = self._travel(q_from, q, duration, 0.5 if faults else 1.0)
        with self._lock:
            if faults:
                for kind in faults:
                    self._apply(kind)
                self._require()
                self._raise_for_safety("move interrupted")
            if stopped_at is not None:
                raise RobotError("move stopped on request before reaching its target")
        self.wait_until_steady(1.0, self.settle_s)

    def _travel(self, q0: np.ndarray, q1: np.ndarray, duration: float, upto: float) -> float | None:
        """Move along the straight joint path up to fraction ``upto``; returns where it stopped."""
        if self.time_scale > 0.0 and duration > 0.0:
            wall = duration * upto / self.time_scale
            t0 = time.monotonic()
            while True:
                f = min((time.monotonic() - t0) / wall, 1.0) * upto
                with self._lock:
                    self._q = q0 + f * (q1 - q0)
                if f >= upto:
                    break
                if self._stop.wait(min(0.005, wall)):
                    return f
        with self._lock:
            self._q = q0 + upto * (q1 - q0)
        return None

    def stop(self) -> None:
        self._stop.set()

    def wait_until_steady(self, timeout_s: float, settle_s: float) -> None:
        with self._lock:
            self._require()
            self._raise_for_safety("waiting for the arm to settle")
        if settle_s > 0.0:
            time.sleep(settle_s)

    def state(self) -> RobotState:
        with self._lock:
            if not self.connected or self.link_down:
                return RobotState(False, False, False, "DISCONNECTED", self._q.copy())
            mode = "POWER_OFF" if self.emergency else "RUNNING"
            return RobotState(True, self.protective, self.emergency, mode, self._q.copy())

    def clear_protective_stop(self) -> None:
        with self._lock:
            self._require()
            if self.emergency:
                self._raise_for_safety("cannot clear the stop")
            self.protective = False

    def close(self) -> None:
        self.connected = False
