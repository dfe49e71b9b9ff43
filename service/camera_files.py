"""Files ``handeye intrinsics`` writes besides the camera files of
:mod:`service.intrinsics_io` (ROS ``camera_info`` and OpenCV FileStorage YAML):

- the config's ``camera:`` block (``K``, ``dist``, size, model);
- the coverage map as a PNG (every feature of every view as a dot, the
  coverage grid's cells shaded by their count).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from solver.intrinsics_report import IntrinsicsReport
from solver.problem import Intrinsics


def _floats(a) -> list[float]:
    return [float(v) for v in np.ravel(a)]


def config_camera_block(intrinsics: Intrinsics, base: dict | None = None,
                        sigma: dict[str, float] | None = None,
                        fixed: tuple[str, ...] = ()) -> dict:
    """The ``camera:`` block with the fitted ``K`` and ``dist`` (other keys from ``base``).

    With ``sigma`` (the fit's 1-sigma by parameter name) it also carries
    ``intrinsics_sigma``, the coefficients held at zero (``fixed``) at 0: the
    planner then knows how well the intrinsics are known
    (``service.run.cell.planning_intrinsics_sigma``).
    """
    block = {k: v for k, v in (base or {}).items()
             if k not in ("intrinsics_file", "intrinsics_sigma")}
    block.update({
        "width": int(intrinsics.width), "height": int(intrinsics.height),
        "K": [[round(float(v), 6) for v in row] for row in np.asarray(intrinsics.K)],
        "dist": [round(float(v), 9) for v in np.ravel(intrinsics.dist)],
        "distortion_model": intrinsics.model,
    })
    if sigma:
        block["intrinsics_sigma"] = {
            **{name: float(f"{v:.3g}") for name, v in sigma.items()},
            **{name: 0.0 for name in fixed},
        }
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
