"""Response schemas of what a client reads: the job's result, the active transform, a plan,
the cell check, drift history and the live progress, with the unit and meaning of each field.

Conventions every schema here follows (and the OpenAPI description states):

- times are ISO 8601 strings in UTC (``2025-06-15T15:06:40Z``) in fields named ``*_at``
  (or ``at``); the Server-Sent Events also keep ``t_s``, the same instant as epoch seconds;
- poses ``T_a_b`` are the pose of frame ``b`` in frame ``a`` (``p_a = T_a_b @ p_b``) as a 4x4
  homogeneous matrix, translation in metres;
- a ``ur_pose`` is UR's pose form ``[x, y, z, rx, ry, rz]``: position in metres, orientation
  as a rotation vector in radians;
- joints are in radians, in the UR order base, shoulder, elbow, wrist 1-3;
- other units are in the field names (``_mm``, ``_deg``, ``_px``, ``_s``, ``_rad``).

The result models are open (``extra="allow"``): a run's result carries more than is listed
(e.g. the solver's ``per_sample`` or a verify's verdict), and what is listed is what a client
may rely on.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from service.formats import NOISE_KEYS

Setup = Literal["eye_to_hand", "eye_in_hand"]
JobMode = Literal["calibrate", "verify", "dry_run"]

STEPS: tuple[str, ...] = (
    "start", "connect", "check", "bootstrap", "plan", "plan file", "approval", "capture",
    "solve", "home",
)
"""The values of ``progress.step`` (``null`` before the run's first step)."""

EVENT_KINDS: dict[str, str] = {
    "step": "the run entered a step (data.step, see progress.step)",
    "pose": "the arm reached planned pose data.pose of data.n_poses",
    "detection": "a frame was detected (data.found, data.sample) or skipped (the reason)",
    "residuals": "the solve's residuals and uncertainty, or a verify's drift (data.drift)",
    "awaiting_approval": "the plan waits for POST /calibrations/{id}/approve "
                         "(GET /calibrations/{id}/plan)",
    "live_view": "the Foxglove live view's address (data.url)",
    "safe_state": "what the arm did when the run stopped (data.action, data.joints [rad])",
    "result": "the run's outcome (data.accepted, or data.checks for a dry run)",
    "log": "a note for the operator (data.level); the service's own notes have "
           "data.source = \"service\"",
    "error": "why the run failed or was cancelled",
    "archive": "the run log's upload to the archive (archive.url): data.archive_state "
               "pending (waits; retried with backoff while the store is down) or uploaded "
               "(data.archive_key, data.archive_sha256)",
    "store": "the job store (api.store) could not be reached during the run: data.outage_s "
             "[s], data.error, and data.kept, how many of this job's writes were kept in "
             "memory and made once it was back",
    "end": "the last event: data.state (a final job state) and data.error; the stream closes",
}
"""Every SSE ``event:`` kind of ``/calibrations/{id}/events`` and what it means."""


def _matrix_field(what: str) -> Any:
    return Field(None, description=f"{what}: 4x4 homogeneous matrix, row-major, translation in "
                 "metres", min_length=4, max_length=4)


Matrix4 = list[Annotated[list[float], Field(min_length=4, max_length=4)]]
UrPose = Annotated[list[float], Field(
    min_length=6, max_length=6,
    description="UR pose [x, y, z, rx, ry, rz]: position in metres, orientation as a rotation "
                "vector in radians (PolyScope's p[...] form)")]
Joints = Annotated[list[float], Field(
    min_length=6, max_length=6, description="joint angles [rad], base to wrist 3")]


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class Uncertainty(_Open):
    """1-sigma of the solved poses, largest axis."""

    rotation_deg_1sigma: float | None = Field(
        None, description="camera pose rotation 1-sigma [deg] (statistical and the arm's "
                          "declared accuracy combined; see statistical / robot_accuracy)")
    translation_mm_1sigma: float | None = Field(
        None, description="camera pose translation 1-sigma [mm] (combined, as above)")
    target_rotation_deg_1sigma: float | None = Field(
        None, description="target mounting rotation 1-sigma [deg]")
    target_translation_mm_1sigma: float | None = Field(
        None, description="target mounting translation 1-sigma [mm]")
    statistical: dict[str, Any] | None = Field(
        None, description="the part the data show (what acceptance judges), same keys [deg, mm]")
    robot_accuracy: dict[str, Any] | None = Field(
        None, description="the part from the arm's declared absolute accuracy "
                          "(robot.absolute_accuracy_*), same keys [deg, mm]")


class Residuals(_Open):
    reprojection_rms_px: float | None = Field(
        None, description="RMS distance of the detected to the predicted corners [px]")
    rotation_rms_deg: float | None = Field(
        None, description="RMS rotation residual of the pose loop [deg]")
    translation_rms_mm: float | None = Field(
        None, description="RMS translation residual of the pose loop [mm]")


class Drift(_Open):
    translation_mm: float | None = Field(
        None, description="translation of the verified against the active camera pose [mm]")
    rotation_deg: float | None = Field(
        None, description="rotation of the verified against the active camera pose [deg]")
    exceeded: bool | None = Field(
        None, description="over api.verify.drift_threshold_mm or drift_threshold_deg")


NOISE_DESCRIPTION = (
    "estimated noise levels and solve diagnostics, every value a number (flags are 0 or 1); "
    + "; ".join(f"{k}: {v}" for k, v in NOISE_KEYS.items()))


# --- the result's versioned blocks: kinematics (handeye-kinematics/1) and touch_error
# (handeye-touch-error/1), docs/dataset-format.md. Numbers are null where not finite.
Number = float | None
FiniteList = list[float | None]


class KinematicParameter(_Open):
    value: Number = Field(description="the estimate (0 when the model was not used) "
                                      "[rad, m, rad/(N m)]")
    sigma: Number = Field(description="its 1-sigma, same unit")


class NamedReason(_Open):
    name: str
    reason: str


class Correlations(_Open):
    names: list[str] = Field(description="the estimated parameters, in matrix order")
    matrix: list[FiniteList] = Field(description="their correlation matrix (-1..1)")


class IntrinsicsUnderKinematics(_Open):
    kept: Literal["given", "refined"] = Field(
        description="the intrinsics kept with the arm modelled (given: the transform-only "
                    "solve's refinement had absorbed the arm's error)")
    likelihood_ratio: Number = Field(None, description="refined against given, both with the "
                                                       "arm modelled, under one noise model")
    dof: int | None = Field(None, description="the refined intrinsics' count")
    reason: str | None = None


class TaskVolumeOut(_Open):
    box_min_m: FiniteList = Field(description="the box's low corner in the base frame [m]")
    box_max_m: FiniteList = Field(description="its high corner [m]")
    tool_rotvecs: list[FiniteList] = Field(
        description="flange orientations used there, UR rotation vectors [rad]")
    tcp_m: FiniteList = Field(description="the tool tip in the flange frame [m]")


class TouchFigures(_Open):
    rms: Number = Field(description="RMS over the points within reach [mm]")
    max: Number = Field(description="largest over them [mm]")
    points: int | None = Field(None, description="points within reach")


class KinematicsBlock(_Open):
    """The result's ``kinematics`` block (``handeye-kinematics/1``): the arm's kinematic error
    model estimated with the two poses. A block without ``schema`` was written before the
    field and is version 1."""

    schema_: Literal["handeye-kinematics/1"] | None = Field(
        None, alias="schema", description="this block's schema; absent: written before it, "
                                          "version 1")
    schema_version: Literal[1] | None = Field(
        None, description="its version: a reader refuses a later one, naming the key")
    mode: Literal["auto", "on", "off"] | None = Field(None, description="solve.kinematics")
    used: bool = Field(description="the model was used (the result's camera pose is the "
                                   "task-volume one and commands can be corrected)")
    reason: str | None = Field(None, description="why it was used or not")
    likelihood_ratio: Number = Field(None, description="the test against the controller's "
                                                       "kinematics")
    dof: int | None = None
    p_value: Number = None
    arm: dict[str, Any] = Field(description="the controller's kinematics the model is relative "
                                            "to: DH a_m, d_m, alpha_rad, theta_rad, link masses "
                                            "and centres, payload")
    T_base_camera: Matrix4 | None = _matrix_field(
        "eye_to_hand: the camera in the physical arm's base")
    T_flange_target: Matrix4 | None = _matrix_field("eye_to_hand: the target on the flange")
    T_flange_camera: Matrix4 | None = _matrix_field(
        "eye_in_hand: the camera on the physical arm's flange")
    T_base_target: Matrix4 | None = _matrix_field("eye_in_hand: the target in the base")
    parameters: dict[str, KinematicParameter] = Field(
        description="the estimated parameters by name (q_offset_j*, link*_*, flange_*, "
                    "compliance_j*)")
    held: list[NamedReason] = Field(description="the parameters held at zero, and why")
    correlations: Correlations | None = None
    noise: dict[str, Number] | None = Field(
        None, description="the noise scales estimated with the model (pixel_px, "
                          "robot_rotation_deg, robot_translation_mm)")
    intrinsics: IntrinsicsUnderKinematics | None = Field(
        None, description="only when the transform-only solve refined the intrinsics: the "
                          "same choice made again with the arm modelled")
    task: TaskVolumeOut | None = Field(None, description="the working volume (when used)")
    task_from: Literal["given", "samples"] | None = None
    predicted_touch_error_mm: dict[str, Number | int] | None = Field(
        None, description="rms, max [mm] over the fit's task poses (poses) with the top-level "
                          "camera pose and no correction")


class TouchErrorBlock(_Open):
    """The result's ``touch_error`` block (``handeye-touch-error/1``): the predicted touch error
    over the working volume. A block without ``schema`` was written before the field and is
    version 1."""

    schema_: Literal["handeye-touch-error/1"] | None = Field(
        None, alias="schema", description="this block's schema; absent: written before it, "
                                          "version 1")
    schema_version: Literal[1] | None = Field(None, description="its version")
    basis: Literal["kinematics", "transform_only"] = Field(
        description="kinematics: from a used kinematics estimate; transform_only: the arm "
                    "taken as the controller's model")
    task: TaskVolumeOut
    task_from: Literal["given", "samples"]
    uncorrected: TouchFigures = Field(description="with the top-level camera pose, no "
                                                  "correction [mm]")
    corrected: TouchFigures | None = Field(description="through the corrected arm (handeye "
                                                       "correct) [mm]; null: transform_only")
    systematic: TouchFigures | None = Field(
        None, description="kinematics: the systematic part of uncorrected [mm]")
    correction_unavailable: str | None = Field(description="null, or why commands cannot go "
                                                           "through a corrected arm")
    grid: dict[str, FiniteList] = Field(description="x_m, y_m, z_m: the grid's axes [m, base]")
    top_view_uncorrected_mm: list[FiniteList] = Field(
        description="rows over y_m, columns over x_m: the largest error over the heights "
                    "[mm] (null where out of reach)")
    top_view_corrected_mm: list[FiniteList] | None = Field(description="the same, corrected")


class JobResult(_Open):
    """A run's result: the solved transforms (calibrate, verify), or the checks and plan of a
    dry run. ``T_base_camera`` and ``T_flange_target`` for ``eye_to_hand``,
    ``T_flange_camera`` and ``T_base_target`` for ``eye_in_hand``."""

    setup: Setup | None = Field(None, description="where the camera is mounted")
    T_base_camera: Matrix4 | None = _matrix_field("eye_to_hand: the camera in the robot base")
    T_flange_target: Matrix4 | None = _matrix_field("eye_to_hand: the target on the flange")
    T_flange_camera: Matrix4 | None = _matrix_field("eye_in_hand: the camera on the flange")
    T_base_target: Matrix4 | None = _matrix_field("eye_in_hand: the target in the robot base")
    accepted: bool | None = Field(
        None, description="the calibration is within the config's acceptance limits")
    why: list[str] | None = Field(None, description="the reasons of the acceptance verdict")
    uncertainty: Uncertainty | None = None
    residuals: Residuals | None = None
    noise: dict[str, Any] | None = Field(None, description=NOISE_DESCRIPTION)
    drift: Drift | None = Field(None, description="verify only: drift of the active transform")
    samples_used: list[int] | None = Field(None, description="indices of the samples solved")
    formats: dict[str, Any] | None = Field(
        None, description="calibrate: the camera pose in every format (as in GET "
                          "/transform); a verify has none: its pose measures the drift and is "
                          "not for a robot program")
    kinematics: KinematicsBlock | None = Field(
        None, description="with joints and solve.kinematics not off: the arm's kinematic "
                          "error model (schema handeye-kinematics/1; docs/dataset-format.md)")
    touch_error: TouchErrorBlock | None = Field(
        None, description="the predicted touch error over the working volume (schema "
                          "handeye-touch-error/1; GET /calibrations/{id}/touch-error.svg "
                          "draws its top view)")
    dry_run: bool | None = Field(None, description="dry run only: true")
    checks: dict[str, Any] | None = Field(
        None, description="dry run only: what the dry run checked (true: passed)")
    plan: dict[str, Any] | None = Field(
        None, description="calibrate: the plan's predicted_sigma and n_poses and, for a plan "
                          "made for the kinematic error model, kinematics: its predicted "
                          "touch error over the task volume (touch_error_mm_1sigma: model_on, "
                          "model_off: rms_mm, max_mm [mm], task_poses), needed_poses and "
                          "needed_rule; dry run: the plan document (as GET "
                          "/calibrations/{id}/plan)")


class Progress(_Open):
    """Where a run is."""

    step: str | None = Field(
        None, description="the run's current step (null before the first)",
        json_schema_extra={"enum": [*STEPS, None]})
    pose: int = Field(0, description="planned poses reached so far")
    n_poses: int | None = Field(None, description="planned poses of the run")


class LastDrift(_Open):
    job_id: str = Field(description="the verify job that measured it")
    translation_mm: float | None = Field(description="drift of the camera position [mm]")
    rotation_deg: float | None = Field(description="drift of the camera orientation [deg]")
    exceeded: bool = Field(description="over api.verify.drift_threshold_mm or _deg")
    at: str | None = Field(description="when the verify was judged (ISO 8601, UTC)")


class TransformOut(_Open):
    """The active camera transform: the camera pose in its mount (``parent_frame``)."""

    job_id: str = Field(description="the calibration job whose result this is")
    activated_at: str | None = Field(description="when it became active (ISO 8601, UTC)")
    calibrated_at: str | None = Field(description="when its run ended (ISO 8601, UTC)")
    setup: Setup | None = Field(description="where the camera is mounted")
    name: str | None = Field(description="the pose's name, T_base_camera or T_flange_camera")
    parent_frame: str | None = Field(description="base (eye_to_hand) or flange (eye_in_hand)")
    child_frame: str | None = Field(description="camera")
    matrix: Matrix4 | None = Field(
        None, description="T_base_camera (eye_to_hand) or T_flange_camera (eye_in_hand): 4x4 "
                          "homogeneous matrix, row-major, translation in metres")
    ur_pose: UrPose | None = None
    ur_pose_polyscope: str | None = Field(None, description="ur_pose as PolyScope's p[...]")
    ros_parent_frame: str | None = Field(None, description="the parent's ROS frame name")
    ros_child_frame: str | None = Field(None, description="the camera's ROS frame name")
    ros_static_transform_publisher: str | None = Field(
        None, description="a ROS 2 static_transform_publisher command line for it")
    uncertainty: Uncertainty | None = None
    residuals: Residuals | None = None
    last_drift: LastDrift | None = Field(
        description="the newest verify of this transform (null: none since it was activated)")
    drift_flagged: bool = Field(description="a verify found drift over the thresholds and "
                                            "api.verify.on_drift is flag")


class PlanPose(_Open):
    joints: Joints
    tcp_pose: UrPose = Field(description="the flange pose in the base (UR pose; m, rad)")
    predicted_corners_px: list[list[float]] = Field(
        description="the target's corners as predicted in the image, [u, v] pixels")
    distance_m: float = Field(description="camera-target distance [m]")
    tilt_deg: float = Field(description="target tilt against the optical axis [deg]")
    margin_px: float = Field(description="smallest corner distance to the image border [px]")


class PlanOut(_Open):
    """A plan document (``handeye-plan/1``): the poses a run drives to, in order."""

    format: Literal["handeye-plan/1"]
    cell_config_sha256: str | None = Field(
        None, description="SHA-256 of the cell config's canonical JSON without its output, "
                          "api and run sections (what the arm does); --plan-file refuses the "
                          "plan for another. Not the SHA-256 of the config file's text")
    robot_model: str = Field(description="the arm model, e.g. ur5e")
    setup: Setup
    home_joints_rad: Joints
    estimates: dict[str, Any] = Field(
        description="the camera and target poses (4x4, m) the safety checks used, and their "
                    "source: guess, bootstrap, reference or plan file")
    poses: list[PlanPose]
    predicted_sigma: dict[str, float | None] = Field(
        description="predicted 1-sigma: rotation_deg_1sigma, translation_mm_1sigma, "
                    "target_rotation_deg_1sigma, target_translation_mm_1sigma [deg, mm]")
    travel_time_s: float | None = Field(None, description="arm travel time [s] at 100 %")
    kinematics: dict[str, Any] | None = Field(
        None, description="only with solve.kinematics on or auto: the kinematic parameters' "
                          "predicted 1-sigma (parameters: sigma, prior_sigma [rad, m, "
                          "rad/(N m)], ratio), the held ones with reasons, the predicted touch "
                          "error over the task volume (touch_error_mm_1sigma: model_on, "
                          "model_off: rms_mm, max_mm [mm]), needed_poses and its needed_rule, "
                          "travel_time_model_off_s [s] and travel_ratio (at most 1.2)")


class CheckItem(BaseModel):
    name: str = Field(description="what was checked (connection, robot mode, camera, ...)")
    status: Literal["pass", "warn", "fail"]
    message: str
    fix: str = Field(description="what to do about a warn or fail (empty when nothing)")


class CheckReportOut(BaseModel):
    """The read-only pre-flight of ``handeye check``."""

    ok: bool = Field(description="no item failed: the cell may run")
    items: list[CheckItem]
    checked_at: str = Field(description="when the check ended (ISO 8601, UTC)")


class DriftPoint(BaseModel):
    job_id: str = Field(description="the verify job")
    at: str | None = Field(description="when the verify ended (ISO 8601, UTC)")
    translation_mm: float | None = Field(description="drift of the camera position [mm]")
    rotation_deg: float | None = Field(description="drift of the camera orientation [deg]")
    exceeded: bool | None = Field(description="over the thresholds")


class DriftHistoryOut(BaseModel):
    threshold_mm: float = Field(description="api.verify.drift_threshold_mm [mm]")
    threshold_deg: float = Field(description="api.verify.drift_threshold_deg [deg]")
    items: list[DriftPoint] = Field(description="finished verify runs, newest first")


# the fleet view (GET /fleet.json, handeye fleet --json; service.api.fleet) -----------------

FleetState = Literal["failing", "drifting", "overdue", "uncalibrated", "ok"]
Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class FleetLimits(BaseModel):
    drift_translation_mm: float = Field(description="the cell's api.verify.drift_threshold_mm")
    drift_rotation_deg: float = Field(description="the cell's api.verify.drift_threshold_deg")


class FleetTransform(BaseModel):
    """A cell's active camera pose ``T_parent_camera`` and its statistical 1-sigma."""

    job_id: str = Field(description="the calibration whose result it is")
    name: str | None = Field(description="T_base_camera (eye_to_hand) or T_flange_camera")
    parent_frame: str | None = Field(description="base (eye_to_hand) or flange (eye_in_hand)")
    activated_at: str | None = Field(description="when it became active (ISO 8601, UTC)")
    calibrated_at: str | None = Field(description="when its run ended (ISO 8601, UTC)")
    translation_mm: Vector3 | None = Field(
        description="the camera's position in the parent frame [mm]")
    rotation_vector_deg: Vector3 | None = Field(
        description="the camera's orientation in the parent frame, rotation vector (axis "
                    "times angle) [deg]")
    translation_mm_1sigma: float | None = Field(
        description="statistical 1-sigma of the position, largest axis [mm]")
    rotation_deg_1sigma: float | None = Field(
        description="statistical 1-sigma of the orientation, largest axis [deg]")


class FleetRun(BaseModel):
    """A cell's last calibration or verify."""

    job_id: str
    state: str = Field(description="the job's final state")
    finished_at: str | None = Field(description="when the run ended (ISO 8601, UTC)")
    verdict: str = Field(description="accepted / not_accepted (calibration), within_limits / "
                                     "limits_exceeded / no_drift (verify), else the state")
    detail: str = Field(description="the verdict's reason, or the job's error")
    drift_translation_mm: float | None = Field(description="a verify's drift [mm]")
    drift_rotation_deg: float | None = Field(description="a verify's drift [deg]")


class FleetDriftPoint(BaseModel):
    at: str | None = Field(description="when the verify ended (ISO 8601, UTC)")
    translation_mm: float = Field(description="drift of the camera position [mm]")
    rotation_deg: float = Field(description="drift of the camera orientation [deg]")
    exceeded: bool = Field(description="over the cell's limits when it was judged")


class FleetTrend(BaseModel):
    points: list[FleetDriftPoint] = Field(description="the last verifies, oldest first")
    slope_translation_mm_per_week: float | None = Field(
        description="least-squares slope of the active transform's verifies [mm/week] "
                    "(null: fewer than 3)")
    slope_rotation_deg_per_week: float | None = Field(description="the same [deg/week]")
    days_to_limit: float | None = Field(
        description="days until the fitted drift reaches a limit (0: over it; null: it does "
                    "not rise)")


class FleetCell(BaseModel):
    cell_id: str = Field(description="the cell's cell.id")
    status: FleetState = Field(description="the most urgent of: failing (last run failed or "
                               "not accepted), drifting (over the limit, or trending to it "
                               "within 7 days), overdue (a verify schedule's time passed "
                               "without a verify), uncalibrated (no active transform), ok")
    reasons: list[str] = Field(description="why, one line each, most urgent first")
    running_mode: str | None = Field(description="the mode of a job queued or running now")
    limits: FleetLimits
    active_transform: FleetTransform | None
    last_calibration: FleetRun | None
    last_verify: FleetRun | None
    drift_trend: FleetTrend
    next_verify_at: str | None = Field(
        description="the next time an enabled verify schedule fires (ISO 8601, UTC)")
    next_verify_schedule: str | None = Field(description="that schedule's name")


class FleetOut(BaseModel):
    """Every cell of the store the service reads (one for SQLite, every cell of a shared
    PostgreSQL store), most urgent first: failing, drifting, overdue, uncalibrated, ok."""

    format: Literal["handeye-fleet/1"]
    generated_at: str | None = Field(description="when the view was taken (ISO 8601, UTC)")
    statuses: list[FleetState] = Field(description="the states, most urgent first")
    cells: list[FleetCell]
