"""Planned versus random calibration stations on the simulated cells.

For both built-in cells (``configs/sim.yaml`` eye-to-hand and
``configs/sim-eye-in-hand.yaml`` eye-in-hand) the planner is asked, from the
config's guesses, for N = 6, 10 and 15 stations. The baselines:

- ``random`` (N) and ``random 2N``: stations a user might jog to — random
  reachable, safe views with the whole target in the image (same margin and
  distance band as the planner) at any tilt from 0 up to the planner's
  largest (fronto-parallel views included);
- ``pool 2N``: 2N stations drawn from the planner's own feasible candidates
  (tilted 15-45 deg, on the home branch), a harder reference that isolates
  the selection from the candidate design.

Each set gets

- the planner's predicted 1-sigma (RMS over the axes, camera X and target Y), and
- the actual error of a full solve: every station is observed with the TRUE
  mounts — rendered (``solver.render``, the config's image formation) and
  detected (``solver.detection``), or as synthetic corners with the request's
  pixel noise — the robot's reported pose perturbed by the request's
  robot noise, and the problem solved with ``solver.calibrate``; the error
  (``transform_error``, rotation angle and translation norm) is divided by
  sqrt(3) and RMS-averaged over the trials so that it compares with the
  per-axis 1-sigma.

Then, per cell and N, the issue's test in one line: the actual error of the
planned N over that of random 2N, with a 90 % paired bootstrap interval over
the trials (the trials differ in their noise draws, and 30 of them leave
the RMS uncertain by about 15 %); and the same ratio of the predicted
1-sigma, what the planner's information model says is attainable. Where the
robot's pose error outweighs the corner noise (``--pixel-noise-px 0.005``,
as on the rendered images) that prediction is itself about 1: each station
then adds nearly the same information wherever it is.

``--robot-error as-built`` replaces the independent robot noise by the
simulated cell's arm (perturbed DH parameters and joint offsets plus encoder
noise): a smooth, pose-dependent error that biases every station set alike,
so the translation errors approach a common floor.

Last, the time to plan 15 from one batch of 2,000 candidates (whole
``plan_poses`` and the selection alone: greedy D-optimal and exchange), and
that of the config's plan, which samples further batches while fewer than
``plan.min_feasible`` candidates are feasible.

Run by hand::

    .venv/bin/python benchmarks/planning.py [--trials 4] [--synthetic-trials 30] [--no-solve]
        [--jobs 2] [--robot-prior estimated] [--robot-error as-built] [--pixel-noise-px 0.005]
        [--intrinsics fixed]

The synthetic-corner table checks the planner's information model (same noise
as modelled) with many trials; the rendered table is the real pipeline
(fewer trials: about 35 s per trial and cell on one core).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import multiprocessing
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.candidates import (  # noqa: E402
    CandidateSet,
    camera_target_from_flange,
    generate_candidates,
)
from planner.kinematics import fk  # noqa: E402
from planner.plan import (  # noqa: E402
    Plan,
    PlanRequest,
    plan_poses,
    predicted_sigma,
    request_information,
    request_prior,
    selection_pool,
)
from planner.selection import (  # noqa: E402
    d_optimal,
    information_factors,
)
from service.config import load_config  # noqa: E402
from service.run.cell import plan_request, solve_options  # noqa: E402
from service.sim.arm import ErrorModel  # noqa: E402
from solver.calibrate import SolveOptions, calibrate  # noqa: E402
from solver.detection import detect_target  # noqa: E402
from solver.problem import CalibrationError, Detection, HandEyeProblem, Sample  # noqa: E402
from solver.projection import project_points  # noqa: E402
from solver.render import ImageFormation, RenderOptions, render_target  # noqa: E402
from solver.targets import target_points  # noqa: E402
from solver.transforms import se3_exp, transform_error  # noqa: E402

CONFIGS = ("configs/sim.yaml", "configs/sim-eye-in-hand.yaml")
SIZES = (6, 10, 15)
ROOT3 = np.sqrt(3.0)


@dataclasses.dataclass
class Cell:
    name: str
    request: PlanRequest
    X_true: np.ndarray
    Y_true: np.ndarray
    render: RenderOptions
    options: SolveOptions
    formation: ImageFormation | None = None


def load_cell(path: str) -> Cell:
    cfg = load_config(ROOT / path)
    X_guess, Y_guess = cfg.guesses()
    X_true, Y_true = cfg.truth()
    r = cfg.sim.render
    return Cell(
        name=cfg.setup,
        request=plan_request(cfg, X_guess, Y_guess),
        X_true=np.asarray(X_true, dtype=float),
        Y_true=np.asarray(Y_true, dtype=float),
        render=RenderOptions(),
        options=solve_options(cfg),
        formation=r.image_formation(),
    )


ROBOT_ERRORS = ("random", "as-built")


class Shooter:
    """Observes and solves the station sets of one trial (observations cached).

    ``rendered``: the corners are detected in a rendered image; ``synthetic``:
    they are the true projections plus Gaussian noise of the request's
    ``pixel_noise_px``. The reported flange pose departs from the true one by
    ``robot_error``: ``random``, the request's robot noise (independent per
    station, as the planner models it), or ``as-built``, the simulated cell's
    arm (``service.sim.arm.ErrorModel.realistic``, drawn per trial:
    perturbed DH parameters and joint offsets, a smooth pose-dependent error
    of about 0.1-1 mm, plus encoder noise per station); the nominal FK of the
    station's joints is reported. A station's noise draws depend only on
    ``seed`` and its pose, so the baselines see the same draws whatever the
    planner picks.
    """

    def __init__(self, cell: Cell, seed: int, mode: str, robot_prior: str = "auto",
                 robot_error: str = "random"):
        self.cell, self.seed, self.mode = cell, seed, mode
        self.options = (dataclasses.replace(cell.options, robot_error="field")
                        if robot_prior == "field"
                        else dataclasses.replace(cell.options, robot_prior=robot_prior))
        self.cache: dict[bytes, Sample] = {}
        self.ids, self.points = target_points(cell.request.target)
        self.arm = (ErrorModel.realistic(cell.request.model, np.random.default_rng(seed))
                    if robot_error == "as-built" else None)

    def _detection(self, C: np.ndarray, rng: np.random.Generator) -> Detection | None:
        r = self.cell.request
        if self.mode == "rendered":
            image = render_target(r.target, r.intrinsics, C, self.cell.render, rng,
                                  formation=self.cell.formation)
            return detect_target(image, r.target)
        uv = project_points(self.points, C, r.intrinsics)
        uv = uv + rng.normal(0.0, r.pixel_noise_px, uv.shape)
        return Detection(uv, self.points, self.ids)

    def sample(self, T_base_flange: np.ndarray, joints: np.ndarray) -> Sample:
        key = np.asarray(T_base_flange).tobytes()
        if key not in self.cache:
            c, r = self.cell, self.cell.request
            station = int.from_bytes(hashlib.blake2b(key, digest_size=8).digest(), "little")
            rng = np.random.default_rng([self.seed, station])
            if self.arm is None:
                noise = np.concatenate([rng.normal(0, r.robot_rot_noise_rad, 3),
                                        rng.normal(0, r.robot_trans_noise_m, 3)])
                T_true, T_reported = T_base_flange, T_base_flange @ se3_exp(noise)
            else:
                T_true = self.arm.true_flange(joints + self.arm.encoder_error(rng))
                T_reported = fk(r.model, joints)
            C = camera_target_from_flange(r.setup, c.X_true, c.Y_true, T_true)
            self.cache[key] = Sample(T_base_flange=T_reported, detection=self._detection(C, rng))
        return self.cache[key]

    def solve_errors(self, stations: list[np.ndarray], joints: list[np.ndarray]
                     ) -> tuple[float, ...] | None:
        r = self.cell.request
        samples = [dataclasses.replace(self.sample(T, q), index=i)
                   for i, (T, q) in enumerate(zip(stations, joints, strict=True))]
        problem = HandEyeProblem(r.setup, samples, r.intrinsics, r.target)
        try:
            res = calibrate(problem, self.options)
        except CalibrationError:
            return None
        c = self.cell
        return (*transform_error(res.X, c.X_true), *transform_error(res.Y, c.Y_true))


def _rms(values: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values else float("nan")


def visible_pool(request: PlanRequest, seed: int) -> CandidateSet:
    """Random reachable, safe views with the whole target in the image (the
    request's margin and distance band), at any tilt from 0 up to the
    request's largest: the stations a user might jog to."""
    r = dataclasses.replace(request, tilt_band_deg=(0.0, request.tilt_band_deg[1]),
                            seed=10_000 + seed, n_candidates=2 * request.n_candidates,
                            min_target_px=0.0)
    return generate_candidates(r)


StationSet = tuple[int, str, list[np.ndarray], list[np.ndarray]]
"""``(N, method, flange poses (4, 4), joints (6,))`` of one set."""


def trial_sets(cell: Cell, trial: int) -> list[StationSet]:
    """Station sets of one trial: planned N, random visible N and 2N, and 2N
    drawn from the planner's own feasible pool, for every N in :data:`SIZES`."""
    rng = np.random.default_rng(2000 + trial)
    pool = selection_pool(dataclasses.replace(cell.request, seed=trial))[0]
    visible = visible_pool(cell.request, trial)
    sets: list[StationSet] = []
    for n in SIZES:
        plan = plan_poses(dataclasses.replace(cell.request, n_poses=n, seed=trial))
        sets.append((n, "planned", [p.T_base_flange for p in plan.poses],
                     [p.joints for p in plan.poses]))
        for m, method, src in ((n, "random", visible), (2 * n, "random 2N", visible),
                               (2 * n, "pool 2N", pool)):
            if m <= len(src.joints):
                pick = rng.choice(len(src.joints), m, replace=False)
                sets.append((n, method, list(src.T_base_flange[pick]), list(src.joints[pick])))
    return sets


def run_trial(args: tuple[Cell, int, str | None, str, str]
              ) -> list[tuple[int, str, int, dict, tuple | None]]:
    """Predicted sigma and (unless ``mode`` is None) solve error of every set of one trial."""
    cell, trial, mode, robot_prior, robot_error = args
    shooter = Shooter(cell, 1000 + trial, mode or "synthetic", robot_prior, robot_error)
    out = []
    for n, method, stations, joints in trial_sets(cell, trial):
        pred = predicted_sigma(cell.request, stations)
        err = shooter.solve_errors(stations, joints) if mode is not None else None
        out.append((n, method, len(stations), pred, err))
    return out


METHOD_ORDER = {"planned": 0, "random": 1, "random 2N": 2, "pool 2N": 3}


def compare(cell: Cell, trials: int, mode: str | None, jobs: int = 1,
            robot_prior: str = "auto", robot_error: str = "random") -> list[dict]:
    """Rows of predicted sigma and actual error per station set; ``mode`` None: no solve."""
    work = [(cell, t, mode, robot_prior, robot_error) for t in range(trials)]
    if jobs > 1:
        with multiprocessing.Pool(jobs) as pool:
            results = pool.map(run_trial, work)
    else:
        results = [run_trial(w) for w in work]
    rows: dict[tuple[int, str], dict] = {}
    for trial, result in enumerate(results):
        for n, method, size, pred, err in result:
            row = rows.setdefault((n, method), {"method": method, "n": size, "base": n,
                                                "pred": [], "err": [], "failed": 0,
                                                "by_trial": {}})
            row["pred"].append(pred)
            if mode is not None:
                if err is None:
                    row["failed"] += 1
                else:
                    row["err"].append(err)
                    row["by_trial"][trial] = np.asarray(err, dtype=float) / ROOT3
    out = []
    for row in rows.values():
        pred = {k: statistics.median(p[k] for p in row["pred"]) for k in row["pred"][0]}
        err = np.array(row["err"]).reshape(-1, 4)
        out.append({
            "method": row["method"], "n": row["n"], "base": row["base"],
            "failed": row["failed"],
            "pred": (pred["rotation_deg_1sigma"], pred["translation_mm_1sigma"],
                     pred["target_rotation_deg_1sigma"], pred["target_translation_mm_1sigma"]),
            "err": tuple(_rms(list(err[:, i] / ROOT3)) for i in range(4)),
            "by_trial": row["by_trial"],
        })
    return sorted(out, key=lambda r: (r["base"], METHOD_ORDER[r["method"]]))


def error_ratio(planned: dict[int, np.ndarray], baseline: dict[int, np.ndarray],
                resamples: int = 2000, seed: int = 0) -> list[tuple[float, float, float]]:
    """RMS error of ``planned`` over that of ``baseline`` on the trials both
    solved, per column (X deg, X mm, Y deg, Y mm), with a 90 % paired bootstrap
    interval over the trials: ``[(ratio, low, high), ...]``."""
    trials = sorted(set(planned) & set(baseline))
    if not trials:
        return [(float("nan"),) * 3] * 4
    a = np.array([planned[t] for t in trials]) ** 2
    b = np.array([baseline[t] for t in trials]) ** 2
    idx = np.random.default_rng(seed).integers(0, len(trials), (resamples, len(trials)))
    boot = np.sqrt(a[idx].mean(axis=1) / b[idx].mean(axis=1))
    ratio = np.sqrt(a.mean(axis=0) / b.mean(axis=0))
    low, high = np.percentile(boot, [5, 95], axis=0)
    return [(float(r), float(lo), float(hi)) for r, lo, hi in zip(ratio, low, high, strict=True)]


def _plan_time(request: PlanRequest, repeats: int) -> tuple[float, Plan]:
    """Median time [s] of ``plan_poses`` (after one warm-up) and the plan."""
    plan = plan_poses(request)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        plan_poses(request)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), plan


