"""The approval routes' answers to requests that cannot be served (in-process app)."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from service.run.events import Event

from .server_fixtures import Cell, FakeOutcome, FakeRunner


def test_confirm_with_a_dry_run_is_422_naming_confirm(tmp_path):
    cell = Cell(tmp_path)
    r = cell.client.post("/calibrations", json={"mode": "dry_run", "confirm": True})
    assert r.status_code == 422
    assert "confirm" in r.text


def test_plan_and_preview_of_a_job_that_showed_none_are_404(tmp_path):
    cell = Cell(tmp_path)
    job = cell.run()
    assert cell.client.get(f"/calibrations/{job['id']}/plan").status_code == 404
    assert cell.client.get(f"/calibrations/{job['id']}/plan/preview.png").status_code == 404


def test_approve_of_an_unknown_job_is_404_and_of_an_ended_one_409(tmp_path):
    cell = Cell(tmp_path)
    assert cell.client.post("/calibrations/nope/approve").status_code == 404
    job = cell.run()
    r = cell.client.post(f"/calibrations/{job['id']}/approve")
    assert r.status_code == 409 and "not awaiting approval" in r.json()["detail"]


def test_approve_needs_the_token(tmp_path):
    cell = Cell(tmp_path, token="s3cret")
    job_id = cell.start(headers={"Authorization": "Bearer s3cret"})
    cell.wait(job_id)
    assert cell.anon.post(f"/calibrations/{job_id}/approve").status_code == 401


def test_the_confirm_option_reaches_the_run_as_an_approval_callable(tmp_path):
    cell = Cell(tmp_path)
    cell.run({"confirm": True})
    assert callable(cell.runner.calls[-1].approve)
    cell.run({})
    assert cell.runner.calls[-1].approve is None


# stage by stage: the first moves, then the plan (a runner that asks as the real one does) ----


PLAN = {"format": "handeye-plan/1", "robot_model": "ur5e", "setup": "eye_to_hand",
        "home_joints_rad": [0.0] * 6, "estimates": {}, "poses": [],
        "predicted_sigma": {"rotation_deg_1sigma": 0.01, "translation_mm_1sigma": 0.1}}
"""A plan document as the schema publishes it (no poses: the fake run moves nothing)."""


class StagedRunner(FakeRunner):
    """Asks ``options.approve`` for the first moves, then for the plan, as the real run."""

    FIRST = {"stage": "bootstrap", "summary": "move home: joints change by up to 45.8 deg; "
             "then 7 small bootstrap moves about home",
             "home": {"at_home": False, "joints_from_deg": [0.0] * 6,
                      "joints_to_deg": [45.8, 0, 0, 0, 0, 0], "change_deg": [45.8, 0, 0, 0, 0, 0],
                      "max_travel_deg": 45.8},
             "bootstrap": {"n_moves": 7, "rotation_deg": 6.0, "translation_m": 0.02,
                           "max_joint_change_deg": 7.5}}

    def __init__(self):
        super().__init__()
        self.answers: list[bool] = []

    def __call__(self, config, config_text, options, on_event, cancel):
        self.calls.append(options)
        preview = Path(options.out_dir) / "plan-preview.png"
        preview.parent.mkdir(parents=True, exist_ok=True)
        preview.write_bytes(b"\x89PNG\r\n\x1a\n")
        for doc, shown in ((self.FIRST, None),
                           ({"stage": "plan", "summary": "the plan of 2 poses from home",
                             "plan": PLAN}, preview)):
            on_event(Event("step", f"waiting for {doc['stage']}", {"step": "approval"}))
            ok = options.approve(doc, shown)
            self.answers.append(bool(ok))
            if not ok:
                return FakeOutcome("cancelled", None, None, f"{doc['stage']} not approved")
        return FakeOutcome("succeeded", None, None, None)


def waiting_at(cell: Cell, job_id: str, stage: str) -> dict:
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        job = cell.client.get(f"/calibrations/{job_id}").json()
        if job["state"] == "awaiting_approval" and (job["approval"] or {}).get("stage") == stage:
            return job
        time.sleep(0.01)
    raise AssertionError(f"job {job_id} never waited at stage {stage}: {job}")


@pytest.fixture
def staged(tmp_path):
    cell = Cell(tmp_path, runner=StagedRunner())
    yield cell
    if cell.jobs.active_job_id:
        cell.jobs.cancel(cell.jobs.active_job_id)
        cell.jobs.wait(cell.jobs.active_job_id, timeout_s=10)


def test_a_confirmed_job_first_waits_for_its_first_moves_with_what_they_are(staged):
    job_id = staged.start({"confirm": True})
    job = waiting_at(staged, job_id, "bootstrap")
    a = job["approval"]
    assert a["details"]["home"]["max_travel_deg"] == 45.8
    assert a["details"]["bootstrap"]["n_moves"] == 7
    assert "45.8 deg" in a["summary"] and a["has_preview"] is False
    assert a["timeout_s"] == staged.config.run.approval_timeout_s
    assert a["deadline_at"] > a["requested_at"]
    assert staged.client.get(f"/calibrations/{job_id}/plan").status_code == 404


def test_approving_names_the_stage_and_another_stage_is_409(staged):
    job_id = staged.start({"confirm": True})
    waiting_at(staged, job_id, "bootstrap")
    r = staged.client.post(f"/calibrations/{job_id}/approve", json={"stage": "plan"})
    assert r.status_code == 409 and "awaits approval of the bootstrap stage" in r.text
    r = staged.client.post(f"/calibrations/{job_id}/approve", json={"stage": "bootstrap"})
    assert r.status_code == 200, r.text
    job = waiting_at(staged, job_id, "plan")
    assert job["approval"]["has_preview"] is True
    assert staged.client.get(f"/calibrations/{job_id}/plan").json() == PLAN
    r = staged.client.post(f"/calibrations/{job_id}/approve", json={"stage": "plan"})
    assert r.status_code == 200 and r.json()["approval"] is None
    assert staged.wait(job_id)["state"] == "succeeded"
    assert staged.runner.answers == [True, True]


def test_an_unknown_stage_is_422_naming_the_field(staged):
    job_id = staged.start({"confirm": True})
    waiting_at(staged, job_id, "bootstrap")
    r = staged.client.post(f"/calibrations/{job_id}/approve", json={"stage": "everything"})
    assert r.status_code == 422 and "stage" in r.text


def test_a_stage_is_approved_once_the_second_client_is_told_no(staged):
    job_id = staged.start({"confirm": True})
    waiting_at(staged, job_id, "bootstrap")
    staged.jobs.approve(job_id, "bootstrap")  # the first client, an instant before
    r = staged.client.post(f"/calibrations/{job_id}/approve", json={"stage": "bootstrap"})
    assert r.status_code == 409
    waiting_at(staged, job_id, "plan")  # and the second's no did not approve the plan


def hold_the_run_after_approval(cell: Cell, monkeypatch) -> threading.Event:
    """Hold the job's own thread at its first "running" write after an approval (the run
    has not gone on yet) until the returned event is set."""
    store, release = cell.jobs.store, threading.Event()
    update = store.update_job

    def held(jid, **fields):
        if (fields.get("state") == "running"
                and threading.current_thread().name.startswith("handeye-job-")):
            release.wait(10)
        return update(jid, **fields)

    monkeypatch.setattr(store, "update_job", held)
    return release


def test_an_approving_client_reads_running_before_the_run_goes_on(staged, monkeypatch):
    job_id = staged.start({"confirm": True})
    waiting_at(staged, job_id, "bootstrap")
    release = hold_the_run_after_approval(staged, monkeypatch)
    r = staged.client.post(f"/calibrations/{job_id}/approve", json={"stage": "bootstrap"})
    release.set()
    assert r.status_code == 200 and r.json()["state"] == "running"
    waiting_at(staged, job_id, "plan")


def test_a_stage_approved_an_instant_before_is_409_saying_so(staged, monkeypatch):
    job_id = staged.start({"confirm": True})
    waiting_at(staged, job_id, "bootstrap")
    release = hold_the_run_after_approval(staged, monkeypatch)
    assert staged.jobs.approve(job_id, "bootstrap") == ("approved", "bootstrap")
    r = staged.client.post(f"/calibrations/{job_id}/approve", json={"stage": "bootstrap"})
    release.set()
    assert r.status_code == 409
    assert "the bootstrap stage of job" in r.text and "was already approved" in r.text
    waiting_at(staged, job_id, "plan")


def test_an_approval_without_a_body_approves_the_stage_waiting(staged):
    job_id = staged.start({"confirm": True})
    waiting_at(staged, job_id, "bootstrap")
    r = staged.client.post(f"/calibrations/{job_id}/approve")
    assert r.status_code == 200, r.text
    waiting_at(staged, job_id, "plan")
    assert staged.runner.answers == [True]


def test_awaiting_approval_is_sent_once_per_stage_and_end_has_an_id(staged):
    job_id = staged.start({"confirm": True})
    for stage in ("bootstrap", "plan"):
        waiting_at(staged, job_id, stage)
        time.sleep(0.1)
        assert staged.client.post(f"/calibrations/{job_id}/approve",
                                  json={"stage": stage}).status_code == 200
    staged.wait(job_id)
    text = staged.client.get(f"/calibrations/{job_id}/events").text
    blocks = [dict(line.split(": ", 1) for line in b.splitlines() if ": " in line)
              for b in text.strip().split("\n\n")]
    waits = [json.loads(b["data"])["data"]["stage"] for b in blocks
             if b.get("event") == "awaiting_approval"]
    assert waits == ["bootstrap", "plan"]
    assert blocks[-1]["event"] == "end"
    assert int(blocks[-1]["id"]) == int(blocks[-2]["id"])  # the last event's: resume ends
    resumed = staged.client.get(f"/calibrations/{job_id}/events",
                                headers={"Last-Event-ID": blocks[-1]["id"]}).text
    assert resumed.startswith(f"id: {blocks[-1]['id']}\nevent: end\n")


class AsksForApproval(FakeRunner):
    """The fake run, after asking for the approval of a plan first (its answer kept)."""

    answer = None

    def __call__(self, config, config_text, options, on_event, cancel):
        self.answer = options.approve({"poses": []}, Path(config.output.dir) / "preview.png")
        return super().__call__(config, config_text, options, on_event, cancel)


def test_an_approval_names_the_api_client_that_gave_it(tmp_path):
    cell = Cell(tmp_path, runner=AsksForApproval())
    job_id = cell.start({"confirm": True})
    deadline = time.monotonic() + 10
    while cell.client.get(f"/calibrations/{job_id}").json()["state"] != "awaiting_approval":
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert cell.client.post(f"/calibrations/{job_id}/approve").status_code == 200
    cell.wait(job_id)
    answer = cell.runner.answer
    assert answer and answer.by == "API client testclient"  # TestClient's peer address
