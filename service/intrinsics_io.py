"""Camera intrinsics files: ROS ``camera_info`` YAML, OpenCV FileStorage YAML, handeye's own.

Formats read by :func:`read_intrinsics_file` (``camera.intrinsics_file`` of a
config) and written by ``handeye export`` beside a dataset:

- **ROS** ``camera_info`` YAML, as ``camera_calibration`` and
  ``camera_info_manager`` write it: ``image_width``, ``image_height``,
  ``camera_name``, ``camera_matrix: {rows: 3, cols: 3, data: [9]}``,
  ``distortion_model`` (``plumb_bob``, ``rational_polynomial``,
  ``equidistant`` = OpenCV's fisheye), ``distortion_coefficients: {rows: 1,
  cols: n, data: [n]}``, ``rectification_matrix``, ``projection_matrix``.
- **OpenCV** FileStorage YAML (``%YAML:1.0`` up to OpenCV 4, ``%YAML 1.2``
  from OpenCV 5; matrices tagged ``!!opencv-matrix``), as
  OpenCV's calibration samples write it: ``camera_matrix`` (3x3),
  ``distortion_coefficients`` (n x 1), ``image_width``, ``image_height``;
  read and written with OpenCV's own ``cv2.FileStorage`` (XML and JSON
  FileStorage files are read too).
- **handeye**: ``K`` (3x3), ``dist`` and optionally ``width``, ``height``,
  ``distortion_model`` (the dataset's ``camera`` section).

Distortion coefficients are in OpenCV's order (k1, k2, p1, p2, k3, ...).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from service.yaml_input import YamlInputError, decode_yaml_bytes, parse_yaml_text
from solver.problem import Intrinsics

#: ROS distortion_model names and ours (ROS calls OpenCV's fisheye model "equidistant").
ROS_MODELS = {"plumb_bob": "plumb_bob", "rational_polynomial": "rational_polynomial",
              "equidistant": "fisheye", "fisheye": "fisheye"}
_TO_ROS = {"plumb_bob": "plumb_bob", "rational_polynomial": "rational_polynomial",
           "fisheye": "equidistant"}
ROS_FILE = "camera_info.yaml"
OPENCV_FILE = "camera_opencv.yaml"

_CV_K = ("camera_matrix", "cameraMatrix", "K")
_CV_DIST = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "dist")


class IntrinsicsFileError(ValueError):
    """An intrinsics file that cannot be used; the message (one line) names it and the key."""


@dataclass
class IntrinsicsFile:
    """What an intrinsics file holds.

    Attributes
    ----------
    K : (3, 3) camera matrix [px].
    dist : (n,) distortion coefficients, OpenCV order.
    model : ``plumb_bob`` | ``rational_polynomial`` | ``fisheye``, or None when
        the file does not say.
    width, height : image size [px], or None when the file does not say.
    format : ``ros`` | ``opencv`` | ``handeye``.
    """

    K: np.ndarray
    dist: np.ndarray
    model: str | None
    width: int | None
    height: int | None
    format: str


def _numbers(v: object, n: int | None, where: str) -> np.ndarray:
    if isinstance(v, str | bytes | dict) or v is None:
        raise IntrinsicsFileError(f"{where}: expected a list of numbers, got {v!r}"[:200])
    try:
        a = np.asarray(v, dtype=float).ravel()
    except (TypeError, ValueError):
        raise IntrinsicsFileError(f"{where}: expected a list of numbers") from None
    if n is not None and a.size != n:
        raise IntrinsicsFileError(f"{where}: expected {n} numbers, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise IntrinsicsFileError(f"{where}: NaN or infinite values are not allowed")
    return a


def _size(v: object, where: str) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or v != int(v) or v <= 0:
        raise IntrinsicsFileError(f"{where}: expected a positive whole number of pixels, "
                                  f"got {v!r}")
    return int(v)


def _model(v: object, where: str) -> str | None:
    if v is None:
        return None
    if v not in ROS_MODELS:
        raise IntrinsicsFileError(f"{where}: unknown distortion model {v!r}; expected "
                                  "plumb_bob, rational_polynomial or equidistant (fisheye)")
    return ROS_MODELS[v]


def _ros_matrix(d: dict, key: str, src: str, rows: int | None, cols: int | None) -> np.ndarray:
    m = d.get(key)
    if not isinstance(m, dict) or "data" not in m:
        raise IntrinsicsFileError(f"{src}: {key}: expected {{rows, cols, data}}")
    r, c = m.get("rows"), m.get("cols")
    for name, value, want in (("rows", r, rows), ("cols", c, cols)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1 or (
                want is not None and value != want):
            expected = want if want is not None else "a positive whole number"
            raise IntrinsicsFileError(f"{src}: {key}.{name}: expected {expected}, got {value!r}")
    data = _numbers(m["data"], r * c, f"{src}: {key}.data")
    return data.reshape(r, c)


def _from_ros(d: dict, src: str) -> IntrinsicsFile:
    K = _ros_matrix(d, "camera_matrix", src, 3, 3)
    dist = (_ros_matrix(d, "distortion_coefficients", src, None, None).ravel()
            if "distortion_coefficients" in d else np.zeros(5))
    return IntrinsicsFile(
        K=K, dist=dist, model=_model(d.get("distortion_model"), f"{src}: distortion_model"),
        width=_size(d.get("image_width"), f"{src}: image_width"),
        height=_size(d.get("image_height"), f"{src}: image_height"), format="ros")


def _from_handeye(d: dict, src: str) -> IntrinsicsFile:
    K = _numbers(d["K"], 9, f"{src}: K").reshape(3, 3)
    dist = _numbers(d.get("dist", [0.0] * 5), None, f"{src}: dist")
    return IntrinsicsFile(
        K=K, dist=dist, model=_model(d.get("distortion_model"), f"{src}: distortion_model"),
        width=_size(d.get("width", d.get("image_width")), f"{src}: width"),
        height=_size(d.get("height", d.get("image_height")), f"{src}: height"),
        format="handeye")


def _cv_node(fs: cv2.FileStorage, names: tuple[str, ...]) -> tuple[str, cv2.FileNode | None]:
    for name in names:
        node = fs.getNode(name)
        if not node.empty():
            return name, node
    return names[0], None


def _cv_int(fs: cv2.FileStorage, names: tuple[str, ...], src: str) -> int | None:
    name, node = _cv_node(fs, names)
    if node is None:
        return None
    return _size(node.real() if node.isReal() or node.isInt() else node.string(),
                 f"{src}: {name}")


def _cv_message(e: cv2.error) -> str:
    text = " ".join(str(e).split())
    return text.split(" error: ", 1)[-1][:200] or "unreadable"


def _cv_mat(node: cv2.FileNode | None, where: str) -> np.ndarray | None:
    if node is None:
        return None
    try:
        return node.mat()
    except cv2.error as e:
        raise IntrinsicsFileError(f"{where}: not a valid !!opencv-matrix ({_cv_message(e)})") \
            from None


def _from_opencv(path: Path, src: str) -> IntrinsicsFile:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as e:
        raise IntrinsicsFileError(f"{src}: not a valid OpenCV FileStorage file: "
                                  f"{_cv_message(e)}") from None
    try:
        if not fs.isOpened():
            raise IntrinsicsFileError(f"{src}: OpenCV cannot open it as a FileStorage file")
        name, node = _cv_node(fs, _CV_K)
        K = _cv_mat(node, f"{src}: {name}")
        if K is None:
            raise IntrinsicsFileError(f"{src}: {name}: required (a 3x3 !!opencv-matrix)")
        K = _numbers(K, 9, f"{src}: {name}").reshape(3, 3)
        dname, dnode = _cv_node(fs, _CV_DIST)
        dist = _cv_mat(dnode, f"{src}: {dname}") if dnode is not None else np.zeros(5)
        if dist is None:
            raise IntrinsicsFileError(f"{src}: {dname}: expected an !!opencv-matrix")
        dist = _numbers(dist, None, f"{src}: {dname}")
        mnode = fs.getNode("distortion_model")
        model = _model(mnode.string() or None, f"{src}: distortion_model") if (
            not mnode.empty()) else None
        return IntrinsicsFile(
            K=K, dist=dist, model=model,
            width=_cv_int(fs, ("image_width", "width"), src),
            height=_cv_int(fs, ("image_height", "height"), src), format="opencv")
    finally:
        fs.release()


def _looks_like_opencv(text: str) -> bool:
    head = text.lstrip()[:200]
    return (head.startswith("%YAML:") or head.startswith("<?xml")
            or head.startswith("<opencv_storage>") or "!!opencv-matrix" in text
            or "opencv-matrix" in head)


def read_intrinsics_file(path: str | Path) -> IntrinsicsFile:
    """Read a ROS ``camera_info``, OpenCV FileStorage or handeye intrinsics file.

    The format is told from the content (``%YAML:1.0`` / ``!!opencv-matrix``
    is OpenCV's, ``camera_matrix: {rows, cols, data}`` ROS's, ``K`` ours).

    Raises
    ------
    IntrinsicsFileError
        One line naming the file and the key, for a missing or unreadable
        file, an unknown layout, a wrong matrix size, NaN, an unknown model.
    """
    path = Path(path)
    src = str(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise IntrinsicsFileError(f"{src}: no such file") from None
    except IsADirectoryError:
        raise IntrinsicsFileError(f"{src}: is a folder, not a file") from None
    except OSError as e:
        raise IntrinsicsFileError(f"{src}: cannot read: {e.strerror}") from None
    try:
        text = decode_yaml_bytes(raw, src)
        if _looks_like_opencv(text):
            return _from_opencv(path, src)
        d = parse_yaml_text(text, src)
    except YamlInputError as e:
        raise IntrinsicsFileError(str(e)) from None
    if not isinstance(d, dict):
        raise IntrinsicsFileError(f"{src}: expected a ROS camera_info, OpenCV or handeye "
                                  "intrinsics file (a mapping)")
    if "camera_matrix" in d:
        return _from_ros(d, src)
    if "K" in d:
        return _from_handeye(d, src)
    raise IntrinsicsFileError(
        f"{src}: camera_matrix: required (a ROS camera_info file with camera_matrix: "
        "{rows, cols, data}, an OpenCV FileStorage file, or K and dist)")


def to_intrinsics(f: IntrinsicsFile, width: int | None = None,
                  height: int | None = None) -> Intrinsics:
    """:class:`Intrinsics` of a file; ``width``/``height`` where the file has none."""
    w, h = f.width or width, f.height or height
    if w is None or h is None:
        raise IntrinsicsFileError("the file gives no image size: image_width, image_height")
    return Intrinsics(K=f.K, dist=f.dist, width=w, height=h, model=f.model or "plumb_bob")


def _flow_dump(doc: dict) -> str:
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def write_ros_camera_info(path: str | Path, intrinsics: Intrinsics,
                          camera_name: str = "camera") -> Path:
    """Write ``intrinsics`` as a ROS ``camera_info`` YAML (as camera_calibration does).

    The rectification is the identity and the projection ``[K | 0]`` (a
    monocular camera); ``fisheye`` is written as ROS's ``equidistant``.
    Numbers are written in full precision, so reading gives them back exactly.
    """
    path = Path(path)
    K = np.asarray(intrinsics.K, dtype=float).reshape(3, 3)
    dist = np.asarray(intrinsics.dist, dtype=float).ravel()
    P = np.hstack([K, np.zeros((3, 1))])
    doc = {
        "image_width": int(intrinsics.width),
        "image_height": int(intrinsics.height),
        "camera_name": str(camera_name),
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in K.ravel()]},
        "distortion_model": _TO_ROS[intrinsics.model],
        "distortion_coefficients": {"rows": 1, "cols": int(dist.size),
                                    "data": [float(v) for v in dist]},
        "rectification_matrix": {"rows": 3, "cols": 3,
                                 "data": [float(v) for v in np.eye(3).ravel()]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in P.ravel()]},
    }
    path.write_text(_flow_dump(doc))
    return path


def write_opencv_yaml(path: str | Path, intrinsics: Intrinsics,
                      rms_px: float | None = None) -> Path:
    """Write ``intrinsics`` as OpenCV FileStorage YAML with ``cv2.FileStorage``.

    Keys as OpenCV's calibration sample writes them: ``image_width``,
    ``image_height``, ``camera_matrix`` (3x3), ``distortion_coefficients``
    (n x 1), plus ``distortion_model`` (ours: plumb_bob, rational_polynomial,
    fisheye) and, from a calibration, ``avg_reprojection_error`` [px].
    """
    path = Path(path)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
    if not fs.isOpened():
        raise OSError(f"{path}: OpenCV cannot write here")
    try:
        fs.write("image_width", int(intrinsics.width))
        fs.write("image_height", int(intrinsics.height))
        fs.write("camera_matrix", np.asarray(intrinsics.K, dtype=np.float64).reshape(3, 3))
        fs.write("distortion_coefficients",
                 np.asarray(intrinsics.dist, dtype=np.float64).reshape(-1, 1))
        fs.write("distortion_model", str(intrinsics.model))
        if rms_px is not None:
            fs.write("avg_reprojection_error", float(rms_px))
    finally:
        fs.release()
    return path


def write_intrinsics_files(folder: str | Path, intrinsics: Intrinsics,
                           camera_name: str = "camera") -> list[Path]:
    """Write :data:`ROS_FILE` and :data:`OPENCV_FILE` into ``folder``; their paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [write_ros_camera_info(folder / ROS_FILE, intrinsics, camera_name),
            write_opencv_yaml(folder / OPENCV_FILE, intrinsics)]
