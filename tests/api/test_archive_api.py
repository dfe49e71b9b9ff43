"""The service's run logs in the archive (archive.url) on a real S3-compatible server
(s3proxy): uploaded with their SHA-256 after the run, waiting with backoff while the store
is down (the run still succeeds), the backlog gauge, local copies removed only after a
verified upload and archive.keep_local_days, and the report / replay routes reading the
archive once the local copy is gone."""

from __future__ import annotations

import hashlib
import shutil
import time
from pathlib import Path

import yaml
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.config import parse_config
from service.log.logreader import read_run

from .server_fixtures import BASE_URL, FakeClock, FakeRunner, fake_replay, sim_doc
from .test_metrics import samples

WAIT_S = 60.0  # an upper bound for the background thread, never a timing asserted


class ArchiveCell:
    """An app with ``archive.url`` on ``bucket``, a fake runner and a TestClient."""

    def __init__(self, tmp_path: Path, bucket: str, runner=None, clock=None, replay=None,
                 **archive) -> None:
        doc = sim_doc(tmp_path)
        doc["cell"] = {"id": "cell-7"}
        doc["archive"] = {"url": f"s3://{bucket}/runs", **archive}
        self.config = parse_config(doc, source="cell.yaml")
        self.runner = runner or FakeRunner()
        self.clock = clock or FakeClock()
        self.app = create_app(self.config, yaml.safe_dump(doc), runner=self.runner,
                              clock=self.clock, replay=replay, scheduler_tick_s=None)
        self.jobs = self.app.state.jobs
        self.archiver = self.app.state.archiver
        auth = {"Authorization": f"Bearer {self.app.state.api_token.value}"}
        self.client = TestClient(self.app, base_url=BASE_URL, headers=auth)

    def run(self) -> dict:
        r = self.client.post("/calibrations", json={})
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        self.jobs.wait(job_id, timeout_s=30)
        return self.job(job_id)

    def job(self, job_id: str) -> dict:
        return self.client.get(f"/calibrations/{job_id}").json()

    def events(self, job_id: str) -> list[dict]:
        return self.app.state.store.events(job_id)

    def backlog(self) -> float | None:
        return samples(self.client.get("/metrics").text).get("handeye_archive_backlog_runs")


def _sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _object_sha256(server, bucket: str, key: str) -> str:
    body = server.client().get_object(Bucket=bucket, Key=key)["Body"].read()
    return hashlib.sha256(body).hexdigest()


def test_a_finished_run_log_is_uploaded_with_its_sha256_and_listed_on_the_job(
        s3_env, s3_server, tmp_path):
    cell = ArchiveCell(tmp_path, s3_env)
    job = cell.run()
    assert job["state"] == "succeeded"
    assert job["archive"]["state"] == "pending"
    assert cell.backlog() == 1
    assert cell.archiver.tick() == 1
    job = cell.job(job["id"])
    key = f"runs/cell-7/{job['id']}/{Path(job['mcap_path']).name}"
    assert job["archive"] == {**job["archive"], "state": "uploaded", "key": key,
                              "url": f"s3://{s3_env}/{key}", "sha256": _sha256(job["mcap_path"]),
                              "attempts": 0, "error": None, "local_removed": False}
    assert _object_sha256(s3_server, s3_env, key) == job["archive"]["sha256"]
    assert cell.backlog() == 0
    said = [e["message"] for e in cell.events(job["id"]) if e["kind"] == "archive"]
    assert any("waits for its upload" in m for m in said)
    assert any(f"archived as s3://{s3_env}/{key}" in m for m in said)


def test_a_failed_run_log_is_archived_too(s3_env, tmp_path):
    cell = ArchiveCell(tmp_path, s3_env, runner=FakeRunner(state="failed"))
    job = cell.run()
    assert job["state"] == "failed"
    cell.archiver.tick()
    assert cell.job(job["id"])["archive"]["state"] == "uploaded"


