"""Acceptance is judged on what the data can show; the arm's accuracy is reported beside it."""

from pathlib import Path

import numpy as np
import pytest

from service.config import AcceptanceConfig, load_config
from service.run.acceptance import judge
from service.run.cell import solve_options
from solver.calibrate import calibrate
from solver.synthetic import make_scene, random_station_poses

CONFIGS = sorted((Path(__file__).resolve().parents[2] / "configs").glob("*.yaml"))


def _result(stat_deg: float, stat_mm: float, acc_deg: float, acc_mm: float,
            rms_px: float = 0.2, n_used: int = 12) -> dict:
    return {
        "uncertainty": {
            "rotation_deg_1sigma": float(np.hypot(stat_deg, acc_deg)),
            "translation_mm_1sigma": float(np.hypot(stat_mm, acc_mm)),
            "statistical": {"rotation_deg_1sigma": stat_deg, "translation_mm_1sigma": stat_mm},
            "robot_accuracy": {"deg": acc_deg, "mm": acc_mm},
        },
        "residuals": {"reprojection_rms_px": rms_px},
        "samples_used": list(range(n_used)),
    }


def test_an_arm_accuracy_at_the_limit_does_not_reject_a_near_perfect_run():
    # the case: statistical 0.0015 deg, accuracy 0.05 deg, limit 0.05 deg
    v = judge(_result(0.0015, 0.02, 0.05, 0.5), AcceptanceConfig(max_rotation_deg_1sigma=0.05))
    assert v.accepted, v.why
    assert v.rotation_deg_1sigma == 0.0015
    assert (v.robot_accuracy_deg, v.robot_accuracy_mm) == (0.05, 0.5)


def test_a_statistical_sigma_over_the_limit_is_not_accepted_and_says_so():
    v = judge(_result(0.08, 0.02, 0.0, 0.0), AcceptanceConfig(max_rotation_deg_1sigma=0.05))
    assert not v.accepted
    assert v.why == ["rotation 1-sigma 0.0800 deg (statistical) exceeds 0.05 deg"]


def test_the_verdict_json_keeps_the_judged_figures_and_the_accuracy_in_separate_fields():
    d = judge(_result(0.01, 0.1, 0.03, 0.3), AcceptanceConfig()).to_json_dict()
    assert d["judged"] == "statistical"
    assert (d["rotation_deg_1sigma"], d["translation_mm_1sigma"]) == (0.01, 0.1)
    assert (d["robot_accuracy_deg"], d["robot_accuracy_mm"]) == (0.03, 0.3)
    assert d["limits"]["max_rotation_deg_1sigma"] == AcceptanceConfig().max_rotation_deg_1sigma


def test_too_few_samples_and_a_large_reprojection_rms_are_each_a_reason():
    v = judge(_result(0.01, 0.1, 0.0, 0.0, rms_px=2.5, n_used=5), AcceptanceConfig())
    assert not v.accepted and len(v.why) == 2


@pytest.mark.parametrize("config_path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_a_good_simulated_run_passes_every_shipped_configs_limits(config_path):
    """The config's own cell (camera, target, setup, guesses as the truth, its planner's
    stations count and bands), corners and flange poses as noisy as the planner assumes,
    solved with the config's solve options (arm accuracy included), judged by its limits."""
    cfg = load_config(config_path)
    assert cfg.robot.absolute_accuracy_deg > 0  # the accuracy is there, and reported
    intr, target = cfg.camera.intrinsics(), cfg.target.spec()
    X, Y = cfg.guesses()
    rng = np.random.default_rng(11)
    n = max(cfg.plan.n_poses, cfg.acceptance.min_samples)
    poses = random_station_poses(cfg.setup, intr, target, X, Y, n, rng,
                                 distance_m=tuple(cfg.plan.distance_band_m),
                                 tilt_deg=tuple(cfg.plan.tilt_band_deg))
    scene = make_scene(
        cfg.setup, intr, target, X, Y, poses,
        pixel_noise_px=cfg.plan.pixel_noise_px or 0.2,
        robot_rot_noise_rad=np.radians(cfg.plan.robot_rotation_noise_deg or 0.0115),
        robot_trans_noise_m=1e-3 * (cfg.plan.robot_translation_noise_mm or 0.2), rng=rng,
    )
    out = calibrate(scene.problem, solve_options(cfg)).to_json_dict()
    assert out["uncertainty"]["robot_accuracy"]["deg"] == cfg.robot.absolute_accuracy_deg
    v = judge(out, cfg.acceptance)
    assert v.accepted, v.why
