"""The controller's TCP is never changed; the run's payload is set and the old one restored.

Real parts: the ``ur_rtde`` 1.6.5 client (URRobot's worker) against the
simulated controller over TCP; the simulated controller records every TCP and
payload it was given.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from planner.kinematics import fk, pose_error
from planner.models import get_model
from service.config import load_config
from service.robot.base import RobotError
from service.robot.ur import SafetyLimits, URRobot
from service.run import runner
from service.run.simcell import SimController
from tests.service import sim_fixtures
from tests.service.sim_fixtures import SimControllerProcess, run_client

pytestmark = [pytest.mark.timeout(120), pytest.mark.usefixtures("hard_timeout")]
hard_timeout = sim_fixtures.hard_timeout

ROOT = Path(__file__).resolve().parents[2]
MODEL = get_model("ur5e")
HOME = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
TOOL_TCP = [0.0, 0.0, 0.15, 0.0, 0.0, 0.3]


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimControllerProcess]:
    controller = sim_fixtures.start_sim_controller(
        tmp_path_factory.mktemp("tcp"), time_scale=20.0, reported_error="none"
    )
    try:
        yield controller
    finally:
        controller.stop()


def _prepare(sim: SimControllerProcess, mass: float = 2.5, cog=(0.0, 0.01, 0.04)) -> None:
    """A cell whose integrator set a tool TCP and the gripper's payload on the pendant."""
    sim.reset()
    sim.set_joints(HOME)
    run_client(sim.host, f"""
c = rtde_control.RTDEControlInterface(HOST)
assert c.setTcp({TOOL_TCP!r})
c.stopScript()
""")
    sim.request("set_state", payload_kg=mass, payload_cog_m=list(cog))


def _robot(sim: SimControllerProcess, **kw) -> URRobot:
    return URRobot(sim.host, "ur5e", SafetyLimits.for_model(MODEL), timeout_s=2.0, settle_s=0.0,
                   watchdog_hz=1.0, **kw)  # fmt: skip


def test_the_driver_keeps_the_controllers_tcp_and_reports_the_flange(sim):
    _prepare(sim)
    tcp_sets_before = len(sim.request("state")["tcp_sets"])
    robot = _robot(sim)
    robot.connect()
    try:
        q = HOME + np.array([0.2, 0.1, -0.1, 0.0, 0.2, 0.3])
        robot.move_joints(q, 1.0, 1.4)
        T = robot.flange_pose()
    finally:
        robot.close()
    state = sim.request("state")
    assert len(state["tcp_sets"]) == tcp_sets_before
    assert np.allclose(state["tcp_offset"], TOOL_TCP)
    assert robot.tcp_offset == pytest.approx(TOOL_TCP)
    mm, rad = pose_error(T, fk(MODEL, q))
    assert mm < 1e-6 and rad < 1e-6


def test_a_read_only_driver_infers_the_tcp_and_reports_the_flange(sim):
    _prepare(sim)
    robot = _robot(sim, read_only=True)
    robot.connect()
    try:
        T = robot.flange_pose()
    finally:
        robot.close()
    assert robot.tcp_offset == pytest.approx(TOOL_TCP, abs=1e-6)
    mm, rad = pose_error(T, fk(MODEL, HOME))
    assert mm < 1e-3 and rad < 1e-6


def test_the_payload_is_set_for_the_session_and_restored_at_close(sim):
    _prepare(sim, mass=2.5, cog=(0.0, 0.01, 0.04))
    robot = _robot(sim, payload=(0.8, [0.0, 0.0, 0.03]))
    robot.connect()
    try:
        during = sim.request("state")
    finally:
        robot.close()
    after = sim.request("state")
    assert during["payload_kg"] == pytest.approx(0.8)
    assert during["payload_cog_m"] == pytest.approx([0.0, 0.0, 0.03])
    assert after["payload_kg"] == pytest.approx(2.5)
    assert after["payload_cog_m"] == pytest.approx([0.0, 0.01, 0.04])
    assert robot.restore_error is None


def test_the_payload_is_restored_after_a_failed_move(sim):
    _prepare(sim, mass=2.5)
    robot = _robot(sim, payload=(0.8, [0.0, 0.0, 0.03]))
    robot.connect()
    try:
        sim.fault("protective_stop", at_move=1)
        with pytest.raises(RobotError):
            robot.move_joints(HOME + np.array([0.5, 0, 0, 0, 0, 0]), 1.0, 1.4)
        sim.reset()  # the operator clears the stop; the driver restarts its program to restore
    finally:
        robot.close()
    assert sim.request("state")["payload_kg"] == pytest.approx(2.5), robot.restore_error
    assert robot.restore_error is None


def test_a_failed_run_restores_the_payload_and_leaves_the_tcp(tmp_path, monkeypatch):
    recorded: dict = {}

    class RecordingSim(SimController):
        def start(self, timeout_s: float = 20.0):
            super().start(timeout_s)
            self.request({"cmd": "set_state", "payload_kg": 2.5, "payload_cog_m": [0, 0, 0.02]})
            return self

        def stop(self) -> None:
            if self.proc is not None and self.proc.poll() is None:
                recorded["state"] = self.request({"cmd": "state"})
            super().stop()

    monkeypatch.setattr(runner, "SimController", RecordingSim)
    cfg = load_config(ROOT / "configs" / "sim.yaml")
    cfg.robot.host = sim_fixtures.free_loopback_host()
    cfg.robot.payload_kg = 0.8
    cfg.robot.payload_cog_m = [0.0, 0.0, 0.03]
    cfg.output.dir = str(tmp_path)

    def on_event(ev) -> None:  # anything that breaks mid-run fails the run
        if ev.kind == "pose" and ev.data.get("pose") == 2:
            raise RuntimeError("the operator display crashed")

    outcome = runner.run_calibration(cfg, "", runner.RunOptions(n_poses=6), on_event,
                                     threading.Event())  # fmt: skip
    assert outcome.state == "failed" and "display crashed" in outcome.error
    state = recorded["state"]
    assert [p["mass_kg"] for p in state["payload_sets"]] == [0.8, 2.5]
    assert state["payload_kg"] == pytest.approx(2.5)
    assert state["tcp_sets"] == []
