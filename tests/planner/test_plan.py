"""Specification of the automatic calibration pose planner ``planner.plan``.

The cells below (also used by the other planner tests) are the built-in
simulated cells: a UR5e, a 1280x1024 camera with f = 1400 px and a 9x6
checkerboard of 30 mm squares; eye-to-hand with the camera about 1.2 m in
front of the base looking back at the arm, eye-in-hand with the camera on the
flange and the board face up on the table. The guesses are a few cm / deg off
the truth, as an integrator would type them in.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from planner.candidates import camera_target_from_flange, generate_candidates
from planner.kinematics import branch_of, fk, joint_travel_time_s
from planner.models import get_model
from planner.plan import Plan, PlanningError, PlanRequest, plan_poses, predicted_sigma
from planner.safety import Envelope, check_configuration, check_path
from planner.visibility import predict_view
from solver.problem import Intrinsics, TargetSpec
from solver.transforms import make_transform, rotvec_to_matrix, transform_error

INTRINSICS = Intrinsics(
    [[1400.0, 0.0, 642.5], [0.0, 1400.0, 508.0], [0.0, 0.0, 1.0]],
    [-0.08, 0.06, 0.0004, -0.0003, 0.0], 1280, 1024,
)
BOARD = TargetSpec("checkerboard", 9, 6, 0.03)
SIGMA_KEYS = {
    "rotation_deg_1sigma", "translation_mm_1sigma",
    "target_rotation_deg_1sigma", "target_translation_mm_1sigma",
}

CELLS = {
    "eye_to_hand": dict(
        home=[-1.5707963, -1.7, 1.9, -0.2, 1.5707963, 0.0],
        X_guess=[[-0.998246853, 0.05917301, -0.001332479, -0.131323466],
                 [0.008480946, 0.120720426, -0.992650317, 1.127165711],
                 [-0.05857725, -0.990921356, -0.121010628, 0.570553242], [0, 0, 0, 1.0]],
        Y_guess=[[1.0, 0.0, 0.0, -0.105], [0.0, -1.0, 0.0, 0.06], [0.0, 0.0, -1.0, 0.0],
                 [0, 0, 0, 1.0]],
        X_true=[[-0.999048361, 0.026161002, -0.034899497, -0.1],
                [0.038903097, 0.17268899, -0.984207835, 1.15],
                [-0.019721104, -0.984628922, -0.173542396, 0.55], [0, 0, 0, 1.0]],
        Y_true=[[0.998410519, -0.052335956, 0.020913719, -0.097692947],
                [-0.052324478, -0.998629535, -0.001096042, 0.062411842],
                [0.02094242, 0.0, -0.999780683, 0.009801046], [0, 0, 0, 1.0]],
        box=([-0.75, -0.2, 0.08], [0.5, 0.95, 0.95]),
        camera_keepout_radius_m=0.3,
    ),
    "eye_in_hand": dict(
        home=[-1.5707963, -1.45, 1.1, -1.22, -1.5707963, 0.0],
        X_guess=[[0.000912936, -0.999999583, 0.000035877, 0.014507142],
                 [0.99965649, 0.000913562, 0.026192873, -0.034614199],
                 [-0.026192895, 0.000011952, 0.999656907, 0.031235485], [0, 0, 0, 1.0]],
        Y_guess=[[0.981627183, -0.190808995, 0.0, -0.201567535],
                 [-0.190808995, -0.981627183, 0.0, 0.606120304], [0.0, 0.0, -1.0, 0.002],
                 [0, 0, 0, 1.0]],
        X_true=[[0.000913562, -0.999390827, 0.034887538, 0.035],
                [0.999657325, 0.0, -0.026176948, -0.055],
                [0.026161002, 0.034899497, 0.999048361, 0.045], [0, 0, 0, 1.0]],
        Y_true=[[0.992546152, -0.121869343, 0.0, -0.235],
                [-0.121869343, -0.992546152, 0.0, 0.58], [0.0, 0.0, -1.0, 0.002],
                [0, 0, 0, 1.0]],
        box=([-0.75, -0.1, 0.2], [0.5, 1.0, 1.0]),
        camera_keepout_radius_m=0.0,
    ),
}
SETUPS = list(CELLS)


def cell_envelope(setup: str, **overrides) -> Envelope:
    """The sim cell's envelope (joint windows as in the shipped configs)."""
    cell = CELLS[setup]
    args = dict(
        box_min_m=np.array(cell["box"][0]),
        box_max_m=np.array(cell["box"][1]),
        keepout_planes=[(np.array([0.0, 0.0, 1.0]), 0.08, "table")],
        camera_keepout_radius_m=cell["camera_keepout_radius_m"],
        joint_min_rad=np.array([-3.6, -3.3, -2.9, -3.6, -3.3, -3.3]),
        joint_max_rad=np.array([0.5, 0.0, 2.9, 2.0, 3.3, 3.3]),
        wrist3_home_window_rad=3.14159,
    )
    args.update(overrides)
    return Envelope(**args)


