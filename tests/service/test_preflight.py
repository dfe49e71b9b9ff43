"""``handeye check``: a read-only pre-flight of the simulated cell in every state.

Real parts: the CLI starts the simulated controller process as ``calibrate``
does (the state from the config's ``sim.faults.controller``), the real
``ur_rtde`` 1.6.5 client reads it over TCP, the simulated camera renders the
home view and OpenCV detects the target.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from planner.models import get_model
from planner.paths import check_joint_path
from service.cli import main
from service.config import load_config
from service.run.cell import envelope_of
from tests.service import sim_fixtures

pytestmark = [pytest.mark.timeout(120), pytest.mark.usefixtures("hard_timeout")]
hard_timeout = sim_fixtures.hard_timeout

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "configs" / "sim.yaml"
ITEMS = [
    "connection", "remote control", "robot mode", "safety mode", "freedrive", "program state",
    "speed slider", "payload", "TCP", "arm model", "camera", "envelope", "path to home",
    "target at home",
]  # fmt: skip


def _config(tmp_path: Path, controller: dict | None = None, sim: dict | None = None,
            **robot) -> Path:
    data = yaml.safe_load(SIM_YAML.read_text())
    data["robot"]["host"] = sim_fixtures.free_loopback_host()
    data["robot"].update(robot)
    if controller:
        data["sim"].setdefault("faults", {})["controller"] = controller
    data["sim"].update(sim or {})
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _check(path: Path, capsys) -> tuple[int, dict[str, dict]]:
    code = main(["check", "--config", str(path), "--json"])
    report = json.loads(capsys.readouterr().out)
    return code, {i["name"]: i for i in report["items"]}


def test_a_healthy_simulated_cell_passes_every_item(tmp_path, capsys):
    code, items = _check(_config(tmp_path), capsys)
    assert list(items) == ITEMS
    assert {k: v["status"] for k, v in items.items() if v["status"] != "pass"} == {}
    assert code == 0


def test_the_text_report_has_one_line_per_item_and_a_verdict(tmp_path, capsys):
    code = main(["check", "--config", str(_config(tmp_path, {"remote_control": False}))])
    out = capsys.readouterr().out.splitlines()
    assert code == 4
    assert len(out) == 1 + len(ITEMS) + 1
    assert "[FAIL] remote control: the robot is in local control -> on the pendant" in out[2]
    assert out[-1] == "1 check(s) failed"


@pytest.mark.parametrize(
    ("controller", "robot", "item", "text"),
    [
        ({"remote_control": False}, {}, "remote control", "local control"),
        ({"protective_stop": True}, {}, "safety mode", "PROTECTIVE_STOP"),
        ({"safety_fault": True}, {}, "safety mode", "FAULT"),
        ({"teach_mode": True}, {}, "freedrive", "freedrive"),
        ({"foreign_program": "pick.urp"}, {}, "program state", "pick.urp"),
    ],
)
def test_each_failing_controller_state_fails_its_item_with_exit_4(
    tmp_path, capsys, controller, robot, item, text
):
    code, items = _check(_config(tmp_path, controller, **robot), capsys)
    assert code == 4
    assert items[item]["status"] == "fail"
    assert text in items[item]["message"] and items[item]["fix"]


def test_a_slider_at_30_percent_warns_and_does_not_fail(tmp_path, capsys):
    code, items = _check(_config(tmp_path, {"speed_slider": 0.3}), capsys)
    assert items["speed slider"]["status"] == "warn"
    assert "30 %" in items["speed slider"]["message"]
    assert code == 0


def test_the_path_to_home_through_the_table_is_refused():
    cfg = load_config(SIM_YAML)
    model = get_model(cfg.robot.model)
    home = np.asarray(cfg.robot.home_joints_rad)
    env = envelope_of(cfg)
    assert check_joint_path(model, home, home, home, env).reason is None
    low = home + np.array([0.0, 0.9, 0.0, 0.0, 0.0, 0.0])  # shoulder down: through the table
    assert check_joint_path(model, low, home, home, env).reason is not None


def test_a_controller_of_another_model_fails_the_kinematics_item(tmp_path, capsys):
    """The controller is a UR10e, the config says UR5e: the check says so, naming
    robot.model, instead of checking the cell against the UR5e's nominal model."""
    sim = sim_fixtures.start_sim_controller(tmp_path, model="ur10e")
    try:
        data = yaml.safe_load(SIM_YAML.read_text())
        data.pop("sim")  # a controller of its own, not the cell's simulated one
        data["camera"].update(driver="opencv", device="/nonexistent/video")
        data["robot"]["host"] = sim.host
        path = tmp_path / "cell.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        code, items = _check(path, capsys)
    finally:
        sim.stop()
    assert items["kinematics"]["status"] == "fail"
    assert "robot.model: ur5e does not match the controller" in items["kinematics"]["message"]
    assert code != 0


