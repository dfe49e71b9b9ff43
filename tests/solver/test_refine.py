"""Nonlinear refinement with robot-pose noise and variance components (solver.refine)."""

from __future__ import annotations

import numpy as np
import pytest

from solver.linear import solve_linear
from solver.pnp import solve_pnp
from solver.problem import Intrinsics
from solver.refine import (
    NoiseModel,
    _Bundle,
    _loss_weights,
    _normal,
    _pixel_only_loss,
    _robust_cost,
    _row_weights,
    gaussian_efficiency,
    refine,
    se3_exp_many,
)
from solver.robot_error import position_field_basis
from solver.synthetic import make_scene, realistic_scene
from solver.transforms import se3_exp, transform_error


def _inputs(scene):
    pr = scene.problem
    return (
        pr.setup,
        [s.T_base_flange for s in pr.samples],
        [s.detection.points_target_m for s in pr.samples],
        [s.detection.corners_px for s in pr.samples],
        pr.intrinsics,
    )


def _linear_start(scene):
    pr = scene.problem
    cams = [solve_pnp(s.detection, pr.intrinsics).T_camera_target for s in pr.samples]
    sol = solve_linear(pr.motions(), cams)
    return sol.X, sol.Y


def _bundle(setup, robot, intrinsics, seed=0, n=6, field=False):
    scene = realistic_scene(setup, n, np.random.default_rng(seed))
    args = _inputs(scene)
    if not field:
        return _Bundle(*args, scene.X_true, scene.Y_true, robot, intrinsics)
    basis = position_field_basis(args[1])
    return _Bundle(*args, scene.X_true, scene.Y_true, robot, intrinsics, basis.basis,
                   basis.rotational)


def test_se3_exp_many_matches_se3_exp_row_by_row():
    xi = np.random.default_rng(0).normal(size=(7, 6))
    xi[0, :3] = 1e-9
    batch = se3_exp_many(xi)
    for row, T in zip(xi, batch, strict=True):
        np.testing.assert_allclose(T, se3_exp(row), atol=1e-12)


@pytest.mark.parametrize("setup", ["eye_to_hand", "eye_in_hand"])
@pytest.mark.parametrize("robot,intrinsics,field", [(True, False, False), (False, True, False),
                                                    (True, True, False), (True, True, True)])
def test_analytic_jacobian_matches_finite_differences(setup, robot, intrinsics, field):
    b = _bundle(setup, robot, intrinsics, field=field)
    sig = NoiseModel(0.2, 3e-4, 2e-4).as_groups()
    p = np.random.default_rng(1).normal(scale=1e-4, size=b.n_params)
    r, Jg, Jl = b.evaluate(p, sig, True)
    J = b.sparse(Jg, Jl, sig).toarray()
    Jn = np.zeros_like(J)
    for k in range(b.n_params):
        h = 1e-7 * max(1.0, abs(p[k]))
        q = p.copy()
        q[k] += h
        Jn[:, k] = (b.evaluate(q, sig, False)[0] - r) / h
    scale = np.abs(J).max(axis=0) + 1e-12
    assert np.max(np.abs(Jn - J).max(axis=0) / scale) < 2e-3


@pytest.mark.parametrize("robot,field", [(True, False), (False, False), (True, True)])
def test_block_normal_equations_match_the_dense_solution(robot, field):
    b = _bundle("eye_in_hand", robot, True, field=field)
    sig = NoiseModel(0.2, 3e-4, 2e-4).as_groups()
    p = np.random.default_rng(2).normal(scale=1e-4, size=b.n_params)
    r, Jg, Jl = b.evaluate(p, sig, True)
    w = _loss_weights(r, "soft_l1", 3.0)
    blocks = _normal(b, r, Jg, Jl, w, sig)
    A = b.sparse(Jg, Jl, sig).toarray() * np.sqrt(w)[:, None]
    Ninv = np.linalg.inv(A.T @ A)
    np.testing.assert_allclose(blocks.step, -Ninv @ (A.T @ (r * np.sqrt(w))), rtol=1e-6,
                               atol=1e-12)
    # the field's coefficients make the matrix less well conditioned
    np.testing.assert_allclose(blocks.cov_gg, Ninv[: b.n_glob, : b.n_glob],
                               rtol=1e-5 if field else 1e-6, atol=1e-18)
    np.testing.assert_allclose(blocks.lev, np.sum((A @ Ninv) * A, axis=1), atol=1e-9)


def test_the_robust_loss_weights_corner_rows_only():
    b = _bundle("eye_to_hand", True, False)
    r = np.full(b.m, 50.0)
    w = _row_weights(b, r, "soft_l1", 3.0)
    assert np.all(w[: b.m_pix] < 0.1)
    assert np.all(w[b.m_pix :] == 1.0)