def test_with_the_archive_down_the_run_succeeds_and_its_log_arrives_once_it_is_back(
        s3_server_factory, tmp_path, monkeypatch):
    server = s3_server_factory()
    for name, value in server.env().items():
        monkeypatch.setenv(name, value)
    bucket = server.new_bucket()
    cell = ArchiveCell(tmp_path, bucket, clock=time.time, retry_initial_s=0.2,
                       retry_max_s=0.5, connect_timeout_s=1.0)
    with cell.client:  # the service's lifespan: the archive's thread runs
        server.stop()
        job = cell.run()
        assert job["state"] == "succeeded" and job["error"] is None
        deadline = time.monotonic() + WAIT_S
        while cell.job(job["id"])["archive"]["attempts"] < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        waiting = cell.job(job["id"])
        assert waiting["archive"]["state"] == "pending"
        assert "store not reachable" in waiting["archive"]["error"]
        assert cell.backlog() == 1
        said = [e["message"] for e in cell.events(job["id"]) if e["kind"] == "archive"]
        assert any("upload waits" in m and "retrying with backoff" in m for m in said)

        server.start()
        while cell.job(job["id"])["archive"]["state"] == "pending" and (
                time.monotonic() < deadline + WAIT_S):
            time.sleep(0.05)
        done = cell.job(job["id"])
    assert done["state"] == "succeeded"
    assert done["archive"]["state"] == "uploaded"
    assert done["archive"]["sha256"] == _sha256(done["mcap_path"])
    assert _object_sha256(server, bucket, done["archive"]["key"]) == _sha256(done["mcap_path"])


def test_the_backlog_survives_a_restart_of_the_service(s3_server_factory, tmp_path, monkeypatch):
    server = s3_server_factory()
    for name, value in server.env().items():
        monkeypatch.setenv(name, value)
    bucket = server.new_bucket()
    server.stop()
    first = ArchiveCell(tmp_path, bucket, connect_timeout_s=1.0)
    job = first.run()
    first.archiver.tick()
    assert first.job(job["id"])["archive"]["attempts"] == 1
    first.app.state.store.close()
    server.start()
    again = ArchiveCell(tmp_path, bucket, clock=FakeClock(first.clock.t + 3600))
    assert again.backlog() == 1
    again.archiver.tick()
    assert again.job(job["id"])["archive"]["state"] == "uploaded"
    assert again.backlog() == 0


def test_the_local_log_is_removed_only_after_its_upload_and_keep_local_days(s3_env, tmp_path):
    cell = ArchiveCell(tmp_path, s3_env, keep_local_days=2)
    job = cell.run()
    local = Path(job["mcap_path"])
    cell.clock.advance(3 * 86400)  # old enough, but not uploaded yet: kept
    cell.archiver._prune()
    assert local.is_file()
    cell.archiver.tick()  # uploaded and old enough: removed
    assert not local.exists()
    assert cell.job(job["id"])["archive"]["local_removed"] is True


def test_a_recent_uploaded_log_is_kept_until_keep_local_days_have_passed(s3_env, tmp_path):
    cell = ArchiveCell(tmp_path, s3_env, keep_local_days=2)
    job = cell.run()
    cell.archiver.tick()
    cell.clock.advance(86400)
    cell.archiver.tick()
    assert Path(job["mcap_path"]).is_file()
    cell.clock.advance(1.5 * 86400)
    cell.archiver.tick()
    assert not Path(job["mcap_path"]).exists()


def test_without_keep_local_days_the_local_log_stays(s3_env, tmp_path):
    cell = ArchiveCell(tmp_path, s3_env)
    job = cell.run()
    cell.archiver.tick()
    cell.clock.advance(1000 * 86400)
    cell.archiver.tick()
    assert Path(job["mcap_path"]).is_file()


def test_a_local_log_whose_stored_object_changed_is_kept(s3_env, s3_server, tmp_path):
    cell = ArchiveCell(tmp_path, s3_env, keep_local_days=0)
    job = cell.run()
    cell.archiver.tick()
    # uploaded and removed at once (keep_local_days 0); a second run's object is replaced
    assert not Path(job["mcap_path"]).exists()
    second = cell.run()
    key = f"runs/cell-7/{second['id']}/{Path(second['mcap_path']).name}"
    cell.archiver._upload(cell.app.state.store.get_job(second["id"]))
    s3_server.client().put_object(Bucket=s3_env, Key=key, Body=b"something else",
                                  Metadata={"sha256": "0" * 64})
    cell.archiver.tick()
    assert Path(second["mcap_path"]).is_file()


def test_no_backlog_gauge_without_an_archive(tmp_path):
    from .server_fixtures import Cell

    assert "handeye_archive_backlog_runs" not in Cell(tmp_path).client.get("/metrics").text


