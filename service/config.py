"""Validated cell configuration (YAML → pydantic models).

Every error names the file and the dotted key, e.g.
``configs/sim.yaml: camera.K: expected a 3x3 matrix``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from solver.problem import Intrinsics, TargetSpec, unknown_names
from solver.transforms import (
    is_rigid_transform,
    make_transform,
    pose_to_transform,
    project_to_rotation,
)


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names file and key."""


Matrix4 = list[list[float]]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec6 = Annotated[list[float], Field(min_length=6, max_length=6)]


def _check_pose(v: Matrix4) -> Matrix4:
    if not is_rigid_transform(np.asarray(v, dtype=float), tol=1e-5):
        raise ValueError("expected a 4x4 rigid transform (orthonormal rotation, last row 0 0 0 1)")
    return v


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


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

    @field_validator("model")
    @classmethod
    def _known_model(cls, v: str) -> str:
        from planner.models import MODELS

        if v.lower() not in MODELS:
            raise ValueError(f"unknown UR model {v!r}; known: {', '.join(sorted(MODELS))}")
        return v.lower()


class CameraConfig(_Strict):
    driver: Literal["sim", "opencv", "folder"] = "sim"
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
    bootstrap_rotation_deg: float = Field(6.0, gt=0, le=30)
    seed: int = 0
    guess_error_camera_deg: float = Field(5.0, ge=0, le=30)
    guess_error_camera_m: float = Field(0.05, ge=0, le=0.5)
    guess_error_target_deg: float = Field(5.0, ge=0, le=30)
    guess_error_target_m: float = Field(0.05, ge=0, le=0.5)
    pixel_noise_px: float | None = Field(None, gt=0, le=10)
    robot_rotation_noise_deg: float | None = Field(None, ge=0, le=1)
    robot_translation_noise_mm: float | None = Field(None, ge=0, le=10)


class SolveConfig(_Strict):
    model_robot_noise: bool = True
    robot_prior: Literal["auto", "estimated"] = "auto"
    refine_intrinsics: bool | Literal["auto"] = "auto"


class AcceptanceConfig(_Strict):
    max_rotation_deg_1sigma: float = Field(0.05, gt=0)
    max_translation_mm_1sigma: float = Field(1.0, gt=0)
    max_reprojection_rms_px: float = Field(1.0, gt=0)
    min_samples: int = Field(8, ge=3)


class OutputConfig(_Strict):
    dir: str = "runs"


class VerifyConfig(_Strict):
    n_poses: int = Field(4, ge=2, le=20)
    drift_threshold_mm: float = Field(1.0, gt=0)
    drift_threshold_deg: float = Field(0.1, gt=0)
    on_drift: Literal["flag", "recalibrate"] = "flag"


class ApiConfig(_Strict):
    token: str | None = None
    db_path: str = "runs/handeye.sqlite"
    auto_activate: bool = True
    verify: VerifyConfig = VerifyConfig()


class RenderConfig(_Strict):
    blur_sigma_px: float = Field(0.7, ge=0)
    noise_std: float = Field(2.0, ge=0)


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


class SimConfig(_Strict):
    time_scale: float = Field(5.0, gt=0, le=100)
    seed: int = 0
    reported_error: Literal["none", "realistic"] = "realistic"
    render: RenderConfig = RenderConfig()
    faults: SimFaultsConfig = SimFaultsConfig()
    truth: dict[str, Matrix4]

    @field_validator("truth")
    @classmethod
    def _truth_poses(cls, v: dict[str, Matrix4]) -> dict[str, Matrix4]:
        for key, T in v.items():
            try:
                _check_pose(T)
            except ValueError as e:
                raise ValueError(f"{key}: {e}") from None
        return v


