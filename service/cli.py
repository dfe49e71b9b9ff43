"""The ``handeye`` command line.

User errors (bad config, dataset, log or cell state) print one line naming
the file, key or sample and exit 2; nothing prints a traceback for them.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

import numpy as np

EXIT_USER_ERROR = 2


class UserError(Exception):
    """An error whose message is the whole story for the user."""


def _user_errors() -> tuple[type[BaseException], ...]:
    from planner.plan import PlanningError
    from service.camera.base import CameraError
    from service.config import ConfigError
    from service.dataset import DatasetError
    from service.log.logreader import LogError
    from service.robot.base import RobotError
    from service.run.simcell import SimCellError
    from solver.problem import CalibrationError

    return (UserError, ConfigError, DatasetError, CalibrationError, PlanningError, LogError,
            RobotError, CameraError, SimCellError, FileNotFoundError)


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


def cmd_solve(args: argparse.Namespace) -> int:
    from service.dataset import load_dataset
    from service.run.pipeline import detect_all, prepare, result_json, solve
    from solver.calibrate import SolveOptions

    ds = load_dataset(args.dataset)
    images = [ds.image(i) for i in range(len(ds.samples))]
    h, w = images[0].shape[:2]
    with _progress(len(images), "detecting", sys.stderr.isatty()) as bar:
        dets = detect_all(images, ds.target, progress=lambda k, n: bar.update(1))
    prepared = prepare(
        ds.setup, ds.target, ds.intrinsics, (ds.width or w, ds.height or h),
        [s.T_base_flange for s in ds.samples], dets, joints=[s.joints for s in ds.samples],
    )
    result = solve(prepared, SolveOptions(refine_intrinsics=INTRINSICS_CHOICES[args.intrinsics],
                                          robot_accuracy_mm=args.robot_accuracy_mm,
                                          robot_accuracy_deg=args.robot_accuracy_deg,
                                          robot_repeatability_mm=_repeatability(args, ds),
                                          **ROBOT_PRIOR_CHOICES[args.robot_prior]))
    out = result_json(result, prepared)
    if args.json:
        print(_dump(out))
    else:
        print(_summary(out, title=f"handeye solve {ds.path.parent}"))
    return 0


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
    lines.append(
        f"uncertainty (1-sigma): camera {u['translation_mm_1sigma']:.3f} mm, "
        f"{u['rotation_deg_1sigma']:.4f} deg; target {u['target_translation_mm_1sigma']:.3f} mm, "
        f"{u['target_rotation_deg_1sigma']:.4f} deg"
    )
    lines.append(
        f"residuals: reprojection RMS {r['reprojection_rms_px']:.3f} px, AX=ZB "
        f"{r['rotation_rms_deg']:.4f} deg / {r['translation_rms_mm']:.3f} mm RMS"
    )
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


# --- plan -------------------------------------------------------------------
def cmd_plan(args: argparse.Namespace) -> int:
    import cv2

    from planner.plan import plan_poses
    from planner.preview import render_preview
    from service.config import load_config
    from service.run.cell import plan_request

    cfg = load_config(args.config)
    X, Y = cfg.guesses()
    req = plan_request(cfg, X, Y, n_poses=args.n_poses)
    plan = plan_poses(req)
    if args.preview and not cv2.imwrite(str(args.preview), render_preview(plan, req)):
        raise UserError(f"{args.preview}: cannot write the preview image")
    if args.json:
        pj = plan.to_json_dict()
        print(_dump({"poses": pj["poses"], "predicted_sigma": pj["predicted_sigma"]}))
        return 0
    print(_plan_table(plan.to_json_dict()))
    if args.preview:
        print(f"preview: {args.preview}")
    return 0


def _plan_table(pj: dict) -> str:
    lines = [f"{'#':>3}  {'joints [deg]':<52} {'distance m':>10} {'tilt deg':>8}"]
    for k, p in enumerate(pj["poses"]):
        q = " ".join(f"{np.degrees(v):7.1f}" for v in p["joints"])
        lines.append(f"{k + 1:>3}  {q:<52} {p['distance_m']:>10.3f} {p['tilt_deg']:>8.1f}")
    s = pj["predicted_sigma"]
    lines.append(
        "predicted 1-sigma: camera "
        f"{s.get('translation_mm_1sigma', float('nan')):.3f} mm, "
        f"{s.get('rotation_deg_1sigma', float('nan')):.4f} deg"
    )
    if "candidates_feasible" in pj:
        lines.append(f"selected from {pj['candidates_feasible']} feasible of "
                     f"{pj['candidates_considered']} sampled candidate poses")
    return "\n".join(lines)


# --- calibrate --------------------------------------------------------------
def cmd_calibrate(args: argparse.Namespace) -> int:
    from service.config import config_text, load_config
    from service.run.runner import RunOptions, run_calibration

    cfg = load_config(args.config)
    opts = RunOptions(
        mode="dry_run" if args.dry_run else "calibrate", n_poses=args.n_poses,
        speed_scale=args.speed_scale, out_dir=Path(args.out) if args.out else None,
        preview_path=Path(args.preview) if args.preview else None,
    )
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
    try:
        outcome = run_calibration(cfg, config_text(args.config), opts, on_event, cancel)
    except KeyboardInterrupt:
        cancel.set()
        raise
    if bar_state.get("bar") is not None:
        bar_state["bar"].close()
    if outcome.state != "succeeded":
        print(f"handeye: calibration {outcome.state}: {outcome.error}", file=sys.stderr)
        if outcome.mcap_path:
            print(f"handeye: every captured frame is in {outcome.mcap_path}", file=sys.stderr)
        return 1
    res = outcome.result
    if args.json:
        print(_dump(res))
    elif res.get("dry_run"):
        print("dry run: checks " + ", ".join(f"{k}={v}" for k, v in res["checks"].items()))
        print(_plan_table(res["plan"]))
        print(f"log: {res['mcap_path']}")
    else:
        print(_summary(res, title=f"handeye calibrate {args.config}"))
    return 0 if res.get("dry_run") or res.get("accepted") else 3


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
def cmd_replay(args: argparse.Namespace) -> int:
    from service.log.replay import replay_run

    rep = replay_run(args.run)
    if args.json:
        print(_dump(rep.to_dict()))
    else:
        print(f"handeye replay {args.run}: {'AGREES' if rep.agree else 'DIFFERS'}")
        for k, v in rep.differences.items():
            print(f"  {k}: {v}")
        for n in rep.notes:
            print(f"  note: {n}")
    return 0 if rep.agree else 1


def cmd_export(args: argparse.Namespace) -> int:
    from service.log.replay import export_run

    out = export_run(args.run, args.dataset_dir)
    print(f"wrote {out}")
    return 0


# --- serve / sim-controller -------------------------------------------------
def cmd_serve(args: argparse.Namespace) -> int:
    from service.api.app import serve

    return serve(args.config, host=args.host, port=args.port)


def cmd_sim_controller(args: argparse.Namespace, rest: list[str]) -> int:
    from service.sim.controller import main as sim_main

    return sim_main(rest)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="handeye",
        description="Camera-to-robot (hand-eye) calibration for Universal Robots arms.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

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
    s.add_argument("--robot-accuracy-mm", type=_non_negative, default=0.0,
                   help="the arm's absolute accuracy (1 sigma) added to the uncertainty [mm]")
    s.add_argument("--robot-accuracy-deg", type=_non_negative, default=0.0,
                   help="the arm's orientation accuracy (1 sigma) added to the uncertainty [deg]")
    s.add_argument("--robot-repeatability-mm", type=_non_negative, default=None,
                   help="the arm's datasheet pose repeatability (ISO 9283, '±' mm): the robot "
                        "prior is not made tighter than it (default: the dataset's "
                        "robot.pose_repeatability_mm, else 0: not declared)")
    s.set_defaults(func=cmd_solve)

    s = sub.add_parser("plan", help="plan calibration poses for a cell from its config")
    s.add_argument("--config", required=True, help="cell config YAML")
    s.add_argument("--json", action="store_true", help="print {poses, predicted_sigma} JSON")
    s.add_argument("--n-poses", type=int, default=None, help="override plan.n_poses")
    s.add_argument("--preview", metavar="FILE.png", help="write a contact sheet of the views")
    s.set_defaults(func=cmd_plan)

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
    s.add_argument("run", help="run log (.mcap)")
    s.add_argument("--json", action="store_true", help="print the audit JSON")
    s.set_defaults(func=cmd_replay)

    s = sub.add_parser("export", help="write a run log as a handeye-dataset/1 folder")
    s.add_argument("run", help="run log (.mcap)")
    s.add_argument("dataset_dir", help="folder to write")
    s.set_defaults(func=cmd_export)

    s = sub.add_parser("serve", help="serve the REST API for a cell")
    s.add_argument("--config", default="configs/sim.yaml", help="cell config YAML")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000)
    s.set_defaults(func=cmd_serve)

    s = sub.add_parser("sim-controller", add_help=False,
                       help="run the simulated UR controller (see handeye sim-controller -h)")
    s.set_defaults(func=None)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "sim-controller":
        return cmd_sim_controller(argparse.Namespace(), argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return args.func(args)
    except _user_errors() as e:
        print(f"handeye: error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("handeye: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