def cell_request(setup: str, **overrides) -> PlanRequest:
    """A planning request for one of the sim cells (guesses, not the truth)."""
    cell = CELLS[setup]
    args = dict(
        setup=setup,
        model=get_model("ur5e"),
        q_home=np.array(cell["home"]),
        intrinsics=INTRINSICS,
        target=BOARD,
        X_guess=np.array(cell["X_guess"]),
        Y_guess=np.array(cell["Y_guess"]),
        envelope=cell_envelope(setup),
    )
    args.update(overrides)
    return PlanRequest(**args)


def true_mounts(setup: str) -> tuple[np.ndarray, np.ndarray]:
    """The sim cell's true ``X`` and ``Y``."""
    return np.array(CELLS[setup]["X_true"]), np.array(CELLS[setup]["Y_true"])


@functools.cache
def cell_plan(setup: str, n_poses: int = 15, seed: int = 0) -> Plan:
    return plan_poses(cell_request(setup, n_poses=n_poses, seed=seed))


def _mount_points(request: PlanRequest):
    from planner.candidates import mount_points

    return mount_points(request.setup, request.X_guess, request.Y_guess, request.target)


@pytest.mark.parametrize("setup", SETUPS)
def test_plan_has_the_requested_number_of_poses_all_on_the_home_branch(setup):
    request = cell_request(setup)
    plan = cell_plan(setup)
    assert len(plan.poses) == request.n_poses
    home_branch = branch_of(request.model, request.q_home)
    assert plan.branch == home_branch
    assert [branch_of(request.model, p.joints) for p in plan.poses] == [home_branch] * 15


@pytest.mark.parametrize("setup", SETUPS)
def test_every_pose_is_safe_and_every_movej_leg_from_home_and_back_passes_the_path_check(setup):
    request = cell_request(setup)
    plan = cell_plan(setup)
    tool, T_base_camera = _mount_points(request)
    path = [request.q_home] + [p.joints for p in plan.poses] + [request.q_home]
    for q in path:
        assert check_configuration(request.model, q, request.q_home, request.envelope,
                                   T_base_camera=T_base_camera, tool_points_flange=tool) is None
    for a, b in zip(path, path[1:], strict=False):
        assert check_path(request.model, a, b, request.q_home, request.envelope,
                          T_base_camera=T_base_camera, tool_points_flange=tool) is None


@pytest.mark.parametrize("setup", SETUPS)
def test_every_pose_sees_the_whole_target_within_the_bands_with_the_guesses(setup):
    request = cell_request(setup)
    for pose in cell_plan(setup).poses:
        np.testing.assert_allclose(fk(request.model, pose.joints), pose.T_base_flange, atol=1e-9)
        C = camera_target_from_flange(setup, request.X_guess, request.Y_guess, pose.T_base_flange)
        view = predict_view(request.intrinsics, request.target, C)
        assert view.in_view and view.margin_px >= request.margin_px
        assert request.distance_band_m[0] <= view.distance_m <= request.distance_band_m[1]
        assert request.tilt_band_deg[0] - 1e-6 <= view.tilt_deg <= request.tilt_band_deg[1] + 1e-6
        np.testing.assert_allclose(pose.predicted_corners_px, view.corners_px, atol=1e-6)
        assert pose.distance_m == pytest.approx(view.distance_m)
        assert pose.margin_px == pytest.approx(view.margin_px)


@pytest.mark.parametrize("setup", SETUPS)
def test_wrist3_stays_within_the_cable_window_of_home(setup):
    request = cell_request(setup)
    q6 = np.array([p.joints[5] for p in cell_plan(setup).poses])
    assert np.all(np.abs(q6 - request.q_home[5]) <= request.envelope.wrist3_home_window_rad)


