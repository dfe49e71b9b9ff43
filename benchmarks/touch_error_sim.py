"""Touch error of hand-eye answers from planned runs on a simulated cell whose arm differs.

The planned-run twin of :mod:`benchmarks.touch_error` (issue 24.6). For every
setup (``configs/sim.yaml`` eye-to-hand, ``configs/sim-eye-in-hand.yaml``), arm
and seed: a calibration run (:func:`service.run.runner.run_calibration`: the
real ur_rtde client against the simulated controller, rendered images, the
planner's 25 stations (``--n-poses``), approved automatically,
``solve.kinematics: auto`` or as ``--kinematics`` says) with the physical arm
set explicitly under ``sim.arm`` (:meth:`service.sim.arm.ErrorModel.from_spec`)
as the synthetic benchmark draws it: DH errors 0.3 mm / 0.3 mrad on links 1-5,
joint offsets 0.4 mrad, stiffness 1.5e5 N m/rad at shoulder and elbow and a
third of it at the wrist, 0.6 kg payload (stated on the pendant and in
``robot.payload_kg`` as well); or the same with twice the DH errors and
offsets; or the same without compliance; or the controller's kinematics
exactly. The controller serves the nominal model; the encoders have no
repeatability noise (the logged joints are the true ones).

The task volume (``task:`` of the config: tool pointing down, 12 cm TCP) is
the synthetic benchmark's working box (a 40 cm square on the table where the
true camera looks, eye-to-hand, or around the target, eye-in-hand), and the 40
test objects are drawn in it as that benchmark draws them (eye-in-hand: each
seen from a station of the run). The touch error of each answer
is evaluated with the simulator's truth (``sim.truth`` and the
:class:`~service.sim.arm.ErrorModel`) by :func:`benchmarks.touch_error.evaluate`:
today's solve (the run's data re-solved with ``kinematics: off``), the run's
kinematic transform, the run's kinematic solve with the correction, the true
camera pose and the transform-only floor.

Run: ``PYTHONPATH=. python benchmarks/touch_error_sim.py [--seeds N] [--setups ...]
[--arms ...] [--time-scale 20]`` (about a minute a run at time scale 20 on two cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from benchmarks.touch_error import (
    ARMS,
    ERROR_SCALE,
    TCP_M,
    _objects,
    _task_box,
    evaluate,
    print_header,
    print_medians,
    print_row,
)
from planner.models import get_model
from service.sim.arm import ErrorModel
from solver.problem import Intrinsics, unknown_names

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
CONFIG_OF = {"eye_to_hand": "sim.yaml", "eye_in_hand": "sim-eye-in-hand.yaml"}
PAYLOAD_KG = 0.6
KINEMATICS = "auto"  # set by --kinematics: the run's solve.kinematics
N_POSES = 25  # set by --n-poses: the run's plan.n_poses (the synthetic benchmark's 25)
STIFFNESS_NM_PER_RAD = [1.5e5, 1.5e5, 1.5e5, 5e4, 5e4, 5e4]


def arm_spec(arm_kind: str, rng: np.random.Generator, payload_cog_m) -> dict:
    """``sim.arm`` of the config for an arm kind, drawn as
    :func:`solver.synthetic.random_physical_arm` draws it (no flange-link errors)."""
    if arm_kind == "exact":
        return {"payload_kg": PAYLOAD_KG, "payload_cog_m": list(payload_cog_m)}
    keep = np.r_[np.ones(5), 0.0] * ERROR_SCALE[arm_kind]
    spec = {
        "dh_errors": {k: (rng.normal(scale=3e-4, size=6) * keep).tolist()
                      for k in ("a_m", "d_m", "alpha_rad")},
        "joint_offsets_rad": (rng.normal(scale=4e-4, size=6) * ERROR_SCALE[arm_kind]).tolist(),
        "payload_kg": PAYLOAD_KG,
        "payload_cog_m": list(payload_cog_m),
    }
    if arm_kind != "no_compliance":
        spec["stiffness_nm_per_rad"] = STIFFNESS_NM_PER_RAD
    return spec


def _true_camera(setup: str, doc: dict) -> tuple[np.ndarray, np.ndarray]:
    x_name, y_name = unknown_names(setup)
    return np.array(doc["sim"]["truth"][x_name]), np.array(doc["sim"]["truth"][y_name])


def run_sim(setup: str, arm_kind: str, seed: int, time_scale: float, tmp: Path) -> dict:
    """One planned run on the simulated cell and its touch errors (a row of
    :func:`benchmarks.touch_error.evaluate` with ``solve_s`` and ``samples``)."""
    from service.config import parse_config
    from service.log.logreader import read_run
    from service.log.replay import logged_arm_model
    from service.run.cell import kinematic_inputs, solve_options
    from service.run.events import Approval
    from service.run.pipeline import detect_all, prepare, solve
    from service.run.runner import RunOptions, run_calibration
    from tests.service.sim_fixtures import free_loopback_host

    rng = np.random.default_rng(1000 * seed + (0 if setup == "eye_to_hand" else 1))
    doc = yaml.safe_load((CONFIGS / CONFIG_OF[setup]).read_text())
    X, Y = _true_camera(setup, doc)
    cam = doc["camera"]
    intr = Intrinsics(K=np.array(cam["K"]), dist=np.array(cam["dist"]),
                      width=int(cam["width"]), height=int(cam["height"]))
    box = _task_box(setup, X, Y)
    objs = _objects(setup, intr, X, box, rng)
    cog = doc["sim"]["faults"]["controller"]["payload_cog_m"]
    doc["sim"]["arm"] = arm_spec(arm_kind, rng, cog)
    doc["sim"]["faults"]["controller"]["payload_kg"] = PAYLOAD_KG
    doc["sim"]["time_scale"] = float(time_scale)
    doc["sim"]["seed"] = int(seed)
    doc["robot"]["payload_kg"] = PAYLOAD_KG
    doc["robot"]["absolute_accuracy_mm"] = 0.3 * ERROR_SCALE.get(arm_kind, 1.0)
    doc["robot"]["payload_cog_m"] = list(cog)
    doc["robot"]["host"] = free_loopback_host()
    doc["solve"]["kinematics"] = KINEMATICS
    doc["plan"]["n_poses"] = N_POSES
    doc["task"] = {"box_min_m": box[0].tolist(), "box_max_m": box[1].tolist(),
                   "tool_rotvecs": [[float(np.pi), 0.0, 0.0]], "tcp_m": TCP_M.tolist()}
    doc["output"]["dir"] = str(tmp / f"{setup}-{arm_kind}-{seed}")
    doc["output"]["live"] = {"enabled": False}
    config = parse_config(doc, source=CONFIG_OF[setup])
    t0 = time.time()
    out = run_calibration(config, yaml.safe_dump(doc), RunOptions(
        approve=lambda plan, preview: Approval(True, by="touch_error_sim benchmark")),
        lambda ev: None, threading.Event())
    t_run = time.time() - t0
    if out.state != "succeeded":
        raise RuntimeError(f"{setup} {arm_kind} seed {seed}: run {out.state}: {out.error}")
    # today's solve: the run's own data re-solved with kinematics off
    log = read_run(out.mcap_path)
    model = logged_arm_model(log, config)
    arm, _ = kinematic_inputs(config, model)
    intr_run = log.intrinsics or config.camera.intrinsics()
    detections = detect_all([s.image for s in log.samples], config.target.spec())
    prepared = prepare(config.setup, config.target.spec(), intr_run,
                       (intr_run.width, intr_run.height),
                       [s.T_base_flange for s in log.samples], detections,
                       indices=[s.index for s in log.samples],
                       joints=[s.joints for s in log.samples])
    t1 = time.time()
    today = solve(prepared, dataclasses.replace(solve_options(config), kinematics="off"))
    t_today = time.time() - t1
    x_name, _ = unknown_names(setup)
    res = out.result
    used_idx = set(res.get("samples_used", []))
    q_used = np.array([s.joints for s in log.samples if s.index in used_idx])
    obs_q = q_used[rng.integers(0, len(q_used), len(objs))]
    errors = ErrorModel.from_spec(get_model(config.robot.model), doc["sim"]["arm"],
                                  np.random.default_rng(seed))

    def phys_fk(q):
        return np.array([errors.true_flange(qi) for qi in np.atleast_2d(q)])

    ref = np.asarray(config.robot.home_joints_rad, dtype=float)
    row = evaluate(setup, model, arm, phys_fk, X, objs, obs_q, today.X,
                   np.array(res[x_name]), res.get("kinematics") or {}, ref)
    row["solve_s"] = (t_today, t_run)
    row["samples"] = len(used_idx)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--setups", nargs="+", default=["eye_to_hand", "eye_in_hand"],
                    choices=list(CONFIG_OF))
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    ap.add_argument("--time-scale", type=float, default=20.0,
                    help="sim.time_scale: simulated seconds per wall-clock second")
    ap.add_argument("--n-poses", type=int, default=25,
                    help="plan.n_poses of the runs (the synthetic benchmark's station count)")
    ap.add_argument("--kinematics", choices=("auto", "on"), default="auto",
                    help="the runs' solve.kinematics (the plan is made for the model either way)")
    args = ap.parse_args()
    global KINEMATICS, N_POSES
    KINEMATICS, N_POSES = args.kinematics, int(args.n_poses)
    table: dict[tuple[str, str], list[dict]] = {}
    print_header("s (today's re-solve, the run)")
    with tempfile.TemporaryDirectory(prefix="touch-error-sim-") as tmp:
        for setup in args.setups:
            for arm_kind in args.arms:
                for seed in range(args.seeds):
                    row = run_sim(setup, arm_kind, seed, args.time_scale, Path(tmp))
                    table.setdefault((setup, arm_kind), []).append(row)
                    print_row(setup, arm_kind, seed, row)
    print_medians(table)


if __name__ == "__main__":
    main()
