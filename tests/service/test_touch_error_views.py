"""The predicted touch error over the working volume as every view shows it: the result
JSON's ``touch_error`` (solver.touch's numbers), the CLI's solve/calibrate summary, the
report (figures and map) and the dashboard's map route.

A synthetic UR5e cell whose arm is not the controller's (solver.synthetic), solved with
the kinematic error model on and off: no simulated run."""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from planner.kinematic_correction import arm_geometry
from service.cli import _summary
from service.log.recording import RunRecorder
from service.log.report import render_report, report_context
from service.run.pipeline import Prepared, result_json
from solver.calibrate import SolveOptions, calibrate
from solver.kinematic_solve import parameter_covariance, physical_arm_of
from solver.problem import TargetSpec
from solver.synthetic import (
    default_intrinsics,
    default_unknowns,
    make_joint_scene,
    random_joint_stations,
    random_physical_arm,
)
from solver.touch import task_of_samples, touch_error_map, transform_only_map

ARM = arm_geometry("ur5e", 0.6, (0.0, 0.0, 0.04))
TARGET = TargetSpec(type="checkerboard", squares_x=6, squares_y=5, square_size_m=0.04)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(4)
    phys = random_physical_arm(ARM, rng, stiffness_nm_per_rad=None)
    intr = default_intrinsics()
    X, Y = default_unknowns("eye_to_hand", rng)
    q = random_joint_stations("eye_to_hand", intr, TARGET, X, Y, phys, 15, rng)
    s = make_joint_scene("eye_to_hand", intr, TARGET, X, Y, phys, q, pixel_noise_px=0.1,
                         rng=rng)
    s.problem.arm = ARM
    return s


@pytest.fixture(scope="module")
def with_kinematics(scene):
    res = calibrate(scene.problem, SolveOptions(kinematics="on", robot_accuracy_mm=0.3))
    return result_json(res, Prepared(scene.problem, [], False))


@pytest.fixture(scope="module")
def without_kinematics(scene):
    res = calibrate(scene.problem, SolveOptions(kinematics="off"))
    return result_json(res, Prepared(scene.problem, [], False))


def _figures(line: str) -> tuple[float, float]:
    m = re.search(r"RMS ([0-9.]+) mm, max ([0-9.]+) mm", line)
    assert m, line
    return float(m.group(1)), float(m.group(2))


def _used(scene, out: dict) -> list:
    used = set(out["samples_used"])
    return [s for s in scene.problem.samples if s.index in used]


def _report_html(tmp_path, scene, result: dict) -> str:
    rec = RunRecorder(tmp_path / "run.mcap", config_text="setup: eye_to_hand\n",
                      software_version="test", metadata={"mode": "calibrate"})
    intr = scene.problem.intrinsics
    for s in scene.problem.samples[:3]:
        rec.log_frame(s.index, np.full((intr.height, intr.width), 120, np.uint8),
                      1_767_323_046_000_000_000 + s.index, intr, T_base_flange=s.T_base_flange,
                      joints=s.joints, detection=s.detection, reason=None,
                      label=f"pose {s.index}", step="capture")
    rec.log_result({**result, "accepted": True, "why": ["all acceptance limits met"]})
    rec.close()
    return render_report(report_context(rec.path, replay=False))


def test_the_results_figures_are_solver_touchs_for_that_result(scene, with_kinematics):
    out = with_kinematics
    block = out["kinematics"]
    assert block["used"] and out["touch_error"]["basis"] == "kinematics"
    samples = _used(scene, out)
    arm, theta = physical_arm_of(block)
    m = touch_error_map("eye_to_hand", arm, theta, parameter_covariance(block),
                        np.array(out["T_base_camera"]), np.array(block["T_base_camera"]),
                        np.array([s.joints for s in samples]),
                        task_of_samples([s.T_base_flange for s in samples]))
    s = m.summary()
    te = out["touch_error"]
    for key in ("uncorrected", "corrected"):
        assert te[key]["rms"] == pytest.approx(s[key]["rms"], rel=1e-9)
        assert te[key]["max"] == pytest.approx(s[key]["max"], rel=1e-9)
    assert te["uncorrected"]["rms"] > te["corrected"]["rms"] > 0
    np.testing.assert_allclose(np.array(te["top_view_uncorrected_mm"], dtype=float),
                               m.top_view(), rtol=1e-9)