@pytest.mark.parametrize("setup", SETUPS)
def test_travel_time_is_the_sum_of_the_legs_from_home_and_back(setup):
    request = cell_request(setup)
    plan = cell_plan(setup)
    path = [request.q_home] + [p.joints for p in plan.poses] + [request.q_home]
    legs = sum(joint_travel_time_s(request.model, a, b, request.speed_scale)
               for a, b in zip(path, path[1:], strict=False))
    assert plan.travel_time_s == pytest.approx(legs)


@pytest.mark.parametrize("setup", SETUPS)
def test_reported_sigma_is_the_predicted_sigma_of_the_planned_stations(setup):
    request = cell_request(setup)
    plan = cell_plan(setup)
    again = predicted_sigma(request, [p.T_base_flange for p in plan.poses])
    assert set(plan.predicted_sigma) == SIGMA_KEYS
    for key in SIGMA_KEYS:
        assert plan.predicted_sigma[key] == pytest.approx(again[key], rel=1e-6)
        assert 0 < again[key] < np.inf


@pytest.mark.parametrize("setup", SETUPS)
def test_ten_planned_poses_beat_ten_random_feasible_ones_over_several_seeds(setup):
    for seed in range(3):
        request = cell_request(setup, n_poses=10, seed=seed)
        planned = cell_plan(setup, n_poses=10, seed=seed).predicted_sigma
        pool = generate_candidates(request).T_base_flange
        rng = np.random.default_rng(100 + seed)
        random10 = [predicted_sigma(request, list(pool[rng.choice(len(pool), 10, False)]))
                    for _ in range(15)]
        random20 = [predicted_sigma(request, list(pool[rng.choice(len(pool), 20, False)]))
                    for _ in range(15)]
        for key in SIGMA_KEYS:
            assert planned[key] <= np.median([r[key] for r in random10])
        for key in ("rotation_deg_1sigma", "translation_mm_1sigma",
                    "target_rotation_deg_1sigma"):
            assert planned[key] <= np.median([r[key] for r in random20])


@pytest.mark.parametrize("setup", SETUPS)
def test_plan_from_a_camera_guess_5cm_5deg_off_keeps_the_target_in_view_of_the_true_camera(setup):
    X_true, Y_true = true_mounts(setup)
    rng = np.random.default_rng(11)
    for trial in range(3):
        axis, shift = rng.normal(size=3), rng.normal(size=3)
        X_guess = make_transform(
            X_true[:3, :3] @ rotvec_to_matrix(np.radians(5.0) * axis / np.linalg.norm(axis)),
            X_true[:3, 3] + 0.05 * shift / np.linalg.norm(shift),
        )
        assert transform_error(X_guess, X_true) == pytest.approx((5.0, 50.0))
        request = cell_request(setup, X_guess=X_guess, Y_guess=Y_true, n_poses=10, seed=trial,
                               n_candidates=800)
        for pose in plan_poses(request).poses:
            C_true = camera_target_from_flange(setup, X_true, Y_true, pose.T_base_flange)
            view = predict_view(request.intrinsics, request.target, C_true)
            assert view.in_view and view.margin_px > 0


def test_target_behind_the_camera_raises_a_planning_error_saying_it_cannot_be_seen():
    request = cell_request("eye_to_hand", distance_band_m=(0.2, 0.25))
    with pytest.raises(PlanningError, match="target cannot be seen from any candidate pose: "
                                            "2000 candidates, 0 fully in view"):
        plan_poses(request)


def test_envelope_that_excludes_every_candidate_raises_with_the_first_reasons():
    env = cell_envelope("eye_to_hand", camera_keepout_radius_m=0.62)
    request = cell_request("eye_to_hand", envelope=env, distance_band_m=(0.45, 0.6),
                           X_guess_rot_err_deg=1.0, X_guess_trans_err_m=0.01)
    with pytest.raises(PlanningError, match="envelope excludes every candidate: .*"
                                            "flange 0.[0-9]+ m from the camera, inside its "
                                            "keep-out radius 0.620 m"):
        plan_poses(request)


