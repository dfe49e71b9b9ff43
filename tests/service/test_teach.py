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

from planner.kinematics import fk
from planner.models import get_model
from service.cli import main
from service.config import load_config
from service.run.simcell import sim_request
from service.run.teach import teach_cli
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
