"""The cell config: validated, with errors that name the file and the key."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from service.config import ConfigError, load_config, parse_config
from solver.transforms import is_rigid_transform

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _sim() -> dict:
    return yaml.safe_load((CONFIGS / "sim.yaml").read_text())


@pytest.mark.parametrize("name", ["sim.yaml", "sim-eye-in-hand.yaml", "ur-cell.example.yaml"])
def test_shipped_configs_validate(name):
    cfg = load_config(CONFIGS / name)
    X, Y = cfg.guesses()
    assert is_rigid_transform(X) and is_rigid_transform(Y)


def test_sim_config_carries_truth_under_setup_names():
    cfg = load_config(CONFIGS / "sim.yaml")
    assert set(cfg.sim.truth) == {"T_base_camera", "T_flange_target"}
    X, Y = cfg.truth()
    assert is_rigid_transform(X) and is_rigid_transform(Y)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml: no such config file"):
        load_config(tmp_path / "nope.yaml")


def test_malformed_yaml_names_file_and_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("setup: eye_to_hand\nrobot: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML at line \d+"):
        load_config(p)


def test_bad_camera_matrix_names_the_key():
    d = _sim()
    d["camera"]["K"] = [[1, 0], [0, 1]]
    with pytest.raises(ConfigError, match=r"cell.yaml: camera.K: .*3x3"):
        parse_config(d, source="cell.yaml")


def test_unknown_key_is_refused_with_its_path():
    d = _sim()
    d["robot"]["sped"] = 1.0
    with pytest.raises(ConfigError, match=r"robot.sped"):
        parse_config(d, source="cell.yaml")


def test_unknown_robot_model_lists_the_known_ones():
    d = _sim()
    d["robot"]["model"] = "ur7"
    with pytest.raises(ConfigError, match=r"robot.model: unknown UR model 'ur7'.*ur5e"):
        parse_config(d, source="cell.yaml")


def test_every_guess_is_optional():
    d = _sim()
    del d["guess"]["T_flange_target"]
    assert parse_config(d).guesses()[1] is None
    del d["guess"]
    assert parse_config(d).guesses() == (None, None)


def test_a_guess_of_the_other_setup_is_named():
    d = _sim()
    d["guess"]["T_flange_camera"] = d["guess"].pop("T_base_camera")
    with pytest.raises(ConfigError, match=r"guess.T_flange_camera: not an unknown of setup "
                                          r"eye_to_hand"):
        parse_config(d, source="cell.yaml")


def test_non_rigid_truth_is_refused():
    d = _sim()
    d["sim"]["truth"]["T_base_camera"][0][0] = 3.0
    with pytest.raises(ConfigError,
                       match=r"cell.yaml: sim.truth.T_base_camera: the rotation is not orthon"):
        parse_config(d, source="cell.yaml")


def test_guess_may_be_a_ur_pose():
    d = _sim()
    d["guess"]["T_base_camera"] = [0.1, 1.1, 0.5, 0.0, 0.0, np.pi / 2]
    X, _ = parse_config(d).guesses()
    assert np.allclose(X[:3, 3], [0.1, 1.1, 0.5])
    assert np.allclose(X[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-9)


def test_rough_guess_matrix_is_made_orthonormal():
    d = _sim()
    d["guess"]["T_base_camera"][0][0] = -0.99
    X, _ = parse_config(d).guesses()
    assert is_rigid_transform(X)


def test_speed_scale_must_be_within_0_and_1():
    d = _sim()
    d["robot"]["speed_scale"] = 1.5
    with pytest.raises(ConfigError, match=r"robot.speed_scale"):
        parse_config(d, source="cell.yaml")


def test_planning_noise_from_the_config_reaches_the_planner():
    from service.run.cell import plan_request

    data = _sim()
    data["plan"].update(pixel_noise_px=0.05, robot_rotation_noise_deg=0.02,
                        robot_translation_noise_mm=0.1)
    cfg = parse_config(data, "cell.yaml")
    req = plan_request(cfg, *cfg.guesses())
    assert req.pixel_noise_px == 0.05
    assert req.robot_rot_noise_rad == pytest.approx(np.radians(0.02))
    assert req.robot_trans_noise_m == pytest.approx(1e-4)


def test_negative_planning_noise_names_the_key():
    data = _sim()
    data["plan"]["pixel_noise_px"] = -1.0
    with pytest.raises(ConfigError, match="plan.pixel_noise_px"):
        parse_config(data, "cell.yaml")


@pytest.mark.parametrize("value, expected", [("auto", "auto"), (True, True), (False, False)])
def test_intrinsics_refinement_is_true_false_or_auto_and_reaches_the_solver(value, expected):
    from service.run.cell import solve_options

    data = _sim()
    data["solve"]["refine_intrinsics"] = value
    assert solve_options(parse_config(data, "cell.yaml")).refine_intrinsics == expected


@pytest.mark.parametrize("value", ["auto", "estimated"])
def test_robot_prior_choice_reaches_the_solver(value):
    from service.run.cell import solve_options

    data = _sim()
    data["solve"]["robot_prior"] = value
    assert solve_options(parse_config(data, "cell.yaml")).robot_prior == value


def test_unknown_robot_prior_names_the_key():
    data = _sim()
    data["solve"]["robot_prior"] = "exact"
    with pytest.raises(ConfigError, match="solve.robot_prior"):
        parse_config(data, "cell.yaml")


def test_unknown_intrinsics_refinement_names_the_key():
    data = _sim()
    data["solve"]["refine_intrinsics"] = "sometimes"
    with pytest.raises(ConfigError, match="solve.refine_intrinsics"):
        parse_config(data, "cell.yaml")


def test_sim_render_section_gives_the_image_formation_and_ideal_switches_it_off():
    from service.config import RenderConfig
    from solver.render import ImageFormation

    assert RenderConfig().image_formation() == ImageFormation()
    assert RenderConfig(ideal=True).image_formation().ideal
    extra = RenderConfig(blur_sigma_px=0.8).image_formation()
    assert extra.lens_blur_sigma_px == pytest.approx(1.0)


WELL_KNOWN = {"fx": 0.05, "fy": 0.05, "cx": 0.03, "cy": 0.03, "k1": 1e-5, "k2": 1e-5,
              "p1": 1e-6, "p2": 1e-6, "k3": 1e-5}


def _planning_sigma(refine, intrinsics_sigma=None):
    from service.run.cell import plan_request

    data = _sim()
    data["solve"]["refine_intrinsics"] = refine
    if intrinsics_sigma is not None:
        data["camera"]["intrinsics_sigma"] = intrinsics_sigma
    cfg = parse_config(data, "cell.yaml")
    return cfg, plan_request(cfg, *cfg.guesses()).intrinsics_sigma


def test_the_plan_takes_the_intrinsics_as_known_when_the_solve_keeps_them_fixed():
    assert _planning_sigma(False)[1] is None


def test_refining_plans_the_intrinsics_as_refined_with_the_solvers_prior():
    from service.run.cell import intrinsics_of
    from solver.refine import intrinsics_prior_sigma

    cfg, sigma = _planning_sigma(True)
    np.testing.assert_array_equal(sigma, intrinsics_prior_sigma(intrinsics_of(cfg)))


def test_auto_plans_intrinsics_given_without_an_uncertainty_as_known():
    assert _planning_sigma("auto")[1] is None


def test_auto_plans_well_known_intrinsics_as_known():
    assert _planning_sigma("auto", WELL_KNOWN)[1] is None


def test_auto_plans_intrinsics_as_refined_when_the_corners_are_less_certain_than_a_corner():
    # cx, cy known to 0.5 px: the image corners are off by more than the 0.2 px corner noise
    given = {**WELL_KNOWN, "cx": 0.5, "cy": 0.5}
    sigma = _planning_sigma("auto", given)[1]
    assert sigma is not None and sigma[2] == 0.5 and sigma[3] == 0.5


def test_refining_plans_the_intrinsics_as_refined_however_well_known():
    assert _planning_sigma(True, WELL_KNOWN)[1] is not None
