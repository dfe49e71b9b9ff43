"""The archive through the command line (real s3proxy): `check-config --writes` and `serve`
refuse a bad archive.url in one line (exit 2), `replay` and `report` take an s3:// key,
`calibrate` uploads its run's log and never fails because the archive is down."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from service.log.archive import Archive, sha256_file
from tests.api.server_fixtures import sim_doc

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args: str, env: dict[str, str], timeout: float = 300) -> subprocess.CompletedProcess:
    full = {**{k: v for k, v in os.environ.items() if not k.startswith("AWS_")},
            "PYTHONPATH": str(ROOT), **env}
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=full)


def _config(tmp_path: Path, url: str) -> str:
    doc = sim_doc(tmp_path)
    doc["archive"] = {"url": url, "connect_timeout_s": 1.0}
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def _one_error_line(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def test_check_config_writes_passes_with_a_usable_archive(s3_server, s3_env, tmp_path):
    r = _cli("check-config", "--writes", "--config", _config(tmp_path, f"s3://{s3_env}/runs"),
             env=s3_server.env())
    assert r.returncode == 0, r.stderr


def test_check_config_writes_names_archive_url_for_a_missing_bucket(s3_server, tmp_path):
    config = _config(tmp_path, "s3://no-such-bucket-here/runs")
    line = _one_error_line(_cli("check-config", "--writes", "--config", config,
                                env=s3_server.env()))
    assert f"{config}: archive.url: " in line and "no bucket 'no-such-bucket-here'" in line


def test_check_config_writes_names_archive_url_for_wrong_credentials(s3_server, s3_env, tmp_path):
    config = _config(tmp_path, f"s3://{s3_env}/runs")
    env = {**s3_server.env(), "AWS_SECRET_ACCESS_KEY": "not-the-secret-4711"}
    line = _one_error_line(_cli("check-config", "--writes", "--config", config, env=env))
    assert "archive.url: " in line and "credentials refused" in line
    assert "not-the-secret-4711" not in line


def test_check_config_writes_names_archive_url_for_a_store_that_does_not_answer(
        s3_server, tmp_path):
    from tests.s3_fixtures import free_port

    env = {**s3_server.env(), "AWS_ENDPOINT_URL": f"http://127.0.0.1:{free_port()}"}
    line = _one_error_line(_cli("check-config", "--writes", "--config",
                                _config(tmp_path, "s3://bucket/runs"), env=env))
    assert "archive.url: " in line and "store not reachable" in line


def test_a_wrong_archive_url_is_exit_2_naming_the_key(tmp_path):
    config = _config(tmp_path, "https://bucket/runs")
    line = _one_error_line(_cli("check-config", "--config", config, env={}))
    assert f"{config}: archive.url: expected s3://bucket/prefix" in line


def test_serve_refuses_to_start_on_a_missing_bucket(s3_server, tmp_path):
    config = _config(tmp_path, "s3://no-such-bucket-here/runs")
    line = _one_error_line(_cli("serve", "--config", config, "--port", "0",
                                env=s3_server.env(), timeout=120))
    assert line.startswith(f"handeye serve: {config}: archive.url: ")


def test_replay_and_report_take_an_s3_key(s3_server, s3_env, tmp_path, confirmed_sim_run,
                                          monkeypatch):
    for name, value in s3_server.env().items():
        monkeypatch.setenv(name, value)
    key = f"runs/c/j/{confirmed_sim_run.name}"
    Archive(f"s3://{s3_env}/runs").upload(confirmed_sim_run, key)
    url = f"s3://{s3_env}/{key}"
    replay = _cli("replay", url, env=s3_server.env())
    assert replay.returncode == 0, replay.stderr
    assert replay.stdout.startswith(f"handeye replay {url}: AGREES")
    out = tmp_path / "report.html"
    report = _cli("report", url, "-o", str(out), "--no-replay", env=s3_server.env())
    assert report.returncode == 0, report.stderr
    assert out.read_text().lstrip().lower().startswith("<!doctype html")


def test_replay_of_a_key_that_is_not_there_is_one_line(s3_server, s3_env):
    line = _one_error_line(_cli("replay", f"s3://{s3_env}/runs/none.mcap", env=s3_server.env()))
    assert f"s3://{s3_env}/runs/none.mcap: no such object in the archive" in line


def test_serve_starts_with_a_warning_when_the_store_does_not_answer(s3_server, tmp_path):
    import httpx

    from tests.api.server_fixtures import LiveServer
    from tests.s3_fixtures import free_port

    env = {**s3_server.env(), "AWS_ENDPOINT_URL": f"http://127.0.0.1:{free_port()}"}
    server = LiveServer(Path(_config(tmp_path, "s3://bucket/runs")), env=env)
    try:
        server.start()
        metrics = httpx.get(server.url + "/metrics", headers=server.auth, timeout=10).text
        backlog = r'^handeye_archive_backlog_runs\{cell_id="[^"]+"\} 0\.0$'
        assert re.search(backlog, metrics, re.M)
        assert "warning: " in server.log() and "archive.url: " in server.log()
        assert "uploads wait until it is back" in server.log()
    finally:
        server.stop()


def _calibrate(tmp_path: Path, url: str, env: dict[str, str], *extra: str
               ) -> subprocess.CompletedProcess:
    """``handeye calibrate --json`` of the sim cell ``cell-cli`` with ``archive.url: url``."""
    doc = sim_doc(tmp_path)
    doc["archive"] = {"url": url, "connect_timeout_s": 1.0}
    doc["cell"] = {"id": "cell-cli"}
    doc["sim"]["time_scale"] = 50.0
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(doc))
    return _cli("calibrate", "--config", str(path), "--json", *extra, env=env)


def test_calibrate_uploads_its_run_log_with_its_sha256_and_keeps_the_local_copy(
        s3_server, s3_env, tmp_path):
    r = _calibrate(tmp_path, f"s3://{s3_env}/fleet", s3_server.env(), "--dry-run")
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    log, record = Path(out["mcap_path"]), out["archive"]
    assert record["state"] == "uploaded" and record["error"] is None
    assert record["key"] == f"fleet/cell-cli/{log.stem}/{log.name}"
    head = s3_server.client().head_object(Bucket=s3_env, Key=record["key"])
    assert log.is_file() and head["Metadata"]["sha256"] == record["sha256"] == sha256_file(log)
    assert f"archive: the run log is archived as s3://{s3_env}/{record['key']}" in r.stderr


@pytest.mark.slow
def test_a_calibration_succeeds_while_the_archive_is_down_and_says_its_log_stays_local(
        s3_server, tmp_path):
    from tests.s3_fixtures import free_port

    env = {**s3_server.env(), "AWS_ENDPOINT_URL": f"http://127.0.0.1:{free_port()}"}
    r = _calibrate(tmp_path, "s3://bucket/runs", env, "--n-poses", "6")
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    log = Path(out["mcap_path"])
    assert out["accepted"] is True and log.is_file()
    assert out["archive"]["state"] == "failed" and "store not reachable" in out["archive"]["error"]
    [said] = [ln for ln in r.stderr.splitlines() if ln.startswith("handeye: archive: ")]
    assert "was not uploaded" in said and f"it stays at {log}" in said


def test_calibrate_refuses_a_missing_bucket_before_the_arm_moves(s3_server, tmp_path):
    r = _calibrate(tmp_path, "s3://no-such-bucket-here/runs", s3_server.env())
    line = _one_error_line(r)
    assert "archive.url: " in line and "no bucket 'no-such-bucket-here'" in line
    assert not list(tmp_path.rglob("*.mcap"))
