"""When the service dies mid-move, the control script's watchdog stops the arm.

Real parts: a "service" subprocess drives the simulated controller through
URRobot (the real ``ur_rtde`` 1.6.5 client in its worker process) and is killed
with SIGKILL mid-move; the simulated controller's control-script emulation must
stop the arm within 0.5 s (its own simulated clock, time scale 1) of the
missed kicks, short of the target.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from service.robot.ur import WATCHDOG_HZ
from tests.service import sim_fixtures

pytestmark = [pytest.mark.timeout(120), pytest.mark.usefixtures("hard_timeout")]
hard_timeout = sim_fixtures.hard_timeout

ROOT = Path(__file__).resolve().parents[2]
HOME = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]
TARGET = [-2.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]

SERVICE = """
import sys, time
import numpy as np
from planner.models import get_model
from service.robot.ur import SafetyLimits, URRobot

if __name__ == "__main__":
    robot = URRobot({host!r}, "ur5e", SafetyLimits.for_model(get_model("ur5e")), timeout_s=3.0)
    robot.connect()
    print("worker", robot._worker.process.pid, flush=True)
    robot.move_joints(np.array({target!r}), 0.5, 1.4)
    print("finished", flush=True)
"""


def _wait(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return False


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_killing_the_service_mid_move_stops_the_arm_within_half_a_second(tmp_path):
    sim = sim_fixtures.start_sim_controller(tmp_path, time_scale=1.0)
    service = None
    try:
        sim.set_joints(HOME)
        code = textwrap.dedent(SERVICE.format(host=sim.host, target=TARGET))
        service = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, text=True,
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
        line = service.stdout.readline()
        assert line.startswith("worker"), line + service.stdout.read()
        worker_pid = int(line.split()[1])
        assert _wait(lambda: sim.truth()["moving"], 20.0), "the move never started"
        assert sim.request("state")["watchdog"]["min_frequency_hz"] == WATCHDOG_HZ
        time.sleep(0.3)
        service.send_signal(signal.SIGKILL)
        service.wait(5.0)
        assert _wait(lambda: not sim.truth()["moving"], 10.0), "the arm kept moving"
        assert _wait(lambda: not _alive(worker_pid), 10.0), "the ur_rtde worker outlived it"
        state = sim.request("state")
        truth = sim.truth()
    finally:
        if service is not None and service.poll() is None:
            service.kill()
        sim.stop()
    stop = state["watchdog_stops"][-1]
    assert stop["was_moving"]
    assert stop["t_stopped_s"] - stop["t_fire_s"] <= 0.5
    assert stop["t_fire_s"] - stop["last_kick_s"] <= 1.0 / WATCHDOG_HZ + 1e-6
    assert np.max(np.abs(np.array(truth["q"]) - TARGET)) > 0.3
