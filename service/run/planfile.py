"""The plan as a document: what the operator reviews, saves and runs exactly.

:func:`plan_document` turns a :class:`planner.plan.Plan` into JSON that
carries, beside the poses, what it was made for: the config keys the plan
depends on (:data:`PLAN_KEYS`, with their values and hash), the arm model,
the setup, home, and the estimates of ``X`` and ``Y`` the safety checks used
(the camera keep-out, the target/camera points on the flange).
``handeye plan --json``, the REST job's ``GET /calibrations/{id}/plan`` and
``handeye calibrate --confirm`` all show this document, and
``handeye calibrate --plan-file`` runs it after :func:`recheck_plan` has
checked it against the current cell: the same values of the plan's config
keys, model, setup and home, every pose and every moveJ path (home → poses →
home) through the current safety checks. Any mismatch is one line naming the
file and key; a changed config key is named with the plan's value and the
config's. Keys outside :data:`PLAN_KEYS` (settle and timeouts, acceptance
limits, solve options other than ``refine_intrinsics`` and ``kinematics``, the camera's device
settings, logs, API, the simulated cell) do not void a reviewed plan.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.kinematics import fk
from planner.models import get_model
from planner.plan import Plan, PlannedPose
from service.config import CellConfig
from service.run.cell import GuessErrors, config_guess_errors, envelope_of, tool_body_sizes
from service.run.motion import MoveGuard
from solver.problem import mount_motion, unknown_names
from solver.transforms import Array, invert_transform, transform_error

FORMAT = "handeye-plan/1"
PLAN_KEYS: tuple[str, ...] = (
    "setup",
    # the arm and its moves: kinematics, home, the speeds of the travel-time estimate
    "robot.model", "robot.home_joints_rad", "robot.speed_rad_s", "robot.accel_rad_s2",
    "robot.speed_scale",
    # the camera model the views were predicted with, its body for the clearance checks
    "camera.width", "camera.height", "camera.K", "camera.dist", "camera.distortion_model",
    "camera.intrinsics_sigma", "camera.body_radius_m", "camera.body_length_m",
    "target",  # the board (its size sets every distance) and its plate
    "envelope",  # every safety check of the poses and paths
    "plan",  # how the poses were chosen
    "solve.refine_intrinsics",  # what the poses were chosen to estimate
    # with the kinematic error model: the arm's parameters too, their priors (the declared
    # accuracy, the payload's gravity torques) and the task volume of the touch error
    "solve.kinematics", "robot.absolute_accuracy_mm", "robot.payload_kg",
    "robot.payload_cog_m", "task",
)
"""The config keys a plan depends on (a section stands for all its keys): a change to
any of them voids a saved plan; a change to any other key does not."""


class PlanFileError(ValueError):
    """A plan file that cannot be run on this cell; the message names file and key."""


def _flatten(value: object, prefix: str, out: dict) -> None:
    if isinstance(value, dict) and value:
        for k, v in value.items():
            _flatten(v, f"{prefix}.{k}", out)
    else:
        out[prefix] = value


def plan_config(config: CellConfig) -> dict:
    """The values of :data:`PLAN_KEYS` in ``config``, one entry per leaf key
    (``"target.square_size_m": 0.03``), JSON-ready."""
    doc = config.model_dump(mode="json")
    out: dict = {}
    for key in PLAN_KEYS:
        node: object = doc
        for part in key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        _flatten(node, key, out)
    return dict(sorted(out.items()))


def config_hash(config: CellConfig) -> str:
    """SHA-256 of the canonical JSON of :func:`plan_config`: only what the plan depends on
    (where logs go, a settle time or an acceptance limit do not change the plan)."""
    return hashlib.sha256(json.dumps(plan_config(config), sort_keys=True).encode()).hexdigest()


def _short(value: object) -> str:
    """A config value in a message: numbers to 6 significant digits, lists flat."""
    def rounded(v: object) -> object:
        if isinstance(v, float):
            return float(f"{v:.6g}")
        if isinstance(v, list):
            return [rounded(x) for x in v]
        if isinstance(v, dict):
            return {k: rounded(x) for k, x in v.items()}
        return v

    return json.dumps(rounded(value), separators=(", ", ": "))


def config_changes(stored: dict, config: CellConfig) -> list[tuple[str, object, object]]:
    """``(key, plan's value, config's value)`` for every plan key that differs
    (a key absent on one side has the value None there)."""
    now = plan_config(config)
    keys = sorted(set(stored) | set(now))
    return [(k, stored.get(k), now.get(k)) for k in keys
            if json.dumps(stored.get(k), sort_keys=True) != json.dumps(now.get(k),
                                                                       sort_keys=True)]


def plan_document(plan: Plan, config: CellConfig, X: Array, Y: Array, source: str,
                  guess_errors: GuessErrors | None = None) -> dict:
    """The plan as a JSON-ready document (``format: handeye-plan/1``).

    ``source`` says where the estimates came from (``"guess"``, ``"bootstrap"``,
    ``"reference"``, ``"plan file"``); ``guess_errors`` how far off they were planned
    to be (default: the config's ``plan.guess_error_*``), kept as ``guess_errors``
    (deg, m): the plan's safety margin, against which a plan-file run checks the
    estimates at home (:func:`check_estimates_at_home`).
    """
    x_name, y_name = unknown_names(config.setup)
    g = guess_errors or config_guess_errors(config)
    doc = plan.to_json_dict()
    doc.update({
        "format": FORMAT,
        "cell_config_sha256": config_hash(config),
        "config": plan_config(config),
        "robot_model": config.robot.model,
        "setup": config.setup,
        "home_joints_rad": [float(v) for v in config.robot.home_joints_rad],
        "estimates": {x_name: np.asarray(X, dtype=float).tolist(),
                      y_name: np.asarray(Y, dtype=float).tolist(), "source": source},
        "guess_errors": {"camera_deg": float(g.camera_deg), "camera_m": float(g.camera_m),
                         "target_deg": float(g.target_deg), "target_m": float(g.target_m)},
    })
    return doc


def result_plan_block(doc: dict) -> dict:
    """What a run's result keeps of the plan it ran (``result.plan``): the plan's predicted
    camera 1-sigma (``predicted_sigma``, deg and mm), its pose count and, when it was made
    for the kinematic error model, what it predicted for it (``kinematics``:
    :func:`planner.kinematic_plan.plan_figures`, the touch-error 1-sigma with the model on
    and off [mm] and the poses the model needs).

    ``doc`` is the plan document the run drove (:func:`plan_document`, or a plan file's).
    """
    from planner.kinematic_plan import plan_figures

    out = {"predicted_sigma": dict(doc.get("predicted_sigma") or {}),
           "n_poses": len(doc.get("poses") or [])}
    if isinstance(doc.get("kinematics"), dict):
        out["kinematics"] = plan_figures(doc["kinematics"])
    return out


def load_plan_file(path: str | Path) -> dict:
    """Read a plan document; PlanFileError names the file when it is not one."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise PlanFileError(f"{path}: no such plan file") from None
    except OSError as e:
        raise PlanFileError(f"{path}: cannot read: {e.strerror}") from None
    except ValueError as e:
        raise PlanFileError(f"{path}: not valid JSON: {e}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise PlanFileError(f"{path}: format: expected {FORMAT!r} (save one with "
                            "`handeye plan --json > plan.json`)")
    return doc


def _joints(doc: dict, where: str) -> list[Array]:
    poses = doc.get("poses")
    if not isinstance(poses, list) or not poses:
        raise PlanFileError(f"{where}: poses: expected a non-empty list")
    out = []
    for k, p in enumerate(poses):
        q = np.asarray(p.get("joints") if isinstance(p, dict) else None, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise PlanFileError(f"{where}: poses[{k}].joints: expected 6 finite angles [rad]")
        out.append(q)
    return out


def plan_estimates(doc: dict, config: CellConfig, where: str = "plan") -> tuple[Array, Array]:
    """The ``X``, ``Y`` (4x4) the plan was made and checked with."""
    est = doc.get("estimates") or {}
    out = []
    for name in unknown_names(config.setup):
        T = np.asarray(est.get(name), dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise PlanFileError(f"{where}: estimates.{name}: expected a 4x4 pose")
        out.append(T)
    return out[0], out[1]


def recheck_plan(doc: dict, config: CellConfig, where: str = "plan") -> list[Array]:
    """Check a plan document against the current cell; the poses' joints in run order.

    Raises
    ------
    PlanFileError : one line naming ``where`` and the key that does not match
        (config hash, model, setup, home) or the pose or path that is not safe.
    """
    if doc.get("format") != FORMAT:
        raise PlanFileError(f"{where}: format: expected {FORMAT!r}")
    have = config_hash(config)
    stored = doc.get("config")
    changes = config_changes(stored, config) if isinstance(stored, dict) else []
    if changes:
        (key, was, now), more = changes[0], changes[1:]
        also = "".join(f"; {k}: {_short(a)} in the plan, {_short(b)} now" for k, a, b in more)
        raise PlanFileError(
            f"{where}: {key}: the plan was made with {_short(was)}, the config has "
            f"{_short(now)}{also}; plan again")
    given = doc.get("cell_config_sha256", doc.get("config_sha256"))  # the key before 28.9
    if given != have:
        raise PlanFileError(
            f"{where}: cell_config_sha256: the plan was made for another config "
            f"({str(given)[:12]}...), this one is {have[:12]}...; plan again"
        )
    for key, value in (("robot_model", config.robot.model), ("setup", config.setup)):
        if doc.get(key) != value:
            raise PlanFileError(f"{where}: {key}: the plan is for {doc.get(key)!r}, the cell "
                                f"is {value!r}")
    q_home = np.asarray(config.robot.home_joints_rad, dtype=float)
    home = np.asarray(doc.get("home_joints_rad"), dtype=float)
    if home.shape != (6,) or not np.allclose(home, q_home, atol=1e-6):
        raise PlanFileError(f"{where}: home_joints_rad: not the cell's home "
                            "(robot.home_joints_rad)")
    joints = _joints(doc, where)
    X, Y = plan_estimates(doc, config, where)
    guard = MoveGuard(config.setup, get_model(config.robot.model), q_home, envelope_of(config),
                      config.target.spec(), X, Y, tool_bodies=tool_body_sizes(config))
    path = [q_home, *joints, q_home]
    for k in range(len(path) - 1):
        verdict = guard.check(path[k], path[k + 1])
        if not verdict.safe:
            a = "home" if k == 0 else f"pose {k}"
            b = "home" if k == len(path) - 2 else f"pose {k + 1}"
            raise PlanFileError(f"{where}: poses: the move {a} -> {b} is not safe: "
                                f"{verdict.reason}")
    return joints


def plan_from_document(doc: dict, config: CellConfig) -> Plan:
    """A :class:`Plan` from a checked document (for the contact sheet and the run)."""
    model = get_model(config.robot.model)
    poses = []
    for p, q in zip(doc["poses"], _joints(doc, "plan"), strict=True):
        poses.append(PlannedPose(
            joints=q, T_base_flange=fk(model, q),
            predicted_corners_px=np.asarray(p.get("predicted_corners_px", np.zeros((0, 2))),
                                            dtype=float).reshape(-1, 2),
            distance_m=float(p.get("distance_m", float("nan"))),
            tilt_deg=float(p.get("tilt_deg", float("nan"))),
            margin_px=float(p.get("margin_px", float("nan"))),
        ))
    return Plan(
        poses=poses, predicted_sigma=dict(doc.get("predicted_sigma") or {}),
        branch=int(doc.get("branch", -1)), travel_time_s=float(doc.get("travel_time_s", 0.0)),
        candidates_considered=int(doc.get("candidates_considered", 0)),
        candidates_feasible=int(doc.get("candidates_feasible", 0)),
    )


def plan_guess_errors(doc: dict, config: CellConfig) -> GuessErrors:
    """The safety margin the plan was made with (``guess_errors``; a document without
    it was made from the config's ``plan.guess_error_*``, which its hash pins)."""
    g = doc.get("guess_errors")
    if not isinstance(g, dict):
        return config_guess_errors(config)
    try:
        return GuessErrors(*(float(g[k]) for k in ("camera_deg", "camera_m", "target_deg",
                                                   "target_m")))
    except (KeyError, TypeError, ValueError):
        raise PlanFileError("plan: guess_errors: expected camera_deg, camera_m, target_deg, "
                            "target_m") from None


@dataclass
class EstimateCheck:
    """The plan's camera estimate against the camera the view at home implies.

    Attributes
    ----------
    camera_deg, camera_mm : the difference of the camera pose implied by the view at
        home (PnP) and the plan's target estimate, from the plan's camera estimate.
    allowed_deg, allowed_mm : the plan's safety margin for that difference: its camera
        and target guess errors, the target's rotation error acting over the lever
        from the target to the camera.
    margins : the plan's guess errors.
    """

    camera_deg: float
    camera_mm: float
    allowed_deg: float
    allowed_mm: float
    margins: GuessErrors
    x_name: str

    @property
    def ok(self) -> bool:
        return self.camera_deg <= self.allowed_deg and self.camera_mm <= self.allowed_mm

    def message(self) -> str:
        g = self.margins
        figures = (f"the view at home puts the camera {self.camera_mm:.0f} mm / "
                   f"{self.camera_deg:.1f} deg from the plan's camera estimate "
                   f"({self.x_name})")
        margin = (f"the plan's safety margin of {self.allowed_mm:.0f} mm / "
                  f"{self.allowed_deg:.1f} deg (guess errors: camera {1e3 * g.camera_m:g} mm / "
                  f"{g.camera_deg:g} deg, target {1e3 * g.target_m:g} mm / {g.target_deg:g} deg)")
        if self.ok:
            return f"{figures}, within {margin}"
        return (f"{figures}, beyond {margin}: the plan's safety checks (camera keep-out, "
                "target in view) were made for a camera that is not there")


def check_estimates_at_home(
    setup: str, X: Array, Y: Array, margins: GuessErrors, T_base_flange: Array,
    T_camera_target: Array,
) -> EstimateCheck:
    """Compare the plan's estimates ``X``, ``Y`` (4x4) with one view at home.

    ``T_camera_target`` is measured (PnP) at the flange pose ``T_base_flange``. With the
    plan's ``Y``, the view implies the camera ``X_home = M @ Y @ inv(T_camera_target)``
    (``M`` the mount motion, :func:`solver.problem.mount_motion`). If both estimates are
    within their margins, ``X_home`` is within ``camera_deg + target_deg`` of ``X`` and
    within ``camera_m + target_m + radians(target_deg) * lever`` [m], ``lever`` being
    the distance from the target to the camera (a target rotated about its origin moves
    the camera it implies by that lever); beyond that, one of them is not.
    """
    M = mount_motion(setup, T_base_flange)
    C = np.asarray(T_camera_target, dtype=float)
    X_home = M @ np.asarray(Y, dtype=float) @ invert_transform(C)
    deg, mm = transform_error(X_home, X)
    lever_m = float(np.linalg.norm(C[:3, 3]))
    g = margins
    allowed_deg = g.camera_deg + g.target_deg
    allowed_mm = 1e3 * (g.camera_m + g.target_m + np.radians(g.target_deg) * lever_m)
    return EstimateCheck(deg, mm, allowed_deg, allowed_mm, g, unknown_names(setup)[0])
