"""Validated cell configuration (YAML → pydantic models).

Every error is one line naming the file and the dotted key, e.g.
``configs/sim.yaml: camera.K: expected a 3x3 matrix``. The file is read as
strict YAML (UTF-8, no duplicate keys: :mod:`service.yaml_input`); no number
may be NaN or infinite; rules spanning several keys are in
:mod:`service.config_checks`. Conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from solver.problem import Intrinsics, TargetSpec, unknown_names
from solver.transforms import (
    make_transform,
    pose_to_transform,
    project_to_rotation,
)


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names file and key.

    The message is always one line (any line breaks are folded into spaces).
    """

    def __init__(self, message: object) -> None:
        super().__init__(" ".join(str(message).split()))


Matrix4 = list[list[float]]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec6 = Annotated[list[float], Field(min_length=6, max_length=6)]


class _SubKeyError(ValueError):
    """A validator's error about one entry (``subkey``) of a mapping field."""

    def __init__(self, subkey: str, message: str) -> None:
        super().__init__(message)
        self.subkey = subkey


CONVENTIONS_HINT = "see docs/conventions.md"
#: How far a guessed rotation may be from orthonormal (max |R^T R - I|): hand-typed
#: guesses rounded to 2-3 digits are ~1e-3 off; they are made exactly orthonormal.
GUESS_ORTHONORMAL_TOL = 0.02
#: The same for exact poses (sim.truth): printed to 9 digits, they are within 1e-8.
EXACT_ORTHONORMAL_TOL = 1e-5


def _pose_array(v: object, shapes: tuple[tuple[int, ...], ...]) -> np.ndarray:
    """``v`` as a finite float array of one of ``shapes``; ValueError otherwise."""
    forms = " or ".join("a 4x4 pose" if s == (4, 4) else "a UR pose [x, y, z, rx, ry, rz]"
                        for s in shapes)
    if not isinstance(v, list | tuple) or any(isinstance(x, str | dict) for x in v):
        raise ValueError(f"expected {forms} (numbers), got {v!r}"[:200])
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"expected {forms}, got rows of different lengths or non-numbers") \
            from None
    if a.shape not in shapes:
        raise ValueError(f"expected {forms}, got shape {'x'.join(map(str, a.shape)) or '()'}")
    if not np.all(np.isfinite(a)):
        raise ValueError("NaN or infinite values are not allowed")
    return a


def check_rotation(R: np.ndarray, tol: float) -> str | None:
    """Why the 3x3 ``R`` is not a rotation within ``tol`` (max |RᵀR - I|), or None."""
    dev = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if dev > tol:
        return (f"the rotation is not orthonormal (max |R^T R - I| = {dev:.2g} > {tol:g}); "
                f"{CONVENTIONS_HINT}")
    if np.linalg.det(R) < 0:
        return f"the rotation is a reflection (det < 0): check the axes' signs; {CONVENTIONS_HINT}"
    return None


