"""A dataset's images as a set: one size, the camera's size, no sample twice."""

import numpy as np
import pytest

from service.dataset import DatasetError, load_dataset, load_images, write_dataset
from solver.problem import Intrinsics, TargetSpec

TARGET = TargetSpec(type="checkerboard", squares_x=9, squares_y=6, square_size_m=0.03)


def _dataset(tmp_path, images, intrinsics=None):
    write_dataset(tmp_path, setup="eye_to_hand", target=TARGET, intrinsics=intrinsics,
                  images=images, T_base_flange=[np.eye(4)] * len(images))
    return load_dataset(tmp_path)


def _noise(seed: int, shape=(48, 64)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, size=shape, dtype=np.uint8)


def test_distinct_images_of_one_size_are_returned_in_sample_order(tmp_path):
    imgs = [_noise(i) for i in range(3)]
    out = load_images(_dataset(tmp_path, imgs))
    assert all(np.array_equal(a, b) for a, b in zip(out, imgs, strict=True))


def test_a_repeated_image_names_both_samples(tmp_path):
    imgs = [_noise(0), _noise(1), _noise(2), _noise(1)]
    with pytest.raises(DatasetError, match=r"samples 1 and 3 are the same image; remove"):
        load_images(_dataset(tmp_path, imgs))


def test_images_of_another_size_than_the_camera_are_named_with_both_sizes(tmp_path):
    intr = Intrinsics(K=[[50, 0, 40], [0, 50, 30], [0, 0, 1]], dist=[0] * 5, width=80,
                      height=60)
    with pytest.raises(DatasetError, match=r"images are 64x48 but the camera is 80x60"):
        load_images(_dataset(tmp_path, [_noise(0), _noise(1)], intr))


def test_images_of_two_sizes_name_the_odd_sample(tmp_path):
    imgs = [_noise(0), _noise(1, (40, 64))]
    with pytest.raises(DatasetError, match=r"samples\[1\].image: images are 64x40 here"):
        load_images(_dataset(tmp_path, imgs))


def test_a_zero_focal_length_is_refused_when_the_dataset_is_read(tmp_path):
    intr = Intrinsics(K=[[0, 0, 32], [0, 50, 24], [0, 0, 1]], dist=[0] * 5, width=64, height=48)
    with pytest.raises(DatasetError, match=r"camera.K: focal length fx = 0 px"):
        _dataset(tmp_path, [_noise(0)], intr)
