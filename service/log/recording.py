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
/events              foxglove.Log               operator events (Foxglove log panel)
/handeye/events      handeye.Event (JSON)       ``{kind, message, level, data, t_ns}``
/handeye/samples     handeye.Sample (JSON)      per frame: poses, joints, detection, reason
/handeye/result      handeye.Result (JSON)      the result JSON
==================== ========================== ==========================================

Plus metadata record ``handeye.run`` (``software_version``, ``config_yaml``
and the caller's keys) and attachment ``config.yaml`` (the config verbatim).
Times are host-clock nanoseconds (``time.time_ns()``); a frame's messages all
carry its capture time ``t_ns`` as log time and header stamp.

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
from pathlib import Path
from typing import Any

import cv2
import foxglove
import numpy as np
from foxglove.channels import (
    CameraCalibrationChannel,
    CompressedImageChannel,
    FrameTransformsChannel,
    JointStatesChannel,
    LogChannel,
)
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    CameraCalibration,
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    JointState,
    JointStates,
    Log,
    LogLevel,
    Quaternion,
    Timestamp,
    Vector3,
)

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

_MATRIX4 = {
    "type": "array", "minItems": 4, "maxItems": 4,
    "items": {"type": "array", "minItems": 4, "maxItems": 4, "items": {"type": "number"}},
}
_NULLABLE_POINTS = {
    "type": ["array", "null"],
    "items": {"type": "array", "items": {"type": "number"}},
}
SAMPLE_SCHEMA: dict[str, Any] = {
    "title": "handeye.Sample",
    "description": "One frame of a run: the robot pose reported for it and what was detected.",
    "type": "object",
    "properties": {
        "index": {"type": "integer", "description": "station / frame index in the run"},
        "t_ns": {"type": "integer", "description": "capture time [ns, host clock]"},
        "tcp_pose": {
            "type": "array", "items": {"type": "number"}, "minItems": 6, "maxItems": 6,
            "description": "reported flange pose as UR [x, y, z, rx, ry, rz] [m, rad]",
        },
        "T_base_flange": {**_MATRIX4, "description": "reported flange pose (4x4) [m]"},
        "joints": {
            "type": ["array", "null"], "items": {"type": "number"},
            "description": "joint angles [rad]",
        },
        "corners_px": {**_NULLABLE_POINTS, "description": "detected image points (N, 2) [px]"},
        "ids": {"type": ["array", "null"], "items": {"type": "integer"}},
        "points_target_m": {
            **_NULLABLE_POINTS, "description": "matching target-frame points (N, 3) [m]",
        },
        "reason": {
            "type": ["string", "null"],
            "description": "why the frame is unusable (null when usable)",
        },
        "image_format": {"type": "string"},
        "width": {"type": "integer"},
        "height": {"type": "integer"},
    },
    "required": ["index", "t_ns", "T_base_flange"],
}
EVENT_SCHEMA: dict[str, Any] = {
    "title": "handeye.Event",
    "description": "An operator-visible event of a run.",
    "type": "object",
    "properties": {
        "kind": {"type": "string"},
        "message": {"type": "string"},
        "level": {"type": "string"},
        "data": {"type": ["object", "null"]},
        "t_ns": {"type": "integer"},
    },
    "required": ["kind", "message"],
}
RESULT_SCHEMA: dict[str, Any] = {
    "title": "handeye.Result",
    "description": "The result JSON of the run (see the dataset-format spec).",
    "type": "object",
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


class RunRecorder:
    """Writes one run's MCAP log incrementally.

    Parameters
    ----------
    path : the ``.mcap`` file to create (must not exist; parents are created).
    config_text : the config file verbatim (metadata + ``config.yaml`` attachment).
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
            meta = {str(k): str(v) for k, v in (metadata or {}).items()}
            meta.update(software_version=str(software_version), config_yaml=str(config_text))
            self._writer.write_metadata(RUN_METADATA, meta)
            self._writer.attach(
                log_time=now, create_time=now, name=CONFIG_ATTACHMENT,
                media_type="application/yaml", data=str(config_text).encode("utf-8"),
            )
            ctx = self.context
            self._image = CompressedImageChannel("/camera/image", context=ctx)
            self._calibration = CameraCalibrationChannel("/camera/calibration", context=ctx)
            self._joints = JointStatesChannel("/robot/joint_states", context=ctx)
            self._tf = FrameTransformsChannel("/tf", context=ctx)
            self._log = LogChannel("/events", context=ctx)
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
        with self._lock:
            self._check_open()
            self._log.log(
                Log(timestamp=_stamp(t), level=_LEVELS[key], message=str(message), name=kind),
                log_time=t,
            )
            self._json(
                self._events,
                {"kind": kind, "message": message, "level": key, "data": data, "t_ns": t},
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
        """
        t = int(t_ns)
        png = encode_png(image)
        T_bf = np.asarray(T_base_flange, dtype=float)
        h, w = image.shape[:2]
        K = np.asarray(intrinsics.K, dtype=float)
        P = np.hstack([K, np.zeros((3, 1))])
        sample = {
            "index": int(index),
            "t_ns": t,
            "tcp_pose": transform_to_pose(T_bf),
            "T_base_flange": T_bf,
            "joints": None if joints is None else np.asarray(joints, dtype=float),
            "corners_px": None if detection is None else detection.corners_px,
            "ids": None if detection is None else detection.ids,
            "points_target_m": None if detection is None else detection.points_target_m,
            "reason": reason,
            "image_format": "png",
            "width": int(w),
            "height": int(h),
        }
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
            self._json(self._samples, sample, t)
            self._writer.flush()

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
            self._json(self._result, result, t)
            self._writer.flush()

    def close(self) -> None:
        """Finish the file (summary, footer); calling it again does nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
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
