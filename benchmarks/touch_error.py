"""Touch error of hand-eye answers on synthetic UR5e cells whose arm is not the controller's.

For every setup (eye-to-hand, eye-in-hand), arm and seed: a physical arm
(:func:`solver.synthetic.random_physical_arm`: DH errors 0.3 mm / 0.3 mrad,
joint offsets 0.4 mrad, stiffness 1.5e5 N m/rad at shoulder and elbow and a
third of it at the wrist, 0.6 kg payload; or the same with twice the DH errors
and offsets; or the same without compliance; or the controller's kinematics
exactly), 25 stations over the joint space where the target is seen (corners
with 0.2 px noise, 0.01 mm repeatability), and 40 test objects drawn uniformly
in a working box on the table (the solve's ``task``: a 40 cm square where the
camera looks, :data:`TASK_SIDE_M`) and in the camera's view, touched with a
12 cm tool pointing down. The camera sees each object exactly (eye-in-hand: from
a station of the calibration); the answer turns it into a target, the
controller's IK gives the joints, and the physical arm's tip lands off it.

Answers: today's solve (``kinematics: off``); the kinematic solve's transform
(``auto``, 24.4a); the kinematic solve with the correction
(:func:`planner.kinematic_correction.correct_poses`, 24.4b); the true camera
pose; the transform-only floor (the best single camera pose for the
controller's kinematics over these objects, knowing the true arm).

Run: ``PYTHONPATH=. python benchmarks/touch_error.py [--seeds N] [--setups ...]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from planner.kinematic_correction import arm_geometry, correct_poses
from planner.kinematics import ik_keeping_branch
from planner.models import get_model
from solver.calibrate import SolveOptions, calibrate
from solver.kinematic_model import fk as kfk
from solver.kinematic_solve import physical_arm_of
from solver.problem import unknown_names
from solver.projection import project_points
from solver.synthetic import (
    SEED_JOINTS_RAD,
    default_intrinsics,
    default_target,
    default_unknowns,
    exact_arm,
    make_joint_scene,
    random_joint_stations,
    random_physical_arm,
)
from solver.touch import TaskVolume, kabsch
from solver.transforms import invert_transform, rotvec_to_matrix

TCP_M = np.array([0.0, 0.0, 0.12])
R_DOWN = rotvec_to_matrix([np.pi, 0.0, 0.0])
ARMS = ("errors", "large", "no_compliance", "exact")
"""The physical arms: the issue's (``errors``), the same with twice the DH errors and
joint offsets (``large``), without compliance, and the controller's kinematics."""
ERROR_SCALE = {"errors": 1.0, "large": 2.0, "no_compliance": 1.0}
"""Each arm's error size against the issue's; its declared absolute accuracy (the
kinematic model's prior) is 0.3 mm times this."""
DEBUG = False
FLANGE_ERRORS = False
"""DH errors on the flange link (6) are TCP errors: they move the tool and the
camera (eye-in-hand) or target (eye-to-hand) alike, so no hand-eye data see
them, and a TCP measured on the physical flange removes them. The benchmark's
arms have them on links 1-5 (``--flange-errors`` adds them)."""


SPREAD_RAD = 0.3  # set by --spread-rad
"""How far the stations are drawn from the seed pose, per joint [rad]
(:func:`solver.synthetic.random_joint_stations`; wider poses separate the arm's
parameters from the two transforms better)."""
TASK_SIDE_M = 0.4  # set by --box-m
TASK_RADIUS_M = 0.45
"""The working box: a square on the table (side ``--box-m``, default this), centred
where the camera looks (eye-to-hand: its optical axis meets the table; eye-in-hand:
the target's place) at :data:`TASK_RADIUS_M` from the base axis. A single
transform absorbs more of the arm's error over a smaller box, so the floor falls
with the side."""


def _task_box(setup, X, Y):
    """(box_min_m, box_max_m) of the working box in the base frame (:data:`TASK_SIDE_M`)."""
    if setup == "eye_to_hand":
        axis, origin = X[:3, 2], X[:3, 3]
        look = origin - axis * origin[2] / axis[2]
    else:
        look = Y[:3, 3]
    centre = TASK_RADIUS_M * look[:2] / np.linalg.norm(look[:2])
    half = TASK_SIDE_M / 2.0
    return np.r_[centre - half, 0.0], np.r_[centre + half, 0.0]


def _objects(setup, intr, X, box, rng, n=40):
    """``n`` test objects drawn uniformly in the working box (eye-to-hand: those the
    camera sees)."""
    out = []
    while len(out) < n:
        o = rng.uniform(box[0], box[1])
        if setup == "eye_to_hand":
            pc = invert_transform(X)[:3] @ np.r_[o, 1.0]
            if pc[2] <= 0.1:
                continue
            uv = project_points(o[None], invert_transform(X), intr)[0]
            if not (0 <= uv[0] < intr.width and 0 <= uv[1] < intr.height):
                continue
        out.append(o)
    return np.array(out)


