"""Live camera frames for the operator's screen: the latest frame of a run as a JPEG.

During every move the sequencer grabs a frame every ``LIVE_PERIOD_S`` (the
camera's quick preview where it has one, detected at the live view's size) and
at each station it shows the captured one, each with the detected corners drawn,
and hands the JPEG to the run's ``on_frame`` sink (the REST service keeps the
latest per job for the dashboard). The frames shown are never the ones the
calibration uses: capture keeps its own grab after the arm has settled.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from solver.detection import detect_target_with_reason, to_gray
from solver.problem import Detection, TargetSpec
from solver.targets import inner_corner_grid

LIVE_PERIOD_S = 0.1
LIVE_WIDTH_PX = 640

FrameSink = Callable[["LiveFrame"], None]


@dataclass(frozen=True)
class LiveFrame:
    """One frame for the live view.

    Attributes
    ----------
    jpeg : the image (at most ``LIVE_WIDTH_PX`` wide) with detected corners drawn.
    label : what the arm was doing ("moving to pose 3", "pose 3").
    corners : how many target features were found (0 when none).
    station : True for a station's captured frame, False for one grabbed in motion.
    """

    jpeg: bytes
    label: str
    corners: int
    station: bool


def live_detection(image: np.ndarray, spec: TargetSpec) -> Detection | None:
    """The target's features in a live-view frame, quickly: a checkerboard's coarse
    inner corners (``findChessboardCorners`` with its fast check, no refinement: the
    live view shows where the board is, it measures nothing); other targets through
    the full detector. The target points are left zero."""
    if spec.type != "checkerboard":
        det, _ = detect_target_with_reason(image, spec)
        return det
    gray = to_gray(image)
    if gray is None:
        return None
    nx, ny = inner_corner_grid(spec)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    ok, corners = cv2.findChessboardCorners(gray, (nx, ny), flags=flags)
    if not ok or corners is None:
        return None
    pts = corners.reshape(-1, 2).astype(float)
    return Detection(pts, np.zeros((len(pts), 3)), None)


def annotated_jpeg(image: np.ndarray, detection: Detection | None, label: str = "") -> bytes:
    """JPEG of a grey or BGR frame with the detected corners drawn in green and ``label``."""
    img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    scale = min(1.0, LIVE_WIDTH_PX / img.shape[1])
    if scale < 1.0:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    if detection is not None:
        for u, v in np.asarray(detection.corners_px, dtype=float) * scale:
            cv2.circle(img, (round(u), round(v)), 4, (60, 220, 60), 2, cv2.LINE_AA)
    if label:
        cv2.putText(img, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2,
                    cv2.LINE_AA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    if not ok:
        raise ValueError(f"could not JPEG-encode a frame of shape {image.shape}")
    return buf.tobytes()
