"""handeye-dataset/1 folders: written and read back unchanged."""

import numpy as np
import pytest

from service.dataset import DatasetError, load_dataset, write_dataset
from solver.problem import Intrinsics, TargetSpec
from solver.transforms import make_transform, rotvec_to_matrix

TARGET = TargetSpec(type="checkerboard", squares_x=9, squares_y=6, square_size_m=0.03)
INTR = Intrinsics(K=[[900, 0, 320], [0, 901, 240], [0, 0, 1]], dist=[0.1, -0.01, 0, 0, 0],
                  width=640, height=480)


def _write(tmp_path, n=3):
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (48, 64), dtype=np.uint8) for _ in range(n)]
    poses = [make_transform(rotvec_to_matrix(rng.normal(size=3)), rng.normal(size=3))
             for _ in range(n)]
    write_dataset(tmp_path, setup="eye_in_hand", target=TARGET, intrinsics=INTR, images=images,
                  T_base_flange=poses, joints=[np.arange(6.0)] * n, robot_model="ur5e")
    return images, poses


def test_written_dataset_reads_back_the_same(tmp_path):
    images, poses = _write(tmp_path)
    ds = load_dataset(tmp_path)
    assert ds.setup == "eye_in_hand" and ds.target == TARGET and ds.robot_model == "ur5e"
    assert np.allclose(ds.intrinsics.K, INTR.K) and np.allclose(ds.intrinsics.dist, INTR.dist)
    for i, s in enumerate(ds.samples):
        assert np.allclose(s.T_base_flange, poses[i], atol=1e-12)
        assert np.array_equal(ds.image(i), images[i])
        assert np.allclose(s.joints, np.arange(6.0))


def test_wrong_format_is_named(tmp_path):
    _write(tmp_path)
    p = tmp_path / "dataset.yaml"
    p.write_text(p.read_text().replace("handeye-dataset/1", "handeye-dataset/9"))
    with pytest.raises(DatasetError, match=r"dataset.yaml: format: expected 'handeye-dataset/1'"):
        load_dataset(tmp_path)


def test_short_tcp_pose_names_the_sample(tmp_path):
    _write(tmp_path)
    p = tmp_path / "dataset.yaml"
    text = p.read_text()
    start = text.index("tcp_pose:", text.index("images/001.png"))
    end = text.index("]", start)
    p.write_text(text[:start] + "tcp_pose: [1, 2, 3]" + text[end + 1:])
    with pytest.raises(DatasetError, match=r"samples\[1\].tcp_pose: expected 6 finite numbers"):
        load_dataset(tmp_path)


def test_missing_image_file_names_the_sample(tmp_path):
    _write(tmp_path)
    (tmp_path / "images" / "002.png").unlink()
    ds = load_dataset(tmp_path)
    with pytest.raises(DatasetError, match=r"samples\[2\].image: no such file"):
        ds.image(2)


def test_bad_setup_is_named(tmp_path):
    _write(tmp_path)
    p = tmp_path / "dataset.yaml"
    p.write_text(p.read_text().replace("setup: eye_in_hand", "setup: hand_in_eye"))
    with pytest.raises(DatasetError, match=r"setup: expected one of eye_to_hand, eye_in_hand"):
        load_dataset(tmp_path)


def test_a_declared_pose_repeatability_reads_back(tmp_path):
    write_dataset(tmp_path, setup="eye_in_hand", target=TARGET, intrinsics=INTR,
                  images=[np.zeros((48, 64), np.uint8)], T_base_flange=[np.eye(4)],
                  robot_model="ur5e", robot_repeatability_mm=0.03)
    assert load_dataset(tmp_path).robot_repeatability_mm == pytest.approx(0.03)


def test_a_dataset_without_a_repeatability_declares_none(tmp_path):
    _write(tmp_path)
    assert load_dataset(tmp_path).robot_repeatability_mm is None


def test_a_negative_pose_repeatability_is_named(tmp_path):
    _write(tmp_path)
    p = tmp_path / "dataset.yaml"
    p.write_text(p.read_text().replace("model: ur5e", "model: ur5e, pose_repeatability_mm: -1"))
    with pytest.raises(DatasetError, match=r"robot.pose_repeatability_mm: must be >= 0"):
        load_dataset(tmp_path)