def _flange_for_tip(tip):
    W = np.eye(4)
    W[:3, :3] = R_DOWN
    W[:3, 3] = tip - R_DOWN @ TCP_M
    return W


def run_scene(setup, arm_kind, seed, n_stations=25):
    rng = np.random.default_rng(1000 * seed + (0 if setup == "eye_to_hand" else 1))
    model = get_model("ur5e")
    arm = arm_geometry("ur5e", 0.6, (0.0, 0.0, 0.04))
    if arm_kind == "exact":
        phys = exact_arm(arm)
    else:
        k = ERROR_SCALE[arm_kind]
        phys = random_physical_arm(arm, rng, length_error_m=k * 0.3e-3,
                                   angle_error_rad=k * 0.3e-3, joint_offset_rad=k * 0.4e-3,
                                   stiffness_nm_per_rad=None
                                   if arm_kind == "no_compliance" else
                                   (1.5e5, 1.5e5, 1.5e5, 5e4, 5e4, 5e4),
                                   flange_errors=FLANGE_ERRORS)
    intr, tg = default_intrinsics(), default_target()
    X, Y = default_unknowns(setup, rng)
    q = random_joint_stations(setup, intr, tg, X, Y, phys, n_stations, rng,
                              spread_rad=SPREAD_RAD)
    scene = make_joint_scene(setup, intr, tg, X, Y, phys, q, pixel_noise_px=0.2,
                             repeatability_m=1e-5, rng=rng)
    box = _task_box(setup, X, Y)
    objs = _objects(setup, intr, X, box, rng)
    scene.problem.arm = arm
    scene.problem.task = TaskVolume(box[0], box[1], [[np.pi, 0.0, 0.0]],
                                    TCP_M, q_ref=SEED_JOINTS_RAD["eye_in_hand"])
    t0 = time.time()
    accuracy_mm = 0.3 * ERROR_SCALE.get(arm_kind, 1.0)  # the arm's declared accuracy
    today = calibrate(scene.problem, SolveOptions(kinematics="off", robot_accuracy_mm=accuracy_mm))
    t1 = time.time()
    kin = calibrate(scene.problem, SolveOptions(kinematics="auto", robot_accuracy_mm=accuracy_mm))
    t2 = time.time()
    obs_q = q[rng.integers(0, len(q), len(objs))]
    extra = {}
    if "field" in COLS:
        extra["field"] = calibrate(scene.problem, SolveOptions(
            kinematics="off", robot_accuracy_mm=accuracy_mm, robot_error="field")).X
    row = evaluate(setup, model, arm, phys.fk, X, objs, obs_q, today.X, kin.X,
                   kin.kinematics or {}, SEED_JOINTS_RAD["eye_in_hand"], extra)
    row["solve_s"] = (t1 - t0, t2 - t1)
    return row