def test_the_cli_summary_prints_both_figures_as_the_result_has_them(with_kinematics):
    text = _summary(with_kinematics, "handeye solve test")
    te = with_kinematics["touch_error"]
    without = next(ln for ln in text.splitlines() if "without correction" in ln)
    with_ = next(ln for ln in text.splitlines() if "with correction" in ln)
    for line, key in ((without, "uncorrected"), (with_, "corrected")):
        rms, mx = _figures(line)
        assert rms == pytest.approx(te[key]["rms"], abs=5e-4)
        assert mx == pytest.approx(te[key]["max"], abs=5e-4)
    assert "predicted touch error over the working volume" in text


def test_without_a_kinematics_estimate_the_cli_says_transform_only_and_no_correction(
        scene, without_kinematics):
    out = without_kinematics
    te = out["touch_error"]
    assert te["basis"] == "transform_only" and te["corrected"] is None
    stat = out["uncertainty"]["statistical"]
    m = transform_only_map("eye_to_hand", np.array(out["T_base_camera"]),
                           np.array([s.T_base_flange for s in _used(scene, out)]),
                           task_of_samples([s.T_base_flange for s in _used(scene, out)]),
                           stat["translation_mm_1sigma"], stat["rotation_deg_1sigma"])
    assert te["uncorrected"]["rms"] == pytest.approx(m.summary()["uncorrected"]["rms"])
    text = _summary(out, "handeye solve test")
    line = next(ln for ln in text.splitlines() if "transform only" in ln)
    assert _figures(line) == pytest.approx((te["uncorrected"]["rms"], te["uncorrected"]["max"]),
                                           abs=5e-4)
    assert "correction unavailable: no kinematics estimate" in text


def test_the_report_shows_the_figures_and_the_map(tmp_path, scene, with_kinematics):
    html = _report_html(tmp_path, scene, with_kinematics)
    te = with_kinematics["touch_error"]
    part = re.search(r'<ul id="touch-error">(.*?)</ul>', html, re.S).group(1)
    assert _figures(re.search(r"without correction[^<]*", part).group(0)) == pytest.approx(
        (te["uncorrected"]["rms"], te["uncorrected"]["max"]), abs=5e-4)
    assert _figures(re.search(r"with correction[^<]*", part).group(0)) == pytest.approx(
        (te["corrected"]["rms"], te["corrected"]["max"]), abs=5e-4)
    uri = re.search(r'id="touch-error-map"[^>]*src="data:image/svg\+xml;base64,([^"]+)"', html)
    svg = base64.b64decode(uri.group(1)).decode()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    assert "without correction" in svg and "with correction" in svg


def test_the_report_of_a_result_without_kinematics_says_correction_is_unavailable(
        tmp_path, scene, without_kinematics):
    html = _report_html(tmp_path, scene, without_kinematics)
    part = re.search(r'<ul id="touch-error">(.*?)</ul>', html, re.S).group(1)
    assert "transform only" in part and "correction unavailable: no kinematics estimate" in part
    assert 'id="touch-error-map"' in html


def test_the_dashboards_map_route_draws_the_jobs_touch_error(tmp_path, with_kinematics):
    from tests.api.server_fixtures import Cell, FakeRunner

    c = Cell(tmp_path, runner=FakeRunner(
        result_extra={"touch_error": with_kinematics["touch_error"]}))
    try:
        job = c.run()
        r = c.client.get(f"/calibrations/{job['id']}/touch-error.svg")
        assert r.status_code == 200 and r.headers["content-type"].startswith("image/svg+xml")
        assert "with correction" in r.text
    finally:
        c.finish()


def test_the_map_route_of_a_job_without_touch_error_is_404(tmp_path):
    from tests.api.server_fixtures import Cell

    c = Cell(tmp_path)
    try:
        job = c.run()
        r = c.client.get(f"/calibrations/{job['id']}/touch-error.svg")
        assert r.status_code == 404 and "no predicted touch error" in r.text
    finally:
        c.finish()


