"""What a plan made for the kinematic error model predicts (the touch-error 1-sigma over the
task volume with the model on and off, the poses the model needs) is kept where the operator
looks after the plan: in the run's result (``result.plan.kinematics``) and in the run's report,
also for a run that ended at the plan's approval.

Real plans of ``configs/sim.yaml`` with ``solve.kinematics: on``; real run logs (MCAP); the
real runner on the in-process simulated arm for the run cancelled at its plan."""

from __future__ import annotations

import re
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml

from planner.kinematic_plan import plan_figures
from planner.plan import plan_poses
from service.config import CellConfig, load_config, parse_config
from service.log.recording import RunRecorder
from service.log.report import render_report, report_context
from service.run.cell import plan_request
from service.run.planfile import plan_document, result_plan_block
from service.touch_error import planned_touch_error_lines

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "configs" / "sim.yaml"
FIGURES = re.compile(r"predicted touch error 1-sigma over the task volume \((\d+) poses\): "
                     r"model on RMS ([\d.]+) mm, max ([\d.]+) mm; "
                     r"model off RMS ([\d.]+) mm, max ([\d.]+) mm")


def _config(kinematics: str) -> CellConfig:
    cfg = load_config(SIM_YAML)
    return cfg.model_copy(update={"solve": cfg.solve.model_copy(
        update={"kinematics": kinematics})})


@pytest.fixture(scope="module")
def plan_doc() -> dict:
    """The plan document of a real 8-pose plan with the kinematic error model on."""
    cfg = _config("on")
    X, Y = cfg.guesses()
    return plan_document(plan_poses(plan_request(cfg, X, Y, n_poses=8)), cfg, X, Y, "guess")


def _shown_figures(html: str) -> tuple[list[float], int]:
    part = re.search(r'<ul id="plan-kinematics">(.*?)</ul>', html, re.S)
    assert part, "the report has no plan-kinematics list"
    m = FIGURES.search(part.group(1))
    assert m, part.group(1)
    needed = re.search(r"poses the model needs: (\d+) \(", part.group(1))
    return [float(v) for v in m.groups()[1:]], int(needed[1])


def _expected(figures: dict) -> list[float]:
    t = figures["touch_error_mm_1sigma"]
    return [t["model_on"]["rms_mm"], t["model_on"]["max_mm"], t["model_off"]["rms_mm"],
            t["model_off"]["max_mm"]]


def test_a_runs_result_keeps_what_its_kinematic_plan_predicted(plan_doc):
    block = result_plan_block(plan_doc)
    assert block["n_poses"] == 8
    assert block["predicted_sigma"] == plan_doc["predicted_sigma"]
    k = block["kinematics"]
    assert k == plan_figures(plan_doc["kinematics"])
    assert set(k["touch_error_mm_1sigma"]) == {"model_on", "model_off"}
    assert k["needed_poses"] == plan_doc["kinematics"]["needed_poses"]
    assert "parameters" not in k  # the figures, not the whole kinematic plan


def test_a_plan_made_without_the_model_leaves_no_kinematic_figures_in_the_result():
    cfg = _config("off")
    X, Y = cfg.guesses()
    doc = plan_document(plan_poses(plan_request(cfg, X, Y, n_poses=6)), cfg, X, Y, "guess")
    assert "kinematics" not in result_plan_block(doc)


def test_the_report_of_a_finished_run_shows_the_plans_kinematic_figures(tmp_path, plan_doc):
    rec = RunRecorder(tmp_path / "run.mcap", config_text="setup: eye_to_hand\n",
                      software_version="test", metadata={"mode": "calibrate"})
    eye = np.eye(4).tolist()
    rec.log_result({"setup": "eye_to_hand", "T_base_camera": eye, "T_flange_target": eye,
                    "samples_used": [], "samples_rejected": [], "accepted": True,
                    "why": ["all acceptance limits met"],
                    "uncertainty": {"rotation_deg_1sigma": 0.02, "translation_mm_1sigma": 0.2,
                                    "target_rotation_deg_1sigma": 0.02,
                                    "target_translation_mm_1sigma": 0.2},
                    "residuals": {"reprojection_rms_px": 0.2},
                    "plan": result_plan_block(plan_doc)})
    rec.close()
    html = render_report(report_context(rec.path, replay=False))
    figures = plan_figures(plan_doc["kinematics"])
    shown, needed = _shown_figures(html)
    assert shown == pytest.approx(_expected(figures), abs=0.005)
    assert needed == figures["needed_poses"]
    assert "(8 poses planned)" in html


def test_the_report_of_a_run_without_a_kinematic_plan_has_no_such_section(tmp_path):
    rec = RunRecorder(tmp_path / "run.mcap", config_text="setup: eye_to_hand\n",
                      software_version="test", metadata={"mode": "calibrate"})
    rec.log_event("step", "planned 6 poses", data={"step": "plan", "n_poses": 6})
    rec.close()
    assert 'id="plan-kinematics"' not in render_report(report_context(rec.path, replay=False))


def test_the_words_are_handeye_plans(plan_doc):
    from service.cli import _kinematics_lines

    words = planned_touch_error_lines(plan_figures(plan_doc["kinematics"]))
    printed = _kinematics_lines(plan_doc["kinematics"], plan_doc["travel_time_s"])
    assert ["  " + w for w in words] == [ln for ln in printed if ln.strip() in words]
    assert len(words) == 2


@pytest.mark.slow
def test_a_run_cancelled_at_its_plan_reports_what_the_plan_predicted(tmp_path):
    """The real runner on the in-process simulated arm, the plan refused: the ``planned``
    event carries the figures of the plan shown for approval, and the report says them."""
    from service.run.events import Approval
    from service.run.runner import RunOptions, run_calibration

    doc = yaml.safe_load(SIM_YAML.read_text())
    doc["robot"]["driver"] = "simulated"
    doc["solve"]["kinematics"] = "on"
    doc["sim"]["time_scale"] = 20.0
    doc["output"] = {"dir": str(tmp_path / "runs"), "live": {"enabled": False}}
    shown: dict = {}

    def approve(stage_doc: dict, preview) -> Approval:
        if stage_doc["stage"] == "plan":
            shown.update(stage_doc["plan"])
        return Approval(stage_doc["stage"] != "plan", by="the test")

    out = run_calibration(parse_config(doc, source="sim.yaml"), yaml.safe_dump(doc),
                          RunOptions(n_poses=6, approve=approve), lambda ev: None,
                          threading.Event())
    assert out.state == "cancelled", out.error
    figures = plan_figures(shown["kinematics"])
    ctx = report_context(out.mcap_path, replay=False)
    assert ctx["planned_kinematics"]["figures"] == figures
    shown_figures, needed = _shown_figures(render_report(ctx))
    assert shown_figures == pytest.approx(_expected(figures), abs=0.005)
    assert needed == figures.get("needed_poses")
