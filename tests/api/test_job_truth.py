"""What a job's record, its events and ``/health`` say is true: a verify is judged by its
drift, the trigger says who started the job, a queued scheduled run is listed, and a cancel
names its cause and where the arm ended (fake runner, real app)."""

from __future__ import annotations

import time
from pathlib import Path

from service.run.events import Event

from .server_fixtures import Cell, FakeOutcome, FakeRunner


def _calibrated(tmp_path, runner=None) -> Cell:
    cell = Cell(tmp_path, runner=runner)
    assert cell.run()["state"] == "succeeded"
    return cell


def test_a_verify_result_carries_a_drift_verdict_and_no_acceptance(tmp_path):
    cell = _calibrated(tmp_path, FakeRunner(drift=(0.059, 0.007)))
    job = cell.run({"mode": "verify"})
    result = job["result"]
    assert "accepted" not in result and "why" not in result
    verify = cell.config.api.verify
    assert result["verdict"] == {
        "kind": "drift", "within_limits": True, "drift_mm": 0.059, "drift_deg": 0.007,
        "limit_mm": verify.drift_threshold_mm, "limit_deg": verify.drift_threshold_deg,
        "summary": f"drift 0.059 mm, 0.0070 deg (limits {verify.drift_threshold_mm:g} mm, "
                   f"{verify.drift_threshold_deg:g} deg): within the limits",
    }


def test_a_verify_result_has_no_paste_ready_formats_a_calibrations_has(tmp_path):
    cell = _calibrated(tmp_path, FakeRunner(drift=(0.059, 0.007)))
    calibration, verify = cell.client.get("/calibrations").json()["items"][0], cell.run(
        {"mode": "verify"})
    assert "formats" in calibration["result"]
    assert "formats" not in verify["result"]
    assert "drift" in verify["result"] and "T_base_camera" in verify["result"]


def test_a_verify_beyond_its_limits_says_they_are_exceeded(tmp_path):
    cell = _calibrated(tmp_path, FakeRunner(drift=(2.5, 0.007)))
    verdict = cell.run({"mode": "verify"})["result"]["verdict"]
    assert verdict["within_limits"] is False and verdict["summary"].endswith("limits exceeded")


def test_a_calibration_keeps_its_acceptance_verdict(tmp_path):
    cell = Cell(tmp_path)
    assert cell.run()["result"]["accepted"] is True


def test_a_job_started_through_the_api_says_manual(tmp_path):
    assert Cell(tmp_path).run()["trigger"] == "manual"


def test_a_schedule_due_during_a_run_is_listed_as_queued_until_it_starts(tmp_path):
    cell = _calibrated(tmp_path)
    cell.runner.release.clear()
    running = cell.start()
    assert cell.client.put("/schedules/nightly", json={"cron": "* * * * *", "mode": "verify"}
                           ).status_code in (200, 201)
    cell.clock.advance(61)
    cell.app.state.scheduler.tick()
    queued = cell.client.get("/health").json()["queued_runs"]
    assert [(q["schedule"], q["mode"]) for q in queued] == [("nightly", "verify")]
    cell.finish()
    assert cell.client.get(f"/calibrations/{running}").json()["state"] == "succeeded"
    cell.runner.release.clear()
    started = cell.app.state.scheduler.tick()
    assert started[0]["outcome"] == "started", started
    assert cell.client.get("/health").json()["queued_runs"] == []
    job = cell.client.get(f"/calibrations/{started[0]['job_id']}").json()
    assert job["trigger"] == "schedule:nightly"
    cell.finish()


def test_an_operator_s_cancel_names_the_route_the_client_and_where_the_arm_is(tmp_path):
    cell = Cell(tmp_path, runner=FakeRunner(block=True))
    job_id = cell.start()
    assert cell.runner.started.wait(5)
    r = cell.client.post(f"/calibrations/{job_id}/cancel", json={},
                         headers={"X-Handeye-Client": "dashboard"})
    assert r.status_code in (200, 202), r.text
    error = cell.wait(job_id)["error"]
    assert error.startswith(f"cancelled by the operator from the dashboard (POST /calibrations/"
                            f"{job_id}/cancel, client testclient); the arm was stopped"), error


class ApprovalRunner(FakeRunner):
    """Waits at the plan's approval like the real runner, and says where the arm is."""

    def __call__(self, config, config_text, options, on_event, cancel):
        out = Path(options.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.started.set()
        on_event(Event("step", "waiting for the operator to approve the plan",
                       {"step": "approval"}))
        if options.approve({"poses": []}, out / "plan-preview.png"):
            return FakeOutcome("succeeded", None, None, None)
        outcome = FakeOutcome("cancelled", None, None, "not approved")
        outcome.arm = "nothing moved after the bootstrap, the arm is at home"
        return outcome


def test_a_stop_of_the_service_during_approval_is_not_called_an_operator_s_cancel(tmp_path):
    cell = Cell(tmp_path, runner=ApprovalRunner())
    job_id = cell.start({"confirm": True})
    assert cell.runner.started.wait(5)
    deadline = time.monotonic() + 10
    while cell.client.get(f"/calibrations/{job_id}").json()["state"] != "awaiting_approval":
        assert time.monotonic() < deadline, "the job never waited for approval"
        time.sleep(0.01)
    cell.jobs.halt("the service was stopped (SIGTERM)")
    job = cell.wait(job_id)
    assert job["error"] == ("the service was stopped (SIGTERM); nothing moved after the "
                            "bootstrap, the arm is at home")


def test_an_approval_timeout_states_the_timeout_and_where_the_arm_is(tmp_path):
    cell = Cell(tmp_path, runner=ApprovalRunner())
    cell.config.run.approval_timeout_s = 0.2
    job = cell.run({"confirm": True})
    assert job["error"] == ("the plan was not approved within 0.2 s (run.approval_timeout_s); "
                            "nothing moved after the bootstrap, the arm is at home")


def test_a_queued_verify_with_nothing_to_verify_is_refused_when_the_robot_frees(tmp_path):
    cell = Cell(tmp_path, runner=FakeRunner(block=True))
    running = cell.start()
    assert cell.runner.started.wait(5)
    assert cell.client.put("/schedules/nightly", json={"cron": "* * * * *", "mode": "verify"}
                           ).status_code in (200, 201)
    cell.clock.advance(61)
    assert cell.app.state.scheduler.tick()[0]["outcome"] == "queued"
    cell.client.post(f"/calibrations/{running}/cancel", json={})
    assert cell.wait(running)["state"] == "cancelled"  # no active transform came of it
    done = cell.app.state.scheduler.tick()
    assert [(d["outcome"], d["job_id"]) for d in done] == [("skipped", None)], done
    assert "no active transform to verify" in done[0]["note"]
    assert cell.client.get("/health").json()["queued_runs"] == []
