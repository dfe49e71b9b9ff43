"""The dashboard's plan view shows what a plan made for the kinematic error model predicts:
the touch-error 1-sigma over the task volume with the model on and off (RMS and max, mm)
and the poses the model needs, beside the plan's camera 1-sigma, while the plan waits.

A real headless Chromium against a real HTTP server with a scripted run
(:mod:`tests.browser.scripted_cell`) whose ``planned`` event carries the kinematic figures
of a real plan of ``configs/sim.yaml`` with ``solve.kinematics: on`` (made by the planner
here, no arm)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from planner.kinematic_plan import plan_figures
from planner.plan import plan_poses
from service.config import load_config
from service.run.cell import plan_request
from tests.browser.browser_fixtures import console_errors, new_driver, open_with_token, wait_for
from tests.browser.scripted_cell import TOKEN, ScriptedCell, ScriptedRunner

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def figures() -> dict:
    """The kinematic figures of a real 8-pose plan of the simulated cell, model on."""
    cfg = load_config(ROOT / "configs" / "sim.yaml")
    cfg = cfg.model_copy(update={"solve": cfg.solve.model_copy(update={"kinematics": "on"})})
    X, Y = cfg.guesses()
    plan = plan_poses(plan_request(cfg, X, Y, n_poses=8))
    return plan_figures(plan.kinematics.to_dict())


def _plan_view(tmp_path, plan_kinematics: dict | None) -> dict:
    """Start one scripted calibration from the dashboard; what the plan view shows while
    the run is under way (it ends only when the test lets it)."""
    from selenium.webdriver.common.by import By

    cell = ScriptedCell(tmp_path)
    cell.runner = ScriptedRunner(plan_kinematics=plan_kinematics)
    cell.start()
    driver = new_driver(1400, 1400)
    try:
        open_with_token(driver, cell.url, TOKEN)
        wait_for(lambda: driver.find_element(By.ID, "st-service").text.startswith("service "),
                 "the status", 20)
        driver.find_element(By.ID, "btn-calibrate").click()
        wait_for(lambda: driver.find_element(By.ID, "plan-info").is_displayed(),
                 "the plan's prediction", 20)
        box = driver.find_element(By.ID, "plan-kinematics")
        seen = {"plan": driver.find_element(By.ID, "plan-info").text,
                "shown": box.is_displayed(), "kinematics": box.text,
                "errors": console_errors(driver)}
        cell.runner.let_one_finish()
        return seen
    finally:
        driver.quit()
        cell.stop()


def test_the_plan_view_shows_the_touch_error_with_the_model_on_and_off_and_the_poses_needed(
        tmp_path, figures):
    seen = _plan_view(tmp_path, figures)
    assert seen["shown"] and seen["plan"].startswith("the plan: 4 poses")
    on, off = (figures["touch_error_mm_1sigma"][k] for k in ("model_on", "model_off"))
    m = re.search(r"predicted touch error 1-sigma over the task volume \((\d+) poses\): "
                  r"model on RMS ([\d.]+) mm, max ([\d.]+) mm; "
                  r"model off RMS ([\d.]+) mm, max ([\d.]+) mm", seen["kinematics"])
    assert m, seen["kinematics"]
    assert int(m[1]) == on["task_poses"]
    assert [float(v) for v in m.groups()[1:]] == pytest.approx(
        [on["rms_mm"], on["max_mm"], off["rms_mm"], off["max_mm"]], abs=0.005)
    needed = re.search(r"poses the model needs: (\d+) \(the smallest pose count",
                       seen["kinematics"])
    assert needed and int(needed[1]) == figures["needed_poses"]
    assert not [e for e in seen["errors"] if "app.js" in e], seen["errors"]


def test_a_plan_made_without_the_model_shows_no_kinematic_figures(tmp_path):
    seen = _plan_view(tmp_path, None)
    assert seen["plan"].startswith("the plan: 4 poses")
    assert not seen["shown"] and seen["kinematics"] == ""
