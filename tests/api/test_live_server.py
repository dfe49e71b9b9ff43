"""The service as users run it: ``serve`` in its own process on 127.0.0.1, the
real runner, the simulated cell (its controller on UR's fixed ports, on a loopback
address of its own, so these tests can run beside another sim run)."""

from __future__ import annotations

from pathlib import Path

import httpx
import numpy as np
import pytest
import yaml

from service.api.app import serve
from service.config import parse_config
from solver.transforms import transform_error
from tests.service.sim_fixtures import free_loopback_host

from .lifecycle_fixtures import sse_until, wait_state
from .server_fixtures import LiveServer, sim_doc

pytestmark = pytest.mark.slow

try:
    from service.run.runner import run_calibration  # noqa: F401

    RUNNER_MISSING = None
except ImportError as e:
    RUNNER_MISSING = f"service.run.runner.run_calibration cannot be imported yet: {e}"

needs_runner = pytest.mark.skipif(RUNNER_MISSING is not None, reason=RUNNER_MISSING or "")

RUN_TIMEOUT_S = 280.0
# An accepted result lies within this many acceptance limits of the simulated truth. Not 3
# of its own 1-sigma: the sim reports flange poses with a realistic kinematic bias that the
# noise-only sigma does not cover.
TRUTH_TOLERANCE = 2.0


def write_config(tmp_path: Path, **api: object) -> Path:
    doc = sim_doc(tmp_path, **api)
    doc["robot"]["host"] = free_loopback_host()
    doc["sim"]["time_scale"] = 20.0
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.fixture
def cell_yaml(tmp_path):
    return write_config(tmp_path)


@pytest.fixture
def server(cell_yaml):
    s = LiveServer(cell_yaml).start()
    yield s
    s.stop()


def sse_events(url: str, until=None, timeout_s: float = RUN_TIMEOUT_S) -> list[tuple[str, dict]]:
    """An event stream up to its ``end`` (or ``until``), read without a token."""
    return sse_until(url, until, timeout_s, headers={})


def first_pose(kind: str, data: dict) -> bool:
    return kind == "pose"



# the served process, without a run ------------------------------------------------


def test_served_service_answers_health_and_openapi(server):
    health = httpx.get(f"{server.url}/health").json()
    assert health["status"] == "ok" and health["robot_busy"] is False
    assert "/calibrations" in httpx.get(f"{server.url}/openapi.json").json()["paths"]


def test_served_service_with_env_token_rejects_an_anonymous_post(cell_yaml):
    s = LiveServer(cell_yaml, env={"HANDEYE_TOKEN": "line-7"}).start()
    try:
        r = httpx.post(f"{s.url}/calibrations")
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    finally:
        s.stop()


def test_served_service_without_a_configured_token_rejects_an_anonymous_post(server):
    r = httpx.post(f"{server.url}/calibrations", json={})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"


def test_serve_reports_a_bad_config_with_exit_code_2(tmp_path, capsys):
    assert serve(str(tmp_path / "missing.yaml")) == 2
    assert "missing.yaml" in capsys.readouterr().err


