"""The simulated physical arm, set value by value under ``sim.arm``: the simulated
controller process's and the in-process simulated robot's (``robot.driver: simulated``).

Unit tests of :class:`service.sim.arm.ErrorModel` and the config block;
``tests/service/test_primary_interface.py`` checks the served kinematics over TCP.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from planner.compliance import gravity_deflection
from planner.kinematics import fk, pose_error
from planner.models import get_model
from service.config import ConfigError, parse_config
from service.sim.arm import ErrorModel
from service.sim.controller import SimController

SIM = yaml.safe_load((Path(__file__).resolve().parents[2] / "configs" / "sim.yaml").read_text())
UR5E = get_model("ur5e")
Q = np.array([0.3, -1.2, 1.4, -1.0, 1.2, 0.4])
STIFF = [1.5e5, 1.5e5, 1.5e5, 5e4, 5e4, 5e4]


def _config(arm: dict) -> dict:
    d = copy.deepcopy(SIM)
    d["sim"]["arm"] = arm
    return d


def test_an_empty_arm_is_exact_and_rigid():
    e = ErrorModel.from_spec(UR5E, {}, np.random.default_rng(0))
    assert pose_error(e.true_flange(Q), fk(UR5E, Q)) == (0.0, 0.0)
    assert e.served_model is None


def test_joint_compliance_bends_the_physical_arm_by_the_gravity_deflection():
    e = ErrorModel.from_spec(UR5E, {"stiffness_nm_per_rad": STIFF, "payload_kg": 0.6},
                             np.random.default_rng(0))  # fmt: skip
    expected = gravity_deflection(UR5E, Q, STIFF, 0.6).q_physical_rad
    np.testing.assert_allclose(e.true_flange(Q), fk(UR5E, expected), atol=1e-15)
    sag_m, _ = pose_error(e.true_flange(Q), fk(UR5E, Q))
    assert 5e-5 < sag_m < 2e-3


def test_the_payload_adds_to_the_deflection():
    rng = np.random.default_rng(0)
    light = ErrorModel.from_spec(UR5E, {"stiffness_nm_per_rad": STIFF}, rng)
    heavy = ErrorModel.from_spec(UR5E, {"stiffness_nm_per_rad": STIFF, "payload_kg": 3.0}, rng)
    sag = [pose_error(m.true_flange(Q), fk(UR5E, Q))[0] for m in (light, heavy)]
    assert sag[1] > sag[0] * 1.2


def test_explicit_dh_errors_and_joint_offsets_are_the_physical_arm():
    spec = {"dh_errors": {"a_m": [0, 1e-3, 0, 0, 0, 0]}, "joint_offsets_rad": [0, 0, 1e-3, 0, 0, 0]}
    e = ErrorModel.from_spec(UR5E, spec, np.random.default_rng(0))
    assert e.true_model.a[1] == UR5E.a[1] + 1e-3
    np.testing.assert_allclose(e.true_flange(Q), fk(e.true_model, Q + [0, 0, 1e-3, 0, 0, 0]))


def test_calibrated_served_kinematics_are_near_the_rigid_physical_arm_and_not_equal():
    spec = {"dh_errors": {"d_m": [3e-4, 0, 0, -2e-4, 1e-4, 2e-4]},
            "joint_offsets_rad": [4e-4, -3e-4, 2e-4, -4e-4, 3e-4, -2e-4],
            "served_kinematics": "calibrated"}  # fmt: skip
    e = ErrorModel.from_spec(UR5E, spec, np.random.default_rng(3))
    gap_m, _ = pose_error(fk(e.served_model, Q), e.true_flange(Q))
    nominal_gap_m, _ = pose_error(fk(UR5E, Q), e.true_flange(Q))
    assert 0.0 < gap_m < 2e-4 < nominal_gap_m


def test_the_controller_reports_poses_through_its_served_kinematics():
    ctl = SimController(arm={"joint_offsets_rad": [1e-3] * 6, "served_kinematics": "calibrated"})
    np.testing.assert_allclose(ctl.tcp_pose_of(Q)[:3], fk(ctl.kinematics, Q)[:3, 3])
    assert ctl.kinematics.theta != (0.0,) * 6


def test_the_default_controller_keeps_the_nominal_model_and_seeded_errors():
    ctl = SimController(seed=7)
    assert ctl.kinematics is ctl.model
    assert ctl.errors.stiffness_nm_per_rad is None
    assert ctl.errors.true_model.a != UR5E.a


def test_the_in_process_simulated_robot_has_the_configs_arm_as_the_controller_process_does():
    from service.run.drivers import make_robot

    arm = {"dh_errors": {"a_m": [0, 3e-4, -3e-4, 0, 0, 0]},
           "joint_offsets_rad": [4e-4, -3e-4, 2e-4, -4e-4, 3e-4, -2e-4],
           "stiffness_nm_per_rad": STIFF, "payload_kg": 0.6}
    d = _config(arm)
    d["robot"]["driver"] = "simulated"
    cfg = parse_config(d, source="cell.yaml")
    robot = make_robot(cfg, None)
    robot.connect()
    robot.move_joints(Q, 1.0, 1.4)
    ctl = SimController(model_name="ur5e", seed=cfg.sim.seed, arm=cfg.sim.arm.model_dump())
    np.testing.assert_allclose(robot.true_flange_pose(), ctl.errors.true_flange(Q), atol=1e-12)
    np.testing.assert_allclose(robot.flange_pose(), fk(UR5E, Q), atol=1e-12)
    gap_m, _ = pose_error(robot.flange_pose(), robot.true_flange_pose())
    assert gap_m > 1e-4  # the arm's errors, where an exact arm would report its truth


def test_the_in_process_robot_reports_through_the_served_kinematics_of_the_arm():
    from service.robot.simulated import SimulatedRobot

    spec = {"joint_offsets_rad": [1e-3] * 6, "served_kinematics": "calibrated"}
    robot = SimulatedRobot("ur5e", q_start=Q, seed=3, arm=spec)
    robot.connect()
    ctl = SimController(seed=3, arm=spec)
    np.testing.assert_allclose(robot.flange_pose(), fk(ctl.kinematics, Q), atol=1e-12)
    assert robot.kinematics.theta != (0.0,) * 6


def test_the_config_takes_the_arm_value_by_value():
    arm = {"dh_errors": {"a_m": [0, 3e-4, -3e-4, 0, 0, 0]}, "stiffness_nm_per_rad": STIFF,
           "payload_kg": 0.6, "served_kinematics": "calibrated"}  # fmt: skip
    cfg = parse_config(_config(arm), source="cell.yaml")
    assert cfg.sim.arm.stiffness_nm_per_rad == STIFF
    assert cfg.sim.arm.dh_errors.a_m[1] == 3e-4


@pytest.mark.parametrize(("arm", "key"), [
    ({"joint_offsets_rad": [0.5, 0, 0, 0, 0, 0]}, "sim.arm.joint_offsets_rad"),
    ({"stiffness_nm_per_rad": [0, 1, 1, 1, 1, 1]}, "sim.arm.stiffness_nm_per_rad"),
    ({"dh_errors": {"d_m": [0.0] * 5}}, "sim.arm.dh_errors.d_m"),
    ({"served_kinematics": "factory"}, "sim.arm.served_kinematics"),
    ({"payload_kg": -1.0}, "sim.arm.payload_kg"),
])  # fmt: skip
def test_a_bad_arm_value_is_one_line_naming_the_key(arm, key):
    with pytest.raises(ConfigError) as e:
        parse_config(_config(arm), source="cell.yaml")
    assert "\n" not in str(e.value)
    assert key in str(e.value)
