"""The run log: one MCAP file per run, readable in Foxglove and by :mod:`service.log.logreader`.

Everything a run saw goes in, as it happens: every frame (lossless PNG) with
the robot pose and joints reported for it and what the detector found, the
operator-visible events, the estimated frames and the result. Each call ends
its own MCAP chunk and flushes the file, so a crash (or SIGKILL) mid-run
leaves every finished frame readable; only the summary section is missing.

Channels
--------
==================== ========================== ==========================================
topic                schema                     content
==================== ========================== ==========================================
/camera/image        foxglove.CompressedImage   frame as PNG, ``frame_id`` ``camera``
/camera/calibration  foxglove.CameraCalibration intrinsics with every frame
/robot/joint_states  foxglove.JointStates       UR joint angles [rad] (when known)
/tf                  foxglove.FrameTransforms   ``base``→``flange`` (reported) per frame;
                                                estimated frames via ``log_transforms``
/camera/annotations  foxglove.ImageAnnotations  per frame: detected corners, the rejection
                                                reason; after the solve the reprojected ones
/events              foxglove.Log               operator events (Foxglove log panel)
/handeye/events      handeye.Event (JSON)       ``{kind, message, level, data, stamp}``
/handeye/samples     handeye.Sample (JSON)      per frame: poses, joints, detection, reason
/handeye/result      handeye.Result (JSON)      the result JSON
==================== ========================== ==========================================

Plus metadata record ``handeye.run`` (``software_version``, ``config_yaml``
and the caller's keys) and attachment ``config.yaml`` (the config verbatim,
but for its secrets: ``api.token`` and every key named like a token, password
or secret read ``<redacted>``, see :mod:`service.redaction`; so do secrets in
events, results and metadata).
Times are host-clock nanoseconds (``time.time_ns()``); a frame's messages all
carry its capture time as log time and header stamp. In the JSON messages a
time is ``stamp: {sec, nsec}`` (an integer nanosecond count above 2^53 would
lose precision in every JavaScript reader), absent values are omitted rather
than null, and points are objects (``{x, y}``), so that Foxglove's JSON-schema
parser accepts every channel. ``docs/foxglove-layout.json`` opens a run with
the image and its annotations, the 3D scene, the joint plot and the events.

A write that fails (the output area full, a file size limit) raises
:class:`RecordingError` saying so; the recorder then refuses every further
write with the same error and writes nothing more, so the file keeps every
record finished before the failure (read it with :mod:`service.log.logreader`).
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import foxglove
import numpy as np
from foxglove.channels import (
    CameraCalibrationChannel,
    CompressedImageChannel,
    FrameTransformsChannel,
    ImageAnnotationsChannel,
    JointStatesChannel,
    LogChannel,
)
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    CameraCalibration,
    Color,
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    JointState,
    JointStates,
    Log,
    LogLevel,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Quaternion,
    TextAnnotation,
    Timestamp,
    Vector3,
)

from service.redaction import redact, redact_text, redact_yaml_text
from solver.problem import Detection, Intrinsics
from solver.transforms import quat_from_matrix, transform_to_pose

RUN_METADATA = "handeye.run"
CONFIG_ATTACHMENT = "config.yaml"
CHUNK_SIZE_BYTES = 4 << 20
UR_JOINT_NAMES = (
    "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint",
)
FOXGLOVE_DISTORTION = {
    "plumb_bob": "plumb_bob",
    "rational_polynomial": "rational_polynomial",
    "fisheye": "kannala_brandt",
}
_LEVELS = {
    "debug": LogLevel.Debug,
    "info": LogLevel.Info,
    "warning": LogLevel.Warning,
    "warn": LogLevel.Warning,
    "error": LogLevel.Error,
    "fatal": LogLevel.Fatal,
    "critical": LogLevel.Fatal,
}

def _number_array(n: int | None = None, description: str = "") -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "array", "items": {"type": "number"}}
    if n is not None:
        schema.update(minItems=n, maxItems=n)
    if description:
        schema["description"] = description
    return schema


def _points(axes: str, unit: str, description: str) -> dict[str, Any]:
    return {
        "type": "array",
        "description": f"{description}, one object per point [{unit}]",
        "items": {
            "type": "object",
            "properties": {a: {"type": "number", "description": f"{a} [{unit}]"} for a in axes},
            "required": list(axes),
        },
    }


# Every schema here obeys Foxglove's JSON-schema parser (the rules are spelled
# out in :func:`service.log.foxglove_rules.schema_problems`): objects always
# list ``properties``, each field has one ``type`` (never a union with
# ``null``: absent values are omitted), arrays hold numbers, strings,
# booleans or objects (never arrays), and integer times are split into
# seconds and nanoseconds so no JavaScript reader loses precision.
STAMP_SCHEMA: dict[str, Any] = {
    "type": "object",
    "description": "capture time on the host clock, as foxglove.Time",
    "properties": {
        "sec": {"type": "integer", "description": "whole seconds since the Unix epoch [s]"},
        "nsec": {"type": "integer", "description": "nanoseconds within the second [ns]"},
    },
    "required": ["sec", "nsec"],
}
SAMPLE_SCHEMA: dict[str, Any] = {
    "title": "handeye.Sample",
    "description": (
        "One frame of a run: the robot pose reported for it and what was detected. "
        "Absent values (no joints, no detection, a usable frame's reason) are omitted."
    ),
    "type": "object",
    "properties": {
        "index": {"type": "integer", "description": "station / frame index in the run"},
        "stamp": STAMP_SCHEMA,
        "tcp_pose": _number_array(
            6, "reported flange pose as UR [x, y, z, rx, ry, rz] [m, rad]"
        ),
        "T_base_flange": _number_array(
            16, "reported flange pose T_base_flange, 4x4 row-major [m]"
        ),
        "joints": _number_array(None, "joint angles [rad]"),
        "corners_px": _points("xy", "px", "detected image points"),
        "ids": {
            "type": "array", "items": {"type": "integer"},
            "description": "feature ids of the detected points (ChArUco / AprilTag corners)",
        },
        "points_target_m": _points("xyz", "m", "matching target-frame points"),
        "reason": {"type": "string", "description": "why the frame is unusable"},
        "label": {"type": "string",
                  "description": "the station's name: home, bootstrap k, pose k"},
        "step": {"type": "string",
                 "description": "the run's step that took the frame: bootstrap, capture..."},
        "image_format": {"type": "string", "description": "encoding of /camera/image"},
        "width": {"type": "integer", "description": "image width [px]"},
        "height": {"type": "integer", "description": "image height [px]"},
    },
    "required": ["index", "stamp", "T_base_flange"],
}
EVENT_SCHEMA: dict[str, Any] = {
    "title": "handeye.Event",
    "description": "An operator-visible event of a run.",
    "type": "object",
    "properties": {
        "kind": {"type": "string", "description": "machine-readable event kind"},
        "message": {"type": "string", "description": "the operator's text"},
        "level": {"type": "string", "description": "debug, info, warning, error or fatal"},
        "data": {
            "type": "object", "properties": {},
            "description": "the event's details (keys depend on kind; omitted when none)",
        },
        "stamp": STAMP_SCHEMA,
    },
    "required": ["kind", "message", "stamp"],
}
RESULT_SCHEMA: dict[str, Any] = {
    "title": "handeye.Result",
    "description": (
        "The result JSON of the run (docs/dataset-format.md). The 4x4 matrices "
        "(T_base_camera, T_flange_target, ...) ride along as row-major nested lists; "
        "Foxglove's parser has no nested arrays, so they are left out of this schema "
        "and their UR poses stand in for them."
    ),
    "type": "object",
    "properties": {
        "setup": {"type": "string", "description": "eye_to_hand or eye_in_hand"},
        **{
            f"{name}_ur_pose": _number_array(6, f"{name} as UR [x, y, z, rx, ry, rz] [m, rad]")
            for name in ("T_base_camera", "T_flange_target", "T_flange_camera", "T_base_target")
        },
        "samples_used": {"type": "array", "items": {"type": "integer"}},
        "samples_rejected": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {"index": {"type": "integer"}, "reason": {"type": "string"}},
            },
        },
        "residuals": {
            "type": "object",
            "properties": {
                "reprojection_rms_px": {"type": "number", "description": "[px]"},
                "rotation_rms_deg": {"type": "number", "description": "[deg]"},
                "translation_rms_mm": {"type": "number", "description": "[mm]"},
            },
        },
        "uncertainty": {
            "type": "object",
            "properties": {
                "rotation_deg_1sigma": {"type": "number", "description": "camera mount [deg]"},
                "translation_mm_1sigma": {"type": "number", "description": "camera mount [mm]"},
                "target_rotation_deg_1sigma": {"type": "number", "description": "[deg]"},
                "target_translation_mm_1sigma": {"type": "number", "description": "[mm]"},
            },
        },
        "per_sample": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "index": {"type": "integer"},
                    "reprojection_rms_px": {"type": "number", "description": "[px]"},
                    "rotation_deg": {"type": "number", "description": "[deg]"},
                    "translation_mm": {"type": "number", "description": "[mm]"},
                },
            },
        },
        "method": {"type": "string"},
        "accepted": {"type": "boolean", "description": "whether the acceptance limits held"},
        # the versioned blocks (docs/dataset-format.md): their versions and choices here, the
        # whole of each in the API's schema (service.api.schemas.KinematicsBlock,
        # TouchErrorBlock); their numbers may be null (not finite), which Foxglove's schemas
        # cannot say
        "kinematics": {
            "type": "object",
            "description": "the arm's kinematic error model (handeye-kinematics/1)",
            "properties": {
                "schema": {"type": "string", "description": "handeye-kinematics/1"},
                "schema_version": {"type": "integer", "description": "1"},
                "mode": {"type": "string", "description": "solve.kinematics: auto, on, off"},
                "used": {"type": "boolean", "description": "the model was used"},
                "reason": {"type": "string", "description": "why it was used or not"},
            },
        },
        "touch_error": {
            "type": "object",
            "description": "the predicted touch error over the working volume "
                           "(handeye-touch-error/1)",
            "properties": {
                "schema": {"type": "string", "description": "handeye-touch-error/1"},
                "schema_version": {"type": "integer", "description": "1"},
                "basis": {"type": "string", "description": "kinematics or transform_only"},
                "task_from": {"type": "string", "description": "given or samples"},
            },
        },
    },
}


def json_safe(value: Any) -> Any:
    """``value`` with numpy types turned into JSON ones and NaN/inf into None."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, Path):
        return str(value)
    return value


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(int(t_ns) // 1_000_000_000, int(t_ns) % 1_000_000_000)


def json_stamp(t_ns: int) -> dict[str, int]:
    """``{"sec", "nsec"}`` of a host-clock time [ns]: exact in every JSON reader."""
    return {"sec": int(t_ns) // 1_000_000_000, "nsec": int(t_ns) % 1_000_000_000}


def _points_json(points: np.ndarray, axes: str) -> list[dict[str, float]]:
    a = np.asarray(points, dtype=float).reshape(-1, len(axes))
    return [{k: float(v) for k, v in zip(axes, row, strict=True)} for row in a]


def _present(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` without its absent (None) values: the schemas have no null."""
    return {k: v for k, v in doc.items() if v is not None}


def _frame_transform(parent: str, child: str, T: np.ndarray, t_ns: int) -> FrameTransform:
    T = np.asarray(T, dtype=float)
    w, x, y, z = quat_from_matrix(T[:3, :3])
    return FrameTransform(
        timestamp=_stamp(t_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        rotation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)),
    )


def encode_png(image: np.ndarray) -> bytes:
    """Lossless PNG of a grey or BGR uint8 image."""
    image = np.ascontiguousarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"run log images must be uint8, got {image.dtype}")
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"could not PNG-encode an image of shape {image.shape}")
    return buf.tobytes()


class RecordingError(RuntimeError):
    """The run log could not be written (the output area is full, or the file cannot grow)."""


LOW_SPACE_BYTES = 1 << 20


def write_failure(path: Path, error: BaseException) -> str:
    """Why writing ``path`` failed, for the operator: a full output area named as such."""
    try:
        st = os.statvfs(path.parent)
        free = st.f_bavail * st.f_frsize
    except OSError:
        free = None
    if free is not None and free < LOW_SPACE_BYTES:
        return (f"cannot write the run log {path}: the output area {path.parent} is full "
                f"({free} bytes free); the log keeps what was written before")
    why = getattr(error, "strerror", None) or str(error)
    return (f"cannot write the run log {path} (disk full or a file size limit?): {why}; "
            "the log keeps what was written before")


def _guarded(method):
    """Turn a failed write into :class:`RecordingError`; after one, refuse every write."""

    @functools.wraps(method)
    def wrapper(self: RunRecorder, *args: Any, **kwargs: Any) -> Any:
        if self.failed is not None:
            raise RecordingError(self.failed)
        try:
            return method(self, *args, **kwargs)
        except (RuntimeError, OSError) as e:
            if self._closed:
                raise
            self.failed = write_failure(self.path, e)
            raise RecordingError(self.failed) from e

    return wrapper


DETECTED_RGBA = (0.1, 0.9, 0.2, 1.0)
REPROJECTED_RGBA = (1.0, 0.2, 0.8, 1.0)
REJECTED_RGBA = (1.0, 0.25, 0.2, 1.0)


@dataclass
class FrameReprojection:
    """One logged frame's corners as the solve predicts them.

    Attributes
    ----------
    t_ns : the frame's capture time [ns, host clock] (its image's stamp).
    detection : the detected features, or None.
    reprojected_px : (N, 2) the detected features' target points projected
        through the solved transforms and the robot pose [px], or None.
    reason : why the solve did not use the frame, or None.
    """

    t_ns: int
    detection: Detection | None
    reprojected_px: np.ndarray | None
    reason: str | None = None


def _color(rgba: tuple[float, float, float, float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _point_marks(t_ns: int, points: np.ndarray, rgba: tuple, thickness: float) -> PointsAnnotation:
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return PointsAnnotation(
        timestamp=_stamp(t_ns), type=PointsAnnotationType.Points,
        points=[Point2(x=float(u), y=float(v)) for u, v in pts],
        outline_color=_color(rgba), thickness=thickness,
    )


def frame_annotations(
    t_ns: int,
    detection: Detection | None,
    reprojected_px: np.ndarray | None,
    reason: str | None,
) -> ImageAnnotations:
    """``foxglove.ImageAnnotations`` for one frame.

    Detected corners as green points, reprojected ones (after the solve) as
    magenta points with a line from each detected corner to its prediction,
    and the rejection reason, when there is one, as red text at the top left.
    Pixel coordinates are those of the logged image [px].
    """
    points: list[PointsAnnotation] = []
    if detection is not None and len(detection.corners_px):
        points.append(_point_marks(t_ns, detection.corners_px, DETECTED_RGBA, 4.0))
        if reprojected_px is not None:
            det = np.asarray(detection.corners_px, dtype=float).reshape(-1, 2)
            rep = np.asarray(reprojected_px, dtype=float).reshape(-1, 2)
            points.append(_point_marks(t_ns, rep, REPROJECTED_RGBA, 3.0))
            pairs = np.stack([det, rep], axis=1).reshape(-1, 2)
            points.append(PointsAnnotation(
                timestamp=_stamp(t_ns), type=PointsAnnotationType.LineList,
                points=[Point2(x=float(u), y=float(v)) for u, v in pairs],
                outline_color=_color(REPROJECTED_RGBA), thickness=1.0,
            ))
    texts = []
    if reason:
        texts.append(TextAnnotation(
            timestamp=_stamp(t_ns), position=Point2(x=10.0, y=30.0), text=str(reason),
            font_size=24.0, text_color=_color(REJECTED_RGBA),
            background_color=_color((0.0, 0.0, 0.0, 0.6)),
        ))
    return ImageAnnotations(points=points, texts=texts)


class RunRecorder:
    """Writes one run's MCAP log incrementally.

    Parameters
    ----------
    path : the ``.mcap`` file to create (must not exist; parents are created).
    config_text : the config file (metadata + ``config.yaml`` attachment), secrets
        redacted.
    software_version : handeye version that made the run.
    metadata : further ``handeye.run`` metadata (run id, setup, operator...).

    Attributes
    ----------
    context : the recorder's own ``foxglove.Context``; pass it to
        ``foxglove.start_server(context=...)`` for a live view of this run.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        config_text: str,
        software_version: str,
        metadata: dict[str, str] | None = None,
    ):
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path}: a run log already exists there")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._closed = False
        self.failed: str | None = None
        try:
            self.context = foxglove.Context()
            options = MCAPWriteOptions(compression=MCAPCompression.Lz4, chunk_size=CHUNK_SIZE_BYTES)
            self._writer = foxglove.open_mcap(
                self.path, context=self.context, writer_options=options
            )
            now = time.time_ns()
            config_text = redact_yaml_text(str(config_text))
            meta = {str(k): str(v) for k, v in redact(dict(metadata or {})).items()}
            meta.update(software_version=str(software_version), config_yaml=config_text)
            self._writer.write_metadata(RUN_METADATA, meta)
            self._writer.attach(
                log_time=now, create_time=now, name=CONFIG_ATTACHMENT,
                media_type="application/yaml", data=config_text.encode("utf-8"),
            )
            ctx = self.context
            self._image = CompressedImageChannel("/camera/image", context=ctx)
            self._calibration = CameraCalibrationChannel("/camera/calibration", context=ctx)
            self._joints = JointStatesChannel("/robot/joint_states", context=ctx)
            self._tf = FrameTransformsChannel("/tf", context=ctx)
            self._log = LogChannel("/events", context=ctx)
            self._annotations = ImageAnnotationsChannel("/camera/annotations", context=ctx)
            self._servers: list[foxglove.WebSocketServer] = []
            self._events = foxglove.Channel("/handeye/events", schema=EVENT_SCHEMA, context=ctx)
            self._samples = foxglove.Channel("/handeye/samples", schema=SAMPLE_SCHEMA, context=ctx)
            self._result = foxglove.Channel("/handeye/result", schema=RESULT_SCHEMA, context=ctx)
            self._writer.flush()
        except (RuntimeError, OSError) as e:
            self.failed = write_failure(self.path, e)
            raise RecordingError(self.failed) from e

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"{self.path}: the run log is closed")

    @staticmethod
    def _json(channel: foxglove.Channel, doc: dict, t_ns: int) -> None:
        channel.log(json.dumps(json_safe(doc), allow_nan=False).encode("utf-8"), log_time=t_ns)

    @_guarded
    def log_event(
        self,
        kind: str,
        message: str,
        level: str = "info",
        data: dict | None = None,
        t_ns: int | None = None,
    ) -> None:
        """An operator-visible event on ``/events`` (Log) and ``/handeye/events`` (JSON).

        ``level`` is ``debug``, ``info``, ``warning``, ``error`` or ``fatal``.
        """
        key = level.lower()
        if key not in _LEVELS:
            raise ValueError(f"unknown event level {level!r}; expected one of {sorted(_LEVELS)}")
        t = time.time_ns() if t_ns is None else int(t_ns)
        message, data = redact_text(str(message)), redact(data)
        with self._lock:
            self._check_open()
            self._log.log(
                Log(timestamp=_stamp(t), level=_LEVELS[key], message=str(message), name=kind),
                log_time=t,
            )
            self._json(
                self._events,
                _present({"kind": kind, "message": message, "level": key, "data": data or None,
                          "stamp": json_stamp(t)}),
                t,
            )
            self._writer.flush()

    @_guarded
    def log_frame(
        self,
        index: int,
        image: np.ndarray,
        t_ns: int,
        intrinsics: Intrinsics,
        *,
        T_base_flange: np.ndarray,
        joints: np.ndarray | None,
        detection: Detection | None,
        reason: str | None,
        label: str | None = None,
        step: str | None = None,
    ) -> None:
        """One frame with the reported robot state and the detection.

        Parameters
        ----------
        index : station / frame index in the run.
        image : (H, W) grey or (H, W, 3) BGR uint8, stored bit-exact as PNG.
        t_ns : capture time [ns, host clock]; every message of the frame has it.
        intrinsics : camera model of the image.
        T_base_flange : (4, 4) flange pose the robot reported [m].
        joints : (6,) joint angles [rad], if known.
        detection : features found, or None.
        reason : why the frame is unusable, or None.
        label : the station's name (``home``, ``bootstrap 3``, ``pose 7``), if known.
        step : the run's step that took it (``bootstrap``, ``capture``...), if known.
        """
        t = int(t_ns)
        png = encode_png(image)
        T_bf = np.asarray(T_base_flange, dtype=float)
        h, w = image.shape[:2]
        K = np.asarray(intrinsics.K, dtype=float)
        P = np.hstack([K, np.zeros((3, 1))])
        sample = _present({
            "index": int(index),
            "stamp": json_stamp(t),
            "tcp_pose": transform_to_pose(T_bf),
            "T_base_flange": T_bf.ravel(),
            "joints": None if joints is None else np.asarray(joints, dtype=float).ravel(),
            "corners_px": None if detection is None else _points_json(detection.corners_px, "xy"),
            "ids": None if detection is None or detection.ids is None else detection.ids,
            "points_target_m": (
                None if detection is None else _points_json(detection.points_target_m, "xyz")
            ),
            "reason": reason,
            "label": label,
            "step": step,
            "image_format": "png",
            "width": int(w),
            "height": int(h),
        })
        annotations = frame_annotations(t, detection, None, reason)
        with self._lock:
            self._check_open()
            self._image.log(
                CompressedImage(timestamp=_stamp(t), frame_id="camera", data=png, format="png"),
                log_time=t,
            )
            self._calibration.log(
                CameraCalibration(
                    timestamp=_stamp(t), frame_id="camera",
                    width=int(intrinsics.width), height=int(intrinsics.height),
                    distortion_model=FOXGLOVE_DISTORTION.get(intrinsics.model, intrinsics.model),
                    D=[float(v) for v in intrinsics.dist],
                    K=[float(v) for v in K.ravel()],
                    R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    P=[float(v) for v in P.ravel()],
                ),
                log_time=t,
            )
            if joints is not None:
                q = np.asarray(joints, dtype=float).ravel()
                names = UR_JOINT_NAMES if len(q) == 6 else [f"joint_{i}" for i in range(len(q))]
                self._joints.log(
                    JointStates(
                        timestamp=_stamp(t),
                        joints=[
                            JointState(name=n, position=float(v))
                            for n, v in zip(names, q, strict=True)
                        ],
                    ),
                    log_time=t,
                )
            self._tf.log(
                FrameTransforms(transforms=[_frame_transform("base", "flange", T_bf, t)]),
                log_time=t,
            )
            self._annotations.log(annotations, log_time=t)
            self._json(self._samples, sample, t)
            self._writer.flush()

    @_guarded
    def log_reprojections(self, frames: list[FrameReprojection]) -> None:
        """After the solve: each frame's detected and reprojected corners on
        ``/camera/annotations``, stamped with the frame's capture time so
        Foxglove's image panel overlays them on that image (the later message
        of a stamp replaces the capture-time one)."""
        with self._lock:
            self._check_open()
            for f in frames:
                msg = frame_annotations(f.t_ns, f.detection, f.reprojected_px, f.reason)
                self._annotations.log(msg, log_time=int(f.t_ns))
            self._writer.flush()

    def serve_live(self, host: str = "127.0.0.1", port: int = 8765) -> foxglove.WebSocketServer:
        """Publish this run's channels live over Foxglove's WebSocket protocol.

        Foxglove (app or Studio) connects to ``ws://host:port`` and shows the
        run as it happens: the same topics as the file. ``port=0`` picks a
        free port (read it from the returned server's ``port``). The server
        stops when the recorder closes. Loopback by default: it has no
        authentication, so bind it elsewhere only on a trusted cell network.
        """
        server = foxglove.start_server(host=host, port=port, context=self.context,
                                       name="handeye")
        self._servers.append(server)
        return server

    @_guarded
    def log_transforms(
        self, transforms: dict[tuple[str, str], np.ndarray], t_ns: int | None = None
    ) -> None:
        """Estimated frames on ``/tf``: ``{(parent, child): T_parent_child (4x4, m)}``."""
        t = time.time_ns() if t_ns is None else int(t_ns)
        msg = FrameTransforms(
            transforms=[_frame_transform(p, c, T, t) for (p, c), T in transforms.items()]
        )
        with self._lock:
            self._check_open()
            self._tf.log(msg, log_time=t)
            self._writer.flush()

    @_guarded
    def log_result(self, result: dict, t_ns: int | None = None) -> None:
        """The result JSON on ``/handeye/result`` (NaN/inf are written as null)."""
        t = time.time_ns() if t_ns is None else int(t_ns)
        with self._lock:
            self._check_open()
            self._json(self._result, redact(result), t)
            self._writer.flush()

    def close(self) -> None:
        """Finish the file (summary, footer); calling it again does nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for server in self._servers:
                server.stop()
            self._servers.clear()
            if self.failed is not None:  # nothing more can be written
                with contextlib.suppress(RuntimeError):
                    self._writer.close()  # refuses at once; the file ends at the last record
                return
            try:
                self._writer.close()
            except RuntimeError as e:
                self.failed = write_failure(self.path, e)
                raise RecordingError(self.failed) from e

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
