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
driver never changes the controller's TCP: it reads it (``getTCPOffset``) and
computes the flange pose from ``getActualTCPPose()``.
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
from service.robot.base import (
    ControllerNotReady,
    ProtectiveStop,
    Robot,
    RobotConnectionError,
    RobotError,
    RobotState,
)
from service.ur_codes import ROBOT_MODES

# planner.kinematics and solver.transforms (scipy) are imported where they are
# used: the spawned worker imports this module and should start fast.

PROTECTIVE_STOP_BIT = 2
EMERGENCY_STOP_BIT = 7
VIOLATION_BIT = 8
FAULT_BIT = 9
POLL_S = 0.01
STOP_DECEL_RAD_S2 = 3.0
REACHED_TOLERANCE_RAD = 1e-3
STILL_RAD_S = 5e-3
UNLOCK_WAIT_S = 8.0
BACKOFF_S = (0.3, 0.6, 1.2, 2.0)
STALE_DATA_S = 0.5
STATE_LAG_S = 0.3
KICK_S = 0.02
WATCHDOG_HZ = 4.0
IDENTITY_BUDGET_S = 3.0


def read_identity(host: str, budget_s: float,
                  kick: Callable[[], None] = lambda: None) -> dict[str, str]:
    """The controller's identity from its dashboard server, within ``budget_s`` [s].

    ``serial_number`` (``get serial number``), ``model`` (``get robot model``) and
    ``software`` (``PolyScopeVersion``), read on a dashboard connection and a
    thread of their own: a late answer never lands on another dashboard
    connection, and ``kick`` (the control watchdog's) is called every
    ``KICK_S`` while the reads wait. What is not answered by the deadline, or
    is answered with an error, is left out; this never raises.
    """
    import dashboard_client

    out: dict[str, str] = {}
    done = threading.Event()

    def read() -> None:
        try:
            d = dashboard_client.DashboardClient(host)
            d.connect(max(1, int(budget_s * 1000)))
            for key, name in (("serial_number", "getSerialNumber"), ("model", "getRobotModel"),
                              ("software", "polyscopeVersion")):
                try:
                    value = str(getattr(d, name)()).strip()
                except Exception:  # noqa: BLE001 - old controllers do not answer every command
                    continue
                if value:
                    out[key] = value
        except Exception:  # noqa: BLE001 - no dashboard connection: no identity
            pass
        finally:
            done.set()

    threading.Thread(target=read, name="ur-identity", daemon=True).start()
    deadline = time.monotonic() + budget_s
    while not done.wait(min(KICK_S, max(0.0, deadline - time.monotonic()))):
        kick()
        if time.monotonic() >= deadline:
            break
    return dict(out)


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
    """Joint speed and acceleration actually commanded: capped, speed scaled.

    This is the one place ``speed_scale`` is applied (callers pass the
    configured, unscaled speed); see :func:`planner.motion.commanded_joint_motion`.
    """
    from planner.motion import commanded_joint_motion

    try:
        return commanded_joint_motion(
            speed_rad_s, accel_rad_s2, limits.speed_scale,
            limits.max_speed_rad_s, limits.max_accel_rad_s2,
        )  # fmt: skip
    except ValueError as exc:
        raise RobotError(f"move refused: {exc}") from None


def move_duration_s(
    q_from: np.ndarray, q_to: np.ndarray, speed: float, accel: float,
    model: URModel | None = None, slider: float = 1.0,
) -> float:
    """Duration [s] of a synchronised trapezoidal joint move (:mod:`planner.motion`)."""
    from planner.motion import movej_duration_s

    return movej_duration_s(model, q_from, q_to, speed, accel, slider)


# ---------------------------------------------------------------- worker side