# one-click runs on the simulated cell -------------------------------------------


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A served cell after the one-click flow: POST, then the event stream until the end."""
    if RUNNER_MISSING:
        pytest.skip(RUNNER_MISSING)
    cell_yaml = write_config(tmp_path_factory.mktemp("calibrated"))
    server = LiveServer(cell_yaml).start()
    try:
        r = httpx.post(f"{server.url}/calibrations", json={"n_poses": 8}, headers=server.auth)
        assert r.status_code == 202
        job_id = r.json()["id"]
        events = sse_events(f"{server.url}/calibrations/{job_id}/events")
        yield server, cell_yaml, job_id, events
    finally:
        server.stop()


def test_one_click_run_streams_its_progress_until_it_succeeds(calibrated):
    _, _, job_id, events = calibrated
    assert events[-1] == ("end", {"id": job_id, "state": "succeeded", "error": None}), events
    kinds = [k for k, _ in events]
    assert {"step", "pose", "detection", "residuals", "result"} <= set(kinds)


def test_one_click_result_recovers_the_simulated_truth(calibrated):
    server, cell_yaml, job_id, _ = calibrated
    job = httpx.get(f"{server.url}/calibrations/{job_id}", headers=server.auth).json()
    result = job["result"]
    assert result["accepted"], result["why"]
    config = parse_config(yaml.safe_load(cell_yaml.read_text()))
    dr, dt = transform_error(np.asarray(result["T_base_camera"]), config.truth()[0])
    assert dt <= TRUTH_TOLERANCE * config.acceptance.max_translation_mm_1sigma
    assert dr <= TRUTH_TOLERANCE * config.acceptance.max_rotation_deg_1sigma
    assert Path(job["mcap_path"]).is_file()


def test_plan_and_result_report_the_1_sigma_on_one_basis(calibrated):
    server, _, job_id, events = calibrated
    planned = [d for k, d in events if k == "step" and "predicted" in d["data"]][-1]
    assert "predicted statistical 1-sigma" in planned["message"]
    assert "including the arm's declared accuracy" in planned["message"]
    result = httpx.get(f"{server.url}/calibrations/{job_id}", headers=server.auth).json()["result"]
    sigma = result["sigma"]
    assert sigma["predicted"] == planned["data"]["predicted"]
    assert sigma["measured"]["statistical"]["translation_mm_1sigma"] == (
        result["uncertainty"]["statistical"]["translation_mm_1sigma"])
    assert sigma["measured"]["including_robot_accuracy"]["translation_mm_1sigma"] == (
        result["uncertainty"]["translation_mm_1sigma"])
    assert result["verdict"]["kind"] == "acceptance"


def test_one_click_result_is_published_as_the_active_transform(calibrated):
    server, _, job_id, _ = calibrated
    job = httpx.get(f"{server.url}/calibrations/{job_id}", headers=server.auth).json()
    transform = httpx.get(f"{server.url}/transform").json()
    assert transform["job_id"] == job_id
    np.testing.assert_allclose(transform["matrix"], job["result"]["T_base_camera"])
    assert "static_transform_publisher" in transform["ros_static_transform_publisher"]


def test_verify_run_measures_the_drift_of_the_active_transform(calibrated):
    server, cell_yaml, _, _ = calibrated
    r = httpx.post(f"{server.url}/calibrations", json={"mode": "verify"}, headers=server.auth)
    assert r.status_code == 202, r.text
    events = sse_events(f"{server.url}/calibrations/{r.json()['id']}/events")
    assert events[-1][1]["state"] == "succeeded", events[-3:]
    job = httpx.get(f"{server.url}/calibrations/{r.json()['id']}", headers=server.auth).json()
    drift = job["result"]["drift"]
    verify = parse_config(yaml.safe_load(cell_yaml.read_text())).api.verify
    assert drift["translation_mm"] <= verify.drift_threshold_mm
    assert drift["rotation_deg"] <= verify.drift_threshold_deg
    assert drift["exceeded"] is False
    assert "accepted" not in job["result"], "a verify is judged by its drift only"
    assert "formats" not in job["result"], "a verify's pose is not one to paste"
    assert job["result"]["verdict"]["kind"] == "drift"
    assert job["result"]["verdict"]["within_limits"] is True
    result_event = [d for k, d in events if k == "result"][-1]
    assert result_event["data"]["verdict"]["kind"] == "drift"
    assert "accepted" not in result_event["data"]
    assert "within the limits" in result_event["message"]
    metrics = httpx.get(f"{server.url}/metrics").text
    assert (f'handeye_last_drift_mm{{cell_id="default"}} {float(drift["translation_mm"])!r}'
            in metrics)


@needs_runner
def test_second_post_during_a_run_is_409(server):
    job_id = httpx.post(f"{server.url}/calibrations", json={"n_poses": 6},
                        headers=server.auth).json()["id"]
    r = httpx.post(f"{server.url}/calibrations", json={"n_poses": 6}, headers=server.auth)
    assert r.status_code == 409 and r.json()["job_id"] == job_id
    httpx.post(f"{server.url}/calibrations/{job_id}/cancel", timeout=30, headers=server.auth)
    wait_state(server, job_id, ("cancelled", "succeeded", "failed"))


@needs_runner
def test_cancel_mid_run_stops_the_arm_and_keeps_the_log(server):
    job_id = httpx.post(f"{server.url}/calibrations", json={"n_poses": 8},
                        headers=server.auth).json()["id"]
    events = sse_events(f"{server.url}/calibrations/{job_id}/events", until=first_pose)
    assert events[-1][0] == "pose", events[-3:]
    r = httpx.post(f"{server.url}/calibrations/{job_id}/cancel", timeout=30,
                   headers=server.auth)
    assert r.status_code in (200, 202), r.text
    job = wait_state(server, job_id, ("cancelled", "succeeded", "failed"), timeout_s=30)
    assert job["state"] == "cancelled"
    assert job["error"].startswith(f"cancelled by the operator through the API (POST "
                                   f"/calibrations/{job_id}/cancel, client 127.0.0.1); "
                                   "the arm was stopped"), job["error"]
    assert Path(job["mcap_path"]).is_file()
    assert httpx.get(f"{server.url}/health").json()["robot_busy"] is False


@needs_runner
def test_restart_during_a_run_marks_the_job_interrupted(cell_yaml):
    first = LiveServer(cell_yaml).start()
    try:
        job_id = httpx.post(f"{first.url}/calibrations", json={"n_poses": 8},
                            headers=first.auth).json()["id"]
        events = sse_events(f"{first.url}/calibrations/{job_id}/events", until=first_pose)
        assert events[-1][0] == "pose", events[-3:]
    finally:
        first.kill()
    second = LiveServer(cell_yaml).start()
    try:
        job = httpx.get(f"{second.url}/calibrations/{job_id}", headers=second.auth).json()
        assert job["state"] == "interrupted"
        assert job["mcap_path"] and Path(job["mcap_path"]).is_file()
        assert httpx.get(f"{second.url}/health").json()["robot_busy"] is False
    finally:
        second.stop()
