"""``handeye teach``: freedrive, record home and the workspace box, write a NEW config.

Real parts: the simulated controller process (started by teach as calibrate
does), the real ``ur_rtde`` 1.6.5 client putting it in teach mode, the arm
pushed by hand through the simulated controller's control channel (only
possible in freedrive), and the config loader reading the file written.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import yaml

from planner.kinematics import fk
from planner.models import get_model
from service.cli import main
from service.config import load_config
from service.run.simcell import sim_request
from service.run.teach import TeachError, record, teach_cli
from tests.service import sim_fixtures

pytestmark = [pytest.mark.timeout(120), pytest.mark.usefixtures("hard_timeout")]
hard_timeout = sim_fixtures.hard_timeout

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "configs" / "sim.yaml"
MODEL = get_model("ur5e")


def _config(tmp_path: Path) -> tuple[Path, str]:
    host = sim_fixtures.free_loopback_host()
    text = SIM_YAML.read_text().replace("host: 127.0.0.1", f"host: {host}", 1)
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    return path, host


def test_teach_records_home_and_the_box_by_freedrive_into_a_new_file(tmp_path, capsys):
    path, host = _config(tmp_path)
    original = path.read_text()
    home = np.asarray(load_config(path).robot.home_joints_rad)
    new_home = home + np.array([0.1, -0.05, 0.05, 0.0, 0.0, 0.2])
    # a box around the new home's flange and target (the taught config is checked)
    corners = [home + np.array([0.5, 0.2, -0.6, 0, 0, 0]),
               home + np.array([-0.5, -0.2, 0.6, 0, 0, 0])]
    poses = [new_home, *corners]
    seen = []

    def operator(prompt: str) -> str:
        q = poses[len(seen)]
        seen.append((prompt, sim_request({"cmd": "state"}, host=host)["freedrive"]))
        reply = sim_request({"cmd": "hand_guide", "q": [float(x) for x in q]}, host=host)
        assert reply["ok"], reply
        return "\n"

    out = tmp_path / "taught.yaml"
    assert teach_cli(path, out, corners=2, read_line=operator) == 0
    diff = capsys.readouterr().out
    taught = load_config(out)
    tcp = [fk(MODEL, q)[:3, 3] for q in corners]
    assert [freedrive for _, freedrive in seen] == [True, True, True]
    assert "home pose" in seen[0][0] and "corner 2 of 2" in seen[2][0]
    assert np.allclose(taught.robot.home_joints_rad, new_home, atol=1e-6)
    assert np.allclose(taught.envelope.box_min_m, np.minimum(*tcp), atol=1e-3)
    assert np.allclose(taught.envelope.box_max_m, np.maximum(*tcp), atol=1e-3)
    assert path.read_text() == original
    changed = [ln for ln in diff.splitlines()
               if ln[:1] in ("+", "-") and ln[:3] not in ("+++", "---")]  # fmt: skip
    keys = sorted(ln[1:].split(":")[0].strip() for ln in changed)
    assert keys == sorted(["home_joints_rad", "box_min_m", "box_max_m"] * 2), diff
    assert out.read_text().count("\n") == original.count("\n")


def test_teach_refuses_a_robot_model_the_controller_is_not_before_freedrive(tmp_path, capsys):
    """The config says UR10e, the simulated controller is a UR5e: one line naming the file
    and robot.model, exit 2, no prompt, no freedrive, nothing written."""
    path, host = _config(tmp_path)
    doc = yaml.safe_load(path.read_text())
    doc["robot"]["model"] = "ur10e"
    doc["sim"]["model"] = "ur5e"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    out = tmp_path / "taught.yaml"
    prompts = []
    with pytest.raises(TeachError) as err:
        teach_cli(path, out, read_line=lambda prompt: prompts.append(prompt) or "\n")
    message = str(err.value)
    assert message.startswith(f"{path}: robot.model ur10e: FK of the reported joints is ")
    assert "the controller looks like a ur5e" in message and "set robot.model: ur5e" in message
    assert "\n" not in message
    assert prompts == [] and not out.exists()
    assert main(["teach", "--config", str(path), "--output", str(out)]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0


def test_a_pushed_arm_outside_freedrive_does_not_move(tmp_path):
    sim = sim_fixtures.start_sim_controller(tmp_path)
    try:
        with pytest.raises(RuntimeError, match="not in freedrive"):
            sim.request("hand_guide", q=[0.1, -1.5, 1.5, -1.5, -1.5, 0.0])
    finally:
        sim.stop()


def test_teach_from_stdin_writes_the_home_it_stands_at(tmp_path, capsys, monkeypatch):
    path, _ = _config(tmp_path)
    out = tmp_path / "taught.yaml"
    monkeypatch.setattr("sys.stdin", io.StringIO("\n"))
    assert main(["teach", "--config", str(path), "-o", str(out)]) == 0
    assert capsys.readouterr().out.strip() == "(no change)"
    assert out.read_text() == path.read_text()


def test_teach_refuses_to_overwrite_an_existing_file_without_force(tmp_path, capsys):
    path, _ = _config(tmp_path)
    out = tmp_path / "taught.yaml"
    out.write_text("keep me\n")
    assert main(["teach", "--config", str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0]
    assert out.read_text() == "keep me\n"


def _local_mode_config(tmp_path: Path) -> tuple[Path, str]:
    """The simulated cell with the pendant in Local mode (no Remote Control)."""
    path, host = _config(tmp_path)
    data = yaml.safe_load(path.read_text())
    data["sim"].setdefault("faults", {})["controller"] = {"remote_control": False}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, host


def test_teach_from_the_pendant_reads_the_arm_in_local_mode_and_uploads_nothing(tmp_path):
    path, host = _local_mode_config(tmp_path)
    home = np.asarray(load_config(path).robot.home_joints_rad)
    jogged = home + np.array([0.05, -0.03, 0.03, 0.0, 0.0, 0.1])
    seen = []

    def operator(prompt: str) -> str:
        state = sim_request({"cmd": "state"}, host=host)
        seen.append((prompt, state["program_uploads"], state["freedrive"]))
        # jogging from the pendant's Move tab (the controller moves the arm itself)
        assert sim_request({"cmd": "set_joints", "q": jogged.tolist()}, host=host)["ok"]
        return "\n"

    out = tmp_path / "taught.yaml"
    assert teach_cli(path, out, freedrive=False, read_line=operator) == 0
    assert np.allclose(load_config(out).robot.home_joints_rad, jogged, atol=1e-6)
    assert [(uploads, freedrive) for _, uploads, freedrive in seen] == [(0, False)]
    assert "jog the arm from the pendant" in seen[0][0]


def test_home_is_recorded_only_where_the_camera_sees_the_target(tmp_path):
    path, host = _config(tmp_path)
    home = np.asarray(load_config(path).robot.home_joints_rad)
    away = home + np.array([1.2, 0.0, 0.0, 0.0, 0.0, 0.0])  # the target out of the image
    good = home + np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    poses, prompts = [away, good], []

    def operator(prompt: str) -> str:
        prompts.append(prompt)
        q = poses[len(prompts) - 1]
        assert sim_request({"cmd": "hand_guide", "q": q.tolist()}, host=host)["ok"]
        return "\n"

    out = tmp_path / "taught.yaml"
    assert teach_cli(path, out, read_line=operator) == 0
    assert len(prompts) == 2
    assert prompts[1].startswith("the camera does not see the target from here: ")
    assert "'anyway'" in prompts[1]
    assert np.allclose(load_config(out).robot.home_joints_rad, good, atol=1e-6)


def test_anyway_records_an_unseen_home_with_a_warning(tmp_path, capsys):
    path, host = _config(tmp_path)
    home = np.asarray(load_config(path).robot.home_joints_rad)
    away = home + np.array([1.2, 0.0, 0.0, 0.0, 0.0, 0.0])
    answers = iter(["\n", "anyway\n"])

    def operator(prompt: str) -> str:
        assert sim_request({"cmd": "hand_guide", "q": away.tolist()}, host=host)["ok"]
        return next(answers)

    out = tmp_path / "taught.yaml"
    assert teach_cli(path, out, read_line=operator) == 0
    err = capsys.readouterr().err
    assert "warning: home recorded although the camera does not see the target" in err
    assert np.allclose(load_config(out).robot.home_joints_rad, away, atol=1e-6)


class _NoFreedriveArm:
    """A controller that accepts teachMode but never reports teach mode on."""

    tcp_offset = None

    def __init__(self) -> None:
        self.teach_calls: list[bool] = []

    def teach_mode(self, on: bool) -> None:
        self.teach_calls.append(on)

    def controller_state(self):
        from types import SimpleNamespace

        return SimpleNamespace(teach_button=False)

    def joints(self):
        return np.zeros(6)


def test_freedrive_the_controller_does_not_report_is_not_claimed_to_be_on():
    prompts, arm = [], _NoFreedriveArm()
    record(arm, 0, lambda p: prompts.append(p) or "\n")
    assert len(prompts) == 1 and "freedrive is on" not in prompts[0]
    assert "does not report freedrive on" in prompts[0] and "freedrive button" in prompts[0]
    assert arm.teach_calls == [True, False]  # teach mode is ended when teaching ends


def test_identical_corners_say_they_coincide_and_name_no_temp_file(tmp_path, capsys):
    path, host = _config(tmp_path)
    home = np.asarray(load_config(path).robot.home_joints_rad)

    def operator(prompt: str) -> str:
        assert sim_request({"cmd": "hand_guide", "q": home.tolist()}, host=host)["ok"]
        return "\n"

    out = tmp_path / "taught2.yaml"
    with pytest.raises(TeachError) as err:
        teach_cli(path, out, corners=2, read_line=operator)
    assert "the corners coincide" in str(err.value) and "use opposite corners" in str(err.value)
    assert ".tmp" not in str(err.value)
    assert not out.exists() and not (tmp_path / "taught2.yaml.tmp").exists()