class CellConfig(_Strict):
    """A whole cell: robot, camera, target, guesses, envelope, plan, solve, API."""

    setup: Literal["eye_to_hand", "eye_in_hand"]
    robot: RobotConfig
    camera: CameraConfig
    target: TargetConfig
    guess: dict[str, Matrix4 | Vec6]
    envelope: EnvelopeConfig
    plan: PlanConfig = PlanConfig()
    solve: SolveConfig = SolveConfig()
    acceptance: AcceptanceConfig = AcceptanceConfig()
    output: OutputConfig = OutputConfig()
    api: ApiConfig = ApiConfig()
    sim: SimConfig | None = None

    @field_validator("guess")
    @classmethod
    def _guess_poses(cls, v: dict) -> dict:
        for key, T in v.items():
            a = np.asarray(T, dtype=float)
            if a.shape == (6,):
                continue
            R = a[:3, :3] if a.shape == (4, 4) else None
            if (
                R is None
                or not np.allclose(a[3], [0, 0, 0, 1])
                or not np.allclose(R.T @ R, np.eye(3), atol=0.02)
                or np.linalg.det(R) < 0
            ):
                raise ValueError(
                    f"{key}: expected a 4x4 pose (rotation orthonormal to 0.02) or a UR pose "
                    "[x, y, z, rx, ry, rz]"
                )
        return v

    def guesses(self) -> tuple[np.ndarray, np.ndarray]:
        """Rough ``X`` and ``Y`` (4x4, rotation made exactly orthonormal)."""
        out = []
        for name in unknown_names(self.setup):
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
    return ".".join(str(p) for p in loc if not isinstance(p, int)) + "".join(
        f"[{p}]" for p in loc if isinstance(p, int)
    )


def parse_config(
    data: object, source: str = "<config>", base_dir: Path | None = None
) -> CellConfig:
    """Validate a config mapping; ConfigError names ``source`` and the key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level")
    try:
        cfg = CellConfig.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        key = _loc(tuple(err["loc"])) or "(top level)"
        msg = err["msg"].removeprefix("Value error, ")
        more = f" (and {len(e.errors()) - 1} more problems)" if len(e.errors()) > 1 else ""
        raise ConfigError(f"{source}: {key}: {msg}{more}") from None
    x_name, y_name = unknown_names(cfg.setup)
    for name in (x_name, y_name):
        if name not in cfg.guess:
            raise ConfigError(f"{source}: guess.{name}: required for setup {cfg.setup}")
        if cfg.sim is not None and name not in cfg.sim.truth:
            raise ConfigError(f"{source}: sim.truth.{name}: required for setup {cfg.setup}")
    try:
        from solver.targets import validate_target

        validate_target(cfg.target.spec())
    except ImportError:
        pass
    except ValueError as e:
        raise ConfigError(f"{source}: {e}") from None
    if cfg.camera.K is None and cfg.camera.intrinsics_file is None:
        raise ConfigError(f"{source}: camera.K: required (or camera.intrinsics_file)")
    if cfg.camera.intrinsics_file is not None and cfg.camera.K is None:
        _load_intrinsics_file(cfg, source, base_dir or Path.cwd())
    return cfg


def _load_intrinsics_file(cfg: CellConfig, source: str, base_dir: Path) -> None:
    path = (base_dir / cfg.camera.intrinsics_file).resolve()
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ConfigError(
            f"{source}: camera.intrinsics_file: cannot read {path}: {e.strerror}"
        ) from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, dict) or "K" not in data:
        raise ConfigError(f"{path}: K: required (a 3x3 camera matrix)")
    try:
        cfg.camera = CameraConfig.model_validate(
            {**cfg.camera.model_dump(), "K": data["K"], "dist": data.get("dist", [0.0] * 5)}
        )
    except ValidationError as e:
        err = e.errors()[0]
        raise ConfigError(f"{path}: {_loc(tuple(err['loc']))}: {err['msg']}") from None


def load_config(path: str | Path) -> CellConfig:
    """Read and validate a YAML config file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(f"{path}: not valid YAML{where}") from None
    return parse_config(data, source=str(path), base_dir=path.parent)


def config_text(path: str | Path) -> str:
    """The config file's text, logged verbatim with every run."""
    return Path(path).read_text()