def test_replay_finds_a_log_that_is_only_in_the_archive(s3_env, tmp_path):
    cell = ArchiveCell(tmp_path, s3_env, keep_local_days=0, replay=fake_replay)
    job = cell.run()
    cell.archiver.tick()
    assert not Path(job["mcap_path"]).exists()
    by_path = cell.client.post("/replays", json={"mcap_path": job["mcap_path"]})
    assert by_path.status_code == 200, by_path.text
    assert by_path.json()["agree"] is True
    by_url = cell.client.post("/replays",
                              json={"mcap_path": cell.job(job["id"])["archive"]["url"]})
    assert by_url.status_code == 200, by_url.text


def test_replay_of_an_object_that_is_no_run_of_this_service_gets_the_one_answer(
        s3_env, s3_server, tmp_path):
    cell = ArchiveCell(tmp_path, s3_env, replay=fake_replay)
    s3_server.client().put_object(Bucket=s3_env, Key="runs/other.mcap", Body=b"\x89MCAP0\r\n")
    r = cell.client.post("/replays", json={"mcap_path": f"s3://{s3_env}/runs/other.mcap"})
    assert r.status_code == 422
    assert "not a run log of this service" in r.text


class CopyRunner(FakeRunner):
    """A fake runner whose log is a real calibration's (the report needs its content)."""

    def __init__(self, log: Path):
        super().__init__()
        self.log = log

    def __call__(self, config, config_text, options, on_event, cancel):
        out = super().__call__(config, config_text, options, on_event, cancel)
        shutil.copyfile(self.log, out.mcap_path)
        out.result = read_run(self.log).result
        return out


def test_the_report_route_reads_the_archive_once_the_local_log_is_gone(
        s3_env, tmp_path, confirmed_sim_run):
    cell = ArchiveCell(tmp_path, s3_env, keep_local_days=0,
                       runner=CopyRunner(confirmed_sim_run))
    job = cell.run()
    assert job["state"] == "succeeded", job["error"]
    cell.archiver.tick()
    assert not Path(job["mcap_path"]).exists()
    r = cell.client.get(f"/calibrations/{job['id']}/report", params={"replay": "false"})
    assert r.status_code == 200, r.text
    assert r.text.lstrip().lower().startswith("<!doctype html")


def test_the_report_route_says_when_the_archive_cannot_be_read(
        s3_server_factory, tmp_path, monkeypatch, confirmed_sim_run):
    server = s3_server_factory()
    for name, value in server.env().items():
        monkeypatch.setenv(name, value)
    cell = ArchiveCell(tmp_path, server.new_bucket(), keep_local_days=0, connect_timeout_s=1.0,
                       runner=CopyRunner(confirmed_sim_run))
    job = cell.run()
    cell.archiver.tick()
    server.stop()
    r = cell.client.get(f"/calibrations/{job['id']}/report", params={"replay": "false"})
    assert r.status_code == 503
    assert "in the archive only" in r.json()["detail"]


def test_the_log_of_a_job_interrupted_by_a_restart_is_archived_too(s3_env, tmp_path):
    from service.api.store import Store

    out_dir = tmp_path / "runs" / "j-old"
    out_dir.mkdir(parents=True)
    (out_dir / "run-1-calibrate.mcap").write_bytes(b"\x89MCAP0\r\n partial")
    store = Store(tmp_path / "handeye.sqlite")
    store.create_job({"id": "j-old", "mode": "calibrate", "state": "running", "trigger": "manual",
                      "options": {"out_dir": str(out_dir)}, "progress": {}, "created_at": 1.0})
    store.close()
    cell = ArchiveCell(tmp_path, s3_env)
    job = cell.job("j-old")
    assert job["state"] == "interrupted" and job["archive"]["state"] == "pending"
    cell.archiver.tick()
    assert cell.job("j-old")["archive"]["sha256"] == _sha256(out_dir / "run-1-calibrate.mcap")


def test_health_names_the_archive_and_counts_the_logs_that_wait_for_their_upload(
        s3_env, tmp_path):
    cell = ArchiveCell(tmp_path, s3_env)
    assert cell.client.get("/health").json()["archive"] == {
        "url": f"s3://{s3_env}/runs", "backlog_runs": 0}
    cell.run()
    assert cell.client.get("/health").json()["archive"]["backlog_runs"] == 1
    assert cell.archiver.tick() == 1
    assert cell.client.get("/health").json()["archive"]["backlog_runs"] == 0


def test_health_has_no_archive_without_archive_url(tmp_path):
    from .server_fixtures import Cell

    assert Cell(tmp_path).client.get("/health").json()["archive"] is None