def test_the_protective_stop_fix_claims_nothing_handeye_does_not_do(tmp_path, capsys):
    code, items = _check(_config(tmp_path, {"protective_stop": True}), capsys)
    fix = items["safety mode"]["fix"]
    assert "Unlock on the pendant" in fix
    assert "dashboard" not in fix and "handeye clears" not in fix


def test_an_empty_payload_with_the_target_board_on_the_flange_warns(tmp_path, capsys):
    code, items = _check(_config(tmp_path, {"payload_kg": 0.0}), capsys)
    item = items["payload"]
    assert item["status"] == "warn", item
    assert "0.00 kg" in item["message"] and "target board on the flange" in item["message"]
    assert "robot.payload_kg" in item["fix"]
    assert code == 0


def test_a_wrong_arm_model_fails_and_names_the_arm_the_controller_looks_like(tmp_path, capsys):
    code, items = _check(_config(tmp_path, model="ur10e", sim={"model": "ur5e"}), capsys)
    item = items["arm model"]
    assert code == 4
    assert item["status"] == "fail", item
    assert item["message"].startswith("robot.model ur10e: FK of the reported joints is 2")
    assert "mm from the controller's pose" in item["message"]
    assert "the controller looks like a ur5e" in item["message"]
    assert "robot.model: ur5e" in item["fix"]
    assert items["TCP"]["status"] == "warn"  # the wrong model's 0.23 m "TCP"


def test_the_checks_tcp_item_says_where_its_tcp_comes_from_and_that_it_is_only_read(
        tmp_path, capsys):
    """``handeye check`` (and the dashboard's cell check) connects read only: the TCP it shows
    is implied by the controller's TCP pose, not an "active TCP" handeye set or read."""
    _, items = _check(_config(tmp_path), capsys)
    tcp = items["TCP"]
    assert tcp["status"] == "pass", tcp
    assert re.match(r"TCP \[[-0., ]+\] from the TCP pose the controller reports and "
                    r"robot\.model's kinematics \(read only", tcp["message"]), tcp["message"]
    assert "active" not in tcp["message"]


@pytest.mark.parametrize(("read", "start"), [
    (True, "the controller reports TCP [0.000, 0.000, 0.150"),
    (False, "TCP [0.000, 0.000, 0.150, 0.000, 0.000, 0.000] from the TCP pose the controller "
            "reports"),
])
def test_the_tcp_item_names_a_read_offset_and_an_implied_one_apart(read, start):
    from service.robot.controller_state import ControllerState, readiness

    state = ControllerState(True, 7, 1, 1, 0, 0, "STOPPED", 1.0, 0.5,
                            tcp_offset=[0.0, 0.0, 0.15, 0.0, 0.0, 0.0], tcp_offset_read=read)
    [tcp] = [i for i in readiness(state) if i.name == "TCP"]
    assert tcp.status == "pass" and tcp.message.startswith(start), tcp.message
    assert "read only" in tcp.message and "active" not in tcp.message


def test_the_right_arm_model_passes_within_a_few_millimetres(tmp_path, capsys):
    _, items = _check(_config(tmp_path), capsys)
    assert items["arm model"]["status"] == "pass"
    assert "robot.model ur5e" in items["arm model"]["message"]

