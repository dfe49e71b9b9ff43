"""Specification of station information and D-optimal selection in ``planner.selection``."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planner.candidates import camera_target_from_flange, generate_candidates
from planner.selection import (
    SIGMA_KEYS,
    d_optimal,
    exchange_d_optimal,
    greedy_d_optimal,
    information_factors,
    log_det,
    prior_information,
    sigma_from_information,
    station_information,
    station_jacobians,
)
from solver.problem import mount_motion
from solver.projection import project_points
from solver.targets import target_points
from solver.transforms import invert_transform, se3_exp
from tests.planner.test_plan import SETUPS, cell_request

STEP = 1e-7


def _stations(setup: str, n: int = 3):
    request = cell_request(setup, n_candidates=200)
    cands = generate_candidates(request)
    return request, cands.T_base_flange[:n]


def _corners(request, T_base_flange, X, Y):
    C = invert_transform(X) @ mount_motion(request.setup, T_base_flange) @ Y
    return project_points(target_points(request.target)[1], C, request.intrinsics)


@pytest.mark.parametrize("setup", SETUPS)
def test_jacobians_match_finite_differences_of_the_calibration_chain(setup):
    request, stations = _stations(setup, 1)
    T, X, Y = stations[0], request.X_guess, request.Y_guess
    C = camera_target_from_flange(setup, X, Y, T[None])
    jac = station_jacobians(setup, C, mount_motion(setup, T)[None], Y,
                            target_points(request.target)[1], request.intrinsics)
    for i in range(6):
        xi = np.zeros(6)
        xi[i] = STEP
        cases = (
            (jac.d_uv_d_X, lambda e: _corners(request, T, X @ se3_exp(e), Y)),
            (jac.d_uv_d_Y, lambda e: _corners(request, T, X, Y @ se3_exp(e))),
            (jac.d_uv_d_robot, lambda e: _corners(request, T @ se3_exp(e), X, Y)),
        )
        for J, corners in cases:
            fd = (corners(xi) - corners(-xi)) / (2 * STEP)
            np.testing.assert_allclose(J[0, :, :, i], fd, rtol=1e-4, atol=0.05)


@pytest.mark.parametrize("setup", SETUPS)
def test_station_information_is_the_jacobian_weighted_by_the_full_corner_covariance(setup):
    request, stations = _stations(setup, 2)
    C = camera_target_from_flange(setup, request.X_guess, request.Y_guess, stations)
    M = np.array([mount_motion(setup, T) for T in stations])
    jac = station_jacobians(setup, C, M, request.Y_guess, target_points(request.target)[1],
                            request.intrinsics)
    sig_px, sig_rot, sig_trans = 0.3, 1e-3, 5e-4
    F = station_information(jac, sig_px, sig_rot, sig_trans)
    for k in range(2):
        Jt = np.concatenate([jac.d_uv_d_X[k], jac.d_uv_d_Y[k]], axis=-1).reshape(-1, 12)
        Jr = jac.d_uv_d_robot[k].reshape(-1, 6)
        robot = np.diag([sig_rot**2] * 3 + [sig_trans**2] * 3)
        cov = sig_px**2 * np.eye(len(Jt)) + Jr @ robot @ Jr.T
        expected = Jt.T @ np.linalg.solve(cov, Jt)
        np.testing.assert_allclose(F[k], expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())


def test_robot_noise_lowers_the_information():
    request, stations = _stations("eye_to_hand", 3)
    C = camera_target_from_flange("eye_to_hand", request.X_guess, request.Y_guess, stations)
    jac = station_jacobians("eye_to_hand", C, stations, request.Y_guess,
                            target_points(request.target)[1], request.intrinsics)
    quiet = station_information(jac, 0.2, 0.0, 0.0).sum(axis=0)
    noisy = station_information(jac, 0.2, 2e-4, 2e-4).sum(axis=0)
    assert np.all(np.linalg.eigvalsh(quiet - noisy) > -1e-6 * np.abs(quiet).max())
    assert log_det(noisy) < log_det(quiet)


def test_information_factors_reproduce_rank_six_station_information():
    request, stations = _stations("eye_in_hand", 4)
    C = camera_target_from_flange("eye_in_hand", request.X_guess, request.Y_guess, stations)
    M = np.array([mount_motion("eye_in_hand", T) for T in stations])
    jac = station_jacobians("eye_in_hand", C, M, request.Y_guess,
                            target_points(request.target)[1], request.intrinsics)
    F = station_information(jac, 0.2, 2e-4, 2e-4)
    L = information_factors(F)
    np.testing.assert_allclose(L @ np.swapaxes(L, 1, 2), F, atol=1e-6 * np.abs(F).max())


def _random_factors(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.normal(size=(n, 12, 6)) * rng.uniform(0.1, 3.0, (n, 1, 1))


def _set_log_det(L: np.ndarray, prior: np.ndarray, subset) -> float:
    return log_det(prior + sum(L[k] @ L[k].T for k in subset))


def test_greedy_first_pick_is_the_single_station_of_largest_log_det():
    rng = np.random.default_rng(0)
    L = _random_factors(rng, 40)
    prior = prior_information(0.1, 0.05, 0.1, 0.05)
    first = greedy_d_optimal(L, 1, prior)[0]
    gains = [log_det(prior + L[k] @ L[k].T) for k in range(40)]
    assert first == int(np.argmax(gains))


def test_greedy_picks_distinct_stations_and_each_one_adds_information():
    rng = np.random.default_rng(1)
    L = _random_factors(rng, 50)
    prior = prior_information(0.1, 0.05, 0.1, 0.05)
    picks = greedy_d_optimal(L, 8, prior)
    assert len(set(picks)) == 8
    values = [log_det(prior + sum(L[k] @ L[k].T for k in picks[:i])) for i in range(9)]
    assert all(b > a for a, b in itertools.pairwise(values))


def test_greedy_keeps_the_chosen_stations_and_respects_the_allowed_mask():
    rng = np.random.default_rng(2)
    L = _random_factors(rng, 30)
    allowed = np.zeros(30, dtype=bool)
    allowed[10:20] = True
    picks = greedy_d_optimal(L, 5, np.eye(12), chosen=[3], allowed=allowed)
    assert picks[0] == 3 and all(10 <= k < 20 for k in picks[1:]) and len(picks) == 5


def test_greedy_is_near_the_best_subset_on_a_small_problem():
    rng = np.random.default_rng(3)
    L = _random_factors(rng, 9)
    prior = prior_information(0.1, 0.05, 0.1, 0.05)
    best = max(_set_log_det(L, prior, s) for s in itertools.combinations(range(9), 3))
    greedy = _set_log_det(L, prior, greedy_d_optimal(L, 3, prior))
    assert greedy >= best - 0.1 * abs(best - log_det(prior))


def _axis_factor(axes: list[int], weight: float) -> np.ndarray:
    L = np.zeros((12, 6))
    for j, a in enumerate(axes):
        L[a, j] = np.sqrt(weight)
    return L


def test_exchange_finds_the_complementary_pair_that_greedy_misses():
    broad = _axis_factor([0, 1, 2, 6, 7, 8], 100.0)
    first_half = _axis_factor([0, 1, 2, 3, 4, 5], 50.0)
    second_half = _axis_factor([6, 7, 8, 9, 10, 11], 50.0)
    L = np.stack([broad, first_half, second_half])
    greedy = greedy_d_optimal(L, 2, np.eye(12))
    assert greedy[0] == 0
    assert sorted(exchange_d_optimal(L, greedy, np.eye(12))) == [1, 2]
    assert sorted(d_optimal(L, 2, np.eye(12))) == [1, 2]


def test_exchange_never_lowers_the_log_det_and_leaves_no_improving_swap():
    rng = np.random.default_rng(4)
    L = _random_factors(rng, 25)
    prior = prior_information(0.1, 0.05, 0.1, 0.05)

    def value(subset):
        return _set_log_det(L, prior, subset)

    start = [0, 1, 2, 3, 4]
    out = exchange_d_optimal(L, start, prior)
    assert len(set(out)) == 5 and value(out) >= value(start)
    for j in range(5):
        for c in set(range(25)) - set(out):
            swapped = out[:j] + [c] + out[j + 1:]
            assert value(swapped) <= value(out) + 1e-6 * abs(value(out))


def test_exchange_swaps_in_only_allowed_stations():
    rng = np.random.default_rng(5)
    L = _random_factors(rng, 30)
    allowed = np.zeros(30, dtype=bool)
    allowed[20:] = True
    out = exchange_d_optimal(L, [0, 1, 2, 3], np.eye(12), allowed=allowed)
    assert out != [0, 1, 2, 3] and len(set(out)) == 4
    assert all(k in (0, 1, 2, 3) or k >= 20 for k in out)


def test_sigma_is_the_rms_over_axes_of_the_covariance_diagonal_in_deg_and_mm():
    sig = np.array([1e-3, 2e-3, 3e-3, 1e-4, 1e-4, 1e-4, 2e-3, 2e-3, 2e-3, 4e-4, 4e-4, 4e-4])
    out = sigma_from_information(np.diag(1.0 / sig**2))
    assert set(out) == set(SIGMA_KEYS)
    assert out["rotation_deg_1sigma"] == pytest.approx(np.degrees(np.sqrt(14e-6 / 3)))
    assert out["translation_mm_1sigma"] == pytest.approx(0.1)
    assert out["target_rotation_deg_1sigma"] == pytest.approx(np.degrees(2e-3))
    assert out["target_translation_mm_1sigma"] == pytest.approx(0.4)


def test_singular_information_gives_infinite_sigma():
    F = np.diag([1.0] * 11 + [0.0])
    assert all(v == np.inf for v in sigma_from_information(F).values())
