"""Specification of candidate stations in ``planner.candidates``."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from planner.candidates import (
    camera_target_from_flange,
    candidate_pool,
    flange_from_camera_target,
    generate_candidates,
    ik_on_branch,
    mount_points,
    sample_camera_target_poses,
)
from planner.kinematics import branch_of, fk, ik_analytic
from planner.safety import check_configuration
from planner.visibility import predict_view
from solver.problem import mount_motion
from solver.transforms import invert_transform, se3_exp
from tests.planner.test_plan import BOARD, INTRINSICS, SETUPS, cell_request

BANDS = dict(distance_band_m=(0.5, 0.8), tilt_band_deg=(20.0, 40.0))


@functools.cache
def _candidates(setup: str):
    return generate_candidates(cell_request(setup, n_candidates=600, **BANDS))


def test_sampled_poses_lie_in_the_bands_and_show_the_whole_target_with_the_margin():
    rng = np.random.default_rng(0)
    poses = sample_camera_target_poses(rng, 300, INTRINSICS, BOARD, (0.5, 0.8), (20.0, 40.0),
                                       margin_px=40.0)
    views = [predict_view(INTRINSICS, BOARD, T) for T in poses]
    assert all(0.5 - 1e-9 <= v.distance_m <= 0.8 + 1e-9 for v in views)
    assert all(20.0 - 1e-6 <= v.tilt_deg <= 40.0 + 1e-6 for v in views)
    assert np.mean([v.in_view and v.margin_px >= 40.0 for v in views]) > 0.9


def test_sampled_poses_are_rotated_about_varied_axes():
    rng = np.random.default_rng(1)
    poses = sample_camera_target_poses(rng, 200, INTRINSICS, BOARD, (0.5, 0.8), (20.0, 40.0))
    normals = poses[:, :3, 2]
    assert np.linalg.svd(normals - normals.mean(axis=0), compute_uv=False)[1] > 1.0
    x_axes = poses[:, :3, 0]
    assert np.min(x_axes @ x_axes[0]) < -0.9


@pytest.mark.parametrize("setup", SETUPS)
def test_flange_pose_from_a_camera_target_pose_closes_the_calibration_chain(setup):
    request = cell_request(setup)
    X, Y = request.X_guess, request.Y_guess
    C = se3_exp([0.3, -0.2, 0.1, 0.05, -0.02, 0.7])
    T = flange_from_camera_target(setup, X, Y, C)
    np.testing.assert_allclose(invert_transform(X) @ mount_motion(setup, T) @ Y, C, atol=1e-12)
    np.testing.assert_allclose(camera_target_from_flange(setup, X, Y, T), C, atol=1e-12)


@pytest.mark.parametrize("setup", SETUPS)
def test_every_candidate_satisfies_the_bands_and_is_in_view_with_the_margin(setup):
    request = cell_request(setup, n_candidates=600, **BANDS)
    cands = _candidates(setup)
    assert len(cands) > 20
    for C in cands.T_camera_target:
        view = predict_view(request.intrinsics, request.target, C)
        assert view.in_view and view.margin_px >= request.margin_px
        assert 0.5 - 1e-9 <= view.distance_m <= 0.8 + 1e-9
        assert 20.0 - 1e-6 <= view.tilt_deg <= 40.0 + 1e-6
    assert np.all(cands.robust_margin_px >= request.margin_px)


@pytest.mark.parametrize("setup", SETUPS)
def test_every_candidate_has_safe_joints_on_the_home_branch_reaching_its_flange_pose(setup):
    request = cell_request(setup, n_candidates=600, **BANDS)
    cands = _candidates(setup)
    tool, T_base_camera = mount_points(setup, request.X_guess, request.Y_guess, request.target)
    home_branch = branch_of(request.model, request.q_home)
    for q, T in zip(cands.joints, cands.T_base_flange, strict=True):
        assert branch_of(request.model, q) == home_branch
        np.testing.assert_allclose(fk(request.model, q), T, atol=1e-7)
        assert check_configuration(request.model, q, request.q_home, request.envelope,
                                   T_base_camera=T_base_camera, tool_points_flange=tool) is None


@pytest.mark.parametrize("setup", SETUPS)
def test_funnel_counts_shrink_stage_by_stage_and_explain_the_rejections(setup):
    cands = _candidates(setup)
    counts = [n for _, n in cands.funnel.stages]
    assert counts[0] == 600 and counts[-1] == len(cands)
    assert counts == sorted(counts, reverse=True)
    assert sum(cands.funnel.reasons.values()) == 600 - len(cands)
    assert cands.funnel.summary().startswith("600 candidates, ")


def test_vectorised_ik_finds_the_same_branch_solutions_as_the_analytic_ik():
    request = cell_request("eye_to_hand")
    rng = np.random.default_rng(7)
    q_samples = request.q_home + rng.normal(scale=0.8, size=(60, 6))
    T = fk(request.model, q_samples)
    T[::3, :3, 3] *= 1.8
    for branch in range(8):
        q, on_branch, reachable = ik_on_branch(request.model, T, branch, request.q_home)
        for k in range(len(T)):
            sols = ik_analytic(request.model, T[k])
            assert reachable[k] == (len(sols) > 0)
            assert on_branch[k] == (branch in sols.branch)
            if on_branch[k]:
                assert branch_of(request.model, q[k]) == branch
                np.testing.assert_allclose(fk(request.model, q[k]), T[k], atol=1e-7)


def test_a_pool_without_a_feasible_minimum_is_one_batch():
    request = cell_request("eye_in_hand", n_candidates=400, **BANDS)
    pool, batch = candidate_pool(request), generate_candidates(request)
    assert pool.considered == 400
    np.testing.assert_array_equal(pool.joints, batch.joints)


def test_a_pool_samples_further_batches_until_enough_are_feasible():
    request = cell_request("eye_in_hand", n_candidates=400, min_feasible=150,
                           max_candidates=8000, **BANDS)
    first = generate_candidates(request)
    pool = candidate_pool(request)
    assert len(first) < 150 <= len(pool)
    assert pool.considered % 400 == 0 and pool.considered < 8000
    np.testing.assert_array_equal(pool.joints[:len(first)], first.joints)
    assert len({q.tobytes() for q in pool.joints}) == len(pool)


def test_a_pool_stops_sampling_at_the_candidate_cap():
    request = cell_request("eye_in_hand", n_candidates=300, min_feasible=10_000,
                           max_candidates=1000, **BANDS)
    pool = candidate_pool(request)
    assert pool.considered == 900


def test_a_pooled_funnel_adds_up_its_batches():
    request = cell_request("eye_in_hand", n_candidates=300, min_feasible=10_000,
                           max_candidates=600, **BANDS)
    pool = candidate_pool(request)
    batches = [generate_candidates(request), generate_candidates(request, batch=1)]
    assert pool.funnel.stages[0] == ("sampled", 600)
    assert pool.funnel.stages[-1][1] == len(pool) == sum(len(b) for b in batches)
    assert sum(pool.funnel.reasons.values()) == sum(sum(b.funnel.reasons.values())
                                                    for b in batches)