def evaluate(setup, model, arm, phys_fk, X, objs, obs_q, X_today, X_kin, block, ref,
             extra: dict | None = None) -> dict:
    """RMS touch errors [mm] of the answers over the test objects.

    Parameters
    ----------
    setup : "eye_to_hand" or "eye_in_hand".
    model : URModel, the controller's kinematics (its IK commands the touches).
    arm : ArmGeometry, the controller's kinematics and payload (its FK turns
        what the camera sees into the base frame, eye-in-hand).
    phys_fk : callable, joints (n, 6) [rad] -> true flange poses (n, 4, 4) of the
        physical arm.
    X : (4, 4) the true camera pose (``T_base_camera`` or ``T_flange_camera``) [m].
    objs : (n, 3) test objects in the base frame [m].
    obs_q : (n, 6) joints [rad] the camera sees each object from (eye-in-hand).
    X_today, X_kin : (4, 4) today's and the kinematic solve's camera pose.
    block : dict, the kinematic solve's ``kinematics`` block (``used``, the arm).
    ref : (6,) joints [rad] whose IK branch the touches take.
    extra : further answers ``{name: (4, 4) camera pose}``, scored like today's.

    Returns
    -------
    dict with today, kin_transform, kin_corrected, true_camera, floor [mm], used,
    and one entry per ``extra`` answer [mm].
    """

    def seen(o, j):
        if setup == "eye_to_hand":
            return invert_transform(X)[:3] @ np.r_[o, 1.0]
        return invert_transform(phys_fk(obs_q[j])[0] @ X)[:3] @ np.r_[o, 1.0]

    def to_base(Xa, p, j):
        if setup == "eye_to_hand":
            return Xa[:3] @ np.r_[p, 1.0]
        return (kfk(arm, obs_q[j][None])[0] @ Xa)[:3] @ np.r_[p, 1.0]

    def touch(target, j):
        qq = ik_keeping_branch(model, _flange_for_tip(target), ref)  # a touch keeps the branch
        return None if qq is None else (phys_fk(qq)[0] @ np.r_[TCP_M, 1.0])[:3]

    def rms(errors):
        e = np.array([x for x in errors if x is not None])
        if DEBUG:
            print("  errors mm:", np.round(1000 * np.sort(e)[-6:], 3), "n", len(e))
        return 1000.0 * float(np.sqrt(np.mean(e**2)))

    def errors_for(Xa):
        out = []
        for j, o in enumerate(objs):
            tip = touch(to_base(Xa, seen(o, j), j), j)
            out.append(None if tip is None else np.linalg.norm(tip - o))
        return out

    # the floor: commanded tips that put the physical tip on each object
    pts, cmds = [], []
    for j, o in enumerate(objs):
        c = o.copy()
        for _ in range(5):
            tip = touch(c, j)
            c = c + (o - tip)
        p = seen(o, j)
        pts.append(p)
        cmds.append(c if setup == "eye_to_hand"
                    else invert_transform(kfk(arm, obs_q[j][None])[0])[:3] @ np.r_[c, 1.0])
    X_floor = kabsch(np.array(pts), np.array(cmds))
    used = bool(block.get("used"))
    corrected = []
    if used:
        arm_est, theta = physical_arm_of(block)
        x_name, _ = unknown_names(setup)
        X_phys = np.array(block[x_name])
        for j, o in enumerate(objs):
            p = seen(o, j)
            if setup == "eye_to_hand":
                t_phys = X_phys[:3] @ np.r_[p, 1.0]
            else:
                t_phys = (kfk(arm_est, obs_q[j][None], theta)[0] @ X_phys)[:3] @ np.r_[p, 1.0]
            cmd = correct_poses(arm_est, theta, _flange_for_tip(t_phys)[None], q_ref=ref)
            qq = ik_keeping_branch(model, cmd.command[0], cmd.joints[0])
            tip = (phys_fk(qq)[0] @ np.r_[TCP_M, 1.0])[:3]
            corrected.append(np.linalg.norm(tip - o))
    return {
        "today": rms(errors_for(X_today)),
        "kin_transform": rms(errors_for(X_kin)),
        "kin_corrected": rms(corrected) if used else rms(errors_for(X_kin)),
        "true_camera": rms(errors_for(X)),
        "floor": rms(errors_for(X_floor)),
        "used": used,
        **{name: rms(errors_for(Xa)) for name, Xa in (extra or {}).items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--setups", nargs="+", default=["eye_to_hand", "eye_in_hand"])
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    ap.add_argument("--box-m", type=float, default=0.4,
                    help="side of the working box the objects are drawn in [m]")
    ap.add_argument("--spread-rad", type=float, default=0.3,
                    help="spread of the stations about the seed pose per joint [rad]")
    ap.add_argument("--flange-errors", action="store_true",
                    help="DH errors on the flange link too (unobservable TCP errors)")
    ap.add_argument("--field", action="store_true",
                    help="also score today's solve with the robot-error field "
                         "(SolveOptions.robot_error='field', column 'field')")
    args = ap.parse_args()
    global FLANGE_ERRORS, COLS, TASK_SIDE_M, SPREAD_RAD
    TASK_SIDE_M, SPREAD_RAD = float(args.box_m), float(args.spread_rad)
    if args.field:
        COLS = (*COLS, "field")
    FLANGE_ERRORS = bool(args.flange_errors)
    table: dict[tuple[str, str], list[dict]] = {}
    print_header()
    for setup in args.setups:
        for arm_kind in args.arms:
            for seed in range(args.seeds):
                row = run_scene(setup, arm_kind, seed)
                table.setdefault((setup, arm_kind), []).append(row)
                print_row(setup, arm_kind, seed, row)
    print_medians(table)


COLS = ("today", "kin_transform", "kin_corrected", "true_camera", "floor")


def print_header(times: str = "solve s (today, kinematic)") -> None:
    """The per-seed table's header; ``times`` names the two durations of ``solve_s``."""
    print(f"{'setup':12s} {'arm':14s} seed " + " ".join(f"{c:>14s}" for c in COLS)
          + f"  model  {times}")


def print_row(setup: str, arm_kind: str, seed: int, row: dict) -> None:
    """One seed's RMS touch errors [mm] (a row of :func:`evaluate` with ``solve_s``)."""
    print(f"{setup:12s} {arm_kind:14s} {seed:4d} "
          + " ".join(f"{row[c]:11.3f} mm" for c in COLS)
          + f"  {'on ' if row['used'] else 'off'}    "
          f"{row['solve_s'][0]:.0f}, {row['solve_s'][1]:.0f}", flush=True)


def print_medians(table: dict[tuple[str, str], list[dict]]) -> None:
    """The median over seeds of each (setup, arm)'s RMS touch errors [mm]."""
    print("\nmedian RMS touch error [mm]")
    print(f"{'setup':12s} {'arm':14s}      " + " ".join(f"{c:>14s}" for c in COLS))
    for (setup, arm_kind), rows in table.items():
        print(f"{setup:12s} {arm_kind:14s}      " + " ".join(
            f"{np.median([r[c] for r in rows]):11.3f} mm" for c in COLS))

if __name__ == "__main__":
    main()
