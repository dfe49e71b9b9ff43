"""Config errors through the command line: exit 2, one line, before anything connects."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def _real_cell(tmp_path: Path, **changes) -> Path:
    """The example real-cell config aimed at a loopback address where nothing listens."""
    d = yaml.safe_load((CONFIGS / "ur-cell.example.yaml").read_text())
    d["robot"]["host"] = "127.61.17.3"
    d["robot"]["timeout_s"] = 2.0
    d["output"]["dir"] = str(tmp_path / "runs")
    for path, value in changes.items():
        *head, last = path.split("__")
        node = d
        for k in head:
            node = node[k]
        node[last] = value
    p = tmp_path / "cell.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


@pytest.mark.parametrize("name", ["sim.yaml", "sim-eye-in-hand.yaml", "ur-cell.example.yaml"])
def test_check_config_accepts_every_shipped_config(name):
    r = run("check-config", "--config", str(CONFIGS / name))
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"ok: {CONFIGS / name} (")


def test_check_config_is_listed_in_help():
    r = run("--help")
    assert "check-config" in r.stdout


def test_a_dry_run_with_a_reversed_box_stops_at_the_config_before_connecting(tmp_path):
    cfg = _real_cell(tmp_path, envelope__box_min_m=[0.6, -0.2, 0.08])
    r = run("calibrate", "--config", str(cfg), "--dry-run")
    assert r.returncode == 2
    assert r.stderr.strip() == (f"handeye: error: {cfg}: envelope.box_max_m: x = 0.5 m is not "
                                "above box_min_m x = 0.6 m")
    assert not (tmp_path / "runs").exists()  # no run log: the run never started


def test_a_dry_run_with_home_outside_its_window_names_the_key_before_connecting(tmp_path):
    cfg = _real_cell(tmp_path, robot__home_joints_rad=[-1.57, 0.3, 1.9, -0.2, 1.57, 0.0])
    r = run("calibrate", "--config", str(cfg), "--dry-run")
    assert r.returncode == 2
    line = r.stderr.strip()
    assert "\n" not in line and "connect" not in line
    assert line.startswith(f"handeye: error: {cfg}: robot.home_joints_rad: joint 2 at 0.300 rad")


def test_an_output_dir_that_cannot_be_written_is_exit_2_without_a_traceback(tmp_path):
    (tmp_path / "afile").write_text("not a folder")
    cfg = _real_cell(tmp_path, output__dir=str(tmp_path / "afile" / "runs"))
    r = run("calibrate", "--config", str(cfg), "--dry-run")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().startswith(f"handeye: error: {cfg}: output.dir: cannot create ")


def test_an_out_folder_that_cannot_be_written_names_the_option(tmp_path):
    (tmp_path / "afile").write_text("not a folder")
    cfg = _real_cell(tmp_path)
    r = run("calibrate", "--config", str(cfg), "--dry-run", "--out", str(tmp_path / "afile"))
    assert r.returncode == 2
    assert r.stderr.strip().startswith(f"handeye: error: {cfg}: --out: ")


def test_a_sim_config_without_its_sim_section_is_not_a_connection_error(tmp_path):
    d = yaml.safe_load((CONFIGS / "sim.yaml").read_text())
    del d["sim"]
    cfg = tmp_path / "nosim.yaml"
    cfg.write_text(yaml.safe_dump(d))
    r = run("calibrate", "--config", str(cfg), "--dry-run", "--out", str(tmp_path / "runs"))
    assert r.returncode == 2
    assert r.stderr.strip().startswith(f"handeye: error: {cfg}: sim: required for camera.driver "
                                       "sim")


def test_check_config_writes_checks_the_database_folder(tmp_path):
    (tmp_path / "afile").write_text("x")
    cfg = _real_cell(tmp_path, api__db_path=str(tmp_path / "afile" / "sub" / "h.sqlite"))
    assert run("check-config", "--config", str(cfg)).returncode == 0
    r = run("check-config", "--config", str(cfg), "--writes")
    assert r.returncode == 2
    assert r.stderr.strip().startswith(f"handeye: error: {cfg}: api.db_path: cannot create ")


def test_serve_refuses_an_unwritable_output_dir_with_exit_2(tmp_path):
    (tmp_path / "afile").write_text("x")
    cfg = _real_cell(tmp_path, output__dir=str(tmp_path / "afile" / "runs"))
    r = run("serve", "--config", str(cfg), "--host", "127.61.17.4", "--port", "0", timeout=60)
    assert r.returncode == 2
    assert f"{cfg}: output.dir: cannot create" in r.stderr
    assert "Traceback" not in r.stderr