@pytest.mark.parametrize("loss", ["soft_l1", "huber", "cauchy", "arctan"])
def test_the_least_squares_loss_callable_matches_the_cost_and_its_derivatives(loss):
    b = _bundle("eye_in_hand", True, False)
    z = np.random.default_rng(4).uniform(0.0, 9.0, size=b.m)
    rho = _pixel_only_loss(b, loss)(z)
    pix = slice(0, b.m_pix)
    np.testing.assert_allclose(0.5 * rho[0, pix].sum(), _robust_cost(np.sqrt(z[pix]), loss, 1.0))
    np.testing.assert_array_equal(rho[0, b.m_pix :], z[b.m_pix :])
    h = 1e-6
    up, dn = _pixel_only_loss(b, loss)(z + h), _pixel_only_loss(b, loss)(z - h)
    np.testing.assert_allclose(rho[1], (up[0] - dn[0]) / (2 * h), rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(rho[2], (up[1] - dn[1]) / (2 * h), rtol=1e-4, atol=1e-6)


def test_gaussian_efficiency_is_one_for_least_squares_and_below_for_robust_losses():
    assert gaussian_efficiency("linear", 3.0) == pytest.approx(1.0)
    assert 0.7 < gaussian_efficiency("soft_l1", 3.0) < 1.0


@pytest.mark.parametrize("setup", ["eye_to_hand", "eye_in_hand"])
def test_noise_free_refinement_from_a_perturbed_start_reaches_truth(setup):
    scene = realistic_scene(setup, 8, np.random.default_rng(3), pixel_noise_px=0.0,
                            robot_rot_noise_rad=0.0, robot_trans_noise_m=0.0)
    X0 = scene.X_true @ se3_exp([0.01, -0.02, 0.01, 0.005, 0.002, -0.004])
    Y0 = scene.Y_true @ se3_exp([-0.01, 0.01, 0.02, -0.003, 0.004, 0.002])
    res = refine(*_inputs(scene), X0, Y0)
    np.testing.assert_allclose(res.X, scene.X_true, atol=1e-6)
    np.testing.assert_allclose(res.Y, scene.Y_true, atol=1e-6)


def test_variance_components_recover_the_pixel_and_robot_noise_scales():
    scene = realistic_scene("eye_in_hand", 30, np.random.default_rng(4), pixel_noise_px=0.2,
                            robot_rot_noise_rad=np.radians(0.03), robot_trans_noise_m=0.3e-3,
                            systematic_fraction=0.0)
    res = refine(*_inputs(scene), *_linear_start(scene))
    assert res.noise.sigma_px == pytest.approx(0.2, rel=0.1)
    assert res.noise.sigma_robot_rot_rad == pytest.approx(np.radians(0.03), rel=0.4)
    assert res.noise.sigma_robot_trans_m == pytest.approx(0.3e-3, rel=0.4)
    assert res.variance_factor == pytest.approx(1.0, rel=0.05)


def test_modelling_robot_noise_beats_taking_robot_poses_as_exact():
    errs = {True: [], False: []}
    for seed in range(3):
        scene = realistic_scene("eye_in_hand", 20, np.random.default_rng(10 + seed),
                                robot_trans_noise_m=0.4e-3, systematic_fraction=0.0)
        start = _linear_start(scene)
        for robot in (True, False):
            res = refine(*_inputs(scene), *start, model_robot_noise=robot)
            errs[robot].append(transform_error(res.X, scene.X_true)[1])
    assert np.median(errs[True]) < np.median(errs[False])


def test_refining_intrinsics_corrects_a_wrong_focal_length():
    scene = realistic_scene("eye_to_hand", 15, np.random.default_rng(5),
                            systematic_fraction=0.0)
    setup, flanges, pts, corners, intr = _inputs(scene)
    K = intr.K.copy()
    K[0, 0] *= 1.01
    K[1, 1] *= 1.01
    wrong = Intrinsics(K=K, dist=intr.dist, width=intr.width, height=intr.height)
    start = _linear_start(scene)
    fixed = refine(setup, flanges, pts, corners, wrong, *start)
    free = refine(setup, flanges, pts, corners, wrong, *start, refine_intrinsics=True)
    assert abs(free.intrinsics.K[0, 0] - intr.K[0, 0]) < 0.3 * abs(K[0, 0] - intr.K[0, 0])
    assert transform_error(free.X, scene.X_true)[1] < transform_error(fixed.X, scene.X_true)[1]


def test_robot_exact_mode_has_no_corrections_and_reports_zero_robot_noise():
    scene = realistic_scene("eye_to_hand", 8, np.random.default_rng(6))
    res = refine(*_inputs(scene), *_linear_start(scene), model_robot_noise=False)
    assert np.all(res.corrections == 0.0)
    assert res.noise.sigma_robot_rot_rad == 0.0 and res.noise.sigma_robot_trans_m == 0.0
    assert res.covariance.shape == (12, 12)


def test_fisheye_jacobian_matches_finite_differences():
    base = realistic_scene("eye_to_hand", 4, np.random.default_rng(7))
    intr = base.problem.intrinsics
    fish = Intrinsics(K=intr.K, dist=[0.02, -0.01, 0.003, -0.001], width=intr.width,
                      height=intr.height, model="fisheye")
    scene = make_scene(base.problem.setup, fish, base.problem.target, base.X_true, base.Y_true,
                       base.T_base_flange_true, rng=np.random.default_rng(8))
    b = _Bundle(*_inputs(scene), scene.X_true, scene.Y_true, True, True)
    sig = NoiseModel(0.2, 3e-4, 2e-4).as_groups()
    p = np.random.default_rng(9).normal(scale=1e-5, size=b.n_params)
    r, Jg, Jl = b.evaluate(p, sig, True)
    J = b.sparse(Jg, Jl, sig).toarray()
    Jn = np.zeros_like(J)
    for k in range(b.n_params):
        q = p.copy()
        q[k] += 1e-7
        Jn[:, k] = (b.evaluate(q, sig, False)[0] - r) / 1e-7
    scale = np.abs(J).max(axis=0) + 1e-12
    assert np.max(np.abs(Jn - J).max(axis=0) / scale) < 2e-3