def timing(cell: Cell, repeats: int = 5) -> tuple[float, float, int, float, int, int]:
    """Median times [s] to plan 15 from one batch of 2000 candidates, of the
    selection alone, and of the config's plan (batches until ``min_feasible``);
    with the feasible and sampled counts."""
    request = dataclasses.replace(cell.request, n_poses=15, n_candidates=2000, min_feasible=0)
    whole, _ = _plan_time(request, repeats)
    default_time, default = _plan_time(dataclasses.replace(cell.request, n_poses=15), repeats)
    cands = selection_pool(request)[0]
    L = information_factors(request_information(request, cands.jacobians))
    prior = request_prior(request)
    select = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        d_optimal(L, 15, prior)
        select.append(time.perf_counter() - t0)
    return (whole, statistics.median(select), len(cands), default_time,
            default.candidates_feasible, default.candidates_considered)


def print_table(title: str, cells: list[Cell], trials: int, mode: str | None,
                jobs: int = 1, robot_prior: str = "auto", robot_error: str = "random") -> None:
    head = (f"{'setup':<12} {'stations':<15} {'pred X deg':>10} {'pred X mm':>9} "
            f"{'err X deg':>9} {'err X mm':>8} {'pred Y deg':>10} {'pred Y mm':>9} "
            f"{'err Y deg':>9} {'err Y mm':>8} {'fail':>4}")
    print(f"{title} ({trials} trials): predicted 1-sigma (median) and actual error (RMS over "
          "trials, per axis = |error| / sqrt 3); X = camera mount, Y = target mount")
    print(head)
    print("-" * len(head))
    ratios, predicted_ratios = [], []
    for cell in cells:
        rows = compare(cell, trials, mode, jobs, robot_prior, robot_error)
        for row in rows:
            p, e = row["pred"], row["err"]
            label = f"{row['method']} ({row['n']})"
            print(f"{cell.name:<12} {label:<15} {p[0]:>10.4f} {p[1]:>9.3f} {e[0]:>9.4f} "
                  f"{e[1]:>8.3f} {p[2]:>10.4f} {p[3]:>9.3f} {e[2]:>9.4f} {e[3]:>8.3f} "
                  f"{row['failed']:>4}")
        print()
        by = {(r["base"], r["method"]): r for r in rows}
        for n in SIZES:
            if (n, "random 2N") in by:
                planned, random2 = by[(n, "planned")], by[(n, "random 2N")]
                predicted = [p / q for p, q in zip(planned["pred"], random2["pred"], strict=True)]
                predicted_ratios.append((cell.name, n, predicted))
                if mode is not None:
                    ratios.append((cell.name, n, error_ratio(planned["by_trial"],
                                                             random2["by_trial"])))
    print("predicted 1-sigma of planned N / random 2N (medians over the trials; what the "
          "planner's information model says is attainable)")
    print(f"{'setup':<12} {'N':>3} " + "".join(f"{c:>10}" for c in ("X deg", "X mm", "Y deg",
                                                                  "Y mm")))
    for name, n, cols in predicted_ratios:
        print(f"{name:<12} {n:>3} " + "".join(f"{r:>10.2f}" for r in cols))
    print()
    if ratios:
        print("actual error of planned N / random 2N (RMS over the trials both solved; "
              "< 1: planned is better) [90 % paired bootstrap interval over trials]")
        print(f"{'setup':<12} {'N':>3} " + "".join(
            f"{c:>22}" for c in ("X deg", "X mm", "Y deg", "Y mm")))
        for name, n, cols in ratios:
            print(f"{name:<12} {n:>3} " + "".join(
                f"{f'{r:.2f} [{lo:.2f}, {hi:.2f}]':>22}" for r, lo, hi in cols))
        print()


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=4, help="trials with rendered images")
    ap.add_argument("--synthetic-trials", type=int, default=30,
                    help="trials with synthetic (Gaussian) corners")
    ap.add_argument("--no-solve", action="store_true", help="predicted sigma only")
    ap.add_argument("--jobs", type=int, default=1, help="trials run in parallel processes")
    ap.add_argument("--robot-prior", choices=("auto", "estimated", "field"), default="auto",
                    help="the solve's robot-prior choice (SolveOptions.robot_prior); "
                         "'estimated' separates the planner from the prior selection; "
                         "'field' solves with one model of a random and a systematic robot "
                         "error (SolveOptions.robot_error='field')")
    ap.add_argument("--pixel-noise-px", type=float, default=None,
                    help="corner noise the planner weighs stations by and the synthetic corners "
                         "carry [px] (default: the config's; the rendered images have ~0.004)")
    ap.add_argument("--robot-error", choices=ROBOT_ERRORS, default="random",
                    help="how the reported flange pose departs from the true one: 'random' "
                         "as the planner models it, or the simulated cell's 'as-built' arm")
    ap.add_argument("--intrinsics", choices=("config", "fixed"), default="config",
                    help="plan the intrinsics as the config's solve: block says "
                         "(refine_intrinsics auto: as refined) or as fixed (known)")
    args = ap.parse_args(argv)
    cells = [load_cell(p) for p in CONFIGS]
    if args.intrinsics == "fixed":
        cells = [dataclasses.replace(c, request=dataclasses.replace(
            c.request, intrinsics_sigma=None)) for c in cells]
    if args.pixel_noise_px is not None:
        cells = [dataclasses.replace(c, request=dataclasses.replace(
            c.request, pixel_noise_px=args.pixel_noise_px)) for c in cells]
    if args.no_solve:
        print_table("predicted only", cells, args.trials, None, args.jobs)
    else:
        what = f"robot prior {args.robot_prior}, {args.robot_error} robot error"
        print_table(f"synthetic corners, {what}", cells, args.synthetic_trials, "synthetic",
                    args.jobs, args.robot_prior, args.robot_error)
        if args.trials > 0:
            print_table(f"rendered images, {what}", cells, args.trials, "rendered", args.jobs,
                        args.robot_prior, args.robot_error)
    print(f"{'setup':<12} {'feasible':>8} {'plan 15 of 2000 [s]':>20} {'selection [s]':>14} "
          f"{'config: feasible / sampled':>27} {'plan 15 [s]':>12}")
    for cell in cells:
        whole, select, feasible, default, pooled, sampled = timing(cell)
        print(f"{cell.name:<12} {feasible:>8} {whole:>20.3f} {select:>14.4f} "
              f"{f'{pooled} / {sampled}':>27} {default:>12.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