def _worker_main(  # pragma: no cover - runs in the worker process
    conn: Any, host: str, read_only: bool = False, watchdog_hz: float = 0.0,
    parent_pid: int | None = None,
) -> None:
    """Worker process: owns the ``ur_rtde`` interfaces, answers ``(op, args)`` requests.

    ``read_only``: only the receive interface and the dashboard are created
    (nothing is uploaded, nothing is set). Otherwise, with ``watchdog_hz`` > 0,
    the control script's watchdog is armed and kicked from this loop between
    requests, so the arm stops when this process dies or hangs. It ends when
    ``parent_pid`` (the driver's process) ends, even while ``ur_rtde`` blocks
    (:func:`service.procs.die_with_parent`).
    """
    if parent_pid is not None:
        from service.procs import die_with_parent

        die_with_parent(parent_pid)
    import dashboard_client
    import rtde_control
    import rtde_receive

    session: dict[str, Any] = {}
    fresh = {"timestamp": -1.0, "changed": time.monotonic()}
    kicks = {"armed": False, "last": 0.0}

    def require() -> tuple[Any, Any, Any]:
        c, r, d = session.get("c"), session.get("r"), session.get("d")
        if r is None:
            raise ConnectionError("not connected")
        if not r.isConnected() or (c is not None and not c.isConnected()):
            raise ConnectionError("the controller closed the connection")
        return c, r, d

    def control() -> Any:
        c, _, _ = require()
        if c is None and not read_only:
            raise ConnectionError("not connected (no control interface)")
        if c is None:
            raise RuntimeError("read-only connection: this driver never takes control")
        return c

    def status() -> dict[str, Any]:
        c, r, _ = require()
        stamp, now = r.getTimestamp(), time.monotonic()
        if stamp != fresh["timestamp"]:
            fresh["timestamp"], fresh["changed"] = stamp, now
        elif now - fresh["changed"] > STALE_DATA_S:
            raise ConnectionError(f"no data from the controller for {now - fresh['changed']:.1f} s")
        out = {
            "q": list(r.getActualQ()),
            "qd": list(r.getActualQd()),
            "pose": list(r.getActualTCPPose()),
            "safety_status_bits": int(r.getSafetyStatusBits()),
            "robot_mode": int(r.getRobotMode()),
            "slider": float(r.getTargetSpeedFraction()) * float(r.getSpeedScaling()),
        }
        if c is None:
            out.update(program_running=int(r.getRuntimeState()) == 2, async_running=False,
                       async_op_id=0)
            return out
        progress = c.getAsyncOperationProgressEx()
        out.update(program_running=bool(c.isProgramRunning()),
                   async_running=bool(progress.isAsyncOperationRunning()),
                   async_op_id=int(progress.operationId()))
        return out

    def controller_state() -> dict[str, Any]:
        _, r, d = require()
        try:
            remote = bool(d.isInRemoteControl())
        except Exception:  # noqa: BLE001 - old controllers do not answer
            remote = None
        try:
            program_state = str(d.programState()).strip()
        except Exception:  # noqa: BLE001
            program_state = ""
        return {
            "remote_control": remote,
            "robot_mode": int(r.getRobotMode()),
            "safety_mode": int(r.getSafetyMode()),
            "runtime_state": int(r.getRuntimeState()),
            "safety_status_bits": int(r.getSafetyStatusBits()),
            "robot_status_bits": int(r.getRobotStatus()),
            "program_state": program_state,
            "speed_slider": float(r.getTargetSpeedFraction()) * float(r.getSpeedScaling()),
            "payload_kg": float(r.getPayload()),
            "payload_cog_m": [float(x) for x in r.getPayloadCog()],
        }

    def identity(budget_s: float) -> dict[str, str]:
        require()
        return read_identity(host, budget_s, kick)

    def connect_receive() -> dict[str, Any]:
        session["r"] = rtde_receive.RTDEReceiveInterface(host)
        d = dashboard_client.DashboardClient(host)
        d.connect()
        session["d"] = d
        return {"state": controller_state(), "status": status()}

    def connect_control(payload: Any) -> dict[str, Any]:
        c = rtde_control.RTDEControlInterface(host)
        session["c"] = c
        require()
        tcp = [float(x) for x in c.getTCPOffset()]
        if payload is not None and not c.setPayload(float(payload[0]), list(payload[1])):
            raise RuntimeError("the controller did not accept the payload")
        arm_watchdog()
        return {"tcp_offset": tcp, "status": status()}

    def arm_watchdog() -> bool:
        if watchdog_hz <= 0.0 or session.get("c") is None:
            return False
        if not session["c"].setWatchdog(watchdog_hz):
            raise RuntimeError("the controller did not accept the watchdog")
        kicks["armed"], kicks["last"] = True, time.monotonic()
        return True

    def kick() -> None:
        c = session.get("c")
        if kicks["armed"] and c is not None and time.monotonic() - kicks["last"] >= KICK_S:
            with contextlib.suppress(Exception):
                c.kickWatchdog()
            kicks["last"] = time.monotonic()

    def set_payload(mass: float, cog: list[float]) -> bool:
        return bool(control().setPayload(float(mass), [float(x) for x in cog]))

    def reupload() -> bool:
        c = control()
        if not c.reuploadScript():
            return False
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            if c.isProgramRunning():
                arm_watchdog()
                return True
            time.sleep(0.01)
        return False

    def steady_rx() -> bool:
        _, r, _ = require()
        return float(np.max(np.abs(r.getActualQd()))) < STILL_RAD_S

    ops: dict[str, Callable[..., Any]] = {
        "connect_receive": connect_receive,
        "connect_control": connect_control,
        "controller_state": controller_state,
        "identity": identity,
        "status": status,
        "moveJ": lambda q, v, a: control().moveJ(list(q), v, a, True),
        "stopJ": lambda a: control().stopJ(a, False),
        "isSteady": lambda: control().isSteady() if session.get("c") else steady_rx(),
        "isJointsWithinSafetyLimits": lambda q: control().isJointsWithinSafetyLimits(list(q)),
        "setPayload": set_payload,
        "teachMode": lambda: control().teachMode(),
        "endTeachMode": lambda: control().endTeachMode(),
        "unlock": lambda: require()[2].unlockProtectiveStop(),
        "closeSafetyPopup": lambda: require()[2].closeSafetyPopup(),
        "reupload": reupload,
    }
    while True:
        try:
            ready = conn.poll(KICK_S)
            if not ready:
                kick()
                continue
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
        kick()
    os._exit(0)  # the parent is gone: no more kicks, the controller's watchdog stops the arm