def test_a_solves_kinematics_block_carries_its_schema_version(with_kinematics):
    from solver.kinematic_solve import KINEMATICS_SCHEMA, KINEMATICS_SCHEMA_VERSION

    block = with_kinematics["kinematics"]
    assert (block["schema"], block["schema_version"]) == (KINEMATICS_SCHEMA,
                                                          KINEMATICS_SCHEMA_VERSION)


def test_a_solves_touch_error_block_carries_its_schema_version(with_kinematics,
                                                                without_kinematics):
    from service.touch_error import TOUCH_ERROR_SCHEMA, TOUCH_ERROR_SCHEMA_VERSION

    for out in (with_kinematics, without_kinematics):
        block = out["touch_error"]
        assert (block["schema"], block["schema_version"]) == (TOUCH_ERROR_SCHEMA,
                                                              TOUCH_ERROR_SCHEMA_VERSION)


# --- the published schemas describe the versioned blocks ------------------------------------


@pytest.fixture(scope="module")
def served_result_schema(tmp_path_factory, with_kinematics):
    """The result schema a real served cell publishes (``/openapi.json``'s ``JobResult``),
    and the result of a job whose runner returned the solve's blocks, as the API serves it."""
    import httpx

    from tests.api.http_fixtures import ThreadServer, free_loopback_address
    from tests.api.server_fixtures import Cell, FakeRunner

    host, port = free_loopback_address()
    cell = Cell(tmp_path_factory.mktemp("schema"), bind_host=host, runner=FakeRunner(
        result_extra={k: with_kinematics[k] for k in ("kinematics", "touch_error")}))
    server = ThreadServer(cell.app, host, port).start()
    try:
        spec = httpx.get(f"{server.url}/openapi.json", timeout=30).json()
        r = httpx.post(f"{server.url}/calibrations", json={}, headers=cell.auth, timeout=30)
        assert r.status_code == 202, r.text
        cell.jobs.wait(r.json()["id"], timeout_s=10)
        job = httpx.get(f"{server.url}/calibrations/{r.json()['id']}", headers=cell.auth,
                        timeout=30)
        assert job.status_code == 200, job.text
        return ({"$ref": "#/components/schemas/JobResult", "components": spec["components"]},
                job.json()["result"])
    finally:
        server.stop()


def _result_file(tmp_path, out: dict) -> dict:
    """``out`` written as ``handeye solve --json`` writes it, and read back."""
    import json

    from service.cli import _dump

    path = tmp_path / "result.json"
    path.write_text(_dump(out))
    return json.loads(path.read_text())


@pytest.mark.parametrize("which", ["with_kinematics", "without_kinematics"])
def test_a_result_file_validates_against_the_published_result_schema(
        tmp_path, request, served_result_schema, which):
    import jsonschema

    from service.log.recording import RESULT_SCHEMA, json_safe

    schema, _ = served_result_schema
    doc = _result_file(tmp_path, request.getfixturevalue(which))
    jsonschema.Draft202012Validator(schema).validate(json_safe(doc))
    jsonschema.validate(json_safe(doc), RESULT_SCHEMA)  # the run log's /handeye/result


def test_the_api_serves_the_blocks_with_their_schema_keys(served_result_schema,
                                                          with_kinematics):
    import jsonschema

    schema, result = served_result_schema
    for key in ("kinematics", "touch_error"):
        assert result[key]["schema"] == with_kinematics[key]["schema"]
        assert result[key]["schema_version"] == 1 and "schema_" not in result[key]
    assert result["kinematics"]["parameters"].keys() == with_kinematics["kinematics"][
        "parameters"].keys()
    jsonschema.Draft202012Validator(schema).validate(result)


@pytest.mark.parametrize("key, change", [
    ("kinematics", {"schema_version": 2}),
    ("touch_error", {"schema_version": 2}),
    ("touch_error", {"schema": "handeye-touch-error/2"}),
    ("touch_error", {"basis": "guessed"}),
    ("kinematics", {"parameters": {"q_offset_j2": {"value": "big", "sigma": 1e-4}}}),
])
def test_the_published_schema_refuses_a_block_it_does_not_describe(
        served_result_schema, with_kinematics, key, change):
    import jsonschema

    from service.log.recording import json_safe

    schema, _ = served_result_schema
    doc = json_safe(with_kinematics)
    doc[key] = {**doc[key], **change}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft202012Validator(schema).validate(doc)
