"""What survives a restart of the service, and what the database stores."""

from __future__ import annotations

import math

from service.api.store import Store, jsonable

from .server_fixtures import Cell, FakeRunner


def test_restart_keeps_history_and_the_active_transform(tmp_path):
    first = Cell(tmp_path)
    job = first.run()
    again = Cell(tmp_path)
    assert again.client.get(f"/calibrations/{job['id']}").json()["state"] == "succeeded"
    assert again.client.get("/transform").json()["job_id"] == job["id"]
    assert again.client.get("/calibrations").json()["total"] == 1


def test_job_running_when_the_process_died_is_interrupted_at_start_up(tmp_path):
    dead = Cell(tmp_path, runner=FakeRunner(block=True))
    job_id = dead.start()
    assert dead.runner.started.wait(5)
    restarted = Cell(tmp_path)
    job = restarted.client.get(f"/calibrations/{job_id}").json()
    assert job["state"] == "interrupted"
    assert "stopped" in job["error"]
    assert job["mcap_path"].endswith(".mcap")
    assert job["finished_at"] is not None
    dead.jobs.cancel(job_id)
    dead.jobs.wait(job_id, timeout_s=10)


def test_interrupted_job_events_end_with_the_reason(tmp_path):
    dead = Cell(tmp_path, runner=FakeRunner(block=True))
    job_id = dead.start()
    assert dead.runner.started.wait(5)
    restarted = Cell(tmp_path)
    text = restarted.client.get(f"/calibrations/{job_id}/events").text
    assert "event: error" in text and '"state": "interrupted"' in text
    dead.jobs.cancel(job_id)
    dead.jobs.wait(job_id, timeout_s=10)


def test_interrupted_job_frees_the_robot_for_a_new_run(tmp_path):
    dead = Cell(tmp_path, runner=FakeRunner(block=True))
    dead.start()
    assert dead.runner.started.wait(5)
    restarted = Cell(tmp_path)
    assert restarted.run()["state"] == "succeeded"
    dead.finish()


def test_store_uses_a_write_ahead_log(tmp_path):
    store = Store(tmp_path / "db" / "h.sqlite")
    mode = store._all("PRAGMA journal_mode")[0][0]
    assert mode == "wal"


def test_results_with_nan_are_stored_as_null(tmp_path):
    c = Cell(tmp_path)
    job = c.run()
    assert job["result"]["uncertainty"]["target_rotation_deg_1sigma"] is None


def test_jsonable_makes_numpy_and_non_finite_values_plain():
    import numpy as np

    out = jsonable({"a": np.float64(1.5), "b": np.arange(2), "c": (math.inf, 1), 3: np.bool_(1)})
    assert out == {"a": 1.5, "b": [0, 1], "c": [None, 1], "3": True}


def test_a_stale_worker_cannot_overwrite_an_interrupted_job(tmp_path):
    dead = Cell(tmp_path, runner=FakeRunner(block=True))
    job_id = dead.start()
    assert dead.runner.started.wait(5)
    restarted = Cell(tmp_path)
    dead.finish()
    assert restarted.client.get(f"/calibrations/{job_id}").json()["state"] == "interrupted"
    assert restarted.client.get("/transform").status_code == 404