def _check_pose_entry(key: str, v: object, tol: float, ur_pose: bool) -> None:
    shapes = ((4, 4), (6,)) if ur_pose else ((4, 4),)
    try:
        a = _pose_array(v, shapes)
    except ValueError as e:
        raise _SubKeyError(key, f"{e}; {CONVENTIONS_HINT}") from None
    if a.shape == (6,):
        return
    if not np.allclose(a[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise _SubKeyError(key, f"the last row must be [0, 0, 0, 1], got {a[3].tolist()}; "
                                f"{CONVENTIONS_HINT}")
    why = check_rotation(a[:3, :3], tol)
    if why:
        raise _SubKeyError(key, why)


def _check_pose_mapping(v: object, tol: float, ur_pose: bool) -> object:
    if isinstance(v, dict):
        for key, T in v.items():
            _check_pose_entry(str(key), T, tol, ur_pose)
    return v


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class RobotConfig(_Strict):
    driver: Literal["ur_rtde", "simulated"] = "ur_rtde"
    host: str = "127.0.0.1"
    model: str = "ur5e"
    home_joints_rad: Vec6
    speed_rad_s: float = Field(1.05, gt=0, le=3.2)
    accel_rad_s2: float = Field(1.4, gt=0, le=40)
    speed_scale: float = Field(0.5, gt=0, le=1)
    settle_s: float = Field(0.2, ge=0, le=10)
    timeout_s: float = Field(20.0, gt=0)
    absolute_accuracy_mm: float = Field(0.3, ge=0, le=20)
    absolute_accuracy_deg: float = Field(0.03, ge=0, le=5)
    pose_repeatability_mm: float = Field(0.03, ge=0, le=5)
    payload_kg: float | None = Field(None, ge=0, le=50)
    payload_cog_m: Vec3 | None = None
    watchdog_hz: float = Field(4.0, ge=0, le=100)

    @field_validator("host")
    @classmethod
    def _host_without_port(cls, v: str) -> str:
        """An address or name only: ur_rtde always uses UR's default ports (30004 RTDE,
        29999 dashboard, 30001-30003 script), so a ``:port`` would be silently ignored."""
        v = v.strip()
        if not v:
            raise ValueError("the controller's address is empty")
        if "://" in v:
            raise ValueError(f"{v!r} is a URL: give the controller's address only")
        bracketed = v.startswith("[")
        if (bracketed and "]:" in v) or (not bracketed and v.count(":") == 1):
            host, port = v.rsplit(":", 1)
            raise ValueError(
                f"{v!r} has a port ({port}): give the address only ({host.strip('[]')!r}); "
                "ur_rtde always uses UR's default ports (30004 RTDE, 29999 dashboard)"
            )
        if "/" in v or " " in v:
            raise ValueError(f"{v!r} is not a host name or IP address")
        return v.strip("[]")

    @field_validator("model")
    @classmethod
    def _known_model(cls, v: str) -> str:
        from planner.models import MODELS

        if v.lower() not in MODELS:
            raise ValueError(f"unknown UR model {v!r}; known: {', '.join(sorted(MODELS))}")
        return v.lower()


class CameraConfig(_Strict):
    driver: Literal["sim", "opencv", "folder", "genicam"] = "sim"
    device: int | str = 0
    folder: str | None = None
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    K: list[list[float]] | None = None
    dist: list[float] | None = None
    distortion_model: Literal["plumb_bob", "rational_polynomial", "fisheye"] = "plumb_bob"
    intrinsics_file: str | None = None
    exposure: float | None = None
    flush_frames: int = Field(2, ge=0)
    # genicam driver: exposure above is in µs there; device = Aravis id, serial or IP.
    pixel_format: str | None = None
    gain_db: float | None = None
    trigger: Literal["software", "off"] = "software"
    frame_timeout_s: float = Field(2.0, gt=0, le=60)
    # the camera body as a capsule for the link-clearance check (eye-in-hand): radius, and
    # length from the optical centre backwards along the optical axis
    body_radius_m: float = Field(0.045, gt=0, le=0.5)
    body_length_m: float = Field(0.1, ge=0, le=1.0)
    max_bad_frames: int = Field(3, ge=1, le=100)  # unusable (stale/black) frames in a row: abort
    # 1-sigma of the intrinsics as `handeye intrinsics` reports them (fx, fy, cx, cy [px],
    # k1, k2, p1, p2, k3 or fisheye k1..k4 [-]); the planner judges from them whether
    # solve.refine_intrinsics auto needs views near the image borders (docs/conventions.md)
    intrinsics_sigma: dict[str, Annotated[float, Field(ge=0)]] | None = None

    @field_validator("intrinsics_sigma")
    @classmethod
    def _sigma_names(cls, v: dict[str, float] | None) -> dict[str, float] | None:
        from solver.intrinsics_report import SIGMA_NAMES

        for name in v or {}:
            if name not in SIGMA_NAMES:
                raise _SubKeyError(name, f"unknown intrinsics parameter; expected some of "
                                         f"{', '.join(SIGMA_NAMES)}")
        return v

    @field_validator("K")
    @classmethod
    def _k_shape(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        if v is not None:
            a = np.asarray(v, dtype=float)
            if a.shape != (3, 3) or a[0, 0] <= 0 or a[1, 1] <= 0:
                raise ValueError("expected a 3x3 camera matrix with positive fx, fy")
        return v

    @field_validator("dist")
    @classmethod
    def _dist_len(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and len(v) not in (4, 5, 8, 12, 14):
            raise ValueError(f"expected 4, 5, 8, 12 or 14 coefficients, got {len(v)}")
        return v

    def intrinsics(self) -> Intrinsics | None:
        if self.K is None:
            return None
        return Intrinsics(
            K=np.asarray(self.K), dist=np.asarray(self.dist or [0.0] * 5),
            width=self.width, height=self.height, model=self.distortion_model,
        )


class TargetConfig(_Strict):
    type: Literal["checkerboard", "charuco", "apriltag"]
    squares_x: int = 0
    squares_y: int = 0
    square_size_m: float = 0.0
    marker_size_m: float = 0.0
    dictionary: str = ""
    family: str = ""
    id: int = 0
    size_m: float = 0.0
    # the plate the pattern is printed on, checked as capsules (eye-to-hand)
    plate_thickness_m: float = Field(0.005, ge=0, le=0.2)
    plate_margin_m: float = Field(0.01, ge=0, le=0.5)

    def spec(self) -> TargetSpec:
        return TargetSpec(
            type=self.type, squares_x=self.squares_x, squares_y=self.squares_y,
            square_size_m=self.square_size_m, marker_size_m=self.marker_size_m,
            dictionary=self.dictionary, family=self.family, tag_id=self.id, size_m=self.size_m,
        )


class PlaneConfig(_Strict):
    name: str = "plane"
    normal: Vec3
    offset_m: float


class EnvelopeConfig(_Strict):
    box_min_m: Vec3
    box_max_m: Vec3
    keepout_planes: list[PlaneConfig] = []
    camera_keepout_radius_m: float = Field(0.25, ge=0)
    joint_min_rad: Vec6 = [-2 * np.pi] * 6
    joint_max_rad: Vec6 = [2 * np.pi] * 6
    wrist3_home_window_rad: float = Field(np.pi, gt=0)


class PlanConfig(_Strict):
    n_poses: int = Field(14, ge=3, le=100)
    n_candidates: int = Field(2000, ge=50)
    min_feasible: int = Field(500, ge=0)
    max_candidates: int = Field(10000, ge=50)
    distance_band_m: tuple[float, float] = (0.45, 0.9)
    tilt_band_deg: tuple[float, float] = (15.0, 45.0)
    margin_px: float = Field(40.0, ge=0)
    # smallest size of the target in every planned view: the square root of its area in the
    # image [px] (docs/conventions.md, "Planned views")
    min_target_px: float = Field(0.0, ge=0)
    bootstrap_rotation_deg: float = Field(6.0, gt=0, le=30)
    bootstrap_translation_m: float = Field(0.02, ge=0, le=0.1)
    bootstrap_retakes: int = Field(2, ge=0, le=10)
    bootstrap_max_rotation_deg_1sigma: float = Field(2.0, gt=0, le=10)
    bootstrap_max_translation_mm_1sigma: float = Field(20.0, gt=0, le=100)
    seed: int = 0
    guess_error_camera_deg: float = Field(5.0, ge=0, le=30)
    guess_error_camera_m: float = Field(0.05, ge=0, le=0.5)
    guess_error_target_deg: float = Field(5.0, ge=0, le=30)
    guess_error_target_m: float = Field(0.05, ge=0, le=0.5)
    pixel_noise_px: float | None = Field(None, gt=0, le=10)
    robot_rotation_noise_deg: float | None = Field(None, ge=0, le=1)
    robot_translation_noise_mm: float | None = Field(None, ge=0, le=10)


class RunConfig(_Strict):
    """The operator in the loop."""

    approval_timeout_s: float = Field(600.0, gt=0, le=86400)  # a plan not approved by then cancels


class SolveConfig(_Strict):
    """How a run's data is solved.

    ``kinematics``: the arm's kinematic error model (:mod:`solver.kinematic_solve`);
    ``off`` by default for runs until the planner plans poses for it (issue 24.3).
    """

    model_robot_noise: bool = True
    robot_prior: Literal["auto", "estimated"] = "auto"
    refine_intrinsics: bool | Literal["auto"] = "auto"
    kinematics: Literal["auto", "on", "off"] = "off"

    @field_validator("kinematics", mode="before")
    @classmethod
    def _yaml_on_off(cls, v: object) -> object:
        """YAML 1.1 reads a bare ``on`` / ``off`` as a boolean."""
        if v is True:
            return "on"
        if v is False:
            return "off"
        return v


class TaskConfig(_Strict):
    """Where the robot works: tool tips in a box of the base frame, the flange
    orientations used there (UR rotation vectors) and the tool tip in the flange."""

    box_min_m: Vec3
    box_max_m: Vec3
    tool_rotvecs: list[Vec3] = Field(min_length=1)
    tcp_m: Vec3 = (0.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _ordered(self) -> TaskConfig:
        if any(h < lo for lo, h in zip(self.box_min_m, self.box_max_m, strict=True)):
            raise ValueError("box_max_m must be >= box_min_m on every axis")
        return self


class AcceptanceConfig(_Strict):
    max_rotation_deg_1sigma: float = Field(0.05, gt=0)
    max_translation_mm_1sigma: float = Field(1.0, gt=0)
    max_reprojection_rms_px: float = Field(1.0, gt=0)
    min_samples: int = Field(8, ge=3)


class LiveViewConfig(_Strict):
    """Foxglove's WebSocket server during a run (``ws://host:port``).

    It has no authentication: keep it on loopback unless the cell network is
    trusted. A port that is taken only costs the live view (a warning), never
    the run.
    """

    enabled: bool = True
    host: str = "127.0.0.1"
    port: int = Field(8765, ge=0, le=65535)


RosFrameName = Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")]


class OutputConfig(_Strict):
    dir: str = "runs"
    live: LiveViewConfig = Field(default_factory=LiveViewConfig)
    # ROS frame names in the exports and the static transform line (ur_description's by
    # default: base = the controller's Base, tool0 = the tool flange; see service.formats)
    ros_base_frame: RosFrameName = "base"
    ros_flange_frame: RosFrameName = "tool0"
    ros_camera_frame: RosFrameName = "camera_optical_frame"
    ros_target_frame: RosFrameName = "calibration_target"


class VerifyConfig(_Strict):
    n_poses: int = Field(4, ge=2, le=20)
    drift_threshold_mm: float = Field(1.0, gt=0)
    drift_threshold_deg: float = Field(0.1, gt=0)
    on_drift: Literal["flag", "recalibrate"] = "flag"


class ApiConfig(_Strict):
    """The REST service (see ``service.api.app``).

    Without ``token`` (and ``HANDEYE_TOKEN``) the service generates one at first
    start, stored owner-only next to ``db_path`` (``handeye token`` prints it).
    ``read_requires_token`` ``None`` means: on whenever the service listens on a
    non-loopback address. ``allowed_hosts`` / ``allowed_origins`` add to the names
    the service is bound to and to its own origin; ``max_body_bytes`` bounds JSON
    bodies, ``max_upload_bytes`` run-log uploads. ``http_nice`` lowers the CPU
    priority of the threads serving HTTP by that many nice steps below the run's
    (0: the same priority; see ``service.api.priority``).
    """

    token: str | None = None
    db_path: str = "runs/handeye.sqlite"
    store: str = "sqlite"
    auto_activate: bool = True
    verify: VerifyConfig = VerifyConfig()
    read_requires_token: bool | None = None
    allowed_hosts: list[str] = []
    allowed_origins: list[str] = []
    max_body_bytes: int = Field(1 << 20, ge=1024, le=1 << 30)
    max_upload_bytes: int = Field(256 << 20, ge=1024, le=1 << 40)
    http_nice: int = Field(10, ge=0, le=19)

    @field_validator("store")
    @classmethod
    def _store_url(cls, v: str) -> str:
        from service.api.store_url import check_store_url

        return check_store_url(v)

    @field_validator("allowed_hosts")
    @classmethod
    def _plain_host_names(cls, v: list[str]) -> list[str]:
        from service.api.origins import normalise_host_name

        return [normalise_host_name(h) for h in v]

    @field_validator("allowed_origins")
    @classmethod
    def _plain_origins(cls, v: list[str]) -> list[str]:
        from service.api.origins import normalise_origin

        return [normalise_origin(o) for o in v]


class ArchiveConfig(_Strict):
    """Run logs in S3-compatible object storage (see ``service.log.archive``).

    ``url`` ``s3://bucket/prefix`` (``None``: no archive); the endpoint and the
    credentials come from the environment (``AWS_ENDPOINT_URL``,
    ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``), never from this file.
    ``keep_local_days``: a log uploaded and verified is removed from
    ``output.dir`` once its run ended that many days ago (``None``: kept).
    While the store is down an upload is retried after ``retry_initial_s``,
    doubling up to ``retry_max_s``; ``connect_timeout_s`` bounds one attempt's
    connect.
    """

    url: str | None = None
    keep_local_days: float | None = Field(None, ge=0)
    retry_initial_s: float = Field(5.0, gt=0, le=3600)
    retry_max_s: float = Field(600.0, gt=0, le=86400)
    connect_timeout_s: float = Field(5.0, gt=0, le=120)

    @field_validator("url")
    @classmethod
    def _s3_url(cls, v: str | None) -> str | None:
        if v is None:
            return v
        from service.log.archive import parse_archive_url

        parse_archive_url(v)
        return v

    @model_validator(mode="after")
    def _backoff_order(self) -> ArchiveConfig:
        if self.retry_max_s < self.retry_initial_s:
            raise ValueError("retry_max_s must be at least retry_initial_s")
        return self


class CellIdentity(_Strict):
    """Which cell this service is: ``id`` tags every row it writes to a shared store.

    Required with a PostgreSQL ``api.store`` (many cells share one database);
    optional with the embedded SQLite store.
    """

    id: str | None = Field(None, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._-]+$")


class RenderConfig(_Strict):
    """The simulated camera's image formation (:class:`solver.render.ImageFormation`).

    ``ideal: true`` renders the bare pattern (exact corners, for tests; two
    frames at a standing pose are then identical, which a run's stale-frame
    check rejects as a frozen camera). The
    defaults give 0.05-0.3 px corner noise (``benchmarks/sim_camera_noise.py``).
    ``blur_sigma_px`` and ``noise_std`` add blur (in quadrature with the lens
    blur) and read noise (grey levels at the linear scale) on top.
    """

    ideal: bool = False
    pixel_pitch_m: float = Field(4.8e-6, gt=0, le=1e-4)
    f_number: float = Field(4.0, ge=0.7, le=64)
    focus_distance_m: float = Field(0.65, gt=0.05, le=100)
    lens_blur_sigma_px: float = Field(0.6, ge=0, le=20)
    white_e: float = Field(2500.0, gt=0)
    full_scale_e: float = Field(4000.0, gt=0)
    read_noise_e: float = Field(9.0, ge=0)
    gamma: float = Field(2.2, ge=0.5, le=4)
    vignetting: float = Field(0.3, ge=0, lt=1)
    motion_blur_px: float = Field(0.0, ge=0, le=50)
    texture: float = Field(0.08, ge=0, le=0.5)
    texture_scale_px: float = Field(2.5, ge=0, le=50)
    blur_sigma_px: float = Field(0.0, ge=0)
    noise_std: float = Field(0.0, ge=0)

    def image_formation(self):
        """The :class:`solver.render.ImageFormation` of this section."""
        from solver.render import ImageFormation

        return ImageFormation(
            ideal=self.ideal, pixel_pitch_m=self.pixel_pitch_m, f_number=self.f_number,
            focus_distance_m=self.focus_distance_m,
            lens_blur_sigma_px=float(np.hypot(self.lens_blur_sigma_px, self.blur_sigma_px)),
            white_e=self.white_e, full_scale_e=self.full_scale_e,
            read_noise_e=float(np.hypot(self.read_noise_e,
                                        self.noise_std * self.full_scale_e / 255.0)),
            gamma=self.gamma, vignetting=self.vignetting, motion_blur_px=self.motion_blur_px,
            texture=self.texture, texture_scale_px=self.texture_scale_px,
        )


class SimControllerStateConfig(_Strict):
    """The simulated controller's state at start (see ``service/sim/states.py``)."""

    remote_control: bool = True
    speed_slider: float = Field(1.0, gt=0, le=1)
    payload_kg: float | None = Field(None, ge=0, le=50)
    payload_cog_m: Vec3 | None = None
    protective_stop: bool = False
    safety_fault: bool = False
    teach_mode: bool = False
    foreign_program: str | None = None


class SimFaultsConfig(_Strict):
    """Faults the simulated cell injects, by planned pose number (1-based)."""

    controller: SimControllerStateConfig | None = None

    protective_stop_at_pose: int | None = Field(None, ge=1)
    drop_connection_at_pose: int | None = Field(None, ge=1)
    black_frame_at_poses: list[int] = []
    stale_frame_at_poses: list[int] = []
    target_hidden_at_poses: list[int] = []
    camera_frozen_from_pose: int | None = Field(None, ge=1)  # every grab from then: the last frame
    camera_black_from_pose: int | None = Field(None, ge=1)  # every grab from then: a black frame
    black_frames_at_bootstrap: list[int] = []  # stations (0 = home): black at the first capture
    lagging_frame_at_bootstrap: list[int] = []  # stations: the previous station's view, once


def _bounded6(bound: float) -> object:
    """Six floats, each within ``[-bound, bound]``."""
    return Annotated[list[Annotated[float, Field(ge=-bound, le=bound)]],
                     Field(min_length=6, max_length=6)]  # fmt: skip


class SimDHErrorsConfig(_Strict):
    """Deltas of the simulated physical arm's DH parameters from the nominal model's."""

    a_m: _bounded6(0.01) = [0.0] * 6  # type: ignore[valid-type]
    d_m: _bounded6(0.01) = [0.0] * 6  # type: ignore[valid-type]
    alpha_rad: _bounded6(0.01) = [0.0] * 6  # type: ignore[valid-type]


class SimResidualConfig(SimDHErrorsConfig):
    """How far the served (calibrated) DH values are from the physical arm's."""

    a_m: _bounded6(0.001) = [0.0] * 6  # type: ignore[valid-type]
    d_m: _bounded6(0.001) = [0.0] * 6  # type: ignore[valid-type]
    alpha_rad: _bounded6(0.001) = [0.0] * 6  # type: ignore[valid-type]
    theta_rad: _bounded6(0.001) = [0.0] * 6  # type: ignore[valid-type]


class SimArmConfig(_Strict):
    """The simulated physical arm, value by value (replaces ``reported_error``): the
    simulated controller process's and the in-process simulated robot's alike.

    Absent keys are exact: an empty ``arm: {}`` is a perfect, rigid arm whose
    controller uses the nominal model. ``served_kinematics: calibrated`` makes the
    controller use (and serve on port 30001) the physical arm's DH values plus
    ``calibration_residual`` (drawn from ``sim.seed``, 20 um / 20 urad, when not
    given), as a factory-calibrated arm; ``nominal`` (default) the published model.
    """

    dh_errors: SimDHErrorsConfig = SimDHErrorsConfig()
    joint_offsets_rad: _bounded6(0.02) = [0.0] * 6  # type: ignore[valid-type]
    stiffness_nm_per_rad: (
        Annotated[list[Annotated[float, Field(gt=0)]], Field(min_length=6, max_length=6)] | None
    ) = None  # None: rigid joints (no compliance)
    payload_kg: float = Field(0.0, ge=0, le=50)
    payload_cog_m: Vec3 = [0.0, 0.0, 0.0]
    encoder_sigma_rad: float = Field(0.0, ge=0, le=1e-3)
    served_kinematics: Literal["nominal", "calibrated"] = "nominal"
    calibration_residual: SimResidualConfig | None = None


class SimConfig(_Strict):
    time_scale: float = Field(5.0, gt=0, le=100)
    seed: int = 0
    reported_error: Literal["none", "realistic"] = "realistic"
    arm: SimArmConfig | None = None  # the physical arm explicitly (reported_error is then unused)
    render: RenderConfig = RenderConfig()
    faults: SimFaultsConfig = SimFaultsConfig()
    start_joints_rad: Vec6 | None = None  # where the simulated arm stands at start (default: home)
    model: str | None = None  # the simulated arm's UR model (default: robot.model)
    truth: dict[str, Matrix4]

    @field_validator("model")
    @classmethod
    def _known_model(cls, v: str | None) -> str | None:
        return None if v is None else RobotConfig._known_model(v)

    @field_validator("truth", mode="before")
    @classmethod
    def _truth_poses(cls, v: object) -> object:
        return _check_pose_mapping(v, EXACT_ORTHONORMAL_TOL, ur_pose=False)


class CellConfig(_Strict):
    """A whole cell: robot, camera, target, guesses, envelope, plan, solve, API."""

    setup: Literal["eye_to_hand", "eye_in_hand"]
    robot: RobotConfig
    camera: CameraConfig
    target: TargetConfig
    guess: dict[str, Matrix4 | Vec6] = {}
    envelope: EnvelopeConfig
    plan: PlanConfig = PlanConfig()
    solve: SolveConfig = SolveConfig()
    task: TaskConfig | None = None
    acceptance: AcceptanceConfig = AcceptanceConfig()
    output: OutputConfig = OutputConfig()
    api: ApiConfig = ApiConfig()
    cell: CellIdentity = CellIdentity()
    archive: ArchiveConfig = ArchiveConfig()
    run: RunConfig = RunConfig()
    sim: SimConfig | None = None

    @field_validator("guess", mode="before")
    @classmethod
    def _guess_poses(cls, v: object) -> object:
        return _check_pose_mapping(v, GUESS_ORTHONORMAL_TOL, ur_pose=True)

    def guesses(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Rough ``X`` and ``Y`` (4x4, rotation made exactly orthonormal); None when not given.

        Every guess is optional: the run measures both unknowns itself (the
        bootstrap); a guess serves the first small moves' safety checks and
        ``handeye plan``.
        """
        out = []
        for name in unknown_names(self.setup):
            if name not in self.guess:
                out.append(None)
                continue
            a = np.asarray(self.guess[name], dtype=float)
            if a.shape == (6,):
                out.append(pose_to_transform(a))
            else:
                out.append(make_transform(project_to_rotation(a[:3, :3]), a[:3, 3]))
        return out[0], out[1]

    def truth(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The simulated cell's true ``X`` and ``Y``, when this is a sim config."""
        if self.sim is None:
            return None
        x_name, y_name = unknown_names(self.setup)
        return np.asarray(self.sim.truth[x_name]), np.asarray(self.sim.truth[y_name])


def _loc(loc: tuple) -> str:
    out = ""
    for p in loc:
        if isinstance(p, int) and not isinstance(p, bool):
            out += f"[{p}]"
        else:
            out += f".{p}" if out else str(p)
    return out


_UNION_TAGS = frozenset({"bool", "int", "str", "float", "dict", "list", "none"})


def _is_union_tag(part: object) -> bool:
    """pydantic's name of a union member in an error's location (``bool``, ``literal['auto']``)."""
    return isinstance(part, str) and (part in _UNION_TAGS or any(c in part for c in "[]'(-"))


def _error_key_and_message(err: dict) -> tuple[tuple, str]:
    loc = tuple(p for p in err["loc"] if not _is_union_tag(p))
    cause = (err.get("ctx") or {}).get("error")
    if isinstance(cause, _SubKeyError):
        loc = loc + (cause.subkey,)
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "missing":
        msg = "required key is missing"
    elif err["type"] == "extra_forbidden":
        msg = "unknown key (misspelt, or in the wrong section?)"
    elif err["type"] == "finite_number":
        msg = "NaN or infinite values are not allowed"
    return loc, msg


def _validation_message(e: ValidationError, source: str) -> str:
    """``source: key: msg`` for the first key in error of ``e`` (one line).

    The alternatives of a union (``true``/``false`` or ``auto``) are joined
    with "or" under the one key they belong to.
    """
    found = [_error_key_and_message(err) for err in e.errors()]
    loc = found[0][0]
    msgs = list(dict.fromkeys(m for k, m in found if k == loc))
    msg = " or ".join(msgs)
    if loc and loc[0] in ("setup", "guess", "target") and CONVENTIONS_HINT not in msg:
        msg += f"; {CONVENTIONS_HINT}"
    others = len({k for k, _ in found} - {loc})
    more = f" (and {others} more problems)" if others else ""
    return f"{source}: {_loc(loc) or '(top level)'}: {msg}{more}"


def parse_config(
    data: object, source: str = "<config>", base_dir: Path | None = None
) -> CellConfig:
    """Validate a config mapping; ConfigError names ``source`` and the key."""
    if data is None:
        raise ConfigError(f"{source}: (top level): the file is empty")
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: (top level): expected a mapping (setup:, robot:, "
                          f"camera: ...), got {type(data).__name__}")
    try:
        cfg = CellConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(_validation_message(e, source)) from None
    x_name, y_name = unknown_names(cfg.setup)
    for key in cfg.guess:
        if key not in (x_name, y_name):
            raise ConfigError(f"{source}: guess.{key}: not an unknown of setup {cfg.setup} "
                              f"(expected {x_name} and/or {y_name})")
    for name in (x_name, y_name):
        if cfg.sim is not None and name not in cfg.sim.truth:
            raise ConfigError(f"{source}: sim.truth.{name}: required for setup {cfg.setup}")
    try:
        from solver.targets import validate_target

        validate_target(cfg.target.spec())
    except ImportError:
        pass
    except ValueError as e:
        raise ConfigError(f"{source}: {_target_message(str(e))}; {CONVENTIONS_HINT}") from None
    if cfg.camera.K is None and cfg.camera.intrinsics_file is None:
        raise ConfigError(f"{source}: camera.K: required (or camera.intrinsics_file)")
    if cfg.camera.intrinsics_file is not None:
        if cfg.camera.K is not None or cfg.camera.dist is not None:
            raise ConfigError(f"{source}: camera.intrinsics_file: give the intrinsics either in "
                              "this file or as camera.K and camera.dist, not both")
        _load_intrinsics_file(cfg, source, base_dir or Path.cwd())
    if cfg.api.store != "sqlite" and cfg.cell.id is None:
        raise ConfigError(f"{source}: cell.id: required with a PostgreSQL api.store (every "
                          "row in the shared database carries the cell's id)")
    _check_contradictions(cfg, source)
    return cfg


def _target_message(msg: str) -> str:
    """solver.targets' ``target.x must ...`` as ``target.x: must ...`` (config key names)."""
    msg = msg.replace("target.tag_id", "target.id")
    msg = msg.replace("target.squares_x/squares_y = ", "target.squares_y: squares_x x squares_y = ")
    return re.sub(r"^(target\.[a-z_]+) (\S)", r"\1: \2", msg)


def _check_contradictions(cfg: CellConfig, source: str) -> None:
    """ConfigError for the first rule of :mod:`service.config_checks` that ``cfg`` breaks."""
    from service.config_checks import first_contradiction

    found = first_contradiction(cfg)
    if found:
        raise ConfigError(f"{source}: {found[0]}: {found[1]}")


def check_output(cfg: CellConfig, source: str, out_dir: str | Path | None = None,
                 db: bool = False) -> None:
    """ConfigError when a run could not write its log in ``output.dir`` (or ``out_dir``).

    For the commands that write (``calibrate``, ``serve``; ``db`` also checks
    ``api.db_path``'s folder), before anything connects.
    """
    from service.config_checks import output_problem

    found = output_problem(cfg, out_dir, db=db)
    if found:
        raise ConfigError(f"{source}: {found[0]}: {found[1]}")


def _load_intrinsics_file(cfg: CellConfig, source: str, base_dir: Path) -> None:
    """Fill camera.K/dist/distortion_model from ``camera.intrinsics_file``.

    ROS ``camera_info``, OpenCV FileStorage and handeye files are read
    (:mod:`service.intrinsics_io`); the file's image size must be the
    camera's, and its distortion model the config's when the config names one.
    """
    from service.intrinsics_io import IntrinsicsFileError, read_intrinsics_file

    key = "camera.intrinsics_file"
    path = (base_dir / str(cfg.camera.intrinsics_file)).resolve()
    try:
        f = read_intrinsics_file(path)
    except IntrinsicsFileError as e:
        raise ConfigError(f"{source}: {key}: {e}") from None
    cam = cfg.camera
    if (f.width, f.height) != (None, None) and (f.width, f.height) != (cam.width, cam.height):
        raise ConfigError(
            f"{source}: camera.width: the camera is {cam.width}x{cam.height} but {key} {path} "
            f"is for {f.width}x{f.height} images: calibrate at the resolution you grab at")
    model = cam.distortion_model
    if f.model is not None:
        if "distortion_model" in cam.model_fields_set and f.model != model:
            raise ConfigError(f"{source}: camera.distortion_model: {model} but {key} {path} "
                              f"is {f.model}; leave camera.distortion_model out")
        model = f.model
    try:
        cfg.camera = CameraConfig.model_validate(
            {**cam.model_dump(exclude_unset=True), "K": f.K.tolist(), "dist": f.dist.tolist(),
             "distortion_model": model})
    except ValidationError as e:
        err = e.errors()[0]
        raise ConfigError(f"{source}: {key}: {path}: {_loc(tuple(err['loc']))}: "
                          f"{err['msg'].removeprefix('Value error, ')}") from None


def load_config(path: str | Path) -> CellConfig:
    """Read and validate a YAML config file."""
    from service.yaml_input import YamlInputError, read_yaml_file

    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: no such config file")
    try:
        data = read_yaml_file(path)
    except YamlInputError as e:
        raise ConfigError(str(e)) from None
    return parse_config(data, source=str(path), base_dir=path.parent)


def config_text(path: str | Path) -> str:
    """The config file's text, logged verbatim with every run."""
    return Path(path).read_text()