class _Worker:
    """Parent-side handle of one worker process."""

    def __init__(self, host: str, read_only: bool = False, watchdog_hz: float = 0.0) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=_worker_main, args=(child, host, read_only, watchdog_hz, os.getpid()),
            name="ur-rtde-worker", daemon=True,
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
    read_only : bool
        Never take control: only the RTDE receive interface and the dashboard
        are used (no control program is uploaded, nothing is set); moves are
        refused. For dry runs and ``handeye check``.
    payload : (mass_kg, cog_m) or None
        Payload set for the session and the controller's previous one restored
        on :meth:`close` (None: the payload is left alone).
    watchdog_hz : float
        Minimum kick frequency of the control script's watchdog (0: none); the
        worker kicks it between requests, so the arm stops within
        ``1 / watchdog_hz`` plus its stopping time when the client dies.

    The controller's TCP is never changed: it is read at connect and the
    flange pose is computed from the reported TCP pose. Before taking control
    the controller's readiness (:mod:`service.robot.controller_state`) is read
    from the receive interface and the dashboard; any failed item refuses the
    connection with its message and fix.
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
        read_only: bool = False,
        payload: tuple[float, list[float]] | None = None,
        watchdog_hz: float = WATCHDOG_HZ,
    ) -> None:
        self.read_only = read_only
        self.payload = payload
        self.watchdog_hz = 0.0 if read_only else watchdog_hz
        self._saved_payload: tuple[float, list[float]] | None = None
        self._T_flange_tcp = np.eye(4)
        self.tcp_offset: list[float] | None = None
        self.connect_state: Any = None
        self.restore_error: str | None = None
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
        from service.robot.controller_state import (
            ControllerState,
            blocking,
            not_ready_message,
            readiness,
        )
        from solver.transforms import invert_transform, pose_to_transform

        worker = _Worker(self.host, self.read_only, self.watchdog_hz)
        try:
            got = worker.call("connect_receive", (), self.connect_timeout_s)
            state = ControllerState(**got["state"])
            st = got["status"]
            if not self.read_only:
                fails = [i for i in blocking(readiness(state)) if i.name not in ("payload", "TCP")]
                if fails:
                    raise ControllerNotReady(not_ready_message(self.host, fails))
                if self._saved_payload is None:
                    self._saved_payload = (state.payload_kg, list(state.payload_cog_m))
                got = worker.call("connect_control", (self.payload,), self.connect_timeout_s)
                self.tcp_offset = got["tcp_offset"]
                st = got["status"]
            else:
                from planner.kinematics import fk

                T_tcp = invert_transform(fk(self.model, np.asarray(st["q"]))) @ pose_to_transform(
                    st["pose"]
                )
                T_tcp[:3, 3] = np.round(T_tcp[:3, 3], 6)
                from solver.transforms import transform_to_pose

                self.tcp_offset = [float(x) for x in transform_to_pose(T_tcp)]
        except RobotError:
            worker.kill()
            raise
        state.tcp_offset = self.tcp_offset
        state.tcp_offset_read = not self.read_only
        self.connect_state = state
        self._T_flange_tcp = pose_to_transform(self.tcp_offset)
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
            except (RobotConnectionError, ControllerNotReady):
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
        bits = st["safety_status_bits"]
        if bits >> FAULT_BIT & 1 or bits >> VIOLATION_BIT & 1:
            raise RobotError(
                f"{context}: the controller reports a safety fault; read it in the pendant's "
                "log, fix it, restart safety and power the arm on"
            )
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
        """``T_base_flange`` from the reported TCP pose and the controller's own TCP."""
        from solver.transforms import invert_transform, pose_to_transform

        T_base_tcp = pose_to_transform(self._retrying(self._status)["pose"])
        return T_base_tcp @ invert_transform(self._T_flange_tcp)

    def reported_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(q, T_base_tcp, T_flange_tcp)`` from one sample of the controller.

        ``q`` [rad] and ``T_base_tcp`` (``getActualTCPPose()``, 4x4 m) come from the
        same receive sample; ``T_flange_tcp`` is the controller's TCP offset read at
        connect, or None on a read-only connection (which cannot read it).
        """
        from solver.transforms import pose_to_transform

        st = self._retrying(self._status)
        T_flange_tcp = None if self.read_only else pose_to_transform(self.tcp_offset)
        return (np.asarray(st["q"], dtype=float), pose_to_transform(st["pose"]), T_flange_tcp)

    def controller_state(self) -> Any:
        """The controller's readiness now (a ``controller_state.ControllerState``)."""
        from service.robot.controller_state import ControllerState

        state = ControllerState(**self._retrying(lambda: self._call("controller_state")))
        state.tcp_offset = self.tcp_offset
        state.tcp_offset_read = not self.read_only
        return state

    def identity(self) -> dict[str, str]:
        """The controller's own identity from the dashboard server: ``serial_number``
        (``get serial number``), ``model`` (``get robot model``, e.g. ``UR5``) and
        ``software`` (``PolyScopeVersion``), see :func:`read_identity`.

        Bounded by :data:`IDENTITY_BUDGET_S` and never retried or reconnected for:
        a command the controller does not answer in time is left out, and the
        watchdog is kept fed meanwhile, so the read never stops or slows a run.
        """
        return dict(self._call("identity", IDENTITY_BUDGET_S,
                               timeout_s=IDENTITY_BUDGET_S + self.timeout_s))

    def teach_mode(self, on: bool) -> None:
        """Freedrive on (``teachMode``) or off (``endTeachMode``)."""
        self._require_control("teach mode")
        if not self._retrying(lambda: self._call("teachMode" if on else "endTeachMode")):
            raise RobotError("the controller refused " + ("teach mode" if on else "to end it"))

    def _require_control(self, what: str) -> None:
        if self.read_only:
            raise RobotError(f"{what} refused: this connection is read-only (dry run / check)")

    def move_joints(self, q: np.ndarray, speed_rad_s: float, accel_rad_s2: float) -> None:
        self._require_control("move")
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
            if not self._status()["program_running"]:
                raise self._failure("move refused", "the control program on the robot stopped")
            raise self._failure("move refused", "the controller's safety limits exclude the target")
        st = self._status()
        op_before = st["async_op_id"]
        q_start = np.asarray(st["q"])
        if self._stop_requested.is_set():
            raise RobotError("move stopped on request before it started")
        slider = float(st.get("slider", 1.0))
        if slider < 0.01:
            raise RobotError(
                "move refused: the pendant's speed slider is at 0 %; raise it and try again"
            )
        if not self._call("moveJ", q.tolist(), speed, accel):
            raise self._failure("move not accepted", "the control program on the robot stopped")
        expected = move_duration_s(q_start, q, speed, accel, self.model, min(slider, 1.0))
        deadline = time.monotonic() + 2.0 * expected + self.timeout_s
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

    def _restore_payload(self) -> None:
        """Put back the payload the controller had before this session (best effort)."""
        if self.read_only or self.payload is None or self._saved_payload is None:
            return
        mass, cog = self._saved_payload
        try:
            st = self._status()
            deadline = time.monotonic() + STATE_LAG_S  # the receive stream may lag a clear
            while not st["safety_status_bits"] & 1 and time.monotonic() < deadline:
                time.sleep(POLL_S)
                st = self._status()
            if not st["program_running"] and st["safety_status_bits"] & 1:
                self._restart_program()
            if not self._call("setPayload", mass, cog):
                raise RobotError("the controller refused it")
        except RobotError as exc:
            self.restore_error = (
                f"the payload could not be restored to {mass:.2f} kg ({exc}); "
                "set it on the pendant"
            )

    def close(self) -> None:
        with self._lock:
            if self._worker is not None and not self._closed:
                self._restore_payload()
            self._closed = True
            if self._worker is not None:
                self._worker.close(min(self.timeout_s, 3.0))
                self._worker = None
