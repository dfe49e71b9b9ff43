"""What the API promises a client is what it does (issue 28, items 6, 7, 9): a wrong token
is 401 everywhere, request bodies are strict, every answer a client reads has a schema with
units, one time convention, the missing routes. Against a real HTTP server (uvicorn) on a
random loopback address; answers are validated against the service's own OpenAPI schema.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from datetime import datetime

import httpx
import jsonschema
import pytest
import yaml

from .http_fixtures import ThreadServer, free_loopback_address
from .server_fixtures import ROOT, SIM_YAML, Cell, FakeRunner, sim_doc

WRONG = {"Authorization": "Bearer not-the-token"}


def serve(tmp_path, runner=None, **api) -> Cell:
    host, port = free_loopback_address()
    cell = Cell(tmp_path, runner=runner, bind_host=host, **api)
    cell.server = ThreadServer(cell.app, host, port).start()
    cell.url = cell.server.url
    cell.http = httpx.Client(base_url=cell.url, headers=cell.auth, timeout=30)
    cell.public = httpx.Client(base_url=cell.url, timeout=30)
    return cell


@pytest.fixture
def served(tmp_path, monkeypatch):
    monkeypatch.delenv("HANDEYE_TOKEN", raising=False)
    cell = serve(tmp_path)
    yield cell
    cell.finish()
    cell.server.stop()


@pytest.fixture
def blocked(tmp_path, monkeypatch):
    monkeypatch.delenv("HANDEYE_TOKEN", raising=False)
    cell = serve(tmp_path, runner=FakeRunner(block=True))
    yield cell
    cell.finish()
    cell.server.stop()


def spec(cell) -> dict:
    return cell.public.get("/openapi.json").json()


def conforms(cell, schema_name: str, doc: dict) -> None:
    """``doc`` is valid against ``components.schemas[schema_name]`` of the served schema."""
    root = {"$ref": f"#/components/schemas/{schema_name}", "components": spec(cell)["components"]}
    jsonschema.Draft202012Validator(root).validate(doc)


def response_schema(cell, path: str, method: str = "get", status: str = "200") -> dict:
    content = spec(cell)["paths"][path][method]["responses"][status].get("content", {})
    return content.get("application/json", {}).get("schema", {})


def is_iso_utc(text: str) -> bool:
    return datetime.fromisoformat(text).utcoffset().total_seconds() == 0


def run_job(cell, body=None) -> dict:
    r = cell.http.post("/calibrations", json={} if body is None else body)
    assert r.status_code == 202, r.text
    cell.jobs.wait(r.json()["id"], timeout_s=10)
    return cell.http.get(f"/calibrations/{r.json()['id']}").json()


# 28.6: a token that is sent must be the right one ---------------------------------


@pytest.mark.parametrize("path", ["/calibrations", "/transform", "/schedules", "/metrics",
                                  "/drift", "/drift.svg", "/health", "/calibrations/x"])
def test_a_wrong_token_on_a_read_is_401_with_the_bearer_challenge(served, path):
    r = served.public.get(path, headers=WRONG)
    assert r.status_code == 401, r.text
    assert r.headers["www-authenticate"] == "Bearer" and "wrong" in r.json()["detail"]


def test_a_malformed_authorization_header_on_a_read_is_401(served):
    assert served.public.get("/calibrations", headers={"Authorization": "Basic Zm9v"}
                             ).status_code == 401


def test_without_a_token_the_same_reads_are_anonymous_on_the_loopback(served):
    assert served.public.get("/calibrations").status_code == 200
    assert served.public.get("/health").status_code == 200


def test_the_right_token_reads(served):
    assert served.http.get("/calibrations").status_code == 200


# 28.7: strict request bodies -------------------------------------------------------


@pytest.mark.parametrize("body,field", [
    ({"confirm": 0}, "confirm"), ({"confirm": 1}, "confirm"), ({"confirm": "yes"}, "confirm"),
    ({"confirm": "off"}, "confirm"), ({"confirm": "no"}, "confirm"),
    ({"n_poses": "5"}, "n_poses"), ({"n_poses": 5.5}, "n_poses"), ({"n_poses": True}, "n_poses"),
    ({"speed_scale": "0.5"}, "speed_scale"), ({"mode": "Calibrate"}, "mode"),
    ({"n_poses": 5, "extra": 1}, "extra"),
])
def test_a_loosely_typed_start_body_is_422_naming_the_field_and_starts_nothing(
        blocked, body, field):
    r = blocked.http.post("/calibrations", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", field]
    assert blocked.runner.calls == []


def test_a_start_without_a_body_is_422_naming_the_body(blocked):
    r = blocked.http.post("/calibrations")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body"]
    assert blocked.runner.calls == []


def test_a_start_with_a_null_body_is_422(blocked):
    r = blocked.http.post("/calibrations", content=b"null",
                          headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][0] == "body"
    assert blocked.runner.calls == []


def test_an_empty_object_starts_a_run_with_the_config_defaults(served):
    assert run_job(served, {})["state"] == "succeeded"
    assert served.runner.calls[-1].n_poses is None


def test_a_whole_number_written_as_a_float_is_that_integer(served):
    run_job(served, {"n_poses": 5.0})
    assert served.runner.calls[-1].n_poses == 5 and type(served.runner.calls[-1].n_poses) is int


def test_a_schedule_with_enabled_0_is_422_naming_it(served):
    r = served.http.put("/schedules/x", json={"cron": "0 3 * * *", "enabled": 0})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "enabled"]


def test_the_schema_requires_the_start_body(served):
    assert spec(served)["paths"]["/calibrations"]["post"]["requestBody"]["required"] is True


def test_an_unknown_query_parameter_is_422_naming_it(served):
    r = served.http.get("/calibrations", params={"limt": 5})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["query", "limt"]
    assert "limit" in r.json()["detail"][0]["msg"]


# 28.9: schemas and units -------------------------------------------------------------


@pytest.mark.parametrize("path,method,name", [
    ("/transform", "get", "TransformOut"),
    ("/calibrations/{job_id}/plan", "get", "PlanOut"),
    ("/checks", "post", "CheckReportOut"),
    ("/calibrations/{job_id}/activate", "post", "TransformOut"),
    ("/drift", "get", "DriftHistoryOut"),
    ("/schedules/{name}", "get", "ScheduleOut"),
])
def test_every_answer_a_client_reads_has_a_schema(served, path, method, name):
    assert response_schema(served, path, method) == {"$ref": f"#/components/schemas/{name}"}


def test_the_job_result_and_progress_have_schemas_and_mode_an_enum(served):
    job = spec(served)["components"]["schemas"]["JobOut"]["properties"]
    assert {"$ref": "#/components/schemas/JobResult"} in job["result"]["anyOf"]
    assert job["progress"] == {"$ref": "#/components/schemas/Progress"}
    assert set(job["mode"]["enum"]) == {"calibrate", "verify", "dry_run"}
    step = spec(served)["components"]["schemas"]["Progress"]["properties"]["step"]
    assert {"connect", "bootstrap", "plan", "approval", "capture", "solve", "home"} <= set(
        step["enum"])


def test_every_progress_step_the_runner_sets_is_in_the_schema_enum(served):
    source = (ROOT / "service" / "run" / "runner.py").read_text()
    used = set(re.findall(r'set_step\("([a-z ]+)"', source))
    used |= set(re.findall(r'self\.step = "([a-z ]+)"', source))
    used |= set(re.findall(r'step="([a-z ]+)"', source))
    enum = spec(served)["components"]["schemas"]["Progress"]["properties"]["step"]["enum"]
    assert used and used <= set(enum)


@pytest.mark.parametrize("schema,field,words", [
    ("TransformOut", "matrix", ["4x4", "metres", "T_base_camera", "T_flange_camera"]),
    ("UrPose", None, ["metres", "rotation vector", "radians"]),
    ("JobResult", "noise", ["pixel_px", "[px]", "variance_factor", "0 or 1"]),
    ("PlanPose", "joints", ["rad"]),
    ("Uncertainty", "translation_mm_1sigma", ["[mm]"]),
])
def test_fields_state_their_units_and_meaning(served, schema, field, words):
    text = json.dumps(spec(served)["components"]["schemas"] if field is None else
                      spec(served)["components"]["schemas"][schema]["properties"][field])
    for w in words:
        assert w in text, (schema, field, w)


def test_the_description_lists_every_sse_event_kind_and_the_time_convention(served):
    description = spec(served)["info"]["description"]
    for kind in ("step", "pose", "detection", "residuals", "awaiting_approval", "result", "log",
                 "error", "end", "safe_state", "live_view"):
        assert f"`{kind}`" in description
    assert "ISO 8601" in description and "UTC" in description


def test_dry_run_is_described_as_moving_nothing(served):
    mode = spec(served)["components"]["schemas"]["StartRequest"]["properties"]["mode"]
    dry = mode["description"].split("dry_run:")[1]
    assert "without moving the arm" in dry and "plan and move" not in mode["description"]


def test_the_last_event_id_header_is_not_nullable(served):
    params = spec(served)["paths"]["/calibrations/{job_id}/events"]["get"]["parameters"]
    header = next(p for p in params if p["name"].lower() == "last-event-id")
    assert header["schema"]["type"] == "integer" and "anyOf" not in header["schema"]


def test_a_job_answer_conforms_to_its_schema(served):
    job = run_job(served)
    conforms(served, "JobOut", job)
    assert job["result"]["accepted"] is True and job["mode"] == "calibrate"


def test_the_transform_conforms_to_its_schema_with_iso_times(served):
    run_job(served)
    transform = served.http.get("/transform").json()
    conforms(served, "TransformOut", transform)
    assert is_iso_utc(transform["activated_at"]) and len(transform["matrix"]) == 4


def test_the_last_drift_time_is_iso_utc_like_every_other_time(served):
    run_job(served)
    run_job(served, {"mode": "verify"})
    drift = served.http.get("/transform").json()["last_drift"]
    assert isinstance(drift["at"], str) and is_iso_utc(drift["at"])
    conforms(served, "TransformOut", served.http.get("/transform").json())


def test_events_carry_their_time_as_iso_utc_and_epoch_seconds(served):
    job = run_job(served)
    text = served.http.get(f"/calibrations/{job['id']}/events").text
    events = [json.loads(line[6:]) for line in text.splitlines() if line.startswith("data: ")]
    timed = [e for e in events if "t_s" in e]
    assert timed
    for e in timed:
        assert datetime.fromisoformat(e["at"]).timestamp() == pytest.approx(e["t_s"], abs=1e-3)


def test_a_real_plan_document_conforms_to_the_plan_schema(served, tmp_path):
    r = subprocess.run([sys.executable, "-m", "service.cli", "plan", "--config", str(SIM_YAML),
                        "--json"], capture_output=True, text=True, cwd=ROOT, timeout=240,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    conforms(served, "PlanOut", doc)
    assert "cell_config_sha256" in doc and "config_sha256" not in doc


def test_a_plan_document_for_the_kinematic_model_conforms_to_the_plan_schema(served, tmp_path):
    import yaml

    d = yaml.safe_load(SIM_YAML.read_text())
    d["solve"]["kinematics"] = "on"
    cfg = tmp_path / "kinematics.yaml"
    cfg.write_text(yaml.safe_dump(d))
    r = subprocess.run([sys.executable, "-m", "service.cli", "plan", "--config", str(cfg),
                        "--json", "--n-poses", "6"], capture_output=True, text=True, cwd=ROOT,
                       timeout=240, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    conforms(served, "PlanOut", doc)
    assert doc["kinematics"]["touch_error_mm_1sigma"]["model_on"]["rms_mm"] > 0


def test_health_names_the_running_job_apart_from_the_active_transform(blocked):
    r = blocked.http.post("/calibrations", json={})
    assert blocked.runner.started.wait(5)
    health = blocked.public.get("/health").json()
    assert health["running_job_id"] == r.json()["id"]
    props = spec(blocked)["components"]["schemas"]["HealthOut"]["properties"]
    assert props["active_job_id"].get("deprecated") is True


def test_health_says_whether_get_transform_has_an_answer(served):
    assert served.public.get("/health").json()["has_active_transform"] is False
    assert served.public.get("/transform").status_code == 404
    run_job(served)  # accepted and activated (api.auto_activate)
    assert served.public.get("/health").json()["has_active_transform"] is True
    assert served.public.get("/transform").status_code == 200


def test_put_schedule_answers_201_on_create_and_200_on_replace(served):
    r = served.http.put("/schedules/nightly", json={"cron": "0 3 * * *"})
    assert r.status_code == 201 and r.headers["location"] == "/schedules/nightly"
    r = served.http.put("/schedules/nightly", json={"cron": "0 4 * * *"})
    assert r.status_code == 200 and r.json()["cron"] == "0 4 * * *"


def test_get_schedule_reads_one_schedule_or_404(served):
    served.http.put("/schedules/nightly", json={"cron": "0 3 * * *", "mode": "verify"})
    r = served.public.get("/schedules/nightly")
    assert r.status_code == 200 and r.json()["name"] == "nightly"
    conforms(served, "ScheduleOut", r.json())
    assert served.public.get("/schedules/other").status_code == 404


def test_drift_history_is_json_newest_first_with_the_thresholds(served):
    run_job(served)
    first = run_job(served, {"mode": "verify"})
    second = run_job(served, {"mode": "verify"})
    doc = served.public.get("/drift").json()
    conforms(served, "DriftHistoryOut", doc)
    assert [p["job_id"] for p in doc["items"]] == [second["id"], first["id"]]
    assert doc["items"][0]["translation_mm"] == pytest.approx(0.2)
    assert doc["threshold_mm"] == served.config.api.verify.drift_threshold_mm
    assert is_iso_utc(doc["items"][0]["at"])


# 25.3: the schema's security is the service's ----------------------------------------


def test_reads_declare_the_token_optional_where_they_are_anonymous(served):
    paths = spec(served)["paths"]
    assert {} in paths["/calibrations"]["get"]["security"]
    assert {} in paths["/health"]["get"]["security"]
    assert {} not in paths["/calibrations"]["post"]["security"]


def test_reads_declare_the_token_required_where_reads_need_it(tmp_path, monkeypatch):
    monkeypatch.delenv("HANDEYE_TOKEN", raising=False)
    cell = serve(tmp_path, read_requires_token=True)
    try:
        paths = spec(cell)["paths"]
        assert paths["/calibrations"]["get"]["security"] == [{"HTTPBearer": []}]
        assert cell.public.get("/calibrations").status_code == 401
        assert {} in paths["/health"]["get"]["security"]
    finally:
        cell.finish()
        cell.server.stop()


def test_the_cell_check_answer_conforms_to_its_schema(tmp_path, monkeypatch):
    from service.api.app import create_app
    from service.config import parse_config
    from tests.service.sim_fixtures import free_loopback_host

    monkeypatch.delenv("HANDEYE_TOKEN", raising=False)
    doc = sim_doc(tmp_path, token="check-token")
    doc["robot"]["host"] = free_loopback_host()  # the simulated controller's own address
    host, port = free_loopback_address()
    app = create_app(parse_config(doc), yaml.safe_dump(doc), scheduler_tick_s=None,
                     bind_host=host)
    server = ThreadServer(app, host, port).start()
    try:
        r = httpx.post(f"{server.url}/checks", json={}, timeout=240,
                       headers={"Authorization": "Bearer check-token"})
        assert r.status_code == 200, r.text
        root = {"$ref": "#/components/schemas/CheckReportOut",
                "components": app.openapi()["components"]}
        jsonschema.Draft202012Validator(root).validate(r.json())
        assert r.json()["items"] and is_iso_utc(r.json()["checked_at"])
    finally:
        server.stop()


def test_the_pages_may_be_opened_with_any_query(served):
    assert served.public.get("/docs", params={"from": "hmi"}).status_code == 200
    assert served.public.get("/", params={"from": "hmi"}).status_code == 200
