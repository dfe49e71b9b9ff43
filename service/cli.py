"""The ``handeye`` command line.

User errors (bad config, dataset, log or cell state) print one line naming
the file, key or sample and exit 2; nothing prints a traceback for them.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import sys
import threading
from pathlib import Path

import numpy as np

from service.exitcodes import ExitCode, for_run, help_epilog

EXIT_USER_ERROR = ExitCode.INPUT_ERROR
EXIT_CANCELLED = ExitCode.CANCELLED


class UserError(Exception):
    """An error whose message is the whole story for the user."""


#: Where the errors whose message is the whole story for the user are defined.
_USER_ERROR_CLASSES = (
    ("service.config", "ConfigError"), ("service.dataset", "DatasetError"),
    ("solver.problem", "CalibrationError"), ("planner.plan", "PlanningError"),
    ("service.log.logreader", "LogError"), ("service.log.report", "ReportError"),
    ("service.robot.base", "RobotError"), ("service.camera.base", "CameraError"),
    ("service.run.simcell", "SimCellError"), ("service.run.planfile", "PlanFileError"),
    ("service.correct", "CorrectError"), ("service.log.archive", "ArchiveError"),
)


def _user_errors() -> tuple[type[BaseException], ...]:
    """The user errors among the modules this command imported: the error being handled is
    an instance of a class whose module is imported, and importing the others (the report's
    plotting, the archive's S3 client) made every error exit about a second slower."""
    loaded = (getattr(sys.modules[module], name) for module, name in _USER_ERROR_CLASSES
              if module in sys.modules)
    return (UserError, *loaded, FileNotFoundError)


def _dump(obj: dict) -> str:
    def default(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        raise TypeError(type(o).__name__)

    return json.dumps(obj, indent=2, default=default, allow_nan=True)


def _progress(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="img", file=sys.stderr, disable=not enabled,
                leave=False)


# --- solve ------------------------------------------------------------------
INTRINSICS_CHOICES: dict[str, bool | str] = {"keep": False, "refine": True, "auto": "auto"}
ROBOT_PRIOR_CHOICES: dict[str, dict] = {
    "auto": {"robot_prior": "auto"},
    "estimated": {"robot_prior": "estimated"},
    "exact": {"model_robot_noise": False},
}


def _speed_scale(text: str) -> float:
    """An argparse type: a speed scale in (0, 1]."""
    from planner.motion import check_speed_scale

    try:
        return check_speed_scale(float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be a fraction of full speed in (0, 1], got {text!r}"
        ) from None


def _non_negative(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not np.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _repeatability(args: argparse.Namespace, ds) -> float:
    """``--robot-repeatability-mm``, else the dataset's ``robot.pose_repeatability_mm``, else 0."""
    if args.robot_repeatability_mm is not None:
        return float(args.robot_repeatability_mm)
    return float(ds.robot_repeatability_mm or 0.0)


def _dataset_arm(ds):
    """The controller's kinematics of a dataset's ``robot.model`` (a UR arm), with its
    payload: the DH values of ``robot.kinematics`` when the dataset carries them (a
    run's export: the controller's calibrated kinematics), else the nominal model;
    None when the model is not given or not a UR arm."""
    from planner.kinematic_correction import arm_geometry
    from planner.models import MODELS, calibrated_model, get_model

    if not ds.robot_model or str(ds.robot_model).strip().lower() not in MODELS:
        return None
    model = get_model(ds.robot_model)
    k = ds.robot_kinematics
    if k is not None:
        model = calibrated_model(model, k["theta_rad"], k["a_m"], k["d_m"], k["alpha_rad"],
                                 source=k["source"])
    return arm_geometry(model, ds.payload_kg, ds.payload_cog_m)


def cmd_solve(args: argparse.Namespace) -> int:
    from service.dataset import load_dataset, load_images
    from service.run.pipeline import (
        check_data,
        check_solved,
        detect_all,
        mark_plausibility,
        prepare,
        result_json,
        solve,
    )
    from solver.calibrate import SolveOptions
    from solver.plausibility import check_tcp_units

    formats = _formats(args)
    ds = load_dataset(args.dataset)
    _refuse(ds.path, check_tcp_units(np.array([s.tcp_pose for s in ds.samples])))
    images = load_images(ds)
    h, w = images[0].shape[:2]
    with _progress(len(images), "detecting", sys.stderr.isatty()) as bar:
        dets = detect_all(images, ds.target, progress=lambda k, n: bar.update(1))
    prepared = prepare(
        ds.setup, ds.target, ds.intrinsics, (ds.width or w, ds.height or h),
        [s.T_base_flange for s in ds.samples], dets, joints=[s.joints for s in ds.samples],
        arm=_dataset_arm(ds), task=ds.task,
    )
    data = check_data(prepared)
    _refuse(ds.path, data.findings)
    kinematics = args.kinematics or ds.solve_kinematics or "auto"
    result = solve(prepared, SolveOptions(refine_intrinsics=INTRINSICS_CHOICES[args.intrinsics],
                                          robot_accuracy_mm=args.robot_accuracy_mm,
                                          robot_accuracy_deg=args.robot_accuracy_deg,
                                          robot_repeatability_mm=_repeatability(args, ds),
                                          kinematics=kinematics,
                                          **ROBOT_PRIOR_CHOICES[args.robot_prior]))
    if result.kinematics is not None:
        print(f"handeye: kinematics ({kinematics}): {result.kinematics['reason']}",
              file=sys.stderr)
    out = result_json(result, prepared)
    out["ros_frames"] = _ros_frames(args).to_dict()
    mark_plausibility(out, check_solved(out, data))
    if args.json:
        print(_dump(out))
    else:
        print(_summary(out, title=f"handeye solve {ds.path.parent}"))
    if args.export_dir:
        import hashlib

        _export(out, args.export_dir, force=False, config_sha256=None, source={
            "dataset": str(ds.path),
            "dataset_sha256": hashlib.sha256(ds.path.read_bytes()).hexdigest()},
            note_stream=sys.stderr if args.json else sys.stdout, formats=formats,
            origin=str(ds.path))
    return ExitCode.NOT_ACCEPTED if out.get("accepted") is False else ExitCode.SUCCESS


def _export(result: dict, folder: str, *, force: bool, config_sha256: str | None,
            source: dict, note_stream=None, formats: tuple[str, ...] | None = None,
            origin: str = "the result") -> bool:
    """Write the exports of a result (not of a NOT ACCEPTED one unless forced); a result
    that was not accepted is said so on ``note_stream`` (stdout; stderr beside --json)."""
    from datetime import UTC, datetime

    from service.formats import ExportError, verdict_note, write_exports

    if result.get("accepted") is False and not force:
        print(f"handeye: no exports written: the result is NOT ACCEPTED "
              f"({'; '.join(result.get('why') or [])})", file=sys.stderr)
        return False
    created = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    try:
        paths = write_exports(result, folder, created_utc=created, config_sha256=config_sha256,
                              source=source, formats=formats)
    except ExportError as e:
        raise UserError(f"{origin}: {e}") from None
    print("exports: " + ", ".join(str(p) for p in paths.values()), file=sys.stderr)
    verdict = verdict_note(result)
    if verdict:
        print(f"handeye: the exports are marked {verdict}", file=note_stream or sys.stdout)
    return True


def cmd_correct(args: argparse.Namespace) -> int:
    from service.correct import command_poses, flange_pose, read_poses_file

    if args.joints is not None:
        out = flange_pose(args.result, np.array(args.joints))
    elif args.pose is not None:
        out = command_poses(args.result, np.array([args.pose]), "--pose")
    else:
        out = command_poses(args.result, read_poses_file(args.poses_file), args.poses_file)
    print(_dump(out) if args.json else "\n".join(
        " ".join(f"{v:.6f}" for v in pose) for pose in out.get("command_poses",
                                                               [out.get("flange_pose")])))
    return ExitCode.SUCCESS


def _add_correct_parser(sub) -> None:
    s = sub.add_parser("correct", help="poses to command so the physical flange reaches wanted "
                                       "poses, through a result's corrected arm")
    s.add_argument("result", help="a result JSON with a kinematics block (handeye solve --json)")
    g = s.add_mutually_exclusive_group(required=True)
    g.add_argument("--poses-file", metavar="F",
                   help="wanted physical flange poses, one UR pose x y z rx ry rz per line")
    g.add_argument("--pose", nargs=6, type=float, metavar="V",
                   help="one wanted physical flange pose x y z rx ry rz [m, rad]")
    g.add_argument("--joints", nargs=6, type=float, metavar="Q",
                   help="joints q1..q6 [rad]: print the physical flange pose predicted there")
    s.add_argument("--json", action="store_true",
                   help='print {"command_poses": [...]} or {"flange_pose": [...]}')
    s.set_defaults(func=cmd_correct)


def cmd_export_result(args: argparse.Namespace) -> int:
    """Exports of a result JSON file or of a run log's result."""
    import hashlib

    from service.formats import ros_frames_from_config, ros_frames_of

    formats = _formats(args)
    path = Path(args.result)
    config_sha = None
    base_frames = None
    if path.suffix == ".mcap":
        from service.config import parse_config
        from service.log.logreader import read_run

        log = read_run(path)
        if not log.result:
            raise UserError(f"{path}: the run logged no result (it did not finish the solve)")
        result = log.result
        if log.config_text:
            config_sha = hashlib.sha256(log.config_text.encode()).hexdigest()
            import yaml

            try:
                base_frames = ros_frames_from_config(
                    parse_config(yaml.safe_load(log.config_text), source=f"{path}: config.yaml"))
            except Exception:  # noqa: BLE001 - an old or foreign config: its stored names
                base_frames = None
    else:
        try:
            result = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise UserError(f"{path}: not a result JSON: {e.msg} at line {e.lineno}") from None
    if not isinstance(result, dict) or "setup" not in result:
        raise UserError(f"{path}: setup: not a handeye result (expected the JSON of "
                        "handeye solve --json or handeye calibrate --json)")
    from solver.problem import unknown_names

    try:
        x_name, y_name = unknown_names(result["setup"])
    except ValueError as e:
        raise UserError(f"{path}: setup: {e}") from None
    from solver.transforms import is_rigid_transform

    for key in (x_name, y_name):
        if key not in result:
            raise UserError(f"{path}: {key}: required key is missing")
        try:
            rigid = is_rigid_transform(np.asarray(result[key], dtype=float), tol=1e-5)
        except (TypeError, ValueError):
            rigid = False
        if not rigid:
            raise UserError(f"{path}: {key}: expected a 4x4 rigid transform")
    result["ros_frames"] = _ros_frames(args, base_frames or ros_frames_of(result)).to_dict()
    source = {"result": str(path), "result_sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    ok = _export(result, args.export_dir, force=args.force, config_sha256=config_sha,
                 source=source, formats=formats, origin=str(path))
    return ExitCode.SUCCESS if ok else ExitCode.NOT_ACCEPTED


def _add_formats_flag(p: argparse.ArgumentParser) -> None:
    from service.formats import EXPORT_FILES

    p.add_argument("--formats", metavar="LIST", default=None,
                   help="the exports to write, comma-separated: " + ", ".join(EXPORT_FILES)
                        + " or all (default: the camera pose's four, and ur_kinematics_yaml "
                          "when the result has a kinematics estimate; asking for it without "
                          "one is an error)")


def _formats(args: argparse.Namespace) -> tuple[str, ...] | None:
    from service.formats import ExportError, parse_formats

    text = getattr(args, "formats", None)
    if text is None:
        return None
    try:
        return parse_formats(text)
    except ExportError as e:
        raise UserError(str(e)) from None


def _add_ros_frame_flags(p: argparse.ArgumentParser) -> None:
    from service.formats import RosFrames

    d = RosFrames()
    g = p.add_argument_group("ROS frame names (ur_description's by default; a config's "
                             "output.ros_*_frame)")
    for key, what in (("base", "the robot base: UR's Base frame"),
                      ("flange", "the tool flange without TCP"),
                      ("camera", "the camera's optical frame (z forward, x right, y down)"),
                      ("target", "the calibration target")):
        g.add_argument(f"--ros-{key}-frame", metavar="NAME", default=None,
                       help=f"{what} (default: {getattr(d, key)})")


def _ros_frames(args: argparse.Namespace, base=None):
    """The ROS frame names: the flags given over ``base`` (default: ur_description's)."""
    from dataclasses import replace

    from service.formats import RosFrames

    frames = base or RosFrames()
    given = {k: getattr(args, f"ros_{k}_frame", None) for k in ("base", "flange", "camera",
                                                               "target")}
    return replace(frames, **{k: v for k, v in given.items() if v})


def _refuse(path: Path, findings: list) -> None:
    """Raise the first ``error`` finding as a one-line UserError naming the file."""
    from solver.plausibility import first_error

    bad = first_error(findings)
    if bad is not None:
        raise UserError(f"{path}: {bad.message}")


def _summary(out: dict, title: str) -> str:
    from service.formats import format_matrix, result_pose_formats

    lines = [title, f"setup: {out['setup']}"]
    f = result_pose_formats(out)
    for key, label in (("camera", "camera"), ("target", "target")):
        p = f[key]
        lines.append(f"T_{p['parent_frame']}_{p['child_frame']} (4x4, m):")
        lines.append(format_matrix(p["matrix"]))
        lines.append(f"  UR pose [x,y,z m, rx,ry,rz rad]: {p['ur_pose_polyscope']}")
        if label == "camera":
            lines.append(f"  ROS: {p['ros_static_transform_publisher']}")
    u, r = out["uncertainty"], out["residuals"]
    lines += _uncertainty_lines(u, (out.get("sigma") or {}).get("predicted"))
    lines.append(
        f"residuals: reprojection RMS {r['reprojection_rms_px']:.3f} px, AX=ZB "
        f"{r['rotation_rms_deg']:.4f} deg / {r['translation_rms_mm']:.3f} mm RMS"
    )
    from service.touch_error import touch_error_lines

    lines += touch_error_lines(out.get("touch_error"))
    lines.append(f"samples used: {len(out['samples_used'])} {out['samples_used']}")
    for rej in out["samples_rejected"]:
        lines.append(f"  sample {rej['index']} rejected: {rej['reason']}")
    if out["camera"].get("estimated"):
        lines.append(f"intrinsics estimated from the images "
                     f"(RMS {out['camera'].get('calibration_rms_px', float('nan')):.3f} px)")
    if "accepted" in out:
        lines.append(("ACCEPTED" if out["accepted"] else "NOT ACCEPTED") + ": "
                     + "; ".join(out["why"]))
    if "truth_error" in out:
        te = ", ".join(f"{k} {v:.4f}" for k, v in out["truth_error"].items())
        lines.append(f"error against the simulated truth: {te}")
    if "drift" in out:
        d = out["drift"]
        lines.append(f"drift of the active transform: {d['translation_mm']:.3f} mm, "
                     f"{d['rotation_deg']:.4f} deg" + (" (EXCEEDED)" if d["exceeded"] else ""))
    if out.get("mcap_path"):
        lines.append(f"log: {out['mcap_path']}")
    return "\n".join(lines)


def _uncertainty_lines(u: dict, predicted: dict | None = None) -> list[str]:
    """The camera's statistical 1-sigma (the headline, what acceptance judges and what the
    plan predicts) with the figure including the arm's declared accuracy beside it, then the
    target's; the plan's prediction on the same basis when ``predicted`` (``result.sigma``'s)
    is given. See :mod:`service.uncertainty_basis`."""
    from service.uncertainty_basis import STATISTICAL_LABEL, measured_figures

    lines = [f"camera uncertainty: {measured_figures(u).line()}"]
    if predicted:
        stat, arm = predicted["statistical"], predicted["including_robot_accuracy"]
        lines.append(
            f"  the plan predicted: {STATISTICAL_LABEL} {stat['translation_mm_1sigma']:.3f} mm, "
            f"{stat['rotation_deg_1sigma']:.4f} deg; including the arm's declared accuracy "
            f"{arm['translation_mm_1sigma']:.3f} mm, {arm['rotation_deg_1sigma']:.4f} deg"
        )
    stat = u.get("statistical") or u
    lines.append(f"target uncertainty: {STATISTICAL_LABEL} "
                 f"{stat['target_translation_mm_1sigma']:.3f} mm, "
                 f"{stat['target_rotation_deg_1sigma']:.4f} deg")
    return lines


# --- plan -------------------------------------------------------------------
def cmd_plan(args: argparse.Namespace) -> int:
    import cv2

    from planner.plan import plan_poses
    from planner.preview import render_preview
    from service.config import load_config
    from service.run.cell import plan_request

    cfg = load_config(args.config)
    X, Y = cfg.guesses()
    if X is None or Y is None:
        raise UserError(f"{args.config}: guess: `handeye plan` plans from the config's guess, "
                        "which is not given; `handeye calibrate --confirm` measures the camera "
                        "first and shows the plan it will run")
    req = plan_request(cfg, X, Y, n_poses=args.n_poses)
    plan = plan_poses(req)
    if args.preview and not cv2.imwrite(str(args.preview), render_preview(plan, req)):
        raise UserError(f"{args.preview}: cannot write the preview image")
    if args.json:
        from service.run.planfile import plan_document

        print(_dump(plan_document(plan, cfg, X, Y, "guess")))
        return 0
    print(_plan_table(plan.to_json_dict(), _arm_accuracy(cfg)))
    for note in plan.notes:
        print(f"note: {note}")
    if args.preview:
        print(f"preview: {args.preview}")
    return 0


def _plan_table(pj: dict, arm_accuracy: tuple[float, float] = (0.0, 0.0)) -> str:
    """The plan's poses and its predicted 1-sigma, on the basis the result reports
    (``arm_accuracy``: the arm's declared accuracy [mm, deg])."""
    from service.uncertainty_basis import predicted_figures

    lines = [f"{'#':>3}  {'joints [deg]':<52} {'distance m':>10} {'tilt deg':>8}"]
    for k, p in enumerate(pj["poses"]):
        q = " ".join(f"{np.degrees(v):7.1f}" for v in p["joints"])
        lines.append(f"{k + 1:>3}  {q:<52} {p['distance_m']:>10.3f} {p['tilt_deg']:>8.1f}")
    predicted = predicted_figures(pj["predicted_sigma"], *arm_accuracy)
    lines.append(f"predicted camera uncertainty: {predicted.line()}")
    if "candidates_feasible" in pj:
        lines.append(f"selected from {pj['candidates_feasible']} feasible of "
                     f"{pj['candidates_considered']} sampled candidate poses")
    if pj.get("kinematics"):
        lines += _kinematics_lines(pj["kinematics"], pj.get("travel_time_s"))
    elif pj.get("travel_time_s") is not None:
        lines.append(f"moveJ travel (estimate): {pj['travel_time_s']:.1f} s")
    return "\n".join(lines)


def _kinematics_lines(k: dict, travel_s: float | None) -> list[str]:
    """What a plan made for the kinematic error model predicts (``Plan.kinematics``)."""
    from planner.kinematic_plan import plan_figures
    from service.touch_error import planned_touch_error_lines

    ratios = [v["ratio"] for v in k["parameters"].values()]
    lines = [f"kinematic error model: {len(ratios)} parameters estimated, {len(k['held'])} "
             "held by the solve's rule (see --json: kinematics.held)"]
    if ratios:
        worst = max(k["parameters"], key=lambda n: k["parameters"][n]["ratio"])
        lines.append(f"  predicted parameter 1-sigma: {np.median(ratios):.2f} of the prior "
                     f"(median), worst {worst} {k['parameters'][worst]['ratio']:.2f}")
    lines += ["  " + ln for ln in planned_touch_error_lines(plan_figures(k))]
    if travel_s is not None:
        lines.append(f"moveJ travel (estimate): {travel_s:.1f} s, "
                     f"{k['travel_ratio']:.2f}x the model-off plan's "
                     f"{k['travel_time_model_off_s']:.1f} s for the same pose count")
    return lines


# --- calibrate --------------------------------------------------------------
def cmd_calibrate(args: argparse.Namespace) -> int:
    from service.api.stores import check_archive
    from service.config import check_output, config_text, load_config
    from service.run.runner import RunOptions, run_calibration

    cfg = load_config(args.config)
    check_output(cfg, args.config, args.out)
    archive_warning = check_archive(cfg, args.config, reachable=False)
    if archive_warning:  # the store is down: the run goes on, its upload is tried at its end
        print(f"handeye: warning: {archive_warning}", file=sys.stderr, flush=True)
    opts = RunOptions(
        mode="dry_run" if args.dry_run else "calibrate", n_poses=args.n_poses,
        speed_scale=args.speed_scale, out_dir=Path(args.out) if args.out else None,
        preview_path=Path(args.preview) if args.preview else None,
    )
    _operator_options(args, cfg, opts)
    show = not args.json
    bar_state: dict = {}

    def on_event(ev) -> None:
        if not show:
            print(f"[{ev.kind}] {ev.message}", file=sys.stderr)
            return
        from tqdm import tqdm

        bar = bar_state.get("bar")
        if ev.kind == "pose":
            if bar is None:
                bar = bar_state["bar"] = tqdm(total=ev.data["n_poses"], desc="capturing",
                                              unit="pose", file=sys.stderr)
            bar.set_postfix_str(ev.message)
            bar.update(1)
            return
        if ev.kind == "step" and ev.data.get("step") == "solve" and bar is not None:
            bar.close()
            bar_state["bar"] = None
        text = f"{ev.kind:>9}: {ev.message}"
        if bar is not None:
            bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr)

    cancel = threading.Event()
    with _ctrl_c_cancels(cancel):
        outcome = run_calibration(cfg, config_text(args.config), opts, on_event, cancel)
    if bar_state.get("bar") is not None:
        bar_state["bar"].close()
    archived = _archive_run_log(cfg, outcome.mcap_path)
    if outcome.state != "succeeded":
        print(f"handeye: calibration {outcome.state}: {outcome.error}", file=sys.stderr)
        if outcome.mcap_path and outcome.frames == 0:
            print(f"handeye: no frame was captured; the run's log is {outcome.mcap_path}",
                  file=sys.stderr)
        elif outcome.mcap_path:
            print(f"handeye: every captured frame is in {outcome.mcap_path}", file=sys.stderr)
        return for_run(outcome.state, outcome.failure, None, args.dry_run)
    res = outcome.result
    if args.json:
        print(_dump(res if archived is None else {**res, "archive": archived}))
    elif res.get("dry_run"):
        print("dry run: checks " + ", ".join(f"{k}={v}" for k, v in res["checks"].items()))
        if res.get("plan"):
            print(_plan_table(res["plan"], _arm_accuracy(cfg)))
        else:
            print("no plan: the config has no guess; the run plans after its bootstrap "
                  "(review that plan with --confirm)")
        print(f"log: {res['mcap_path']}")
    else:
        print(_summary(res, title=f"handeye calibrate {args.config}"))
    return for_run(outcome.state, None, bool(res.get("accepted")), bool(res.get("dry_run")))


def _archive_run_log(cfg, mcap_path: str | Path | None) -> dict | None:
    """Upload the run's log to ``archive.url`` (none: ``None``), saying on stderr where it
    went or why it did not; the archive record (``service.api.archiver.archive_record``'s
    keys). The run's outcome and exit code never depend on it; the local log stays."""
    from service.api.archiver import upload_run_log
    from service.log.archive import from_config

    archive = from_config(cfg)
    if archive is None or not mcap_path or not Path(mcap_path).is_file():
        return None
    record = upload_run_log(cfg, archive, mcap_path)
    print(f"handeye: archive: {record.pop('message')}", file=sys.stderr, flush=True)
    return record


@contextlib.contextmanager
def _ctrl_c_cancels(cancel: threading.Event):
    """The first Ctrl-C (SIGINT) cancels the run like the API's cancel: the arm is stopped
    within a control cycle and the run ends ``cancelled`` (exit 5) with every frame kept.
    A second Ctrl-C interrupts at once."""
    import signal

    from service.run.events import request_cancel

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_sigint(signum, frame) -> None:
        if cancel.is_set():
            raise KeyboardInterrupt
        print("handeye: cancelling: stopping the arm (Ctrl-C again to interrupt at once)",
              file=sys.stderr)
        request_cancel(cancel, "cancelled by the operator (Ctrl-C)")

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


# --- check-config -----------------------------------------------------------
def cmd_check_config(args: argparse.Namespace) -> int:
    """Load a config as every command does; exit 0 (one ``ok`` line) or 2 (the error)."""
    from service.config import check_output, load_config

    cfg = load_config(args.config)
    if args.writes:
        from service.api.stores import check_archive, check_store

        check_output(cfg, args.config, db=True)
        check_store(cfg, args.config)
        check_archive(cfg, args.config, reachable=True)
    print(f"ok: {args.config} ({cfg.setup}, {cfg.robot.model} via {cfg.robot.driver}, "
          f"camera {cfg.camera.driver} {cfg.camera.width}x{cfg.camera.height}, "
          f"target {cfg.target.type})")
    return 0


def _operator_options(args: argparse.Namespace, cfg, opts) -> None:
    """``--plan-file`` (checked against the cell before anything moves) and ``--confirm``."""
    if args.plan_file:
        from service.run.planfile import load_plan_file, recheck_plan

        if args.dry_run:
            raise UserError("--plan-file: not with --dry-run (the dry run plans from the guess)")
        opts.plan_file = load_plan_file(args.plan_file)
        recheck_plan(opts.plan_file, cfg, where=args.plan_file)
    if args.confirm:
        if args.dry_run:
            raise UserError("--confirm: not with --dry-run (a dry run moves nothing)")
        opts.approve = functools.partial(_ask_on_stdin, arm_accuracy=_arm_accuracy(cfg))


def _arm_accuracy(cfg) -> tuple[float, float]:
    """The arm's declared absolute accuracy (1-sigma) [mm, deg] of a cell config."""
    return cfg.robot.absolute_accuracy_mm, cfg.robot.absolute_accuracy_deg


def _ask_on_stdin(doc: dict, preview_path: Path | None,
                  arm_accuracy: tuple[float, float] = (0.0, 0.0)):
    """Show one approval stage (:mod:`service.run.approval`) on stderr and ask on stdin;
    only ``y``/``yes`` approves.

    Returns a :class:`~service.run.events.Approval` naming the operator at the
    terminal (and the login user), which the run log records with the answer.
    """
    import getpass

    from service.run.approval import approval_text
    from service.run.events import Approval

    if doc["stage"] != "plan":
        print(approval_text(doc), file=sys.stderr)
        question = ("move the arm home now? [y/N] " if doc["stage"] == "home" else
                    "make these first moves now (the plan is shown before the first planned "
                    "move)? [y/N] ")
    elif "views" in doc["plan"]:
        views = doc["plan"]["views"]
        print(f"{'#':>3}  {'view':<34} joints [deg]", file=sys.stderr)
        for k, v in enumerate(views):
            q = " ".join(f"{a:7.1f}" for a in v["joints_deg"])
            print(f"{k + 1:>3}  {v['label']:<34} {q}", file=sys.stderr)
        print(f"contact sheet of the predicted views: {preview_path}", file=sys.stderr)
        question = f"visit these {len(views)} views now? [y/N] "
    else:
        plan_doc = doc["plan"]
        print(_plan_table(plan_doc, arm_accuracy), file=sys.stderr)
        print(f"contact sheet of the predicted views: {preview_path}", file=sys.stderr)
        question = (f"moveJ travel {plan_doc.get('travel_time_s', float('nan')):.1f} s; "
                    "run this plan now? [y/N] ")
    print(question, end="", file=sys.stderr, flush=True)
    try:
        answer = sys.stdin.readline() if sys.stdin is not None else ""
    except (OSError, ValueError):
        answer = ""
    print(file=sys.stderr)
    try:
        user = getpass.getuser()
    except Exception:  # noqa: BLE001 - no login name (a container without one)
        user = None
    by = "operator at the terminal" + (f" (user {user})" if user else "")
    return Approval(answer.strip().lower() in ("y", "yes"), by=by)


# --- check / teach ----------------------------------------------------------
def cmd_check(args: argparse.Namespace) -> int:
    """Read-only pre-flight of a cell: every item pass / warn / fail with its fix."""
    from service.config import load_config
    from service.run.preflight import exit_code, run_checks

    cfg = load_config(args.config)
    report = run_checks(cfg)
    if args.json:
        print(_dump(report.to_json()))
    else:
        print(f"handeye check {args.config}")
        for line in report.lines():
            print("  " + line)
        failed = sum(i.failed for i in report.items)
        print("all checks passed" if report.ok else f"{failed} check(s) failed")
    return exit_code(report)


def cmd_teach(args: argparse.Namespace) -> int:
    """Record home (and the workspace corners) by freedrive into a new config file."""
    from service.run.teach import TeachError, teach_cli

    try:
        return teach_cli(Path(args.config), Path(args.output), force=args.force,
                         corners=args.corners, freedrive=not args.pendant)
    except TeachError as e:
        print(f"handeye: error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR


# --- replay / export --------------------------------------------------------
@contextlib.contextmanager
def _run_log(ref: str):
    """A run log's local path: ``ref`` itself, or for ``s3://bucket/key`` a verified copy
    fetched from the archive (endpoint and credentials from the environment; removed after)."""
    from service.log.archive import fetched, is_object_url

    if not is_object_url(ref):
        yield ref
        return
    with fetched(ref) as local:
        yield str(local)


def cmd_replay(args: argparse.Namespace) -> int:
    from service.log.replay import replay_run

    with _run_log(args.run) as path:
        rep = replay_run(path)
    if args.json:
        print(_dump(rep.to_dict()))
    else:
        print(f"handeye replay {args.run}: {'AGREES' if rep.agree else 'DIFFERS'}")
        for k, v in rep.differences.items():
            print(f"  {k}: {v}")
        for n in rep.notes:
            print(f"  note: {n}")
    return ExitCode.SUCCESS if rep.agree else ExitCode.REPLAY_DIFFERS


def cmd_export(args: argparse.Namespace) -> int:
    from service.log.replay import export_run

    out = export_run(args.run, args.dataset_dir)
    print(f"wrote {out}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from service.log.logreader import read_run
    from service.log.report import write_report

    previous = None
    if args.previous:
        if args.previous.startswith("s3://"):
            with _run_log(args.previous) as prev_path:
                previous = read_run(Path(prev_path)).result
        elif (prev := Path(args.previous)).suffix == ".mcap":
            previous = read_run(prev).result
        else:
            try:
                previous = json.loads(prev.read_text())
            except (OSError, ValueError) as e:
                raise UserError(f"{prev}: not a result JSON ({e})") from None
    with _run_log(args.run) as run_path:
        written = write_report(run_path, args.out, previous=previous,
                               replay=not args.no_replay, pdf=args.pdf)
    for path in written:
        print(f"wrote {path}")
    return 0


# --- serve / sim-controller -------------------------------------------------
def cmd_serve(args: argparse.Namespace) -> int:
    from service.api.app import serve

    return serve(args.config, host=args.host, port=args.port)


def cmd_migrate(args: argparse.Namespace) -> int:
    """Apply the store's pending schema migrations (``serve`` also does at start)."""
    from service.api.stores import migrate_store
    from service.config import load_config

    print(migrate_store(load_config(args.config), args.config))
    return 0


def cmd_fleet(args: argparse.Namespace) -> int:
    """Every cell of a shared store (``--store``): state, transform, runs, drift, schedule."""
    import time

    from service.api.fleet import fleet_document, fleet_status, fleet_text
    from service.api.stores import open_fleet_store

    if args.verify_points < 1:
        raise UserError("--verify-points: at least 1")
    if args.grace_min < 0:
        raise UserError("--grace-min: not negative")
    try:
        store = open_fleet_store(args.store)
    except ValueError as e:
        raise UserError(f"--store: {e}") from None
    try:
        fleet = fleet_status(store, time.time(), trend_points=args.verify_points,
                             grace_s=args.grace_min * 60.0)
    finally:
        store.close()
    if args.json:
        print(json.dumps(fleet_document(fleet), indent=2))
    else:
        print(fleet_text(fleet), end="")
    return 0


def cmd_token(args: argparse.Namespace) -> int:
    from service.api.auth import resolve_token
    from service.config import load_config

    token = resolve_token(load_config(args.config))
    made = " (generated now)" if token.created else ""
    print(f"handeye token: from {token.source}{made}", file=sys.stderr)
    print(token.value)
    return 0


def cmd_sim_controller(args: argparse.Namespace, rest: list[str]) -> int:
    from service.sim.controller import main as sim_main

    return sim_main(rest)


# --- target -----------------------------------------------------------------
def cmd_target(args: argparse.Namespace) -> int:
    from service.target_print import (
        TargetPrintError,
        make_target_spec,
        target_config_text,
        write_target,
    )

    try:
        spec = make_target_spec(
            args.type, rows=args.rows, cols=args.cols, square_mm=args.square_mm,
            marker_mm=args.marker_mm, dictionary=args.dict, tag_id=args.id,
        )
        layout = write_target(args.output, spec, args.paper)
    except TargetPrintError as e:
        raise UserError(str(e)) from None
    except OSError as e:
        raise UserError(f"-o {args.output}: cannot write: {e.strerror}") from None
    sheet = f"{layout.paper.upper() if layout.paper != 'letter' else 'Letter'}"
    print(f"wrote {args.output} ({sheet}{' landscape' if layout.landscape else ''}); "
          "print it at 100 % and check the scale bar with a ruler", file=sys.stderr)
    print("# the config's target block for this print:")
    print(target_config_text(spec), end="")
    return 0


def _add_target_parser(sub) -> None:
    s = sub.add_parser("target", help="write a printable calibration target (PDF or SVG) and "
                                      "print its config block")
    s.add_argument("--type", required=True, choices=["checkerboard", "charuco", "apriltag"])
    s.add_argument("--rows", type=int, default=None,
                   help="squares down (not inner corners; default 6)")
    s.add_argument("--cols", type=int, default=None,
                   help="squares across (default 9); checkerboard: one of rows/cols even")
    s.add_argument("--square-mm", type=float, default=None, help="square side [mm] (default 20)")
    s.add_argument("--marker-mm", type=float, default=None,
                   help="ChArUco marker side (default 15) or AprilTag side, outer edge of the "
                        "black border (default 120) [mm]")
    s.add_argument("--dict", default=None,
                   help="ChArUco dictionary (default DICT_5X5_100) or AprilTag family "
                        "(default 36h11)")
    s.add_argument("--id", type=int, default=None, help="AprilTag id (default 0)")
    s.add_argument("--paper", default="a4", choices=["a4", "a3", "letter"])
    s.add_argument("-o", "--output", required=True, help="file to write (.pdf or .svg)")
    s.set_defaults(func=cmd_target)


# --- cameras ----------------------------------------------------------------
def cmd_cameras(args: argparse.Namespace) -> int:
    from service.camera.discovery import list_cameras, listing_text

    listing = list_cameras()
    print(_dump(listing.to_dict()) if args.json else listing_text(listing))
    return 0


def _add_cameras_parser(sub) -> None:
    s = sub.add_parser("cameras", help="list the UVC and GenICam cameras this machine sees, "
                                       "with their modes")
    s.add_argument("--json", action="store_true", help="print the listing as JSON")
    s.set_defaults(func=cmd_cameras)


# --- intrinsics -------------------------------------------------------------
def cmd_intrinsics(args: argparse.Namespace) -> int:
    from service.run.intrinsics_run import (
        intrinsics_from_images,
        intrinsics_summary,
        load_intrinsics_config,
        outcome_json,
        run_intrinsics,
        write_intrinsics_files,
    )

    cfg, text, nominal = load_intrinsics_config(args.config, args.hfov_deg)
    if args.images:
        if args.confirm or args.dry_run:
            raise UserError(f"--{'confirm' if args.confirm else 'dry-run'}: not with --images "
                            "(the arm does not move)")
        outcome = intrinsics_from_images(cfg, args.images)
    else:
        if nominal:
            print(f"no camera.K in {args.config}: planning with a nominal {args.hfov_deg:g} deg "
                  "field of view (--hfov-deg)", file=sys.stderr)

        def on_event(ev) -> None:
            if ev.kind in ("step", "pose", "log", "error") or ev.data.get("found") is False:
                print(f"{ev.kind:>9}: {ev.message}", file=sys.stderr)

        if args.confirm and args.dry_run:
            raise UserError("--confirm: not with --dry-run (a dry run moves nothing)")
        cancel = threading.Event()
        with _ctrl_c_cancels(cancel):
            outcome = run_intrinsics(cfg, text, out_dir=args.out, n_views=args.n_views,
                                     on_event=on_event, cancel=cancel,
                                     approve=_ask_on_stdin if args.confirm else None,
                                     dry_run=args.dry_run)
        if outcome.dry_run:
            return _intrinsics_dry_run(outcome, args.json)
        if outcome.cancelled:
            print(f"handeye: intrinsics cancelled: {outcome.error}", file=sys.stderr)
            return EXIT_CANCELLED
    if outcome.report is None:
        print(f"handeye: intrinsics failed: {outcome.error}", file=sys.stderr)
        if outcome.mcap_path:
            print(f"handeye: every captured frame is in {outcome.mcap_path}", file=sys.stderr)
        return 1
    files = write_intrinsics_files(outcome, args.out, cfg)
    if args.json:
        print(_dump(outcome_json(outcome, files)))
        return 0
    print(intrinsics_summary(outcome))
    for kind, path in files.items():
        print(f"{kind}: {path}")
    print(Path(files["config_camera_block"]).read_text(), end="")
    return 0


def _intrinsics_dry_run(outcome, as_json: bool) -> int:
    """What ``intrinsics --dry-run`` checked and planned; exit 0, or 4 when a check failed."""
    if as_json:
        print(_dump({"dry_run": True, "checks": outcome.checks, "error": outcome.error,
                     "views": outcome.planned_views, "preview_path": outcome.preview_path,
                     "notes": outcome.notes, "mcap_path": outcome.mcap_path}))
    else:
        print("dry run: checks " + ", ".join(f"{k}={v}" for k, v in outcome.checks.items()))
        for note in outcome.notes:
            print(f"note: {note}")
        if outcome.planned_views:
            print(f"{len(outcome.planned_views)} views planned (from the config's guess):")
            for k, label in enumerate(outcome.planned_views):
                print(f"  {k + 1:>3}  {label}")
            print(f"contact sheet of the predicted views: {outcome.preview_path}")
        print(f"log: {outcome.mcap_path}")
    if outcome.error:
        print(f"handeye: intrinsics dry run failed: {outcome.error}", file=sys.stderr)
        return ExitCode.CELL_FAULT
    return ExitCode.SUCCESS


def _add_intrinsics_parser(sub) -> None:
    s = sub.add_parser("intrinsics", help="calibrate the camera's intrinsics: the arm shows the "
                                          "target over the whole image, or from --images")
    s.add_argument("--config", required=True, help="cell config YAML (camera.K may be absent)")
    s.add_argument("--images", metavar="DIR", help="fit to the images of this folder instead "
                                                   "of driving the arm")
    s.add_argument("--out", default="intrinsics", help="folder for the camera files and the "
                                                       "MCAP log (default: intrinsics)")
    s.add_argument("--n-views", type=int, default=40, help="views to plan (default 40)")
    s.add_argument("--hfov-deg", type=float, default=60.0,
                   help="horizontal field of view to plan with when the config has no camera.K")
    s.add_argument("--confirm", action="store_true",
                   help="ask on stdin before the arm moves: first the move home and the "
                        "bootstrap's small moves, then the planned views (table and contact "
                        f"sheet); anything but yes cancels (exit {EXIT_CANCELLED})")
    s.add_argument("--dry-run", action="store_true",
                   help="check the cell and plan the views (from the config's guess), "
                        "without moving the arm")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.set_defaults(func=cmd_intrinsics)


def _parser_with_exit_codes(**kw) -> argparse.ArgumentParser:
    """A command's parser; its ``--help`` ends with the exit codes, the same for all."""
    kw.setdefault("epilog", help_epilog())
    kw.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
    return argparse.ArgumentParser(**kw)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="handeye",
        description="Camera-to-robot (hand-eye) calibration for Universal Robots arms.",
        epilog=help_epilog(), formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND",
                           parser_class=_parser_with_exit_codes)

    s = sub.add_parser("solve", help="solve a handeye-dataset/1 folder and print the result")
    s.add_argument("dataset", help="dataset folder (with dataset.yaml)")
    s.add_argument("--json", action="store_true", help="print only the result JSON on stdout")
    s.add_argument("--intrinsics", choices=list(INTRINSICS_CHOICES), default="auto",
                   help="keep the dataset's camera intrinsics, refine them jointly with the "
                        "hand-eye unknowns, or refine them only when the data show them to be "
                        "off (default: auto)")
    s.add_argument("--robot-prior", choices=list(ROBOT_PRIOR_CHOICES), default="auto",
                   help="how the reported flange poses are trusted: the prior strength chosen by "
                        "held-out views (auto; with 12 samples or fewer only when the estimated "
                        "robot noise is implausibly large, over 1 mm or 0.1 deg), the robot "
                        "noise estimated from the data (estimated), or the poses taken as exact "
                        "(exact) (default: auto)")
    s.add_argument("--kinematics", choices=("auto", "on", "off"), default=None,
                   help="estimate the arm's kinematic error (joint offsets, link errors, "
                        "gravity compliance) when the samples carry joints and robot.model "
                        "is a UR arm: when a likelihood-ratio test says the arm is not the "
                        "controller's model (auto), always (on), never (off) (default: the "
                        "dataset's solve.kinematics, a run's export carries its run's; else auto)")
    s.add_argument("--robot-accuracy-mm", type=_non_negative, default=0.0,
                   help="the arm's absolute accuracy (1 sigma) added to the uncertainty [mm]")
    s.add_argument("--robot-accuracy-deg", type=_non_negative, default=0.0,
                   help="the arm's orientation accuracy (1 sigma) added to the uncertainty [deg]")
    s.add_argument("--robot-repeatability-mm", type=_non_negative, default=None,
                   help="the arm's datasheet pose repeatability (ISO 9283, '±' mm): the robot "
                        "prior is not made tighter than it (default: the dataset's "
                        "robot.pose_repeatability_mm, else 0: not declared)")
    s.add_argument("--export-dir", metavar="DIR", default=None,
                   help="also write the exports there (ROS 2 launch file, URDF joint, "
                        "easy_handeye2 calibration, versioned JSON, and with a kinematics "
                        "estimate the corrected UR kinematics YAML); not for a NOT ACCEPTED "
                        "result")
    _add_formats_flag(s)
    _add_ros_frame_flags(s)
    s.set_defaults(func=cmd_solve)

    s = sub.add_parser("export-result",
                       help="write a result's exports: ROS 2 launch file, URDF joint, "
                            "easy_handeye2 calibration, versioned JSON")
    s.add_argument("result", help="a result JSON (handeye solve/calibrate --json) or a run log "
                                  "(.mcap, its logged result and config)")
    s.add_argument("export_dir", help="folder to write the exports to")
    s.add_argument("--force", action="store_true",
                   help="export a NOT ACCEPTED result too")
    _add_formats_flag(s)
    _add_ros_frame_flags(s)
    s.set_defaults(func=cmd_export_result)

    s = sub.add_parser("plan", help="plan calibration poses for a cell from its config",
                       description="Plan calibration poses from the config's guess: the poses, "
                                   "their predicted 1-sigma and the moveJ travel estimate. With "
                                   "solve.kinematics on or auto the poses are planned for the "
                                   "arm's kinematic error model too, and the output says how "
                                   "many poses it needs and the predicted touch-error 1-sigma "
                                   "over the task volume with the model on and off.")
    s.add_argument("--config", required=True, help="cell config YAML")
    s.add_argument("--json", action="store_true", help="print {poses, predicted_sigma} JSON")
    s.add_argument("--n-poses", type=int, default=None, help="override plan.n_poses")
    s.add_argument("--preview", metavar="FILE.png", help="write a contact sheet of the views")
    s.set_defaults(func=cmd_plan)

    s = sub.add_parser("check-config",
                       help="validate a cell config (exit 0, or 2 with the file and key)")
    s.add_argument("--config", required=True, help="cell config YAML")
    s.add_argument("--writes", action="store_true",
                   help="also check that output.dir and api.db_path's folder can be written "
                        "(as calibrate and serve need), that a PostgreSQL api.store and an "
                        "archive.url can be used with the credentials in the environment")
    s.set_defaults(func=cmd_check_config)

    s = sub.add_parser("calibrate", help="run a whole automated calibration of a cell")
    s.add_argument("--config", default="configs/sim.yaml", help="cell config YAML")
    s.add_argument("--out", help="folder for the MCAP log (default: output.dir of the config)")
    s.add_argument("--json", action="store_true", help="print the result JSON on stdout")
    s.add_argument("--dry-run", action="store_true",
                   help="check the cell and plan, without moving the arm")
    s.add_argument("--n-poses", type=int, default=None, help="override plan.n_poses")
    s.add_argument("--speed-scale", type=_speed_scale, default=None,
                   help="override robot.speed_scale (in (0, 1])")
    s.add_argument("--preview", metavar="FILE.png", help="write the plan's preview image")
    s.add_argument("--confirm", action="store_true",
                   help="ask on stdin before the arm moves: first the move home (every "
                        "joint's change) and the bootstrap's small moves, then, after the "
                        "bootstrap and planning, the plan that will run (table and contact "
                        "sheet) before the first planned move; anything but yes cancels "
                        f"(exit {EXIT_CANCELLED})")
    s.add_argument("--plan-file", metavar="PLAN.json",
                   help="run this saved plan exactly (from `handeye plan --json` or a job's "
                        "plan), after checking it against the cell: config hash, model, home, "
                        "every pose and path (exit 2 on any mismatch)")
    s.set_defaults(func=cmd_calibrate)

    s = sub.add_parser("check", help="read-only pre-flight of a cell (exit 4 on a fault)")
    s.add_argument("--config", required=True, help="cell config YAML")
    s.add_argument("--json", action="store_true", help="print the items as JSON")
    s.set_defaults(func=cmd_check)

    s = sub.add_parser("teach", help="record home (and workspace corners) into a new config")
    s.add_argument("--config", required=True, help="cell config YAML to start from")
    s.add_argument("-o", "--output", required=True, help="the new config file to write")
    s.add_argument("--force", action="store_true", help="overwrite the output if it exists")
    s.add_argument("--corners", type=int, default=0,
                   help="also record this many workspace-box corners (0, or 2 to 8)")
    s.add_argument("--pendant", action="store_true",
                   help="move the arm from the pendant instead of freedrive (teach mode)")
    s.set_defaults(func=cmd_teach)

    s = sub.add_parser("replay", help="audit a run: re-detect, re-solve, compare with its log")
    s.add_argument("run", help="run log (.mcap), or its s3://bucket/key in the archive")
    s.add_argument("--json", action="store_true", help="print the audit JSON")
    s.set_defaults(func=cmd_replay)

    s = sub.add_parser("export", help="write a run log as a handeye-dataset/1 folder")
    s.add_argument("run", help="run log (.mcap)")
    s.add_argument("dataset_dir", help="folder to write")
    s.set_defaults(func=cmd_export)

    s = sub.add_parser("report", help="write a run's calibration report (HTML, --pdf)")
    s.add_argument("run", help="run log (.mcap), or its s3://bucket/key in the archive")
    s.add_argument("-o", "--out", required=True, help="report file (.html; .pdf implies --pdf)")
    s.add_argument("--pdf", action="store_true", help="also print it to PDF (needs Chromium)")
    s.add_argument("--previous", help="previous calibration (.mcap or result .json) to compare")
    s.add_argument("--no-replay", action="store_true",
                   help="skip the replay audit (re-detect and re-solve) in the summary")
    s.set_defaults(func=cmd_report)

    s = sub.add_parser("serve", help="serve the REST API for a cell")
    s.add_argument("--config", default="configs/sim.yaml", help="cell config YAML")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000)
    s.set_defaults(func=cmd_serve)

    s = sub.add_parser("migrate", help="apply the store's pending schema migrations "
                                       "(api.store; serve also applies them at start)")
    s.add_argument("--config", required=True, help="cell config YAML")
    s.set_defaults(func=cmd_migrate)

    s = sub.add_parser("fleet", help="every cell of a shared store: failing, drifting and "
                                     "overdue cells first, with the reason")
    s.add_argument("--store", required=True,
                   help="the shared store: a postgresql://user@host:port/dbname URL (password "
                        "from HANDEYE_PG_PASSWORD or PGPASSWORD), or one cell's SQLite file")
    s.add_argument("--json", action="store_true",
                   help="print the handeye-fleet/1 JSON document (as GET /fleet.json)")
    s.add_argument("--verify-points", type=int, default=12,
                   help="how many of the last verifies the drift trend shows (default 12)")
    s.add_argument("--grace-min", type=float, default=30.0,
                   help="minutes after a verify schedule's time before a missing verify makes "
                        "the cell overdue (default 30)")
    s.set_defaults(func=cmd_fleet)

    s = sub.add_parser("token", help="print the REST API's bearer token (generated and stored "
                                     "owner-only next to the database when none is configured)")
    s.add_argument("--config", default="configs/sim.yaml", help="cell config YAML")
    s.set_defaults(func=cmd_token)

    s = sub.add_parser("sim-controller", add_help=False,
                       help="run the simulated UR controller (see handeye sim-controller -h)")
    s.set_defaults(func=None)
    _add_target_parser(sub)
    _add_cameras_parser(sub)
    _add_intrinsics_parser(sub)
    _add_correct_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "sim-controller":
        return cmd_sim_controller(argparse.Namespace(), argv[1:])
    from service.redaction import install_log_redaction

    install_log_redaction()
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return int(args.func(args))
    except _user_errors() as e:
        print(f"handeye: error: {e}", file=sys.stderr)
        return ExitCode.INPUT_ERROR
    except KeyboardInterrupt:
        print("handeye: cancelled (interrupted)", file=sys.stderr)
        return ExitCode.CANCELLED
    except OSError as e:
        print(f"handeye: error: {e}", file=sys.stderr)
        return ExitCode.INPUT_ERROR
    except Exception as e:  # noqa: BLE001 - a bug: one line, the traceback only on request
        import os
        import traceback

        if os.environ.get("HANDEYE_DEBUG"):
            traceback.print_exc()
        print(f"handeye: internal error: {type(e).__name__}: {e} (a bug in handeye; "
              "run with HANDEYE_DEBUG=1 for the traceback and please report it)",
              file=sys.stderr)
        return ExitCode.INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
