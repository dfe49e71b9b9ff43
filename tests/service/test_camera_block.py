"""The config's ``camera:`` block written by the intrinsics step carries the fit's 1-sigmas,
so the planner knows how well the intrinsics are known."""

from __future__ import annotations

import numpy as np

from service.camera_files import config_camera_block
from service.config import CameraConfig
from solver.problem import Intrinsics

INTR = Intrinsics(K=np.array([[1400.0, 0, 640], [0, 1400.0, 512], [0, 0, 1]]),
                  dist=np.array([-0.1, 0.05, 0.0, 0.0, 0.0]), width=1280, height=1024)
SIGMA = {"fx": 0.41, "fy": 0.39, "cx": 0.33, "cy": 0.31, "k1": 4e-4, "k2": 1e-3,
         "p1": 2e-5, "p2": 2e-5}


def test_the_block_carries_every_fitted_sigma_and_the_fixed_ones_at_zero():
    block = config_camera_block(INTR, {}, SIGMA, ("k3",))["camera"]
    assert block["intrinsics_sigma"] == {**SIGMA, "k3": 0.0}


def test_the_block_with_sigmas_is_a_valid_camera_config():
    block = config_camera_block(INTR, {}, SIGMA, ("k3",))["camera"]
    assert CameraConfig.model_validate(block).intrinsics_sigma["fx"] == 0.41


def test_without_sigmas_the_block_has_no_intrinsics_sigma():
    assert "intrinsics_sigma" not in config_camera_block(INTR, {"intrinsics_sigma": {"fx": 9.0}}
                                                         )["camera"]
