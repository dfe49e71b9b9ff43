"""ROS frame names are ur_description's (base, tool0) or the config's, and the printed
``static_transform_publisher`` line parses back to the 4x4."""

import shlex
from pathlib import Path

import numpy as np
import pytest
import yaml

from service.config import ConfigError, parse_config
from service.formats import (
    RosFrames,
    pose_formats,
    result_pose_formats,
    ros_frames_from_config,
    ros_static_tf,
    transform_formats,
)
from solver.transforms import make_transform, matrix_from_quat, rotvec_to_matrix

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
T = make_transform(rotvec_to_matrix([2.9, -0.4, 0.7]), [0.031, -0.054, 0.118])
FLAGS = ("--x", "--y", "--z", "--qx", "--qy", "--qz", "--qw", "--frame-id", "--child-frame-id")


def parse_static_tf(line: str) -> tuple[np.ndarray, str, str]:
    """The ROS 2 flag form back to (T_parent_child, parent, child); every flag once."""
    words = shlex.split(line)
    assert words[:4] == ["ros2", "run", "tf2_ros", "static_transform_publisher"]
    flags = words[4::2]
    assert sorted(flags) == sorted(FLAGS), flags
    v = dict(zip(flags, words[5::2], strict=True))
    q = np.array([float(v["--qw"]), float(v["--qx"]), float(v["--qy"]), float(v["--qz"])])
    assert abs(np.linalg.norm(q) - 1) < 1e-8
    t = [float(v["--x"]), float(v["--y"]), float(v["--z"])]
    return make_transform(matrix_from_quat(q), t), v["--frame-id"], v["--child-frame-id"]


def test_the_static_transform_parses_back_to_the_matrix():
    back, parent, child = parse_static_tf(ros_static_tf(T, "flange", "camera"))
    assert np.allclose(back, T, atol=1e-6)
    assert (parent, child) == ("tool0", "camera_optical_frame")


def test_the_default_names_are_ur_descriptions_base_and_tool0():
    # ur_macro.xacro: 'base' = the controller's Base (base_link is rotated pi about z);
    # 'tool0' = the tool flange ('flange' is rotated against it)
    assert (RosFrames().base, RosFrames().flange) == ("base", "tool0")


def test_an_eye_in_hand_camera_hangs_from_tool0_and_its_target_from_base():
    f = result_pose_formats({"setup": "eye_in_hand", "T_flange_camera": T.tolist(),
                             "T_base_target": np.eye(4).tolist()})
    _, parent, child = parse_static_tf(f["camera"]["ros_static_transform_publisher"])
    assert (parent, child) == ("tool0", "camera_optical_frame")
    _, parent, child = parse_static_tf(f["target"]["ros_static_transform_publisher"])
    assert (parent, child) == ("base", "calibration_target")


def test_an_eye_to_hand_camera_hangs_from_base():
    f = transform_formats({"setup": "eye_to_hand", "T_base_camera": T.tolist()})
    back, parent, _ = parse_static_tf(f["ros_static_transform_publisher"])
    assert parent == "base" and f["ros_parent_frame"] == "base"
    assert np.allclose(back, T, atol=1e-6)


@pytest.mark.parametrize("seed", range(20))
def test_any_pose_round_trips_through_the_line(seed):
    rng = np.random.default_rng(seed)
    Ti = make_transform(rotvec_to_matrix(rng.uniform(-np.pi, np.pi, 3)), rng.normal(size=3))
    back, _, _ = parse_static_tf(pose_formats(Ti, "base", "camera")["ros_static_transform_"
                                                                    "publisher"])
    assert np.allclose(back, Ti, atol=2e-6)


def _config(**output) -> dict:
    doc = yaml.safe_load((CONFIGS / "sim-eye-in-hand.yaml").read_text())
    doc["output"].update(output)
    return doc


def test_the_config_renames_the_frames_for_a_prefixed_robot_description():
    cfg = parse_config(_config(ros_base_frame="ur_base", ros_flange_frame="ur_tool0",
                               ros_camera_frame="wrist_cam_optical_frame"), "cell.yaml")
    frames = ros_frames_from_config(cfg)
    result = {"setup": "eye_in_hand", "T_flange_camera": T.tolist(),
              "ros_frames": frames.to_dict()}
    _, parent, child = parse_static_tf(transform_formats(result)["ros_static_transform_publisher"])
    assert (parent, child) == ("ur_tool0", "wrist_cam_optical_frame")


def test_a_config_without_names_uses_ur_descriptions():
    cfg = parse_config(_config(), "cell.yaml")
    assert ros_frames_from_config(cfg) == RosFrames()


def test_a_frame_name_with_a_space_is_a_config_error_naming_the_key():
    with pytest.raises(ConfigError, match=r"cell.yaml: output.ros_flange_frame"):
        parse_config(_config(ros_flange_frame="tool 0"), "cell.yaml")
