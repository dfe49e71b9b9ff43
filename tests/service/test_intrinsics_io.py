"""Intrinsics files: ROS camera_info and OpenCV FileStorage read and written, as a config
and ``handeye export`` use them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from service.config import ConfigError, parse_config
from service.intrinsics_io import (
    OPENCV_FILE,
    ROS_FILE,
    IntrinsicsFileError,
    read_intrinsics_file,
    write_intrinsics_files,
    write_opencv_yaml,
    write_ros_camera_info,
)
from solver.problem import Intrinsics

CONFIGS = Path(__file__).resolve().parents[2] / "configs"

# As ROS camera_calibration's cameracalibrator saves it (ost.yaml), for a 1280x1024 camera.
ROS_OST_YAML = """\
image_width: 1280
image_height: 1024
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [1398.204113,    0.      ,  641.837264,
            0.      , 1401.129481,  509.361209,
            0.      ,    0.      ,    1.      ]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.081204, 0.061533, 0.000412, -0.000297, 0.000000]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1., 0., 0.,
         0., 1., 0.,
         0., 0., 1.]
projection_matrix:
  rows: 3
  cols: 4
  data: [1378.566406,    0.      ,  640.123952,    0.      ,
            0.      , 1389.915039,  508.772338,    0.      ,
            0.      ,    0.      ,    1.      ,    0.      ]
"""
ROS_K = np.array([[1398.204113, 0.0, 641.837264], [0.0, 1401.129481, 509.361209],
                  [0.0, 0.0, 1.0]])
ROS_DIST = np.array([-0.081204, 0.061533, 0.000412, -0.000297, 0.0])

# As OpenCV 4's cv::FileStorage writes it (OpenCV 5 writes "%YAML 1.2").
OPENCV4_YAML = """\
%YAML:1.0
---
image_width: 1280
image_height: 1024
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1.3982041130000000e+03, 0., 6.4183726400000003e+02, 0.,
       1.4011294810000000e+03, 5.0936120900000002e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -8.1203999999999998e-02, 6.1532999999999997e-02,
       4.1199999999999999e-04, -2.9700000000000001e-04, 0. ]
