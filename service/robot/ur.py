"""Driver for Universal Robots arms over ``ur_rtde`` (RTDE, dashboard and script ports).

The ``ur_rtde`` client runs in a worker **process** (``multiprocessing``,
spawn) that the driver talks to through a pipe, with a timeout around every
call: ``ur_rtde`` can block forever in its handshake, holds the GIL while it
does, and its automatic reconnect crashes the process. A hung or crashed
worker is killed and replaced; the service only ever sees
:class:`RobotConnectionError`. After a connection loss the driver builds a new
worker after a short back-off and keeps trying for ``reconnect_window_s``.

Moves are sent asynchronously (``moveJ(..., asynchronous=True)``) and watched
by polling, so :meth:`URRobot.stop` can interrupt them from another thread.
Before every move the target is checked against the configured joint limits,
the configured workspace envelope (``pose_check`` on the forward kinematics of
the target) and the controller's own safety limits; after it the driver waits
until the controller reports the arm steady, plus ``settle_s``.

Frames and units: joints in radians, ``T_base_flange`` 4x4 in metres; the
driver sets a zero TCP offset so ``getActualTCPPose()`` is the flange pose.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.models import URModel, get_model
from service import procs
from service.robot.base import ProtectiveStop, Robot, RobotConnectionError, RobotError, RobotState

# planner.kinematics and solver.transforms (scipy) are imported where they are
# used: the spawned worker imports this module and should start fast.

ROBOT_MODES = {
    -1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
    4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING", 8: "UPDATING_FIRMWARE",
}  # fmt: skip
PROTECTIVE_STOP_BIT = 2
EMERGENCY_STOP_BIT = 7
POLL_S = 0.01
STOP_DECEL_RAD_S2 = 3.0
REACHED_TOLERANCE_RAD = 1e-3
STILL_RAD_S = 5e-3
UNLOCK_WAIT_S = 8.0
BACKOFF_S = (0.3, 0.6, 1.2, 2.0)
STALE_DATA_S = 0.5
STATE_LAG_S = 0.3


@dataclass
class SafetyLimits:
    """Limits the driver enforces before any motion is sent.

    Attributes
    ----------
    q_min, q_max : ndarray (6,)
        Allowed joint range [rad] (may be tighter than the controller's).
    max_speed_rad_s : float
        Joint speed cap [rad/s] applied to every move.
    max_accel_rad_s2 : float
        Joint acceleration cap [rad/s^2].
    speed_scale : float
        Factor in (0, 1] applied to the (capped) speed of every move.
    pose_check : callable, optional
        ``pose_check(T_base_flange) -> reason or None``; a reason refuses the
        target (e.g. it leaves the configured workspace envelope).
    """

    q_min: np.ndarray
    q_max: np.ndarray
    max_speed_rad_s: float
    max_accel_rad_s2: float
    speed_scale: float = 1.0
    pose_check: Callable[[np.ndarray], str | None] | None = None

    def __post_init__(self) -> None:
        self.q_min = np.asarray(self.q_min, dtype=float).reshape(6)
        self.q_max = np.asarray(self.q_max, dtype=float).reshape(6)
        if np.any(self.q_min > self.q_max):
            raise ValueError("every q_min must be <= q_max")
        if not 0.0 < self.speed_scale <= 1.0:
            raise ValueError("speed_scale must be in (0, 1]")
        if self.max_speed_rad_s <= 0.0 or self.max_accel_rad_s2 <= 0.0:
            raise ValueError("max_speed_rad_s and max_accel_rad_s2 must be positive")

    @classmethod
    def for_model(
        cls,
        model: URModel,
        max_speed_rad_s: float = 1.05,
        max_accel_rad_s2: float = 1.4,
        speed_scale: float = 1.0,
        pose_check: Callable[[np.ndarray], str | None] | None = None,
    ) -> SafetyLimits:
        """Limits with the model's joint range (unlimited joints capped at ±2π)."""
        lo = np.maximum(np.asarray(model.q_min, dtype=float), -2.0 * math.pi)
        hi = np.minimum(np.asarray(model.q_max, dtype=float), 2.0 * math.pi)
        return cls(lo, hi, max_speed_rad_s, max_accel_rad_s2, speed_scale, pose_check)


def check_target(model: URModel, limits: SafetyLimits, q: np.ndarray) -> np.ndarray:
    """Validate a joint target against ``limits``; returns it as a float array.

    Raises
    ------
    RobotError
        With the reason the target is refused (nothing is sent to the robot).
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise RobotError("move refused: the target must be 6 finite joint angles")
    outside = [
        f"joint {j + 1} at {math.degrees(q[j]):.1f} deg "
        f"(allowed {math.degrees(limits.q_min[j]):.1f}..{math.degrees(limits.q_max[j]):.1f})"
        for j in range(6)
        if not limits.q_min[j] <= q[j] <= limits.q_max[j]
    ]
    if outside:
        raise RobotError("move refused: target outside the joint limits: " + "; ".join(outside))
    if limits.pose_check is not None:
        from planner.kinematics import fk

        reason = limits.pose_check(fk(model, q))
        if reason:
            raise RobotError(f"move refused: {reason}")
    return q


def scaled_motion(
    limits: SafetyLimits, speed_rad_s: float, accel_rad_s2: float
) -> tuple[float, float]:
    """Joint speed and acceleration actually commanded: capped, speed scaled."""
    if not (speed_rad_s > 0.0 and accel_rad_s2 > 0.0):
        raise RobotError("move refused: speed and acceleration must be positive")
    speed = min(speed_rad_s, limits.max_speed_rad_s) * limits.speed_scale
    return speed, min(accel_rad_s2, limits.max_accel_rad_s2)


def move_duration_s(q_from: np.ndarray, q_to: np.ndarray, speed: float, accel: float) -> float:
    """Duration [s] of a synchronised trapezoidal joint move (leading joint)."""
    d = float(np.max(np.abs(np.asarray(q_to) - np.asarray(q_from))))
    if d >= speed * speed / accel:
        return d / speed + speed / accel
    return 2.0 * math.sqrt(d / accel)


# ---------------------------------------------------------------- worker side


def _worker_main(
    conn: Any, host: str, parent_pid: int | None = None
) -> None:  # pragma: no cover - runs in the worker process
    """Worker process: owns the ``ur_rtde`` interfaces, answers ``(op, args)`` requests.

    It ends when ``parent_pid`` (the driver's process) ends, even while
    ``ur_rtde`` blocks (:func:`service.procs.die_with_parent`).
    """
    if parent_pid is not None:
        from service.procs import die_with_parent

        die_with_parent(parent_pid)
    import dashboard_client
    import rtde_control
    import rtde_receive

    session: dict[str, Any] = {}
    fresh = {"timestamp": -1.0, "changed": time.monotonic()}

    def require() -> tuple[Any, Any, Any]:
        c, r, d = session.get("c"), session.get("r"), session.get("d")
        if c is None or r is None:
            raise ConnectionError("not connected")
        if not (c.isConnected() and r.isConnected()):
            raise ConnectionError("the controller closed the connection")
        return c, r, d

    def status() -> dict[str, Any]:
        c, r, _ = require()
        stamp, now = r.getTimestamp(), time.monotonic()
        if stamp != fresh["timestamp"]:
            fresh["timestamp"], fresh["changed"] = stamp, now
        elif now - fresh["changed"] > STALE_DATA_S:
            raise ConnectionError(f"no data from the controller for {now - fresh['changed']:.1f} s")
        progress = c.getAsyncOperationProgressEx()
        return {
            "q": list(r.getActualQ()),
            "qd": list(r.getActualQd()),
            "pose": list(r.getActualTCPPose()),
            "safety_status_bits": int(r.getSafetyStatusBits()),
            "robot_mode": int(r.getRobotMode()),
            "program_running": bool(c.isProgramRunning()),
            "async_running": bool(progress.isAsyncOperationRunning()),
            "async_op_id": int(progress.operationId()),
        }

    def connect() -> dict[str, Any]:
        session["r"] = rtde_receive.RTDEReceiveInterface(host)
        session["c"] = rtde_control.RTDEControlInterface(host)
        d = dashboard_client.DashboardClient(host)
        d.connect()
        session["d"] = d
        c, _, _ = require()
        if not c.setTcp([0.0] * 6):
            raise RuntimeError("the controller did not accept a zero TCP offset")
        return status()

    def reupload() -> bool:
        c, _, _ = require()
        if not c.reuploadScript():
            return False
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            if c.isProgramRunning():
                return True
            time.sleep(0.01)
        return False

    ops: dict[str, Callable[..., Any]] = {
        "connect": connect,
        "status": status,
        "moveJ": lambda q, v, a: require()[0].moveJ(list(q), v, a, True),
        "stopJ": lambda a: require()[0].stopJ(a, False),
        "isSteady": lambda: require()[0].isSteady(),
        "isJointsWithinSafetyLimits": lambda q: require()[0].isJointsWithinSafetyLimits(list(q)),
        "unlock": lambda: require()[2].unlockProtectiveStop(),
        "closeSafetyPopup": lambda: require()[2].closeSafetyPopup(),
        "reupload": reupload,
    }
    while True:
        try:
            op, args = conn.recv()
        except (EOFError, OSError):
            break
        if op == "close":
            conn.send(("ok", None))
            conn.close()
            os._exit(0)  # the OS closes the sockets; ur_rtde's disconnect() only sleeps
        try:
            conn.send(("ok", ops[op](*args)))
        except ConnectionError as exc:
            conn.send(("connection", str(exc)))
        except Exception as exc:  # noqa: BLE001 - every failure goes back to the driver
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class _Worker:
    """Parent-side handle of one worker process."""

    def __init__(self, host: str) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=_worker_main, args=(child, host, os.getpid()), name="ur-rtde-worker",
            daemon=True,
        )
        self.process.start()
        child.close()
        procs.track(self.process.pid, "ur-rtde-worker")

    def call(self, op: str, args: tuple[Any, ...], timeout_s: float) -> Any:
        try:
            self.conn.send((op, args))
            if not self.conn.poll(timeout_s):
                raise RobotConnectionError(
                    f"the robot controller did not answer within {timeout_s:.1f} s ({op})"
                )
            kind, value = self.conn.recv()
        except (EOFError, OSError, BrokenPipeError) as exc:
            self.process.join(0.2)
            code = self.process.exitcode
            raise RobotConnectionError(
                f"the ur_rtde client process ended unexpectedly (exit code {code}) during {op}"
            ) from exc
        if kind == "ok":
            return value
        if kind == "connection":
            raise RobotConnectionError(f"lost the connection to the robot controller: {value}")
        raise RobotError(value)

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(2.0)
        self.conn.close()
        procs.untrack(self.process.pid)

    def close(self, timeout_s: float) -> None:
        with contextlib.suppress(RobotError):
            if self.process.is_alive():
                self.call("close", (), timeout_s)
        self.process.join(timeout_s)
        self.kill()


# ---------------------------------------------------------------- driver


class URRobot(Robot):
    """A UR arm driven through ``ur_rtde`` in a supervised worker process.

    Parameters
    ----------
    host : str
        Controller address (``ur_rtde`` always uses UR's default ports).
    model_name : str
        UR model of the arm, e.g. ``"ur5e"`` (kinematics for the envelope check).
    limits : SafetyLimits
        Limits enforced before every move.
    timeout_s : float
        Longest wait for any single controller request [s].
    settle_s : float
        Extra wait after the controller reports the arm steady [s].
    reconnect_window_s : float
        How long to keep trying to reconnect after a connection loss [s].
    connect_timeout_s : float, optional
        Longest wait for one connection attempt (it uploads and starts the
        control program) [s]; default ``2 * timeout_s + 5``.
    """

    def __init__(
        self,
        host: str,
        model_name: str,
        limits: SafetyLimits,
        timeout_s: float = 5.0,
        settle_s: float = 0.2,
        reconnect_window_s: float = 10.0,
        connect_timeout_s: float | None = None,
    ) -> None:
        self.host = host
        self.model_name = model_name
        self.model = get_model(model_name)
        self.limits = limits
        self.timeout_s = timeout_s
        self.settle_s = settle_s
        self.reconnect_window_s = reconnect_window_s
        self.connect_timeout_s = (
            2.0 * timeout_s + 5.0 if connect_timeout_s is None else connect_timeout_s
        )
        self.reconnects = 0
        self._worker: _Worker | None = None
        self._lock = threading.RLock()
        self._stop_requested = threading.Event()
        self._last_q: np.ndarray | None = None
        self._closed = False
        self._reconnecting = False

    # ------------------------------------------------------------ plumbing

    def __enter__(self) -> URRobot:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _drop_worker(self) -> None:
        if self._worker is not None:
            self._worker.kill()
            self._worker = None

    def _call(self, op: str, *args: Any, timeout_s: float | None = None) -> Any:
        """One worker request; a connection failure kills the worker and is re-raised."""
        with self._lock:
            if self._worker is None:
                raise RobotConnectionError(f"not connected to the robot controller at {self.host}")
            try:
                return self._worker.call(
                    op, args, self.timeout_s if timeout_s is None else timeout_s
                )
            except RobotConnectionError:
                self._drop_worker()
                raise

    def _connect_once(self) -> None:
        worker = _Worker(self.host)
        try:
            st = worker.call("connect", (), self.connect_timeout_s)
        except RobotError:
            worker.kill()
            raise
        self._worker = worker
        self._last_q = np.asarray(st["q"])

    def connect(self) -> None:
        """Connect (first attempt errors are raised as they are, no retry)."""
        with self._lock:
            if self._closed:
                raise RobotError("the robot driver was closed")
            if self._worker is not None:
                return
            try:
                self._connect_once()
            except RobotConnectionError:
                raise
            except RobotError as exc:
                raise RobotConnectionError(
                    f"cannot connect to the robot controller at {self.host}: {exc}"
                ) from exc

    def _reconnect(self, cause: Exception) -> None:
        """Rebuild the worker after a connection loss, retrying for ``reconnect_window_s``."""
        with self._lock:
            self._reconnecting = True
            try:
                self._drop_worker()
                deadline = time.monotonic() + self.reconnect_window_s
                last: Exception = cause
                attempt = 0
                while not self._closed:
                    time.sleep(BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)])
                    attempt += 1
                    try:
                        self._connect_once()
                        self.reconnects += 1
                        return
                    except RobotError as exc:
                        last = exc
                    if time.monotonic() >= deadline:
                        break
                if self._closed:
                    raise RobotError("the robot driver was closed")
                raise RobotConnectionError(
                    f"lost the connection to the robot controller at {self.host} and could "
                    f"not reconnect within {self.reconnect_window_s:.0f} s: {last}"
                ) from cause
            finally:
                self._reconnecting = False

    def _ensure(self) -> None:
        if self._worker is None:
            if self._closed:
                raise RobotError("the robot driver was closed")
            self._reconnect(RobotConnectionError("not connected"))

    def _retrying(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn``; after a connection loss reconnect once and run it again."""
        self._ensure()
        try:
            return fn()
        except RobotConnectionError as exc:
            self._reconnect(exc)
            return fn()

    def _status(self) -> dict[str, Any]:
        st = self._call("status")
        self._last_q = np.asarray(st["q"])
        return st

    @staticmethod
    def _stops(st: dict[str, Any]) -> tuple[bool, bool]:
        bits = st["safety_status_bits"]
        return bool(bits >> PROTECTIVE_STOP_BIT & 1), bool(bits >> EMERGENCY_STOP_BIT & 1)

    def _raise_for_safety(self, st: dict[str, Any], context: str) -> None:
        protective, emergency = self._stops(st)
        if emergency:
            raise RobotError(
                f"{context}: the emergency stop is engaged; release it, then power the arm on "
                "and release the brakes on the teach pendant"
            )
        if protective:
            raise ProtectiveStop(
                f"{context}: the robot is in a protective stop; check the cell, then clear it"
            )
        if ROBOT_MODES.get(st["robot_mode"]) != "RUNNING":
            mode = ROBOT_MODES.get(st["robot_mode"], str(st["robot_mode"]))
            raise RobotError(f"{context}: the arm is not ready (robot mode {mode})")

    # ------------------------------------------------------------ Robot API

    def joints(self) -> np.ndarray:
        return np.asarray(self._retrying(self._status)["q"], dtype=float)

    def flange_pose(self) -> np.ndarray:
        from solver.transforms import pose_to_transform

        return pose_to_transform(self._retrying(self._status)["pose"])

    def move_joints(self, q: np.ndarray, speed_rad_s: float, accel_rad_s2: float) -> None:
        self._stop_requested.clear()
        q = check_target(self.model, self.limits, q)
        speed, accel = scaled_motion(self.limits, speed_rad_s, accel_rad_s2)
        self._retrying(lambda: self._move(q, speed, accel))

    def _failure(self, context: str, fallback: str) -> RobotError:
        """Why a controller request failed: a safety stop if the state shows one soon.

        The receive stream can lag the control connection by a few cycles, so
        the state is watched for ``STATE_LAG_S`` before ``fallback`` is assumed.
        """
        self._settled_safety(context)
        return RobotError(f"{context}: {fallback}")

    def _move(self, q: np.ndarray, speed: float, accel: float) -> None:
        st = self._status()
        self._raise_for_safety(st, "cannot move")
        if not st["program_running"]:
            self._settled_safety("cannot move")
            self._restart_program()
        if not self._call("isJointsWithinSafetyLimits", q.tolist()):
            raise self._failure("move refused", "the controller's safety limits exclude the target")
        st = self._status()
        op_before = st["async_op_id"]
        q_start = np.asarray(st["q"])
        if self._stop_requested.is_set():
            raise RobotError("move stopped on request before it started")
        if not self._call("moveJ", q.tolist(), speed, accel):
            raise self._failure("move not accepted", "the control program on the robot stopped")
        deadline = (
            time.monotonic() + 2.0 * move_duration_s(q_start, q, speed, accel) + self.timeout_s
        )
        while True:
            time.sleep(POLL_S)
            st = self._status()
            self._raise_for_safety(st, "move interrupted")
            if not st["program_running"]:
                raise self._failure("move interrupted", "the control program on the robot stopped")
            if st["async_op_id"] != op_before and not st["async_running"]:
                break
            if time.monotonic() > deadline:
                self._call("stopJ", STOP_DECEL_RAD_S2)
                raise RobotError("move did not finish in time; the arm was stopped")
        if self._stop_requested.is_set():
            raise RobotError("move stopped on request before reaching its target")
        self._wait_steady(self.timeout_s, self.settle_s, target=q)

    def stop(self) -> None:
        self._stop_requested.set()
        if self._worker is None or self._reconnecting:
            return
        with contextlib.suppress(RobotConnectionError):
            self._call("stopJ", STOP_DECEL_RAD_S2)

    def wait_until_steady(self, timeout_s: float, settle_s: float) -> None:
        self._retrying(lambda: self._wait_steady(timeout_s, settle_s))

    def _wait_steady(
        self, timeout_s: float, settle_s: float, target: np.ndarray | None = None
    ) -> None:
        """Wait for ``isSteady``, then for received joint data at rest (and at ``target``)."""
        deadline = time.monotonic() + timeout_s
        while not self._call("isSteady"):
            st = self._status()
            self._raise_for_safety(st, "waiting for the arm to settle")
            if time.monotonic() > deadline:
                raise RobotError(f"the arm did not come to rest within {timeout_s:.1f} s")
            time.sleep(POLL_S)
        while True:
            st = self._status()
            self._raise_for_safety(st, "waiting for the arm to settle")
            still = float(np.max(np.abs(st["qd"]))) < STILL_RAD_S
            error = 0.0 if target is None else float(np.max(np.abs(np.asarray(st["q"]) - target)))
            if still and error <= REACHED_TOLERANCE_RAD:
                break
            if time.monotonic() > deadline:
                if still:
                    raise RobotError(
                        f"move ended {math.degrees(error):.2f} deg short of its target"
                    )
                raise RobotError(f"the arm did not come to rest within {timeout_s:.1f} s")
            time.sleep(POLL_S)
        time.sleep(settle_s)

    def state(self) -> RobotState:
        if self._reconnecting:
            return RobotState(False, False, False, "DISCONNECTED", self._last_q)
        with self._lock:
            if self._worker is None:
                return RobotState(False, False, False, "DISCONNECTED", self._last_q)
            try:
                st = self._status()
            except RobotError:
                return RobotState(False, False, False, "DISCONNECTED", self._last_q)
        protective, emergency = self._stops(st)
        mode = ROBOT_MODES.get(st["robot_mode"], str(st["robot_mode"]))
        return RobotState(True, protective, emergency, mode, np.asarray(st["q"]))

    def clear_protective_stop(self) -> None:
        self._retrying(self._clear_protective_stop)

    def _clear_protective_stop(self) -> None:
        st = self._status()
        protective, emergency = self._stops(st)
        if emergency:
            self._raise_for_safety(st, "cannot clear the stop")
        if protective:
            deadline = time.monotonic() + UNLOCK_WAIT_S
            while True:
                try:
                    self._call("unlock")
                    break
                except RobotConnectionError:
                    raise
                except RobotError as exc:
                    if time.monotonic() > deadline:
                        raise RobotError(
                            f"the controller refused to release the protective stop: {exc}"
                        ) from exc
                    time.sleep(0.25)
            self._call("closeSafetyPopup")
        deadline = time.monotonic() + STATE_LAG_S
        while True:
            st = self._status()
            try:
                self._raise_for_safety(st, "cannot clear the stop")
                break
            except RobotError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(POLL_S)
        if not st["program_running"]:
            self._restart_program()

    def _settled_safety(self, context: str) -> dict[str, Any]:
        """State after ``STATE_LAG_S``, raising for any safety stop seen meanwhile."""
        deadline = time.monotonic() + STATE_LAG_S
        while True:
            st = self._status()
            self._raise_for_safety(st, context)
            if time.monotonic() > deadline:
                return st
            time.sleep(POLL_S)

    def _restart_program(self) -> None:
        if not self._call("reupload", timeout_s=self.timeout_s + 6.0):
            raise self._failure(
                "cannot restart the control program", "the controller did not start it"
            )

    def close(self) -> None:
        with self._lock:
            self._closed = True
            if self._worker is not None:
                self._worker.close(min(self.timeout_s, 3.0))
                self._worker = None
