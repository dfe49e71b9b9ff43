"""The built-in simulated cell: controller process, truth channel, simulated camera."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from service.config import CellConfig
from solver.transforms import Array

CONTROL_PORT = 30100
UR_PORTS = (30004, 29999, 30003)


class SimCellError(RuntimeError):
    """The simulated controller could not be started or answered badly."""


def sim_request(
    cmd: dict, host: str = "127.0.0.1", port: int = CONTROL_PORT, timeout_s: float = 2.0
) -> dict:
    """One request on the simulated controller's JSON control channel (loopback)."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as s:
            s.sendall((json.dumps(cmd) + "\n").encode())
            buf = b""
            while not buf.endswith(b"\n"):
                chunk = s.recv(65536)
                if not chunk:
                    break
                buf += chunk
    except OSError as e:
        raise SimCellError(f"simulated controller control channel: {e}") from None
    try:
        return json.loads(buf.decode())
    except ValueError:
        raise SimCellError(f"simulated controller sent an unreadable reply: {buf[:80]!r}") from None


def _port_open(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


class SimController:
    """Runs ``handeye sim-controller`` as a child process for the duration of a run.

    It listens on ``robot.host`` (a loopback address: 127.0.0.1, or another
    127.x.y.z so that several simulated cells can run side by side).
    """

    def __init__(self, config: CellConfig, log_path: Path | None = None):
        if config.sim is None:
            raise SimCellError("the config has no sim section: not a simulated cell")
        self.config = config
        self.host = config.robot.host
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None

    def start(self, timeout_s: float = 20.0) -> SimController:
        busy = [p for p in (*UR_PORTS, CONTROL_PORT) if _port_open(self.host, p)]
        if busy:
            raise SimCellError(
                f"ports {busy} on {self.host} are already in use: another simulated controller "
                "(or a URSim) is running; stop it first"
            )
        sim = self.config.sim
        cmd = [
            sys.executable, "-m", "service.sim",
            "--model", self.config.robot.model,
            "--time-scale", str(sim.time_scale),
            "--seed", str(sim.seed),
            "--reported-error", sim.reported_error,
            "--control-port", str(CONTROL_PORT),
            "--host", self.host,
        ]
        out = open(self.log_path, "ab") if self.log_path else subprocess.DEVNULL  # noqa: SIM115
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise SimCellError(
                    f"simulated controller exited at start-up (code {self.proc.returncode})"
                )
            if all(_port_open(self.host, p) for p in (*UR_PORTS, CONTROL_PORT)):
                self.request({"cmd": "set_joints", "q": list(self.config.robot.home_joints_rad)})
                self._apply_controller_state()
                return self
            time.sleep(0.1)
        self.stop()
        raise SimCellError(f"simulated controller did not open its ports within {timeout_s} s")

    def _apply_controller_state(self) -> None:
        """Put the controller in the state of ``sim.faults.controller`` (remote off, ...)."""
        state = self.config.sim.faults.controller
        if state is None:
            return
        wanted = state.model_dump(exclude_none=True, exclude_defaults=True)
        if wanted:
            reply = self.request({"cmd": "set_state", **wanted})
            if not reply.get("ok"):
                raise SimCellError(f"sim.faults.controller: {reply.get('error')}")

    def request(self, cmd: dict, timeout_s: float = 2.0) -> dict:
        return sim_request(cmd, host=self.host, timeout_s=timeout_s)

    def truth_T_base_flange(self) -> Array:
        """The TRUE flange pose now (not the reported one)."""
        return np.asarray(self.request({"cmd": "truth"})["T_base_flange"], dtype=float)

    def fault(self, **kwargs) -> dict:
        return self.request({"cmd": "fault", **kwargs})

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            try:
                self.request({"cmd": "shutdown"}, timeout_s=1.0)
                self.proc.wait(timeout=3)
            except (SimCellError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(timeout=5)
        self.proc = None

    def __enter__(self) -> SimController:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class FaultyCamera:
    """Wraps a simulated camera to inject the config's frame faults at given poses.

    ``arm(label)`` is called before each capture; a black or stale frame is
    served once (the sequencer's retry then gets a good one), a hidden target
    on every grab at that pose (as if it were out of view).
    """

    def __init__(self, camera, black: list[int], stale: list[int], hidden: list[int]):
        self.camera = camera
        self.intrinsics = camera.intrinsics
        self.black, self.stale, self.hidden = set(black), set(stale), set(hidden)
        self.pending: str | None = None
        self.hide = False
        self.last = None

    def arm(self, label: str) -> None:
        k = int(label.split()[-1]) if label.startswith("pose ") else None
        self.pending = "black" if k in self.black else "stale" if k in self.stale else None
        self.hide = k in self.hidden

    def grab(self):
        from dataclasses import replace

        frame = self.camera.grab()
        if self.pending == "black" or self.hide:
            level = 0 if self.pending == "black" else 100
            frame = replace(frame, image=np.full_like(frame.image, level))
            self.pending = None
        elif self.pending == "stale" and self.last is not None:
            frame = self.last
            self.pending = None
        self.last = frame
        return frame

    def close(self) -> None:
        self.camera.close()
