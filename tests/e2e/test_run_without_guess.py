"""No hand-typed guess is needed: the run finds the camera and the target mounting
by itself, in both setups, and a far-off guess does not spoil it.

Judged against the simulated truth: within 1 mm and 0.1 deg for the camera and
the target. Real parts: the simulated UR controller process driven by the real
``ur_rtde`` client, rendered frames detected with OpenCV.
"""

from __future__ import annotations

import numpy as np
import pytest

from solver.problem import unknown_names
from solver.transforms import transform_error
from tests.e2e.guesses import config_with_guess
from tests.e2e.test_run_sim import run

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", ["sim.yaml", "sim-eye-in-hand.yaml"])
@pytest.mark.parametrize("guess", ["none", "off"])
def test_the_run_finds_both_unknowns_within_1_mm_and_a_tenth_of_a_degree(tmp_path, name, guess):
    cfg, text = config_with_guess(tmp_path, name, guess, degrees=30.0, metres=0.2)
    assert all(g is None for g in cfg.guesses()) == (guess == "none")
    out, events = run(cfg, text, n_poses=8)
    assert out.state == "succeeded", out.error
    for unknown, truth in zip(unknown_names(cfg.setup), cfg.truth(), strict=True):
        dr, dt = transform_error(np.asarray(out.result[unknown]), truth)
        assert dt <= 1.0 and dr <= 0.1, (unknown, dt, dr)
