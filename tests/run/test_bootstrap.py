"""Specification of the bootstrap's stations and of when its measurement is trusted."""

from __future__ import annotations

import numpy as np

from planner.kinematics import fk
from planner.models import get_model
from service.run.bootstrap import (
    FLOOR_DEG,
    BootstrapLimits,
    bootstrap_stations,
    compare_with_guess,
    judge_bootstrap,
    untrusted_message,
)
from solver.problem import HandEyeResult, Intrinsics, Residuals, Uncertainty
from solver.transforms import make_transform, rotvec_to_matrix, transform_error

UR5E = get_model("ur5e")
HOME = np.array([-1.5707963, -1.7, 1.9, -0.2, 1.5707963, 0.0])


def _result(n: int = 8, rms: float = 0.1, deg: float = 0.02, mm: float = 0.2) -> HandEyeResult:
    intr = Intrinsics(K=np.diag([1400.0, 1400.0, 1.0]), dist=np.zeros(5), width=1280, height=1024)
    return HandEyeResult(
        setup="eye_to_hand", X=np.eye(4), Y=np.eye(4), intrinsics=intr,
        samples_used=list(range(n)), samples_rejected=[],
        residuals=Residuals(rms, 0.01, 0.1),
        uncertainty=Uncertainty(deg, mm, deg, mm),
    )


def test_stations_start_at_home_and_stay_small_motions_about_it():
    st = bootstrap_stations(UR5E, HOME, rotation_deg=6.0, translation_m=0.02)
    assert st[0].label == "home" and np.allclose(st[0].q, HOME)
    T_home = fk(UR5E, HOME)
    for s in st[1:]:
        dr, dt = transform_error(fk(UR5E, s.q), T_home)
        assert dr <= 12.0 + 1e-6 and dt <= 20.0 + 1e-6


def test_stations_rotate_about_three_distinct_axes_and_translate():
    st = bootstrap_stations(UR5E, HOME, rotation_deg=6.0, translation_m=0.02)
    T_home = fk(UR5E, HOME)
    axes, shifts = [], 0
    for s in st[1:]:
        D = np.linalg.inv(T_home) @ fk(UR5E, s.q)
        angle = np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1))
        if angle > 1e-3:
            w = np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]])
            axes.append(np.abs(w / np.linalg.norm(w)))
        else:
            shifts += 1
    assert len({int(np.argmax(a)) for a in axes}) == 3
    assert shifts == 2


def test_a_self_consistent_measurement_is_trusted_with_error_bounds_from_its_sigma():
    v = judge_bootstrap(_result(deg=0.5, mm=3.0), BootstrapLimits())
    assert v.trusted and not v.reasons
    assert np.isclose(v.errors[0], 2.5) and np.isclose(v.errors[1], 0.015)


def test_error_bounds_never_fall_below_the_floor():
    v = judge_bootstrap(_result(deg=0.001, mm=0.01), BootstrapLimits())
    assert v.errors[0] == FLOOR_DEG


def test_views_that_do_not_fit_one_rigid_cell_are_not_trusted():
    v = judge_bootstrap(_result(rms=3.5), BootstrapLimits(max_reprojection_rms_px=1.0))
    assert not v.trusted and "reprojection RMS 3.50 px" in v.reasons[0]


def test_a_large_sigma_is_not_trusted():
    v = judge_bootstrap(_result(mm=45.0), BootstrapLimits(max_translation_mm_1sigma=20.0))
    assert not v.trusted
    assert any("camera translation 1-sigma 45 mm" in r for r in v.reasons)


def test_too_few_views_are_not_trusted():
    v = judge_bootstrap(_result(n=4), BootstrapLimits(min_views=5))
    assert not v.trusted and "only 4 views" in v.reasons[0]


def test_a_non_finite_sigma_is_not_trusted():
    assert not judge_bootstrap(_result(deg=float("nan")), BootstrapLimits()).trusted


def test_the_stop_message_says_what_is_wrong_and_that_the_guess_is_not_used():
    v = judge_bootstrap(_result(rms=3.5), BootstrapLimits())
    msg = untrusted_message(v, guess_given=True)
    assert "not reliable" in msg and "3.50 px" in msg and "guess is not used" in msg


def test_a_guess_far_from_a_trusted_measurement_is_reported_as_off():
    X = make_transform(np.eye(3), [0.0, 1.0, 0.5])
    X_guess = make_transform(rotvec_to_matrix([0, 0, np.radians(25)]), [0.15, 1.0, 0.5])
    cmp = compare_with_guess(X, np.eye(4), X_guess, np.eye(4), (2.0, 0.02, 2.0, 0.02))
    assert not cmp.consistent
    assert np.isclose(cmp.camera_mm, 150.0) and np.isclose(cmp.camera_deg, 25.0)
    assert "planning from the measurement" in cmp.message()


def test_a_guess_within_the_bounds_agrees():
    X = make_transform(np.eye(3), [0.0, 1.0, 0.5])
    X_guess = make_transform(np.eye(3), [0.005, 1.0, 0.5])
    assert compare_with_guess(X, np.eye(4), X_guess, np.eye(4), (2.0, 0.02, 2.0, 0.02)).consistent
