"""Camera files written by ``handeye intrinsics``.

- ROS ``camera_info`` YAML (the ``camera_calibration_parsers`` layout:
  ``image_width``, ``camera_matrix: {rows, cols, data}``, ...);
- OpenCV FileStorage YAML (``cv2.FileStorage``: ``camera_matrix``,
  ``distortion_coefficients`` as ``!!opencv-matrix``), readable by
  ``cv2.FileStorage(path, cv2.FILE_STORAGE_READ)``;
- the config's ``camera:`` block (``K``, ``dist``, size, model);
- the coverage map as a PNG (every feature of every view as a dot, the
  coverage grid's cells shaded by their count).

Note for the lead: branch ``config`` writes readers/writers for these
formats too; these writers are small and self-contained so they can be
replaced by those.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml

from solver.intrinsics_report import IntrinsicsReport
from solver.problem import Intrinsics

ROS_MODELS = {"plumb_bob": "plumb_bob", "rational_polynomial": "rational_polynomial",
              "fisheye": "equidistant"}


def _floats(a) -> list[float]:
    return [float(v) for v in np.ravel(a)]


def ros_camera_info(intrinsics: Intrinsics, camera_name: str = "camera") -> dict:
    """The ROS ``camera_info`` mapping (no rectification: R = I, P = [K | 0])."""
    K = np.asarray(intrinsics.K, float)
    dist = _floats(intrinsics.dist)
    P = np.hstack([K, np.zeros((3, 1))])
    return {
        "image_width": int(intrinsics.width),
        "image_height": int(intrinsics.height),
        "camera_name": camera_name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": _floats(K)},
        "distortion_model": ROS_MODELS[intrinsics.model],
        "distortion_coefficients": {"rows": 1, "cols": len(dist), "data": dist},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": _floats(np.eye(3))},
        "projection_matrix": {"rows": 3, "cols": 4, "data": _floats(P)},
    }


def write_ros_camera_info(path: str | Path, intrinsics: Intrinsics,
                          camera_name: str = "camera") -> None:
    Path(path).write_text(yaml.safe_dump(ros_camera_info(intrinsics, camera_name),
                                         sort_keys=False, default_flow_style=None))


def write_opencv_yaml(path: str | Path, intrinsics: Intrinsics, rms_px: float | None = None
                      ) -> None:
    """OpenCV FileStorage YAML with ``camera_matrix`` and ``distortion_coefficients``."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("image_width", int(intrinsics.width))
        fs.write("image_height", int(intrinsics.height))
        fs.write("camera_matrix", np.asarray(intrinsics.K, np.float64))
        fs.write("distortion_model", intrinsics.model)
        fs.write("distortion_coefficients",
                 np.asarray(intrinsics.dist, np.float64).reshape(1, -1))
        if rms_px is not None:
            fs.write("avg_reprojection_error", float(rms_px))
    finally:
        fs.release()


def config_camera_block(intrinsics: Intrinsics, base: dict | None = None) -> dict:
    """The ``camera:`` block with the fitted ``K`` and ``dist`` (other keys from ``base``)."""
    block = {k: v for k, v in (base or {}).items() if k not in ("intrinsics_file",)}
    block.update({
        "width": int(intrinsics.width), "height": int(intrinsics.height),
        "K": [[round(float(v), 6) for v in row] for row in np.asarray(intrinsics.K)],
        "dist": [round(float(v), 9) for v in np.ravel(intrinsics.dist)],
        "distortion_model": intrinsics.model,
    })
    return {"camera": block}


def write_coverage_png(path: str | Path, report: IntrinsicsReport,
                       corners_px: list[np.ndarray], max_side_px: int = 800) -> None:
    """The coverage map: cells shaded by their feature count, features as dots."""
    intr = report.intrinsics
    w, h = int(intr.width), int(intr.height)
    scale = min(1.0, max_side_px / max(w, h))
    W, H = max(1, round(w * scale)), max(1, round(h * scale))
    img = np.full((H, W, 3), 255, np.uint8)
    rows, cols = report.coverage.shape
    peak = max(1, int(report.coverage.max()))
    for i in range(rows):
        for j in range(cols):
            n = int(report.coverage[i, j])
            shade = 255 - int(120 * n / peak)
            color = (255, shade, shade) if n else (200, 200, 255)
            cv2.rectangle(img, (int(j * W / cols), int(i * H / rows)),
                          (int((j + 1) * W / cols) - 1, int((i + 1) * H / rows) - 1), color, -1)
    for i in range(1, rows):
        cv2.line(img, (0, int(i * H / rows)), (W, int(i * H / rows)), (160, 160, 160), 1)
    for j in range(1, cols):
        cv2.line(img, (int(j * W / cols), 0), (int(j * W / cols), H), (160, 160, 160), 1)
    for c in corners_px:
        for x, y in np.asarray(c, float).reshape(-1, 2) * scale:
            cv2.circle(img, (int(round(x)), int(round(y))), 1, (0, 0, 0), -1)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"cannot write {path}")
