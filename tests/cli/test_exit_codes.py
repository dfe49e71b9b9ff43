"""Exit codes a script can rely on: defined once, documented, the same for every command.

One test per code; the runs that end in a fault or a cancel drive the simulated
cell (its own controller process, the real ur_rtde client).
"""

import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from service import cli
from service.exitcodes import MEANINGS, ExitCode, for_run
from tests.service.sim_fixtures import free_loopback_host

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
COMMANDS = ("solve", "plan", "calibrate", "replay", "export", "export-result", "serve")


def run(*args: str, timeout: float = 200) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def sim_config(tmp_path: Path, **sim) -> Path:
    doc = yaml.safe_load((CONFIGS / "sim.yaml").read_text())
    doc["sim"]["time_scale"] = 20.0
    doc["sim"].update(sim)
    doc["robot"]["host"] = free_loopback_host()
    doc["output"]["dir"] = str(tmp_path / "runs")
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_the_codes_are_distinct_and_each_has_a_meaning():
    assert len({int(c) for c in ExitCode}) == len(ExitCode) == len(MEANINGS)
    assert [int(c) for c in ExitCode] == list(range(len(ExitCode)))


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_every_commands_help_lists_every_exit_code(command):
    r = run(*([command] if command else []), "--help")
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    assert "exit codes (the same for every command):" in text
    for code, meaning in MEANINGS.items():
        assert f"{int(code)} {meaning}" in text


def test_the_readme_documents_every_exit_code():
    rows = dict(re.findall(r"^\| (\d) \| (.+) \|$", (ROOT / "README.md").read_text(), re.M))
    assert sorted(int(k) for k in rows) == [int(c) for c in ExitCode]
    for code, meaning in MEANINGS.items():
        lead = meaning.split(":")[0].split(" (")[0]  # e.g. "robot or camera fault during a run"
        assert rows[str(int(code))].replace("`", "").startswith(lead)


def test_success_is_0():
    r = run("plan", "--config", str(CONFIGS / "sim.yaml"), "--json", "--n-poses", "4")
    assert r.returncode == ExitCode.SUCCESS == 0, r.stderr


def test_a_bug_is_1_with_one_line_and_no_traceback(monkeypatch, capsys):
    def broken(args):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(cli, "cmd_plan", broken)
    monkeypatch.delenv("HANDEYE_DEBUG", raising=False)
    code = cli.main(["plan", "--config", str(CONFIGS / "sim.yaml")])
    err = capsys.readouterr().err
    assert code == ExitCode.INTERNAL_ERROR == 1
    assert err.startswith("handeye: internal error: ZeroDivisionError: division by zero")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_an_input_error_is_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("setup: sideways\n")
    r = run("plan", "--config", str(bad))
    assert r.returncode == ExitCode.INPUT_ERROR == 2
    assert "bad.yaml" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_usage_error_is_2():
    r = run("solve")
    assert r.returncode == ExitCode.INPUT_ERROR


@pytest.mark.parametrize("state,failure,accepted,dry_run,code", [
    ("succeeded", None, True, False, ExitCode.SUCCESS),
    ("succeeded", None, None, True, ExitCode.SUCCESS),
    ("succeeded", None, False, False, ExitCode.NOT_ACCEPTED),
    ("failed", "input", None, False, ExitCode.INPUT_ERROR),
    ("failed", "fault", None, False, ExitCode.CELL_FAULT),
    ("failed", "internal", None, False, ExitCode.INTERNAL_ERROR),
    ("failed", None, None, True, ExitCode.INTERNAL_ERROR),
    ("cancelled", None, None, False, ExitCode.CANCELLED),
])
def test_how_a_run_ended_decides_its_code(state, failure, accepted, dry_run, code):
    assert for_run(state, failure, accepted, dry_run) == code


@pytest.mark.slow
def test_a_run_not_accepted_is_3(tmp_path):
    cfg = sim_config(tmp_path)
    doc = yaml.safe_load(cfg.read_text())
    doc["acceptance"]["max_translation_mm_1sigma"] = 1e-6
    cfg.write_text(yaml.safe_dump(doc))
    r = run("calibrate", "--config", str(cfg), "--n-poses", "6")
    assert r.returncode == ExitCode.NOT_ACCEPTED == 3, r.stderr[-2000:]
    assert "NOT ACCEPTED: translation 1-sigma" in r.stdout


@pytest.mark.slow
def test_a_protective_stop_is_4(tmp_path):
    r = run("calibrate", "--config", str(sim_config(tmp_path,
                                                    faults={"protective_stop_at_pose": 1})),
            "--n-poses", "4")
    assert r.returncode == ExitCode.CELL_FAULT == 4, r.stderr[-2000:]
    assert "protective stop" in r.stderr


@pytest.mark.slow
def test_ctrl_c_cancels_the_run_with_5_and_keeps_the_log(tmp_path):
    cfg = sim_config(tmp_path)
    p = subprocess.Popen([sys.executable, "-m", "service.cli", "calibrate", "--config", str(cfg),
                          "--json", "--n-poses", "8"], cwd=ROOT, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    lines = []
    for line in p.stderr:  # --json: one event per line on stderr
        lines.append(line)
        if line.startswith("[pose]"):
            p.send_signal(signal.SIGINT)
            break
    err = "".join(lines) + p.stderr.read()
    p.wait(timeout=120)
    assert p.returncode == ExitCode.CANCELLED == 5, err[-2000:]
    assert "calibration cancelled" in err
    assert list((tmp_path / "runs").glob("*.mcap"))
