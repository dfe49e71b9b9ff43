"""The automated calibration run: bootstrap, plan, capture, solve, judge, home.

:func:`run_calibration` is the one entry point used by ``handeye calibrate``
and by the REST API's jobs. It never raises for what happens in the cell: a
fault ends the run with ``state="failed"`` and a message, a cancel with
``state="cancelled"``; both keep every captured frame in the MCAP log.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import cv2
import numpy as np

from planner.kinematic_plan import plan_figures
from planner.kinematics import fk, fk_frames
from planner.models import get_model
from planner.motion import check_speed_scale
from planner.plan import Plan, PlanningError, plan_poses
from service.camera.base import Camera, CameraError, Frame, check_frame
from service.config import CellConfig
from service.formats import ros_frames_from_config, transform_formats
from service.log.recording import FrameReprojection, RecordingError, RunRecorder
from service.robot.base import ControllerNotReady, ProtectiveStop, Robot, RobotError
from service.robot.primary_interface import ControllerModel
from service.run.acceptance import acceptance_verdict, drift_verdict
from service.run.acceptance import judge as judge_acceptance
from service.run.cell import (
    GuessErrors,
    arm_model,
    envelope_of,
    intrinsics_of,
    kinematic_inputs,
    plan_request,
    solve_options,
    tool_body_sizes,
)
from service.run.drivers import make_camera, make_robot
from service.run.events import SERVICE_STOPPED, Event, EventSink, approver_of, cancel_cause
from service.run.identity import cell_identity
from service.run.liveframes import (
    LIVE_PERIOD_S,
    LIVE_WIDTH_PX,
    FrameSink,
    LiveFrame,
    annotated_jpeg,
    live_detection,
)
from service.run.motion import HOME_ADVICE, MoveGuard
from service.run.pipeline import prepare, result_json, solve
from service.run.planfile import (
    PlanFileError,
    check_estimates_at_home,
    plan_document,
    plan_estimates,
    plan_from_document,
    plan_guess_errors,
    recheck_plan,
    result_plan_block,
)
from service.run.preflight import controller_items
from service.run.safestate import decide_safe_state
from service.run.simcell import FaultyCamera, SimCellError, SimController
from service.uncertainty_basis import measured_figures, predicted_figures, sigma_block
from solver.detection import detect_target_with_reason
from solver.problem import CalibrationError, Detection, mount_motion, unknown_names
from solver.projection import project_points
from solver.quality import predicted_camera_target
from solver.targets import target_points
from solver.transforms import (
    Array,
    invert_transform,
    transform_error,
    transform_to_pose,
)

if TYPE_CHECKING:
    from service.run.bootstrap import Station

__all__ = ["RunOptions", "RunOutcome", "run_calibration", "transform_formats"]

VERSION = "0.1.0"
ARM_LINKS = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link")
BOOTSTRAP_FLOOR_DEG = 1.0
BOOTSTRAP_FLOOR_M = 0.01
# the arm moved while its first moves waited for approval: above this [rad] on a joint
# (well above the reported joints' noise), the moves approved are not the ones it would make
MOVED_WHILE_WAITING_RAD = 1e-2


class RunCancelledError(Exception):
    """The operator cancelled the run."""


@dataclass
class RunOptions:
    """What to run and overrides of the config."""

    mode: Literal["calibrate", "verify", "dry_run"] = "calibrate"
    n_poses: int | None = None
    speed_scale: float | None = None
    out_dir: Path | None = None
    reference: dict | None = None
    preview_path: Path | None = None
    on_frame: FrameSink | None = None
    # the operator's yes to each stage (service.run.approval): (document, contact sheet or None)
    approve: Callable[[dict, Path | None], bool] | None = None
    plan_file: dict | None = None

    def __post_init__(self) -> None:
        if self.speed_scale is not None:
            check_speed_scale(self.speed_scale)


@dataclass
class RunOutcome:
    """How a run ended, its result JSON and its MCAP log."""

    state: Literal["succeeded", "failed", "cancelled"]
    result: dict | None
    mcap_path: str | None
    error: str | None
    plan: dict | None = None
    # for a failed run, what failed: "input" (config, plan), "fault" (robot, camera, the
    # cell's data) or "internal" (a bug); see service.exitcodes.for_run
    failure: Literal["input", "fault", "internal"] | None = None
    # how many frames the MCAP log holds (None: not counted, e.g. a run in another process)
    frames: int | None = None
    # for a cancelled run, where the arm ended ("the arm was stopped at home", ...)
    arm: str | None = None


@dataclass
class _Captured:
    T_base_flange: list[Array] = field(default_factory=list)
    joints: list[Array] = field(default_factory=list)
    detections: list[tuple[Detection | None, str]] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    t_ns: list[int | None] = field(default_factory=list)


class _Run:
    def __init__(
        self, config: CellConfig, config_text: str, options: RunOptions,
        on_event: EventSink, cancel: threading.Event,
    ):
        self.config = config
        self.config_text = config_text
        self.options = options
        self.emit_sink = on_event
        self.cancel = cancel
        self.model = get_model(config.robot.model)  # until connect() reads the controller's
        self.arm_from_controller = False
        self.q_home = np.asarray(config.robot.home_joints_rad, dtype=float)
        self.spec = config.target.spec()
        self.intrinsics = intrinsics_of(config)
        self.envelope = envelope_of(config)
        self.captured = _Captured()
        self.recorder: RunRecorder | None = None
        self.robot: Robot | None = None
        self.camera: Camera | None = None
        self.sim: SimController | None = None
        self.last_frame: Frame | None = None
        self.bad_frames = 0
        self.step = "start"
        # a confirmed run moves nothing, a return home after a failure included, before the
        # operator approved its first moves (approve_first_moves)
        self.moves_approved = options.approve is None
        self.X_guess, self.Y_guess = config.guesses()
        self.guess_errors: GuessErrors | None = None
        self.controller_checks = "not checked"  # check's controller items at connect
        self.speed_scale = check_speed_scale(
            config.robot.speed_scale if options.speed_scale is None else options.speed_scale
        )
        # unscaled: the driver applies speed_scale (planner.motion.commanded_joint_motion)
        self.speed = config.robot.speed_rad_s
        self.accel = config.robot.accel_rad_s2

    def emit(self, kind: str, message: str, level: str = "info", **data) -> None:
        data.setdefault("step", self.step)
        ev = Event(kind=kind, message=message, data=data)
        if self.recorder is not None and self.recorder.failed is None:
            self.recorder.log_event(kind, message, level=level, data=data)
        self.emit_sink(ev)

    def set_step(self, step: str, message: str, **data) -> None:
        self.step = step
        self.emit("step", message, **data)

    def check_cancel(self) -> None:
        if self.cancel.is_set():
            raise RunCancelledError()

    # --- motion -------------------------------------------------------------
    def _static_check(self, q: Array) -> str | None:
        """The check of the configuration ``q`` alone, with the same bodies as every move
        (links, the camera body or target plate on the flange, the camera keep-out)."""
        q = np.asarray(q, dtype=float)
        return self.path_check(q, q_from=q).reason

    def _camera_in_base_estimate(self) -> Array | None:
        return self.X_guess if self.config.setup == "eye_to_hand" else None

    def _target_points_base(self, q: Array) -> Array | None:
        if self.config.setup != "eye_to_hand" or self.Y_guess is None:
            return None
        _, pts = target_points(self.spec)
        T = fk(self.model, q) @ self.Y_guess
        return pts @ T[:3, :3].T + T[:3, 3]

    def path_check(self, q: Array, q_from: Array | None = None):
        """The check of the moveJ path from ``q_from`` (default: where the arm stands) to ``q``."""
        guard = MoveGuard(self.config.setup, self.model, self.q_home, self.envelope, self.spec,
                          self.X_guess, self.Y_guess,
                          tool_bodies=tool_body_sizes(self.config))
        start = self.robot.joints() if q_from is None else q_from
        return guard.check(np.asarray(start, dtype=float), np.asarray(q, dtype=float))

    def move(self, q: Array, label: str) -> None:
        """A safety-checked (the whole moveJ path), cancellable blocking move."""
        self.check_cancel()
        start = np.asarray(self.robot.joints(), dtype=float)
        verdict = self.path_check(q, q_from=start)
        if not verdict.safe:
            advice = f"; {HOME_ADVICE}" if label == "home" else ""
            raise RobotError(f"refusing to move to {label}: {verdict.reason}{advice}")
        # the live view's label says what the arm does: a move of no length is no "moving"
        moving_label = (f"moving to {label}" if np.max(np.abs(np.asarray(q, dtype=float) - start))
                        > 1e-3 else f"at {label}")
        done = threading.Event()

        def watch() -> None:  # nothing else in this loop: a cancel stops the arm at once
            while not done.wait(0.004):
                if self.cancel.is_set():
                    self.robot.stop()
                    return

        def live() -> None:  # its own thread: a slow camera never delays the cancel
            while not done.wait(LIVE_PERIOD_S):
                self._show_live(moving_label)

        threads = [threading.Thread(target=watch, daemon=True)]
        if self.options.on_frame is not None:
            threads.append(threading.Thread(target=live, daemon=True))
        for th in threads:
            th.start()
        try:
            self.robot.move_joints(q, self.speed, self.accel)
        except RobotError:
            if self.cancel.is_set():
                raise RunCancelledError() from None
            raise
        finally:
            done.set()
            for th in threads:
                th.join()
        self.check_cancel()
        if label == "home" and self.options.on_frame is not None:
            self._show_live("at home")  # no capture follows every move home: the view says so

    # --- live view ----------------------------------------------------------
    def _show_live(self, label: str) -> None:
        """Grab, detect and hand one frame to the live view while the arm moves; a
        camera hiccup here only costs that frame (capture has its own grab)."""
        camera = getattr(self.camera, "camera", self.camera)  # past the fault injector
        if not getattr(camera, "live", True):  # a folder of images: each grab uses one up
            return
        try:
            frame = getattr(camera, "preview", camera.grab)()
            image = frame.image
            scale = min(1.0, LIVE_WIDTH_PX / image.shape[1])
            if scale < 1.0:  # detect at the live view's size: fast enough for >= 5 frames/s
                image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            det = live_detection(image, self.spec)
        except Exception:
            return
        self._send_live(image, det, label, station=False)

    def _send_live(self, image: Array, det: Detection | None, label: str, station: bool) -> None:
        try:
            self.options.on_frame(LiveFrame(annotated_jpeg(image, det, label), label,
                                            0 if det is None else len(det), station))
        except Exception as e:  # the live view never stops a run
            self.emit("log", f"live view: {e}", level="debug")

    # --- capture ------------------------------------------------------------
    def grab_checked(self) -> tuple[Frame | None, str | None]:
        """A frame that passed :func:`check_frame`, or None and why (one retry).

        Raises CameraError after ``camera.max_bad_frames`` unusable frames in a
        row (across poses; stale, black, flat, empty — not saturated ones, whose
        glare depends on the pose): a camera that stopped delivering new
        images ends the run before the arm makes its moves for nothing.
        """
        for attempt in range(2):
            frame = self.camera.grab()
            reason = check_frame(frame, self.last_frame)
            if reason is None:
                self.last_frame = frame
                self.bad_frames = 0
                return frame, None
            if not reason.startswith("frame is saturated"):  # glare depends on the pose
                self.bad_frames += 1
            limit = self.config.camera.max_bad_frames
            if self.bad_frames >= limit:
                raise CameraError(
                    f"{self.bad_frames} unusable frames in a row (camera.max_bad_frames "
                    f"{limit}; last: {reason}): the camera has stopped delivering new images; "
                    "check its cable, trigger and exposure"
                )
            self.emit("log", f"camera: {reason}" + (", retrying" if attempt == 0 else ""),
                      level="warning")
        return None, reason

    def capture(self, label: str) -> Detection | None:
        self.robot.wait_until_steady(timeout_s=self.config.robot.timeout_s,
                                     settle_s=self.config.robot.settle_s)
        T = self.robot.flange_pose()
        q = self.robot.joints()
        det, reason, frame = None, "no frame", None
        if isinstance(self.camera, FaultyCamera):
            self.camera.arm(label)
        for attempt in range(2):
            frame, freason = self.grab_checked()
            if frame is None:
                reason = f"camera: {freason}"
                break
            det, reason = detect_target_with_reason(frame.image, self.spec)
            if det is not None:
                break
            if attempt == 0:
                self.emit("log", f"{label}: {reason}, retrying once", level="warning")
        index = len(self.captured.T_base_flange)
        if frame is not None and self.options.on_frame is not None:
            self._send_live(frame.image, det, label, station=True)
        if frame is not None:
            self.recorder.log_transforms(self._arm_chain(q), t_ns=frame.t_ns)
            self.recorder.log_frame(
                index, frame.image, frame.t_ns, self.intrinsics, T_base_flange=T, joints=q,
                detection=det, reason=None if det is not None else reason, label=label,
                step=self.step,
            )
        self.captured.T_base_flange.append(T)
        self.captured.joints.append(q)
        self.captured.detections.append((det, reason if det is None else ""))
        self.captured.labels.append(label)
        self.captured.t_ns.append(None if frame is None else frame.t_ns)
        if det is None:
            self.emit("detection", f"{label}: skipped ({reason})", level="warning",
                      sample=index, found=False, reason=reason)
        else:
            self.emit("detection", f"{label}: {len(det)} corners", sample=index, found=True,
                      corners=len(det))
        return det

    def _arm_chain(self, q: Array) -> dict:
        """Link frames of the arm at ``q`` (FK of the nominal model) for the 3D view."""
        F = fk_frames(self.model, q)
        out = {}
        for i in range(1, len(F) - 1):
            parent = "base" if i == 1 else ARM_LINKS[i - 2]
            out[(parent, ARM_LINKS[i - 1])] = invert_transform(F[i - 1]) @ F[i]
        return out

    # --- phases -------------------------------------------------------------
    def connect(self) -> None:
        self.set_step("connect", "connecting to the robot and the camera")
        cfg = self.config
        if cfg.sim is not None and cfg.robot.driver == "ur_rtde":
            self.sim = SimController(cfg, log_path=self.out_dir / "sim-controller.log").start()
        self.robot = make_robot(cfg, self.sim, self.speed_scale,
                                 read_only=self.options.mode == "dry_run")
        self.robot.connect()
        self.check_controller()
        self.use_arm_model(arm_model(cfg))
        st = self.robot.state()
        if st.protective_stop or st.emergency_stop:
            raise RobotError(f"the robot is not ready: mode {st.mode}, "
                             f"protective stop {st.protective_stop}, e-stop {st.emergency_stop}")
        self.camera = make_camera(cfg, self.sim, self.robot)
        f = cfg.sim.faults if cfg.sim is not None else None
        if f and (f.black_frame_at_poses or f.stale_frame_at_poses or f.target_hidden_at_poses
                  or f.camera_frozen_from_pose or f.camera_black_from_pose
                  or f.black_frames_at_bootstrap or f.lagging_frame_at_bootstrap):
            self.camera = FaultyCamera(self.camera, f.black_frame_at_poses,
                                       f.stale_frame_at_poses, f.target_hidden_at_poses,
                                       f.camera_frozen_from_pose, f.camera_black_from_pose,
                                       f.black_frames_at_bootstrap, f.lagging_frame_at_bootstrap)
        self.log_identity()

    def log_identity(self) -> None:
        """The arm's and the camera's identity (model, serial number...) into the run log."""
        ident = cell_identity(self.robot, self.camera, self.config)
        rob, cam = ident["robot"], ident["camera"]
        self.emit("identity", f"robot {rob.get('model', rob['configured_model'])} serial "
                  f"{rob.get('serial_number', 'unknown')}; camera {cam['driver']} "
                  f"{cam.get('device', '')}".rstrip(), **ident)

    def use_arm_model(self, arm: ControllerModel) -> None:
        """Take ``arm`` for every FK and IK of the run (checks, bootstrap, plan, the driver's
        own target check) and say so."""
        self.model = arm.model
        if self.robot is not None and hasattr(self.robot, "model"):
            self.robot.model = arm.model
        self.arm_from_controller = arm.from_controller
        level = "info" if arm.from_controller else "warning"
        self.emit("log", f"arm model: {arm.note}", level=level,
                  arm_model={"from_controller": arm.from_controller, "source": arm.model.source,
                             "theta": list(arm.model.theta), "a": list(arm.model.a),
                             "d": list(arm.model.d), "alpha": list(arm.model.alpha)})  # fmt: skip

    def check_controller(self) -> None:
        """Refuse, before anything moves, a controller that ``handeye check`` fails.

        The same items as the check (:func:`service.run.preflight.controller_items`):
        the readiness (the driver already refuses it before taking control; the dry
        run's read-only connection is refused here) and whether ``robot.model`` fits the
        controller's pose. Warnings are logged; failures raise
        :class:`ControllerNotReady`.
        """
        items = controller_items(self.robot, self.config)
        for item in items:
            if item.status == "warn":
                self.emit("log", item.line(), level="warning")
        fails = [i for i in items if i.failed]
        warned = [i.name for i in items if i.status == "warn"]
        self.controller_checks = "warned: " + ", ".join(warned) if warned else "passed"
        if fails:
            from service.robot.controller_state import not_ready_message

            raise ControllerNotReady(not_ready_message(self.config.robot.host, fails))

    def inject_motion_fault(self, pose: int) -> None:
        f = self.config.sim.faults if self.config.sim is not None else None
        if f is None or self.sim is None:
            return
        if f.protective_stop_at_pose == pose:
            self.sim.fault(kind="protective_stop", at_move=1)
        if f.drop_connection_at_pose == pose:
            self.sim.fault(kind="drop_connection", at_move=1, refuse_s=1.0)

    def go_home(self) -> None:
        q = self.robot.joints()
        if np.max(np.abs(q - self.q_home)) > 1e-3:
            self.move(self.q_home, "home")

    def bootstrap(self) -> tuple[Array, Array]:
        """Measure ``X`` and ``Y`` from small motions at home (:mod:`service.run.bootstrap`)."""
        from service.run.bootstrap import measure

        self.set_step("bootstrap", "bootstrap: small rotations and translations at home")
        X, Y, errors = measure(self)
        self.guess_errors = GuessErrors(*errors)
        return X, Y

    def plan(self, X: Array, Y: Array, n_poses: int | None) -> Plan:
        self.set_step("plan", "planning calibration poses")
        self.recorder.log_transforms(self._estimated_frames(X, Y))
        req = plan_request(self.config, X, Y, n_poses=n_poses,
                           speed_scale=self.speed_scale, q_home=self.q_home,
                           guess_errors=self.guess_errors, model=self.model)
        plan = plan_poses(req)
        sig = plan.predicted_sigma
        predicted = predicted_figures(sig, self.config.robot.absolute_accuracy_mm,
                                      self.config.robot.absolute_accuracy_deg)
        extra, said = {}, ""
        if plan.kinematics is not None:
            k = plan.kinematics
            on, off = k.prediction.touch_on, k.prediction.touch_off
            said = (f"; touch error 1-sigma over the task volume {on.rms_mm:.2f} mm RMS with "
                    f"the kinematic model ({off.rms_mm:.2f} mm without)"
                    + (f", the model needs {k.needed_poses} poses" if k.needed_poses else ""))
            extra["kinematics"] = plan_figures(k.to_dict())
        self.emit("step", f"planned {len(plan.poses)} poses; predicted {predicted.line()}{said}",
                  n_poses=len(plan.poses), predicted_sigma=sig,
                  predicted=predicted.to_json_dict(), **extra)
        if self.options.preview_path is not None:
            import cv2

            from planner.preview import render_preview

            cv2.imwrite(str(self.options.preview_path), render_preview(plan, req))
        return plan

    def saved_plan(self, doc: dict) -> tuple[Plan, dict]:
        """Run a saved, re-checked plan exactly: its estimates, its poses; home is captured."""
        self.set_step("plan", f"running the saved plan of {len(doc['poses'])} poses")
        self.X_guess, self.Y_guess = plan_estimates(doc, self.config)
        self.capture("home")
        self.check_plan_estimates(doc)
        return plan_from_document(doc, self.config), doc

    def check_plan_estimates(self, doc: dict) -> None:
        """Refuse a saved plan whose estimates the view at home contradicts.

        The plan's camera keep-out and its views were made for its estimates of the
        camera and the target within its margin (``guess_errors``); the home view
        (PnP) measures them before the first planned move
        (:func:`service.run.planfile.check_estimates_at_home`). Raises
        :class:`PlanFileError` naming the figures; the arm stays at home.
        """
        from solver.pnp import solve_pnp

        det, reason = self.captured.detections[-1]
        if det is None:
            raise PlanFileError(f"plan file: the target is not seen from home ({reason}): the "
                                "plan's estimates cannot be checked; the arm is at home")
        T = self.captured.T_base_flange[-1]
        M = mount_motion(self.config.setup, T)
        C = solve_pnp(det, self.intrinsics, predicted_camera_target(self.X_guess, self.Y_guess,
                                                                      M)).T_camera_target
        check = check_estimates_at_home(self.config.setup, self.X_guess, self.Y_guess,
                                        plan_guess_errors(doc, self.config), T, C)
        data = {"camera_mm": check.camera_mm, "camera_deg": check.camera_deg,
                "allowed_mm": check.allowed_mm, "allowed_deg": check.allowed_deg}
        if not check.ok:
            raise PlanFileError(f"plan file: {check.message()}; the arm is at home: plan again "
                                "for this cell (handeye plan --json, or calibrate without "
                                "--plan-file)")
        self.emit("log", f"plan file: {check.message()}", estimate_check=data)

    def bootstrap_moves(self) -> list[Station]:
        """The bootstrap's stations other than home that it visits: those whose moveJ path
        from the station visited before (home first) passes the path check, as
        :func:`service.run.bootstrap.measure` leaves the others out."""
        from service.run.bootstrap import bootstrap_stations

        p = self.config.plan
        out, q_from = [], self.q_home
        for st in bootstrap_stations(self.model, self.q_home, p.bootstrap_rotation_deg,
                                     p.bootstrap_translation_m)[1:]:
            if self.path_check(st.q, q_from=q_from).safe:
                out.append(st)
                q_from = st.q
        return out

    def approve_first_moves(self, bootstrap: bool) -> None:
        """Ask the operator before the first motion: the move home, the bootstrap's moves.

        The path home is checked first (an unsafe one is refused, nothing asked);
        nothing is asked when the arm stands at home and no bootstrap follows.
        Anything but an approval cancels the run before anything moved, and so
        does an arm that moved (over :data:`MOVED_WHILE_WAITING_RAD`) while the
        operator was asked: the move home approved is no longer the one it would
        make.
        """
        from service.run.approval import first_moves_document, home_move

        q = np.asarray(self.robot.joints(), dtype=float)
        home = home_move(q, self.q_home)
        if not home.at_home:
            verdict = self.path_check(self.q_home, q_from=q)
            if not verdict.safe:
                raise RobotError(f"refusing to move to home: {verdict.reason}; {HOME_ADVICE}")
        stations = [s.q for s in self.bootstrap_moves()] if bootstrap else None
        p = self.config.plan
        doc = first_moves_document(home, stations, self.q_home, p.bootstrap_rotation_deg,
                                   p.bootstrap_translation_m)
        if doc is None:
            self.moves_approved = True  # at home, no bootstrap: nothing moves before the plan
            return
        self.set_step("approval", f"waiting for the operator to approve the first moves: "
                      f"{doc['summary']}", stage=doc["stage"])
        approved = self.options.approve(doc, None)
        self.check_cancel()
        if not approved:
            self.emit("not_approved", f"the {doc['stage']} moves were not approved",
                      stage=doc["stage"], by=approver_of(approved))
            raise RunCancelledError(f"the {doc['stage']} moves were not approved")
        moved = np.asarray(self.robot.joints(), dtype=float) - q
        if np.max(np.abs(moved)) > MOVED_WHILE_WAITING_RAD:
            raise RunCancelledError(
                f"the arm moved by {np.degrees(np.max(np.abs(moved))):.1f} deg (largest joint) "
                f"while the {doc['stage']} moves waited for approval, so they are not the ones "
                "approved; handeye moved nothing: start the run again")
        self.moves_approved = True
        self.emit("approved", f"{doc['stage']} moves approved by {approver_of(approved)}",
                  stage=doc["stage"], by=approver_of(approved))

    def await_approval(self, plan: Plan, plan_json: dict) -> None:
        """Show the plan (its document and contact sheet) and wait for the operator's yes.

        The arm is at home. Anything but an approval cancels the run
        (:class:`RunCancelledError`), the arm staying at home.
        """
        import cv2

        from planner.preview import render_preview
        from service.run.approval import plan_stage_document

        preview = Path(self.options.preview_path or self.out_dir / "plan-preview.png")
        req = plan_request(self.config, self.X_guess, self.Y_guess, n_poses=len(plan.poses),
                           q_home=self.q_home, guess_errors=self.guess_errors, model=self.model)
        cv2.imwrite(str(preview), render_preview(plan, req))
        self.set_step("approval", f"the plan of {len(plan.poses)} poses waits for approval "
                      f"(contact sheet {preview})", stage="plan", preview_path=str(preview),
                      n_poses=len(plan.poses))
        approved = self.options.approve(plan_stage_document(plan_json), preview)
        self.check_cancel()
        if not approved:
            self.emit("not_approved", "the plan was not approved", stage="plan",
                      by=approver_of(approved))
            raise RunCancelledError("the plan was not approved")
        self.emit("approved", f"plan approved by {approver_of(approved)}", stage="plan",
                  by=approver_of(approved), step="capture")

    def _prepared(self):
        c = self.captured
        arm, task = kinematic_inputs(self.config, self.model)
        return prepare(
            self.config.setup, self.spec, self.intrinsics,
            (self.intrinsics.width, self.intrinsics.height), c.T_base_flange, c.detections,
            joints=c.joints, arm=arm, task=task,
        )

    def judge(self, result: dict) -> tuple[bool, list[str]]:
        """Accepted and why, on the statistical 1-sigma (see :mod:`service.run.acceptance`)."""
        verdict = judge_acceptance(result, self.config.acceptance)
        result["acceptance"] = verdict.to_json_dict()
        return verdict.accepted, verdict.why

    def solve_and_judge(self) -> dict:
        self.set_step("solve", "solving")
        prepared = self._prepared()
        res = solve(prepared, solve_options(self.config))
        out = result_json(res, prepared)
        if self.options.mode != "verify":  # a verify is judged by its drift (verify_drift)
            ok, why = self.judge(out)
            out["accepted"] = ok
            out["why"] = why
            out["verdict"] = acceptance_verdict(ok, why)
        out["ros_frames"] = ros_frames_from_config(self.config).to_dict()
        if self.options.mode != "verify":  # a verify's pose measures drift, it is not to paste
            out["formats"] = transform_formats(out)
        x_name, y_name = unknown_names(self.config.setup)
        truth = self.config.truth()
        if truth is not None:
            ex = transform_error(res.X, truth[0])
            ey = transform_error(res.Y, truth[1])
            out["truth_error"] = {
                f"{x_name}_rotation_deg": ex[0], f"{x_name}_translation_mm": ex[1],
                f"{y_name}_rotation_deg": ey[0], f"{y_name}_translation_mm": ey[1],
            }
        self.recorder.log_transforms(self._estimated_frames(res.X, res.Y))
        self.recorder.log_reprojections(self._reprojections(res))
        self.emit("residuals", f"reprojection RMS {out['residuals']['reprojection_rms_px']:.3f} px,"
                  f" camera {measured_figures(out['uncertainty']).line()}",
                  residuals=out["residuals"], uncertainty=out["uncertainty"])
        return out

    def _estimated_frames(self, X: Array, Y: Array) -> dict:
        """The camera and target frames for ``/tf``, under the names the images
        (``frame_id`` ``camera``) and the detections use, so Foxglove's 3D
        panel places the camera; logged from the bootstrap and after the solve."""
        if self.config.setup == "eye_to_hand":
            return {("base", "camera"): X, ("flange", "target"): Y}
        return {("flange", "camera"): X, ("base", "target"): Y}

    def _reprojections(self, res) -> list[FrameReprojection]:
        """Each logged frame's corners as the solution predicts them through the
        reported robot pose (what the per-sample reprojection RMS measures)."""
        c = self.captured
        rejected = {r.index: r.reason for r in res.samples_rejected}
        out = []
        for i, (t_ns, T, (det, _)) in enumerate(
            zip(c.t_ns, c.T_base_flange, c.detections, strict=True)
        ):
            if t_ns is None:
                continue
            rep = None
            if det is not None:
                C = predicted_camera_target(res.X, res.Y, mount_motion(self.config.setup, T))
                rep = project_points(det.points_target_m, C, res.intrinsics)
            out.append(FrameReprojection(t_ns, det, rep, rejected.get(i)))
        return out

    def emit_result(self, out: dict) -> None:
        """The ``result`` event: the acceptance of a calibration, the drift of a verify."""
        verdict = out.get("verdict") or {}
        if verdict.get("kind") == "drift":
            self.emit("result", verdict["summary"], verdict=verdict)
            return
        self.emit("result", "accepted" if out["accepted"] else
                  "not accepted: " + "; ".join(out["why"]), accepted=out["accepted"],
                  verdict=verdict)

    def verify_drift(self, out: dict) -> None:
        ref = self.options.reference
        v = self.config.api.verify
        if not ref:
            out["verdict"] = drift_verdict(None, None, v.drift_threshold_mm,
                                           v.drift_threshold_deg)
            return
        x_name, _ = unknown_names(self.config.setup)
        dr, dt = transform_error(np.asarray(out[x_name]), np.asarray(ref[x_name]))
        out["verdict"] = drift_verdict(dt, dr, v.drift_threshold_mm, v.drift_threshold_deg)
        out["drift"] = {"translation_mm": dt, "rotation_deg": dr,
                        "exceeded": not out["verdict"]["within_limits"]}
        self.emit("residuals", f"drift of the active transform: {dt:.3f} mm, {dr:.4f} deg",
                  drift=out["drift"])

    def _start_live_view(self) -> None:
        live = self.config.output.live
        if not live.enabled:
            return
        try:
            server = self.recorder.serve_live(live.host, live.port)
        except Exception as e:  # a taken port costs the live view, not the run
            self.emit("log", f"live view not started on {live.host}:{live.port}: {e}",
                      level="warning")
            return
        url = f"ws://{live.host}:{server.port}"
        self.emit("live_view", f"live view for Foxglove at {url}", url=url)

    # --- the whole run ------------------------------------------------------
    def run(self) -> RunOutcome:
        opts = self.options
        self.out_dir = Path(opts.out_dir or self.config.output.dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        started = datetime.now(UTC)
        stamp = started.strftime("%Y%m%dT%H%M%S_%fZ")
        mcap_path = self.out_dir / f"run-{stamp}-{opts.mode}.mcap"
        self.recorder = RunRecorder(
            mcap_path, config_text=self.config_text, software_version=VERSION,
            metadata={"mode": opts.mode, "setup": self.config.setup,
                      "robot_model": self.config.robot.model, "run_id": mcap_path.stem,
                      "started_utc": started.isoformat(timespec="milliseconds")},
        )
        plan_json = None
        self._start_live_view()
        try:
            saved = None
            if opts.plan_file is not None:
                self.step = "plan file"
                saved = recheck_plan(opts.plan_file, self.config, where="plan file")
            self.connect()
            if opts.mode == "dry_run":
                return self.dry_run(mcap_path)
            if opts.approve is not None:
                self.approve_first_moves(bootstrap=saved is None and not (
                    opts.mode == "verify" and opts.reference))
            self.go_home()
            if saved is not None:
                plan, plan_json = self.saved_plan(opts.plan_file)
            elif opts.mode == "verify" and opts.reference:
                x_name, y_name = unknown_names(self.config.setup)
                X, Y = np.asarray(opts.reference[x_name]), np.asarray(opts.reference[y_name])
                self.guess_errors = GuessErrors(BOOTSTRAP_FLOOR_DEG, BOOTSTRAP_FLOOR_M,
                                                BOOTSTRAP_FLOOR_DEG, BOOTSTRAP_FLOOR_M)
                self.move(self.q_home, "home")
                self.capture("home")
            else:
                X, Y = self.bootstrap()
            if saved is None:
                self.X_guess, self.Y_guess = X, Y
                n = opts.n_poses or (self.config.api.verify.n_poses if opts.mode == "verify"
                                     else None)
                plan = self.plan(X, Y, n)
                plan_json = plan_document(plan, self.config, X, Y,
                                          "reference" if opts.reference else "bootstrap",
                                          self.guess_errors)
            if opts.approve is not None:
                self.await_approval(plan, plan_json)
            for k, pose in enumerate(plan.poses):
                self.step = "capture"
                self.emit("pose", f"pose {k + 1} of {len(plan.poses)}", pose=k + 1,
                          n_poses=len(plan.poses))
                self.inject_motion_fault(k + 1)
                self.move(pose.joints, f"pose {k + 1}")
                self.capture(f"pose {k + 1}")
            out = self.solve_and_judge()
            if opts.mode == "verify":
                self.verify_drift(out)
            self.set_step("home", "returning home")
            self.move(self.q_home, "home")
            out["mcap_path"] = str(mcap_path)
            out["plan"] = result_plan_block(plan_json)
            out["sigma"] = sigma_block(out["uncertainty"], plan.predicted_sigma)
            self.recorder.log_result(out)
            self.emit_result(out)
            return RunOutcome("succeeded", out, str(mcap_path), None, plan_json)
        except RunCancelledError as e:
            self._stop_robot()
            arm = self.where_the_arm_is()
            cause = cancel_cause(self.cancel) or str(e) or "cancelled by the operator"
            why = f"{cause}, at the {self.step} step; {arm}"
            self.emit("error", f"{why}; {len(self.captured.T_base_flange)} frames kept",
                      level="warning", state="cancelled", **self._arm_at())
            return RunOutcome("cancelled", None, str(mcap_path), why, plan_json,
                              frames=len(self.captured.T_base_flange), arm=arm)
        except ControllerNotReady as e:
            return self._fail(f"{self.step}: {e}; nothing moved", mcap_path, plan_json, "fault")
        except ProtectiveStop as e:
            msg = f"protective stop during {self.step}: {e}; the arm is stopped, clear the " \
                  f"stop on the pendant before the next run"
            return self._fail(msg, mcap_path, plan_json, "fault")
        except (RobotError, CameraError, CalibrationError, SimCellError, RecordingError) as e:
            self._stop_robot()
            msg = f"{self.step}: {e}"
            return self._fail(f"{msg}; {self.end_in_safe_state()}", mcap_path, plan_json, "fault")
        except (PlanningError, ValueError) as e:
            self._stop_robot()
            msg = f"{self.step}: {e}"
            return self._fail(f"{msg}; {self.end_in_safe_state()}", mcap_path, plan_json, "input")
        except Exception as e:  # noqa: BLE001 - a run must end with a state, whatever broke
            self._stop_robot()
            msg = f"{self.step}: unexpected {type(e).__name__}: {e}"
            return self._fail(f"{msg}; {self.end_in_safe_state()}", mcap_path, plan_json,
                              "internal")
        finally:
            self._close()

    def home_checks(self) -> tuple[dict, list[str]]:
        """A dry run's checks at home, moving nothing: ``(checks, warnings)``.

        ``checks``: ``at_home`` (within 1e-2 rad per joint), then
        ``path_home_safe`` when away from home, or ``target_visible_at_home``
        (one frame captured) when there; ``home_inside_envelope``. The warnings
        say what the run would do first. Raises RobotError when home itself
        violates the envelope.
        """
        checks: dict = {}
        warnings: list[str] = []
        q = self.robot.joints()
        if np.max(np.abs(q - self.q_home)) > 1e-2:
            checks["at_home"] = False
            warnings.append("the arm is not at the home pose; the run would move it home first")
            verdict = self.path_check(self.q_home)
            checks["path_home_safe"] = verdict.safe
            if not verdict.safe:
                warnings.append(f"the path home is not safe: {verdict.reason}; {HOME_ADVICE}")
        else:
            checks["at_home"] = True
            self.capture("home")
            checks["target_visible_at_home"] = self.captured.detections[-1][0] is not None
        reason = self._static_check(self.q_home)
        checks["home_inside_envelope"] = reason is None
        if reason:
            raise RobotError(f"the home pose violates the envelope: {reason}")
        return checks, warnings

    def dry_run(self, mcap_path: Path) -> RunOutcome:
        self.set_step("check", "checking the cell without moving the arm")
        st = self.robot.state()
        checks = {"robot_connected": st.connected, "robot_mode": st.mode,
                  "protective_stop": st.protective_stop, "controller": self.controller_checks}
        at_home, warnings = self.home_checks()
        checks.update(at_home)
        for w in warnings:
            self.emit("log", w, level="warning")
        self._dry_run_refusals(checks)
        if self.X_guess is None or self.Y_guess is None:
            self.emit("log", "no guess in the config: the plan is made after the bootstrap "
                      "measures the camera; review it with `handeye calibrate --confirm`")
            self.emit("result", "dry run complete: nothing moved", checks=checks)
            return RunOutcome("succeeded", {"dry_run": True, "checks": checks, "plan": None,
                                            "mcap_path": str(mcap_path)}, str(mcap_path), None)
        plan = self.plan(self.X_guess, self.Y_guess, self.options.n_poses)
        plan_json = plan_document(plan, self.config, self.X_guess, self.Y_guess, "guess")
        self.emit("result", "dry run complete: nothing moved", checks=checks)
        return RunOutcome("succeeded", {"dry_run": True, "checks": checks, "plan": plan_json,
                                        "mcap_path": str(mcap_path)},
                          str(mcap_path), None, plan_json)

    def _dry_run_refusals(self, checks: dict) -> None:
        """Fail the dry run where the run would fail before its first planned move: a
        path home the run refuses, a target it does not see from home (the bootstrap and
        a plan file start from that view). The controller's items were applied at
        connect (:meth:`check_controller`)."""
        if checks.get("path_home_safe") is False:
            raise RobotError(f"the run would refuse to move home: the path is not safe "
                             f"({self.path_check(self.q_home).reason}); {HOME_ADVICE}")
        if checks.get("target_visible_at_home") is False:
            reason = self.captured.detections[-1][1]
            raise CalibrationError(f"the run would stop: the target is not seen from home "
                                   f"({reason}); check the home pose (handeye teach), the "
                                   "target mounting and the light")

    def _fail(self, msg: str, mcap_path: Path, plan_json: dict | None,
              failure: Literal["input", "fault", "internal"] = "internal") -> RunOutcome:
        self.emit("error", msg, level="error", state="failed", failure=failure,
                  **self._arm_at())
        return RunOutcome("failed", None, str(mcap_path), msg, plan_json, failure,
                          len(self.captured.T_base_flange))

    def end_in_safe_state(self) -> str:
        """After a failure: return home when that path is safe, else stay stopped.

        A confirmed run whose first moves were not approved yet moves nothing.

        See :mod:`service.run.safestate`; returns the one-line outcome, also
        emitted as a ``safe_state`` event with the joints the arm ends at.
        """
        if self.robot is None or self.options.mode == "dry_run":
            return "the arm was not moved"
        if not self.moves_approved:
            return "the arm was not moved (its first moves were not approved)"
        state = q = verdict = None
        with contextlib.suppress(Exception):
            state = self.robot.state()
            q = np.asarray(self.robot.joints(), dtype=float)
            verdict = self.path_check(self.q_home, q_from=q)
        decision = decide_safe_state(state, q, self.q_home, verdict)
        why = decision.why
        if decision.action == "return_home":
            try:
                self.move(self.q_home, "home")
            except (RobotError, RunCancelledError) as e:
                self._stop_robot()
                why = f"the arm is stopped where it is (the return home failed: {e or 'cancelled'})"
        end_q = None
        with contextlib.suppress(Exception):
            end_q = [float(v) for v in self.robot.joints()]
        self.emit("safe_state", why, level="warning", action=decision.action, joints=end_q)
        return why

    def _arm_at(self) -> dict:
        """Where the arm stands now, for the run's last event: ``{"joints": [rad],
        "tcp_pose": UR [x, y, z, rx, ry, rz] of the flange [m, rad]}``. Read from the
        state, which never waits for a reconnect: without a connection only the last
        known joints (``joints_last_known``), or nothing."""
        if self.robot is None:
            return {}
        out: dict = {}
        with contextlib.suppress(Exception):
            st = self.robot.state()
            if st.q is not None:
                out["joints"] = [float(v) for v in st.q]
            if not st.connected:
                return {"joints_last_known": True, **out} if out else {}
            out["tcp_pose"] = [float(v) for v in transform_to_pose(self.robot.flange_pose())]
        return out

    def where_the_arm_is(self) -> str:
        """Where a stopped run leaves the arm, in the operator's words (for a cancel)."""
        if self.robot is None:
            return "the arm was not moved (the robot was not connected)"
        if not self.moves_approved:  # a confirmed run asked before its first motion
            return "nothing moved, the arm is where it was"
        idle = self.step in ("approval", "plan")  # the run left the arm at home; no move since
        head = "nothing moved after the bootstrap" if self.options.mode == "calibrate" else (
            "nothing moved after the arm went home")
        if idle and (cancel_cause(self.cancel) or "").startswith(SERVICE_STOPPED):
            # the stop of the service ends the robot's worker process too: no read-back
            return f"{head}, which ended at home (not read back: the service is stopping)"
        try:  # read back even when the run did not move it: the pendant may have
            q = np.asarray(self.robot.joints(), dtype=float)
        except Exception:  # noqa: BLE001 - a robot that does not answer any more
            if idle:
                return f"{head}, which ended at home; where the arm stands now is unknown " \
                       "(the robot does not answer)"
            return "the arm was stopped; where it stands is unknown (the robot does not answer)"
        at_home = bool(np.max(np.abs(q - self.q_home)) <= 1e-2)
        if idle:
            return f"{head}, the arm is at home" if at_home else (
                f"{head}, but the arm stands away from home (moved outside the run?); the next "
                "run moves it home first, on a checked path")
        if at_home:
            return "the arm was stopped at home"
        return "the arm was stopped where it stood, away from home (the next run moves it home " \
               "first, on a checked path)"

    def _stop_robot(self) -> None:
        if self.robot is not None:
            with contextlib.suppress(RobotError):
                self.robot.stop()

    def _close(self) -> None:
        for closer in (
            lambda: self.camera and self.camera.close(),
            lambda: self.robot and self.robot.close(),
            lambda: self.sim and self.sim.stop(),
            lambda: self.recorder and self.recorder.close(),
        ):
            with contextlib.suppress(Exception):
                closer()


def run_calibration(
    config: CellConfig,
    config_text: str,
    options: RunOptions,
    on_event: EventSink,
    cancel: threading.Event,
) -> RunOutcome:
    """Run a whole calibration (or a verify / dry run) on the configured cell.

    Blocking; meant for a worker thread. ``cancel.set()`` stops the arm within
    one control cycle and ends the run ``cancelled`` with every captured frame
    kept in the MCAP log.
    """
    return _Run(config, config_text, options, on_event, cancel).run()