def test_unreachable_guesses_raise_saying_no_visible_pose_is_reachable():
    X = np.array(CELLS["eye_to_hand"]["X_guess"])
    X[:3, 3] += [0.0, 3.0, 0.0]
    env = cell_envelope("eye_to_hand", box_max_m=np.array([0.5, 5.0, 0.95]))
    with pytest.raises(PlanningError, match="no candidate pose from which the target is seen "
                                            "is reachable and safe: .*out of the arm's reach"):
        plan_poses(cell_request("eye_to_hand", X_guess=X, envelope=env))


def test_unsafe_home_raises_with_its_reason():
    q_home = np.array(CELLS["eye_to_hand"]["home"])
    q_home[4] = 0.02
    with pytest.raises(PlanningError, match="home configuration is not safe: wrist singular"):
        plan_poses(cell_request("eye_to_hand", q_home=q_home))


def test_too_few_feasible_candidates_raise_rather_than_return_a_short_plan():
    with pytest.raises(PlanningError, match=r"only \d+ of 40 candidate poses are feasible, "
                                            "30 requested"):
        plan_poses(cell_request("eye_in_hand", n_candidates=40, n_poses=30))


def test_plan_json_has_exactly_the_documented_keys():
    doc = cell_plan("eye_to_hand").to_json_dict()
    assert set(doc) == {"poses", "predicted_sigma", "branch", "travel_time_s",
                        "candidates_considered", "candidates_feasible"}
    assert set(doc["predicted_sigma"]) == SIGMA_KEYS
    for pose in doc["poses"]:
        assert set(pose) == {"joints", "tcp_pose", "predicted_corners_px", "distance_m",
                             "tilt_deg", "margin_px"}
        assert len(pose["joints"]) == 6 and len(pose["tcp_pose"]) == 6
        assert np.shape(pose["predicted_corners_px"]) == (40, 2)


def test_tcp_pose_in_json_is_the_flange_pose_as_a_ur_pose():
    plan = cell_plan("eye_to_hand")
    from solver.transforms import pose_to_transform

    for pose, doc in zip(plan.poses, plan.to_json_dict()["poses"], strict=True):
        np.testing.assert_allclose(pose_to_transform(doc["tcp_pose"]), pose.T_base_flange,
                                   atol=1e-12)


def test_same_request_gives_the_same_plan():
    request = cell_request("eye_in_hand", n_poses=6, n_candidates=500)
    a, b = plan_poses(request), plan_poses(dataclasses.replace(request))
    np.testing.assert_array_equal([p.joints for p in a.poses], [p.joints for p in b.poses])


def test_station_that_no_safe_movej_reaches_is_replaced(monkeypatch):
    import planner.plan as plan_module

    request = cell_request("eye_in_hand", n_poses=6, n_candidates=400)
    first = plan_poses(request)
    banned = first.poses[0].joints
    real_check_path = plan_module.check_path

    def check_path(model, a, b, *args, **kwargs):
        if np.allclose(a, banned) or np.allclose(b, banned):
            return "path sample 3/20: flange 0.010 m below keep-out plane 'fixture'"
        return real_check_path(model, a, b, *args, **kwargs)

    monkeypatch.setattr(plan_module, "check_path", check_path)
    again = plan_poses(request)
    assert len(again.poses) == 6
    assert not any(np.allclose(p.joints, banned) for p in again.poses)
    assert any("no safe moveJ path" in note for note in again.notes)


def test_blocked_leg_between_two_stations_is_routed_around(monkeypatch):
    import planner.plan as plan_module

    request = cell_request("eye_in_hand", n_poses=6, n_candidates=400)
    first = plan_poses(request)
    a_q, b_q = first.poses[1].joints, first.poses[2].joints
    real_check_path = plan_module.check_path

    def check_path(model, a, b, *args, **kwargs):
        pair = {a.tobytes(), b.tobytes()}
        if pair == {a_q.tobytes(), b_q.tobytes()}:
            return "path sample 10/20: arm between wrist 1 and wrist 2 too near the camera"
        return real_check_path(model, a, b, *args, **kwargs)

    monkeypatch.setattr(plan_module, "check_path", check_path)
    again = plan_poses(request)
    run = [p.joints.tobytes() for p in again.poses]
    assert a_q.tobytes() in run and b_q.tobytes() in run
    assert abs(run.index(a_q.tobytes()) - run.index(b_q.tobytes())) != 1
