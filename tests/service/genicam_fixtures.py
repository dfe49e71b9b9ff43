"""Aravis' fake GigE Vision camera (``arv-fake-gv-camera-0.8``) as a fixture.

The fake camera speaks the real GVCP/GVSP protocol but can only listen on an
interface address, so it uses 127.0.0.1 and GigE Vision's fixed GVCP port
3956: a lock file makes test sessions running at the same time take turns.
"""

from __future__ import annotations

import fcntl
import os
import random
import signal
import string
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.system_parts import missing, require_program

ADDRESS = "127.0.0.1"
LOCK = Path("/tmp/handeye-fake-gv-camera.lock")
START_TIMEOUT_S = 20.0


def aravis():
    """The Aravis module through PyGObject; skip (fail under CI) without it."""
    try:
        import gi

        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis
    except (ImportError, ValueError) as e:
        missing(f"Aravis through PyGObject is not available ({e}; Debian gir1.2-aravis-0.8 "
                "and PyGObject in .venv)")
    return Aravis


def _all_threads_stopped(pid: int) -> bool:
    """Whether every thread of process ``pid`` is in state T (stopped), from /proc."""
    states = []
    for stat in Path(f"/proc/{pid}/task").glob("*/stat"):
        try:
            states.append(stat.read_text().rsplit(")", 1)[1].split()[0])
        except (OSError, IndexError):
            continue  # a thread that just ended
    return bool(states) and all(state in ("T", "t") for state in states)


@dataclass
class FakeGigECamera:
    """A running fake camera process; ``serial`` is random per session."""

    program: str
    serial: str
    log_path: Path
    process: subprocess.Popen | None = None

    @property
    def device_id(self) -> str:
        return f"Aravis-Fake-{self.serial}"

    def start(self) -> None:
        log = self.log_path.open("ab")
        self.process = subprocess.Popen(
            [self.program, "-i", ADDRESS, "-s", self.serial], stdout=log,
            stderr=subprocess.STDOUT,
        )
        Aravis = aravis()
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if self.process.poll() is not None:
                raise RuntimeError(f"fake camera exited: {self.log_path.read_text()[-500:]}")
            try:
                cam = Aravis.Camera.new(ADDRESS)
                if cam.get_device_serial_number() == self.serial:
                    del cam
                    return
            except Exception:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("fake camera did not answer on 127.0.0.1 within 20 s")
            time.sleep(0.2)

    def pause(self) -> None:
        """SIGSTOP: the camera stops answering, as after a cable pull.

        Returns once every thread of the process is stopped: the signal is
        delivered asynchronously, and a thread still running could answer one
        more trigger.
        """
        os.kill(self.process.pid, signal.SIGSTOP)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not _all_threads_stopped(self.process.pid):
            if time.monotonic() > deadline:
                raise RuntimeError("the fake camera did not stop on SIGSTOP within 20 s")
            time.sleep(0.001)

    def resume(self) -> None:
        os.kill(self.process.pid, signal.SIGCONT)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            os.kill(self.process.pid, signal.SIGCONT)
            self.process.terminate()
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)
        self.process = None


@pytest.fixture(scope="module")
def fake_gige_camera(tmp_path_factory) -> Iterator[FakeGigECamera]:
    """The fake GigE Vision camera on 127.0.0.1, exclusively for this module."""
    program = require_program("arv-fake-gv-camera-0.8", "aravis-tools")
    aravis()
    serial = "HE" + "".join(random.choices(string.digits, k=6))
    log_path = tmp_path_factory.mktemp("fake-gv") / "fake-gv-camera.log"
    with LOCK.open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        cam = FakeGigECamera(program, serial, log_path)
        try:
            cam.start()
            yield cam
        finally:
            cam.stop()
