"""The dashboard shows a result's predicted touch error over the working volume: the
figures (RMS and max, without and with correction, or transform only and why correction is
unavailable) and the top-view map drawn by the service.

A real headless Chromium against a real HTTP server with a scripted run
(:mod:`tests.browser.scripted_cell`) whose result carries a ``touch_error`` block made by
solver.touch on a small task box."""

from __future__ import annotations

import re

import numpy as np
import pytest

from planner.kinematic_correction import arm_geometry
from service.touch_error import touch_error_json
from solver.kinematic_model import N_PARAMS, parameter_names
from solver.synthetic import SEED_JOINTS_RAD, default_unknowns
from solver.touch import TaskVolume, touch_error_map, transform_only_map
from tests.browser.browser_fixtures import console_errors, new_driver, open_with_token, wait_for
from tests.browser.scripted_cell import TOKEN, ScriptedCell, ScriptedRunner

ARM = arm_geometry("ur5e", 0.6)
TASK = TaskVolume([0.3, -0.2, 0.0], [0.55, 0.2, 0.1], [[np.pi, 0.0, 0.0]], [0.0, 0.0, 0.12],
                  q_ref=SEED_JOINTS_RAD["eye_in_hand"])
STATIONS = SEED_JOINTS_RAD["eye_to_hand"] + np.random.default_rng(0).normal(scale=0.2,
                                                                           size=(6, 6))


def _kinematics_block() -> dict:
    X, _ = default_unknowns("eye_to_hand", np.random.default_rng(1))
    names = parameter_names()
    theta, cov = np.zeros(N_PARAMS), np.zeros((N_PARAMS, N_PARAMS))
    theta[names.index("q_offset_j2")] = 1e-3
    cov[names.index("q_offset_j2"), names.index("q_offset_j2")] = (1e-4) ** 2
    m = touch_error_map("eye_to_hand", ARM, theta, cov, X, X, STATIONS, TASK, per_axis_xy=3)
    return touch_error_json(m, TASK, "given", None)


def _transform_only_block() -> dict:
    X, _ = default_unknowns("eye_to_hand", np.random.default_rng(1))
    m = transform_only_map("eye_to_hand", X, np.eye(4)[None], TASK, 0.05, 0.004)
    return touch_error_json(m, TASK, "given", "no kinematics estimate (test)")


class TouchRunner(ScriptedRunner):
    def __init__(self, block: dict):
        super().__init__()
        self.block = block

    def __call__(self, *args, **kw):
        outcome = super().__call__(*args, **kw)
        if outcome.result is not None:
            outcome.result["touch_error"] = self.block
        return outcome


def _wait(predicate, what: str, timeout_s: float = 20.0):
    return wait_for(predicate, what, timeout_s)


def _shown(tmp_path, block: dict) -> dict:
    """Run one scripted calibration to its result in the dashboard; what it shows."""
    from selenium.webdriver.common.by import By

    cell = ScriptedCell(tmp_path)
    cell.runner = TouchRunner(block)
    cell.start()
    driver = new_driver(1400, 1800)
    try:
        open_with_token(driver, cell.url, TOKEN)
        _wait(lambda: driver.find_element(By.ID, "st-service").text.startswith("service "),
              "the status")
        driver.find_element(By.ID, "btn-calibrate").click()
        _wait(cell.runner.started.is_set, "the run")
        cell.runner.let_one_finish()
        _wait(lambda: driver.find_element(By.ID, "res-touch").is_displayed(), "the touch error")
        _wait(lambda: driver.execute_script(
            "const i = document.getElementById('res-touch-map');"
            " return !i.hidden && i.complete && i.naturalWidth > 0;"), "the map")
        return {"lines": driver.find_element(By.ID, "res-touch-lines").text,
                "volume": driver.find_element(By.ID, "res-touch-volume").text,
                "errors": console_errors(driver)}
    finally:
        driver.quit()
        cell.stop()


def _figures(text: str, label: str) -> tuple[float, float]:
    m = re.search(label + r"[^\n]*RMS ([0-9.]+) mm, max ([0-9.]+) mm", text)
    assert m, text
    return float(m.group(1)), float(m.group(2))


def test_the_result_shows_the_touch_error_with_and_without_correction_and_its_map(tmp_path):
    block = _kinematics_block()
    seen = _shown(tmp_path, block)
    for label, key in (("without correction", "uncorrected"), ("with correction", "corrected")):
        assert _figures(seen["lines"], label) == pytest.approx(
            (block[key]["rms"], block[key]["max"]), abs=5e-4)
    assert "given task box" in seen["volume"] and "250 x 400 x 100 mm" in seen["volume"]
    assert not [e for e in seen["errors"] if "touch" in e], seen["errors"]


def test_without_a_kinematics_estimate_it_shows_transform_only_and_no_correction(tmp_path):
    block = _transform_only_block()
    seen = _shown(tmp_path, block)
    assert _figures(seen["lines"], "transform only") == pytest.approx(
        (block["uncorrected"]["rms"], block["uncorrected"]["max"]), abs=5e-4)
    assert "correction unavailable: no kinematics estimate (test)" in seen["lines"]
