"""Specification of UR forward/inverse kinematics in ``planner.kinematics``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.kinematics import (
    IKSolutions,
    branch_of,
    fk,
    fk_frames,
    geometric_jacobian,
    ik_all,
    ik_analytic,
    ik_keeping_branch,
    ik_nearest,
    ik_numeric,
    jacobian_body,
    jacobian_space,
    joint_travel_time_s,
    pose_error,
    singularity_measures,
    wrap_to_pi,
)
from planner.models import MODELS, URModel, get_model
from solver.transforms import adjoint, invert_transform, matrix_to_rotvec, se3_log

MODEL_LIST = list(MODELS.values())
MODEL_IDS = list(MODELS)
ROUND_TRIP_POSES = 1500
FD_STEP = 1e-6


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[0, 3], T[2, 3] = x, z
    return T


def _dh_product(model: URModel, q: np.ndarray) -> np.ndarray:
    """Textbook DH chain ``prod Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, written out separately."""
    T = np.eye(4)
    for i in range(6):
        T = T @ _rot_z(q[i]) @ _trans(z=model.d[i]) @ _trans(x=model.a[i]) @ _rot_x(model.alpha[i])
    return T


def _random_q(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    return rng.uniform(-math.pi, math.pi, 6 if n is None else (n, 6))


def _assert_reproduces(model: URModel, q: np.ndarray, T: np.ndarray, tol: float = 1e-9) -> None:
    pos_m, rot_rad = pose_error(fk(model, q), T)
    assert pos_m <= tol and rot_rad <= tol, (pos_m, rot_rad)


def _assert_all_reproduce(model: URModel, Q: np.ndarray, T: np.ndarray, tol: float = 1e-9) -> None:
    """Every row of ``Q`` reaches ``T``: position and rotation angle (via |R - I|) within tol."""
    poses = fk(model, Q)
    pos_m = np.linalg.norm(poses[:, :3, 3] - T[:3, 3], axis=1)
    dR = np.swapaxes(poses[:, :3, :3], 1, 2) @ T[:3, :3] - np.eye(3)
    rot_rad = np.linalg.norm(dR, axis=(1, 2)) / math.sqrt(2)  # = 2 sin(angle / 2)
    assert np.max(pos_m, initial=0.0) <= tol and np.max(rot_rad, initial=0.0) <= tol


def _arm_plane_zero_q2(model: URModel, q: np.ndarray) -> float:
    """q2 that puts the wrist centre on the shoulder-offset cylinder (bisection)."""
    a2, a3, d5 = model.a[1], model.a[2], model.d[4]

    def reach(x: float) -> float:
        return a2 * math.cos(x) + a3 * math.cos(x + q[2]) + d5 * math.sin(x + q[2] + q[3])

    grid = np.linspace(-math.pi, math.pi, 721)
    values = [reach(x) for x in grid]
    k = next(i for i in range(720) if values[i] * values[i + 1] < 0)
    lo, hi = grid[k], grid[k + 1]
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if reach(lo) * reach(mid) <= 0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


# ---------------------------------------------------------------- forward


def test_fk_of_ur5e_at_zero_matches_published_pose():
    T = fk(get_model("ur5e"), np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], _rot_x(math.pi / 2)[:3, :3], atol=1e-12)


def test_fk_of_ur5e_pointing_up_matches_hand_derived_pose():
    # shoulder lift -90 deg raises the arm straight up, wrist 1 -90 deg turns the tool to -y
    T = fk(get_model("ur5e"), [0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0])
    np.testing.assert_allclose(
        T[:3, 3], [0.0, -0.1333 - 0.0996, 0.1625 + 0.425 + 0.3922 + 0.0997], atol=1e-12
    )
    np.testing.assert_allclose(T[:3, :3], [[-1, 0, 0], [0, 0, -1], [0, -1, 0]], atol=1e-12)


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_fk_equals_the_product_of_dh_link_transforms(model):
    rng = np.random.default_rng(1)
    for q in _random_q(rng, 20):
        np.testing.assert_allclose(fk(model, q), _dh_product(model, q), atol=1e-13)


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_fk_equals_the_last_of_fk_frames(model):
    rng = np.random.default_rng(2)
    for q in _random_q(rng, 20):
        frames = fk_frames(model, q)
        assert frames.shape == (7, 4, 4)
        np.testing.assert_allclose(frames[6], fk(model, q), atol=1e-14)


def test_fk_frames_start_at_the_base_and_put_joint_axes_on_their_z():
    model = get_model("ur10e")
    q = _random_q(np.random.default_rng(3))
    frames = fk_frames(model, q)
    np.testing.assert_array_equal(frames[0], np.eye(4))
    # turning joint i leaves frame i-1 fixed and turns about its z axis
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = 0.3
        moved = fk_frames(model, q + dq)
        np.testing.assert_allclose(moved[i], frames[i], atol=1e-13)
        expected = frames[i] @ _rot_z(0.3) @ invert_transform(frames[i]) @ frames[i + 1]
        np.testing.assert_allclose(moved[i + 1], expected, atol=1e-13)


def test_fk_of_a_batch_matches_single_calls():
    model = get_model("ur5e")
    Q = _random_q(np.random.default_rng(4), 7)
    batch = fk(model, Q)
    assert batch.shape == (7, 4, 4)
    for q, T in zip(Q, batch, strict=True):
        np.testing.assert_allclose(T, fk(model, q), atol=1e-15)


def test_fk_rejects_a_joint_vector_of_the_wrong_length():
    with pytest.raises(ValueError):
        fk(get_model("ur5e"), np.zeros(5))


# -------------------------------------------------------------- Jacobians


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_space_jacobian_matches_finite_differences_of_fk(model):
    rng = np.random.default_rng(5)
    for q in _random_q(rng, 3):
        T_inv = invert_transform(fk(model, q))
        J = jacobian_space(model, q)
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = FD_STEP
            numeric = (se3_log(fk(model, q + dq) @ T_inv) - se3_log(fk(model, q - dq) @ T_inv)) / (
                2 * FD_STEP
            )
            np.testing.assert_allclose(J[:, i], numeric, atol=1e-8)


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_body_jacobian_matches_finite_differences_of_fk(model):
    rng = np.random.default_rng(6)
    for q in _random_q(rng, 3):
        T_inv = invert_transform(fk(model, q))
        J = jacobian_body(model, q)
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = FD_STEP
            numeric = (se3_log(T_inv @ fk(model, q + dq)) - se3_log(T_inv @ fk(model, q - dq))) / (
                2 * FD_STEP
            )
            np.testing.assert_allclose(J[:, i], numeric, atol=1e-8)


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_geometric_jacobian_gives_flange_velocity_then_angular_velocity(model):
    q = _random_q(np.random.default_rng(7))
    T = fk(model, q)
    J = geometric_jacobian(model, q)
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = FD_STEP
        T_plus, T_minus = fk(model, q + dq), fk(model, q - dq)
        linear = (T_plus[:3, 3] - T_minus[:3, 3]) / (2 * FD_STEP)
        angular = (
            matrix_to_rotvec(T_plus[:3, :3] @ T[:3, :3].T)
            - matrix_to_rotvec(T_minus[:3, :3] @ T[:3, :3].T)
        ) / (2 * FD_STEP)
        np.testing.assert_allclose(J[:3, i], linear, atol=1e-8)
        np.testing.assert_allclose(J[3:, i], angular, atol=1e-8)


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_body_jacobian_is_the_inverse_pose_adjoint_of_the_space_jacobian(model):
    q = _random_q(np.random.default_rng(8))
    T = fk(model, q)
    np.testing.assert_allclose(
        jacobian_body(model, q),
        adjoint(invert_transform(T)) @ jacobian_space(model, q),
        atol=1e-13,
    )


# ---------------------------------------------------------- singularities


def test_singularity_measures_vanish_at_a_wrist_singularity():
    model = get_model("ur5e")
    q = np.array([0.4, -1.2, 1.5, -0.8, 0.0, 0.9])
    s = singularity_measures(model, q)
    assert s.wrist == pytest.approx(0.0, abs=1e-15)
    assert s.manipulability == pytest.approx(0.0, abs=1e-12)
    assert s.elbow > 0.9
    assert s.shoulder_m > 0.1
    assert np.linalg.matrix_rank(jacobian_space(model, q), tol=1e-9) == 5


def test_elbow_measure_vanishes_with_the_arm_stretched():
    model = get_model("ur10e")
    s = singularity_measures(model, [0.2, -0.7, 0.0, -1.0, 1.1, 0.3])
    assert s.elbow == pytest.approx(0.0, abs=1e-15)
    assert s.manipulability == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_shoulder_measure_is_the_wrist_centre_distance_from_the_base_axis_in_the_arm_plane(
    model,
):
    rng = np.random.default_rng(9)
    for q in _random_q(rng, 5):
        wrist_centre = fk_frames(model, q)[5, :3, 3]
        radial_m = math.hypot(wrist_centre[0], wrist_centre[1])
        expected = math.sqrt(max(radial_m**2 - model.d[3] ** 2, 0.0))
        assert singularity_measures(model, q).shoulder_m == pytest.approx(expected, abs=1e-12)


def test_shoulder_measure_vanishes_at_the_shoulder_singularity():
    model = get_model("ur5e")
    q = np.array([0.3, 0.0, 1.1, 0.2, 0.7, 0.4])
    q[1] = _arm_plane_zero_q2(model, q)
    s = singularity_measures(model, q)
    assert s.shoulder_m == pytest.approx(0.0, abs=1e-12)
    assert s.manipulability == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_manipulability_factors_into_elbow_wrist_and_shoulder_measures(model):
    rng = np.random.default_rng(10)
    for q in _random_q(rng, 5):
        s = singularity_measures(model, q)
        product = abs(model.a[1] * model.a[2]) * s.elbow * s.wrist * s.shoulder_m
        assert s.manipulability == pytest.approx(product, rel=1e-9)


# ------------------------------------------------------------ analytic IK


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_ik_round_trip_reproduces_random_poses_and_recovers_the_original_branch(model):
    rng = np.random.default_rng(11)
    Q = _random_q(rng, ROUND_TRIP_POSES)
    for q, T in zip(Q, fk(model, Q), strict=True):
        sols = ik_analytic(model, T)
        assert 1 <= len(sols) <= 8
        assert np.all(np.isfinite(sols.q))
        _assert_all_reproduce(model, sols.q, T)
        own = sols.q[sols.branch == branch_of(model, q)]
        assert len(own) == 1
        np.testing.assert_allclose(wrap_to_pi(own[0] - q), 0.0, atol=1e-6)


def test_ik_solutions_are_wrapped_and_labelled_with_their_branch():
    model = get_model("ur5e")
    rng = np.random.default_rng(12)
    for q in rng.uniform(-2 * math.pi, 2 * math.pi, (50, 6)):
        sols = ik_analytic(model, fk(model, q))
        assert isinstance(sols, IKSolutions)
        assert np.all(sols.q > -math.pi) and np.all(sols.q <= math.pi)
        assert [branch_of(model, qs) for qs in sols.q] == sols.branch.tolist()
        assert len(set(sols.branch.tolist())) == len(sols)


def test_ik_finds_all_eight_branches_in_the_middle_of_the_workspace():
    model = get_model("ur5e")
    q = np.array([0.5, -1.3, 1.4, -1.6, -1.4, 0.3])
    sols = ik_analytic(model, fk(model, q))
    assert sorted(sols.branch.tolist()) == list(range(8))


def test_branch_flags_follow_shoulder_elbow_and_wrist_signs():
    model = get_model("ur5e")
    rng = np.random.default_rng(17)
    for q in _random_q(rng, 50):
        reach = (
            model.a[1] * math.cos(q[1])
            + model.a[2] * math.cos(q[1] + q[2])
            + model.d[4] * math.sin(q[1] + q[2] + q[3])
        )
        expected = 4 * int(reach > 0) + 2 * int(math.sin(q[2]) < 0) + int(math.sin(q[4]) < 0)
        assert branch_of(model, q) == expected
        mirrored = q.copy()
        mirrored[4] = -q[4]
        assert branch_of(model, mirrored) ^ branch_of(model, q) == 1


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_ik_at_a_wrist_singularity_returns_valid_solutions(model):
    rng = np.random.default_rng(13)
    for q in _random_q(rng, 100):
        q[4] = rng.choice([0.0, math.pi])
        T = fk(model, q)
        sols = ik_analytic(model, T)
        assert len(sols) >= 1
        assert np.all(np.isfinite(sols.q))
        _assert_all_reproduce(model, sols.q, T)


def test_ik_at_a_wrist_singularity_uses_the_reference_wrist3_angle():
    model = get_model("ur5e")
    T = fk(model, [0.4, -1.2, 1.5, -0.8, 0.0, 0.9])
    sols = ik_analytic(model, T, q6_ref=-0.6)
    singular = np.abs(np.sin(sols.q[:, 4])) < 1e-9
    assert np.count_nonzero(singular) >= 1
    np.testing.assert_allclose(sols.q[singular, 5], -0.6, atol=1e-9)
    for qs in sols.q:
        _assert_reproduces(model, qs, T)


def test_ik_at_a_wrist_singularity_moves_wrist3_when_the_reference_is_out_of_reach():
    # nearly stretched arm, wrist 3 far from 0: with q6 = 0 the elbow could not reach
    model = get_model("ur5e")
    T = fk(model, [0.3, -0.2, 0.02, 0.4, 0.0, 2.5])
    sols = ik_analytic(model, T)
    assert len(sols) >= 1
    for qs in sols.q:
        _assert_reproduces(model, qs, T)


def test_ik_at_the_shoulder_singularity_returns_valid_solutions():
    model = get_model("ur5e")
    q = np.array([0.3, 0.0, 1.1, 0.2, 0.7, 0.4])
    q[1] = _arm_plane_zero_q2(model, q)
    T = fk(model, q)
    sols = ik_analytic(model, T)
    assert len(sols) >= 1
    assert np.all(np.isfinite(sols.q))
    for qs in sols.q:
        _assert_reproduces(model, qs, T)
    assert np.min(np.max(np.abs(wrap_to_pi(sols.q - q)), axis=1)) < 1e-6


def test_ik_of_a_pose_out_of_reach_is_empty():
    T = np.eye(4)
    T[:3, 3] = [3.0, 0.0, 0.5]
    sols = ik_analytic(get_model("ur5e"), T)
    assert len(sols) == 0
    assert sols.q.shape == (0, 6)


# ---------------------------------------------------------- ik_all / nearest


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_ik_all_copies_lie_within_limits_and_differ_by_whole_turns(model):
    rng = np.random.default_rng(14)
    lo, hi = np.array(model.q_min), np.array(model.q_max)
    for q in _random_q(rng, 10):
        T = fk(model, q)
        base = ik_analytic(model, T)
        every = ik_all(model, T)
        assert np.all(every.q >= lo - 1e-12) and np.all(every.q <= hi + 1e-12)
        principal = {int(b): qb for qb, b in zip(base.q, base.branch, strict=True)}
        turns = (every.q - np.array([principal[int(b)] for b in every.branch])) / (2 * math.pi)
        np.testing.assert_allclose(turns, np.round(turns), atol=1e-12)
        # with +-2 pi limits every finite-limited joint has two copies
        finite = np.isfinite(lo) & np.isfinite(hi)
        assert len(every) >= len(base) * 2 ** int(finite.sum())
        _assert_all_reproduce(model, every.q, T)


def test_ik_all_gives_an_unlimited_joint_only_its_principal_value():
    model = get_model("ur3")
    T = fk(model, [0.2, -1.1, 1.3, -0.4, 0.9, 2.0])
    base = ik_analytic(model, T)
    every = ik_all(model, T)
    assert len(every) == len(base) * 2**5
    assert set(np.round(every.q[:, 5], 12)) == set(np.round(base.q[:, 5], 12))


def test_ik_all_respects_custom_limits():
    model = get_model("ur5e")
    q = np.array([0.2, -1.1, 1.3, -0.4, 0.9, 2.0])
    T = fk(model, q)
    q_min = np.array([-math.pi, -math.pi, -math.pi, -math.pi, -math.pi, 0.0])
    q_max = np.array([math.pi, 0.0, math.pi, math.pi, math.pi, 3 * math.pi])
    every = ik_all(model, T, q_min=q_min, q_max=q_max)
    assert len(every) >= 1
    assert np.all(every.q >= q_min - 1e-12) and np.all(every.q <= q_max + 1e-12)
    assert np.min(np.max(np.abs(every.q - q), axis=1)) < 1e-9


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_ik_nearest_returns_the_configuration_itself_when_it_is_the_reference(model):
    rng = np.random.default_rng(15)
    for q in rng.uniform(-2 * math.pi, 2 * math.pi, (30, 6)):
        np.testing.assert_allclose(ik_nearest(model, fk(model, q), q), q, atol=1e-9)


def test_ik_nearest_restricted_to_a_branch_returns_that_branch():
    model = get_model("ur5e")
    q = np.array([0.5, -1.3, 1.4, -1.6, -1.4, 0.3])
    T = fk(model, q)
    for b in range(8):
        found = ik_nearest(model, T, q, branch=b)
        assert found is not None
        assert branch_of(model, found) == b
        _assert_reproduces(model, found, T)


TOOL_DOWN = np.diag([1.0, -1.0, -1.0])
"""A flange pointing straight down (rotation vector [pi, 0, 0])."""


def _tool_down_at(x_m: float, y_m: float, z_m: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = TOOL_DOWN, [x_m, y_m, z_m]
    return T


def test_ik_keeping_branch_stays_on_the_reference_branch_where_the_nearest_flips():
    model = get_model("ur5e")
    q_ref = np.array([2.92, -1.33, 0.94, -1.19, -1.63, 2.81])  # a tool-down working pose
    W = _tool_down_at(0.0, 0.5, 0.12)  # 80 degrees of base turn away, tool still down
    nearest = ik_nearest(model, W, q_ref)
    kept = ik_keeping_branch(model, W, q_ref)
    assert branch_of(model, nearest) != branch_of(model, q_ref)  # the flip it avoids
    assert branch_of(model, kept) == branch_of(model, q_ref)
    _assert_reproduces(model, kept, W)


def test_ik_keeping_branch_is_none_out_of_reach():
    q_ref = np.array([0.5, -1.3, 1.4, -1.6, -1.4, 0.3])
    assert ik_keeping_branch(get_model("ur5e"), _tool_down_at(3.0, 0.0, 0.3), q_ref) is None


def test_ik_nearest_picks_the_whole_turn_copy_closest_to_the_reference():
    model = get_model("ur5e")
    q = np.array([-0.5, -1.3, 1.4, 1.6, -1.4, -0.3])
    turns = np.array([2 * math.pi, 0.0, 0.0, -2 * math.pi, 0.0, 2 * math.pi])
    found = ik_nearest(model, fk(model, q), q + turns + 0.05)
    np.testing.assert_allclose(found, q + turns, atol=1e-9)


def test_ik_nearest_lets_an_unlimited_wrist3_follow_the_reference_across_turns():
    model = get_model("ur3e")
    q = np.array([0.2, -1.1, 1.3, -0.4, 0.9, 2.0])
    q_ref = q.copy()
    q_ref[5] += 3 * 2 * math.pi
    found = ik_nearest(model, fk(model, q), q_ref)
    np.testing.assert_allclose(found, q_ref, atol=1e-9)


def test_ik_nearest_returns_none_for_a_pose_out_of_reach():
    T = np.eye(4)
    T[:3, 3] = [0.0, 3.0, 0.0]
    assert ik_nearest(get_model("ur10e"), T, np.zeros(6)) is None


# ------------------------------------------------------------- numeric IK


@pytest.mark.parametrize("model", MODEL_LIST, ids=MODEL_IDS)
def test_ik_numeric_converges_from_a_nearby_start(model):
    rng = np.random.default_rng(16)
    for q in _random_q(rng, 5):
        T = fk(model, q)
        result = ik_numeric(model, T, q + rng.uniform(-0.1, 0.1, 6))
        assert result.converged
        assert result.position_error_m <= 1e-10 and result.rotation_error_rad <= 1e-10
        _assert_reproduces(model, result.q, T, tol=1e-10)
        assert 0 < result.iterations <= 100


def test_ik_numeric_converges_to_a_wrist_singular_target():
    model = get_model("ur5e")
    q = np.array([0.4, -1.2, 1.5, -0.8, 0.0, 0.9])
    result = ik_numeric(model, fk(model, q), q + 0.05)
    assert result.converged


def test_ik_numeric_at_the_solution_takes_no_step():
    model = get_model("ur5e")
    q = np.array([0.4, -1.2, 1.5, -0.8, 0.6, 0.9])
    result = ik_numeric(model, fk(model, q), q)
    assert result.converged and result.iterations == 0
    np.testing.assert_array_equal(result.q, q)


def test_ik_numeric_reports_non_convergence_for_a_pose_out_of_reach():
    model = get_model("ur5e")
    T = np.eye(4)
    T[:3, 3] = [3.0, 0.0, 0.0]
    result = ik_numeric(model, T, np.array([0.0, -1.5, 1.5, -1.5, -1.5, 0.0]))
    assert not result.converged
    assert result.position_error_m > 2.0
    assert np.all(np.isfinite(result.q))


# ------------------------------------------------------------------ timing


def test_joint_travel_time_is_zero_between_equal_configurations():
    q = np.array([0.1, -1.0, 1.2, -0.3, 0.4, 0.5])
    assert joint_travel_time_s(get_model("ur5e"), q, q) == 0.0


def test_joint_travel_time_grows_with_distance():
    model = get_model("ur10e")
    q0 = np.zeros(6)
    times = [joint_travel_time_s(model, q0, np.full(6, d)) for d in (0.01, 0.1, 0.5, 1.0, 3.0, 6.0)]
    assert all(t1 < t2 for t1, t2 in zip(times, times[1:], strict=False))


def test_joint_travel_time_follows_a_trapezoid_or_triangle_profile():
    model = get_model("ur5e")
    accel = 1.4
    short = np.array([0.5, 0, 0, 0, 0, 0])
    assert joint_travel_time_s(model, np.zeros(6), short, accel_rad_s2=accel) == pytest.approx(
        2 * math.sqrt(0.5 / accel)
    )
    v = 0.1 * math.pi
    long = np.array([2.0, 0, 0, 0, 0, 0])
    assert joint_travel_time_s(
        model, np.zeros(6), long, speed_scale=0.1, accel_rad_s2=accel
    ) == pytest.approx(2.0 / v + v / accel)


def test_joint_travel_time_is_set_by_the_slowest_joint():
    model = get_model("ur10e")  # base 120 deg/s, wrists 180 deg/s
    base_only = np.array([3.0, 0, 0, 0, 0, 0])
    wrist_only = np.array([0, 0, 0, 0, 0, 3.0])
    t_base = joint_travel_time_s(model, np.zeros(6), base_only, speed_scale=0.2)
    t_wrist = joint_travel_time_s(model, np.zeros(6), wrist_only, speed_scale=0.2)
    assert t_base > t_wrist
    both = joint_travel_time_s(model, np.zeros(6), base_only + wrist_only, speed_scale=0.2)
    assert both == pytest.approx(t_base)


def test_joint_travel_time_is_slower_at_a_lower_speed_scale():
    model = get_model("ur5e")
    q = np.array([2.0, 1.0, 0, 0, 0, 0])
    fast = joint_travel_time_s(model, np.zeros(6), q, speed_scale=1.0)
    slow = joint_travel_time_s(model, np.zeros(6), q, speed_scale=0.25)
    assert slow > fast


@pytest.mark.parametrize(("speed_scale", "accel"), [(0.0, 1.4), (-1.0, 1.4), (1.0, 0.0)])
def test_joint_travel_time_rejects_non_positive_speed_or_acceleration(speed_scale, accel):
    with pytest.raises(ValueError):
        joint_travel_time_s(get_model("ur5e"), np.zeros(6), np.ones(6), speed_scale, accel)