"""

INTR = Intrinsics(K=[[1400.123456789, 0.0, 642.5], [0.0, 1399.987654321, 508.0],
                     [0.0, 0.0, 1.0]],
                  dist=[-0.08, 0.06, 0.0004, -0.0003, 1e-17], width=1280, height=1024)


def _config_with(intrinsics_file: Path, **camera) -> dict:
    d = yaml.safe_load((CONFIGS / "sim.yaml").read_text())
    for key in ("K", "dist", "distortion_model"):
        d["camera"].pop(key)
    d["camera"]["intrinsics_file"] = str(intrinsics_file)
    d["camera"].update(camera)
    return d


def test_a_ros_camera_info_file_as_camera_calibration_saves_it_is_read(tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text(ROS_OST_YAML)
    f = read_intrinsics_file(p)
    assert f.format == "ros"
    assert np.array_equal(f.K, ROS_K) and np.array_equal(f.dist, ROS_DIST)
    assert (f.width, f.height, f.model) == (1280, 1024, "plumb_bob")


def test_a_config_takes_its_intrinsics_from_a_ros_camera_info_file(tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text(ROS_OST_YAML)
    cfg = parse_config(_config_with(p), source="cell.yaml")
    intr = cfg.camera.intrinsics()
    assert np.array_equal(intr.K, ROS_K) and np.array_equal(intr.dist, ROS_DIST)


def test_a_file_opencv_wrote_with_filestorage_is_read(tmp_path):
    p = tmp_path / "calib.yml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 1024)
    fs.write("camera_matrix", ROS_K)
    fs.write("distortion_coefficients", ROS_DIST.reshape(5, 1))
    fs.release()
    assert p.read_text().startswith("%YAML") and "!!opencv-matrix" in p.read_text()
    f = read_intrinsics_file(p)
    assert f.format == "opencv"
    assert np.array_equal(f.K, ROS_K) and np.array_equal(f.dist, ROS_DIST)
    assert (f.width, f.height, f.model) == (1280, 1024, None)
    cfg = parse_config(_config_with(p), source="cell.yaml")
    assert np.array_equal(cfg.camera.intrinsics().K, ROS_K)


def test_an_opencv_4_file_with_its_yaml_1_0_header_is_read(tmp_path):
    p = tmp_path / "camera.yml"
    p.write_text(OPENCV4_YAML)
    f = read_intrinsics_file(p)
    assert f.format == "opencv"
    assert np.allclose(f.K, ROS_K, rtol=1e-15, atol=0)
    assert np.allclose(f.dist, ROS_DIST, rtol=1e-15, atol=0)
    assert (f.width, f.height) == (1280, 1024)


def test_an_opencv_file_with_the_tutorial_names_is_read(tmp_path):
    p = tmp_path / "out_camera_data.yml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("cameraMatrix", ROS_K)
    fs.write("distCoeffs", ROS_DIST.reshape(1, 5))
    fs.release()
    f = read_intrinsics_file(p)
    assert np.array_equal(f.K, ROS_K) and np.array_equal(f.dist, ROS_DIST)
    assert f.width is None


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "fisheye"])
def test_ros_camera_info_round_trips_exactly(tmp_path, model):
    n = {"plumb_bob": 5, "rational_polynomial": 8, "fisheye": 4}[model]
    intr = Intrinsics(K=INTR.K, dist=np.linspace(-0.1, 0.1, n) / 3, width=1280, height=1024,
                      model=model)
    f = read_intrinsics_file(write_ros_camera_info(tmp_path / "c.yaml", intr))
    assert np.array_equal(f.K, intr.K) and np.array_equal(f.dist, intr.dist)
    assert (f.width, f.height, f.model) == (1280, 1024, model)


def test_the_ros_file_is_what_camera_info_manager_expects(tmp_path):
    d = yaml.safe_load(write_ros_camera_info(tmp_path / "c.yaml", INTR, "wrist_cam").read_text())
    assert d["camera_name"] == "wrist_cam"
    assert d["camera_matrix"]["rows"] == 3 and d["camera_matrix"]["cols"] == 3
    assert d["distortion_coefficients"] == {"rows": 1, "cols": 5, "data": INTR.dist.tolist()}
    assert d["rectification_matrix"]["data"] == np.eye(3).ravel().tolist()
    P = np.asarray(d["projection_matrix"]["data"]).reshape(3, 4)
    assert np.array_equal(P[:, :3], INTR.K) and not P[:, 3].any()


def test_fisheye_is_written_under_the_ros_name_equidistant(tmp_path):
    intr = Intrinsics(K=INTR.K, dist=[0.1, 0.01, 0.001, 0.0001], width=1280, height=1024,
                      model="fisheye")
    d = yaml.safe_load(write_ros_camera_info(tmp_path / "c.yaml", intr).read_text())
    assert d["distortion_model"] == "equidistant"


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "fisheye"])
def test_opencv_yaml_round_trips_exactly(tmp_path, model):
    n = {"plumb_bob": 5, "rational_polynomial": 8, "fisheye": 4}[model]
    intr = Intrinsics(K=INTR.K, dist=np.linspace(-0.1, 0.1, n) / 3, width=1280, height=1024,
                      model=model)
    p = write_opencv_yaml(tmp_path / "c.yaml", intr)
    assert p.read_text().startswith("%YAML") and "!!opencv-matrix" in p.read_text()
    f = read_intrinsics_file(p)
    assert np.array_equal(f.K, intr.K) and np.array_equal(f.dist, intr.dist)
    assert (f.width, f.height, f.model) == (1280, 1024, model)


def test_opencv_reads_the_file_we_write_with_its_own_names(tmp_path):
    fs = cv2.FileStorage(str(write_opencv_yaml(tmp_path / "c.yaml", INTR)),
                         cv2.FILE_STORAGE_READ)
    assert np.array_equal(fs.getNode("camera_matrix").mat(), INTR.K)
    assert np.array_equal(fs.getNode("distortion_coefficients").mat().ravel(), INTR.dist)
    assert int(fs.getNode("image_width").real()) == 1280
    fs.release()


def test_the_handeye_format_still_reads(tmp_path):
    p = tmp_path / "cam.yaml"
    p.write_text(yaml.safe_dump({"K": INTR.K.tolist(), "dist": INTR.dist.tolist()}))
    f = read_intrinsics_file(p)
    assert f.format == "handeye" and np.array_equal(f.K, INTR.K)


def test_export_writes_both_standard_files_beside_the_dataset(tmp_path):
    from service.log.recording import RunRecorder
    from service.log.replay import export_run

    text = (CONFIGS / "sim.yaml").read_text()
    run = tmp_path / "run.mcap"
    rec = RunRecorder(run, config_text=text, software_version="test", metadata={})
    rng = np.random.default_rng(0)
    for i in range(3):
        T = np.eye(4)
        T[:3, 3] = [0.1 * i, 0.4, 0.5]
        rec.log_frame(i, rng.integers(0, 255, (1024, 1280), dtype=np.uint8), 1000 + i, INTR,
                      T_base_flange=T, joints=np.zeros(6), detection=None, reason="not found")
    rec.close()
    out = export_run(run, tmp_path / "ds")
    for name in (ROS_FILE, OPENCV_FILE):
        f = read_intrinsics_file(out.parent / name)
        assert np.array_equal(f.K, INTR.K) and np.array_equal(f.dist, INTR.dist)
        assert (f.width, f.height) == (1280, 1024)


def test_write_intrinsics_files_gives_both_paths(tmp_path):
    paths = write_intrinsics_files(tmp_path / "new", INTR)
    assert [p.name for p in paths] == [ROS_FILE, OPENCV_FILE]
    assert all(p.exists() for p in paths)


def _ros_text(**changes) -> str:
    d = yaml.safe_load(ROS_OST_YAML)
    d.update(changes)
    return yaml.safe_dump(d)


@pytest.mark.parametrize("text, expected", [
    (_ros_text(camera_matrix={"rows": 3, "cols": 3, "data": [1.0] * 8}),
     r"ost.yaml: camera_matrix.data: expected 9 numbers, got 8"),
    (_ros_text(camera_matrix={"rows": 2, "cols": 3, "data": [1.0] * 6}),
     r"ost.yaml: camera_matrix.rows: expected 3, got 2"),
    (_ros_text(distortion_model="kannala"), r"ost.yaml: distortion_model: unknown distortion"),
    (_ros_text(image_width=-5), r"ost.yaml: image_width: expected a positive whole number"),
    (ROS_OST_YAML.replace("0.061533", ".nan"), r"ost.yaml: distortion_coefficients.data: NaN"),
    ("camera_name: x\n", r"ost.yaml: camera_matrix: required \(a ROS camera_info file"),
    ("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n",
     r"ost.yaml: camera_matrix: not a valid !!opencv-matrix"),
])
def test_a_bad_intrinsics_file_is_one_line_naming_file_and_key(tmp_path, text, expected):
    p = tmp_path / "ost.yaml"
    p.write_text(text)
    with pytest.raises(IntrinsicsFileError, match=expected) as e:
        read_intrinsics_file(p)
    assert "\n" not in str(e.value)


def test_a_config_names_its_key_and_the_intrinsics_file(tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text(_ros_text(camera_matrix={"rows": 3, "cols": 3, "data": [1.0] * 8}))
    with pytest.raises(ConfigError, match=rf"cell.yaml: camera.intrinsics_file: {p}: "
                                          r"camera_matrix.data: expected 9 numbers"):
        parse_config(_config_with(p), source="cell.yaml")


def test_a_missing_intrinsics_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"cell.yaml: camera.intrinsics_file: .*nope.yaml: "
                                          r"no such file"):
        parse_config(_config_with(tmp_path / "nope.yaml"), source="cell.yaml")


def test_an_intrinsics_file_for_another_resolution_is_refused(tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text(ROS_OST_YAML)
    with pytest.raises(ConfigError, match=r"cell.yaml: camera.width: the camera is 640x480 but "
                                          r"camera.intrinsics_file .* is for 1280x1024"):
        parse_config(_config_with(p, width=640, height=480), source="cell.yaml")


def test_a_distortion_model_that_contradicts_the_file_is_refused(tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text(ROS_OST_YAML)
    with pytest.raises(ConfigError, match=r"camera.distortion_model: fisheye but "):
        parse_config(_config_with(p, distortion_model="fisheye"), source="cell.yaml")


def test_intrinsics_in_the_config_and_a_file_at_once_is_a_contradiction(tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text(ROS_OST_YAML)
    d = _config_with(p, K=ROS_K.tolist())
    with pytest.raises(ConfigError, match=r"camera.intrinsics_file: give the intrinsics either"):
        parse_config(d, source="cell.yaml")


def test_a_relative_intrinsics_file_is_found_beside_the_config(tmp_path):
    from service.config import load_config

    (tmp_path / "ost.yaml").write_text(ROS_OST_YAML)
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(yaml.safe_dump(_config_with(Path("ost.yaml"))))
    assert np.array_equal(load_config(cfg).camera.intrinsics().K, ROS_K)
