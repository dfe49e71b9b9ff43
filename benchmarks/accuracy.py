"""Accuracy and speed of our solve against every OpenCV hand-eye method.

Run from the project root::

    .venv/bin/python -m benchmarks.accuracy            # synthetic + timing + real data
    .venv/bin/python -m benchmarks.accuracy --skip-real --scenes 20
    .venv/bin/python -m benchmarks.accuracy --check  # the full real-data judgement

1. Synthetic scenes of both setups (15-20 stations each) in four noise
   regimes (corner noise 0.1-0.3 px, robot error 0.05-0.5 mm / 0.01-0.05 deg
   per axis, 30 % of its variance a smooth function of the flange position):
   median rotation [deg] and translation [mm] error of X (the camera pose) and
   Y against the truth, for our closed form, our refinement with the robot
   taken as exact, with the robot noise modelled (scales by variance
   components), our default (robot-prior scale chosen by cross-validation,
   intrinsics refined only when the data show them off — here they are
   exact), and every OpenCV method on the same PnP poses.
2. Solve time for 30 samples.
3. Real datasets in ``../shared/datasets``: 4-fold held-out reprojection RMS
   [px] (views predicted from their reported robot pose) for ours (default,
   and with the intrinsics kept or always refined) and every OpenCV method on
   the same folds: per fold shuffle and, for a set of few views, the mean over
   every way to split it into 4 folds (105 for 8 views), which is the
   exact expectation over the shuffle; on 8 views ten shuffles leave that
   mean uncertain by a few tenths of a pixel, as much as the methods differ.
4. The real-data judgement (also alone with ``--check``, exit 1 if it fails):
   on each real dataset, our default against the best OpenCV method on the
   mean held-out RMS over every 4-fold split (sets of few views) or over fold
   shuffles 0-2 (sets of many views). The test suite judges a fixed subset of
   these splits (tests/solver/test_real_datasets.py).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import yaml

from solver.calibrate import SolveOptions, calibrate, prepare_samples
from solver.crossval import (
    fold_assignment,
    fold_partitions,
    holdout_over_splits,
    holdout_reprojection,
)
from solver.linear import solve_linear
from solver.opencv_methods import ALL_METHODS, opencv_solve
from solver.problem import HandEyeProblem, Intrinsics, Sample, TargetSpec
from solver.refine import NoiseModel, refine
from solver.synthetic import (
    default_intrinsics,
    default_target,
    default_unknowns,
    make_scene,
    random_station_poses,
)
from solver.transforms import pose_to_transform, transform_error

DATASETS = Path(__file__).resolve().parents[1].parent / "shared" / "datasets"

OURS: dict[str, SolveOptions] = {
    "ours: linear (dual quaternion)": SolveOptions(refine=False),
    "ours: refined, robot exact": SolveOptions(model_robot_noise=False, refine_intrinsics=False),
    "ours: refined, robot noise (VCE)": SolveOptions(robot_prior="estimated",
                                                     refine_intrinsics=False),
    "ours: default (robot prior by CV)": SolveOptions(),
    "ours: robot-error field": SolveOptions(robot_error="field"),
}
"""The ablations keep the (exact) intrinsics; the default chooses for itself."""


REGIMES: dict[str, tuple[float, float, float] | None] = {
    "mixed (levels drawn from the ranges)": None,
    "low robot noise (0.15 px, 0.01 deg, 0.1 mm)": (0.15, 0.01, 0.1e-3),
    "mid robot noise (0.2 px, 0.02 deg, 0.2 mm)": (0.2, 0.02, 0.2e-3),
    "high robot noise (0.3 px, 0.05 deg, 0.5 mm)": (0.3, 0.05, 0.5e-3),
}
SYSTEMATIC_FRACTION = 0.3


def realistic_benchmark_scene(setup: str, rng: np.random.Generator,
                              levels: tuple[float, float, float] | None = None):
    """A synthetic scene and its noise levels (px, deg, m): ``levels`` or, if
    None, drawn from the realistic ranges (0.1-0.3 px, 0.01-0.05 deg,
    0.05-0.5 mm per axis)."""
    intr, target = default_intrinsics(), default_target()
    X, Y = default_unknowns(setup, rng)
    n = int(rng.integers(15, 21))
    poses = random_station_poses(setup, intr, target, X, Y, n, rng)
    if levels is None:
        levels = (float(rng.uniform(0.1, 0.3)), float(rng.uniform(0.01, 0.05)),
                  float(rng.uniform(0.05e-3, 0.5e-3)))
    px, deg, m = levels
    scene = make_scene(
        setup, intr, target, X, Y, poses,
        pixel_noise_px=px,
        robot_rot_noise_rad=float(np.radians(deg)),
        robot_trans_noise_m=m,
        systematic_fraction=SYSTEMATIC_FRACTION,
        rng=rng,
    )
    return scene, levels


BOUND = "reference: MLE, true noise scales"


def known_noise_options(levels: tuple[float, float, float]) -> SolveOptions:
    """The maximum-likelihood solve given the true noise scales (no estimation,
    no robust loss, no prior choice): an estimator no method can beat by much
    on these scenes, shown as the attainable floor."""
    px, deg, m = levels
    return SolveOptions(robot_prior="estimated", estimate_noise=False, loss="linear",
                        noise=NoiseModel(px, float(np.radians(deg)), m))


def _fmt_row(name: str, cells: list[str], width: int = 36) -> str:
    return f"{name:<{width}}" + "".join(f"{c:>12}" for c in cells)


def synthetic_table(n_scenes: int, seed: int = 0) -> None:
    """Median errors per method, setup and noise regime; prints the tables."""
    methods = list(OURS) + [BOUND] + [f"opencv {m}" for m in ALL_METHODS]
    summary = []
    for regime, levels in REGIMES.items():
        for setup in ("eye_to_hand", "eye_in_hand"):
            errs: dict[str, list[tuple[float, float, float, float]]] = {m: [] for m in methods}
            for k in range(n_scenes):
                scene, drawn = realistic_benchmark_scene(
                    setup, np.random.default_rng(seed + 1000 + k), levels)
                pr = scene.problem
                for name, opts in {**OURS, BOUND: known_noise_options(drawn)}.items():
                    res = calibrate(pr, opts)
                    errs[name].append(transform_error(res.X, scene.X_true)
                                      + transform_error(res.Y, scene.Y_true))
                for m in ALL_METHODS:
                    X, Y = opencv_solve(pr, m)
                    errs[f"opencv {m}"].append(transform_error(X, scene.X_true)
                                               + transform_error(Y, scene.Y_true))
            med = {m: np.median(np.array(v), axis=0) for m, v in errs.items()}
            print(f"\n{setup}, {regime}: median error over {n_scenes} scenes "
                  f"(15-20 stations, {SYSTEMATIC_FRACTION:.0%} of the robot error systematic)")
            print(_fmt_row("method", ["X rot deg", "X trans mm", "Y rot deg", "Y trans mm"]))
            for m in methods:
                v = med[m]
                print(_fmt_row(m, [f"{v[0]:.4f}", f"{v[1]:.3f}", f"{v[2]:.4f}", f"{v[3]:.3f}"]))
            cv_names = [f"opencv {m}" for m in ALL_METHODS]
            best_t = min(cv_names, key=lambda m: med[m][1])
            best_r = min(cv_names, key=lambda m: med[m][0])
            ours = med["ours: default (robot prior by CV)"]
            vce = med["ours: refined, robot noise (VCE)"]
            bound = med[BOUND]
            summary.append((setup, regime, ours[1] / med[best_t][1], vce[1] / med[best_t][1],
                            bound[1] / med[best_t][1], best_t.split()[1],
                            ours[0] / med[best_r][0], vce[0] / med[best_r][0],
                            best_r.split()[1]))
    print("\nours / best OpenCV method (median camera error X; < 1 is better; 'trans MLE' is "
          "the reference solve with the true noise scales)")
    print(_fmt_row("setup, regime", ["trans dflt", "trans VCE", "trans MLE", "best", "rot dflt",
                                     "rot VCE", "best"], width=56))
    for setup, regime, td, tv, tb, bt, rd, rv, br in summary:
        print(_fmt_row(f"{setup}, {regime}", [f"{td:.2f}x", f"{tv:.2f}x", f"{tb:.2f}x", bt,
                                              f"{rd:.2f}x", f"{rv:.2f}x", br], width=56))


def timing_table(n_samples: int = 30, repeats: int = 5) -> None:
    """Wall time of linear + refine and of the full pipeline for ``n_samples`` stations."""
    print(f"\nsolve time, {n_samples} samples x 54 corners (best of {repeats})")
    print(_fmt_row("step", ["eye_to_hand", "eye_in_hand"]))
    rows: dict[str, list[str]] = {}
    for setup in ("eye_to_hand", "eye_in_hand"):
        rng = np.random.default_rng(7)
        intr, target = default_intrinsics(), default_target()
        X, Y = default_unknowns(setup, rng)
        poses = random_station_poses(setup, intr, target, X, Y, n_samples, rng)
        pr = make_scene(setup, intr, target, X, Y, poses, pixel_noise_px=0.2,
                        robot_rot_noise_rad=np.radians(0.02), robot_trans_noise_m=0.2e-3,
                        systematic_fraction=0.3, rng=rng).problem
        obs, _ = prepare_samples(pr)

        def linear_refine(obs=obs, pr=pr, setup=setup):
            lin = solve_linear([o.M for o in obs], [o.C for o in obs])
            refine(setup, [o.sample.T_base_flange for o in obs],
                   [o.detection.points_target_m for o in obs],
                   [o.detection.corners_px for o in obs], pr.intrinsics, lin.X, lin.Y)

        steps: dict[str, Callable[[], object]] = {
            "linear + refine (robot noise, VCE)": linear_refine,
            "calibrate, robot prior by VCE": lambda pr=pr: calibrate(
                pr, SolveOptions(robot_prior="estimated")),
            "calibrate, default (prior by CV)": lambda pr=pr: calibrate(pr),
        }
        for name, fn in steps.items():
            best = np.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn()
                best = min(best, time.perf_counter() - t0)
            rows.setdefault(name, []).append(f"{best:.3f} s")
    for name, cells in rows.items():
        print(_fmt_row(name, cells))


def load_dataset_problem(folder: Path) -> tuple[HandEyeProblem, int]:
    """A ``handeye-dataset/1`` folder as a problem with detections.

    Samples whose image shows no target are left out; the intrinsics are
    estimated from the detections when the dataset gives none. Returns the
    problem and the number of samples in the file.
    """
    from solver.detection import detect_target
    from solver.intrinsics import estimate_intrinsics

    meta = yaml.safe_load((folder / "dataset.yaml").read_text())
    t = meta["target"]
    spec = TargetSpec(
        type=t["type"],
        squares_x=int(t.get("squares_x", 0)),
        squares_y=int(t.get("squares_y", 0)),
        square_size_m=float(t.get("square_size_m", 0.0)),
        marker_size_m=float(t.get("marker_size_m", 0.0)),
        dictionary=str(t.get("dictionary", "")),
        family=str(t.get("family", "")),
        tag_id=int(t.get("id", 0)),
        size_m=float(t.get("size_m", 0.0)),
    )
    samples = []
    for i, s in enumerate(meta["samples"]):
        image = cv2.imread(str(folder / s["image"]), cv2.IMREAD_UNCHANGED)
        det = detect_target(image, spec) if image is not None else None
        if det is not None:
            samples.append(Sample(T_base_flange=pose_to_transform(s["tcp_pose"]),
                                  detection=det, index=i))
    cam = meta["camera"]
    if "K" in cam:
        intr = Intrinsics(K=cam["K"], dist=cam.get("dist", [0.0] * 5), width=cam["width"],
                          height=cam["height"], model=cam.get("distortion_model", "plumb_bob"))
    else:
        intr = estimate_intrinsics([s.detection for s in samples], cam["width"],
                                   cam["height"]).intrinsics
    return HandEyeProblem(setup=meta["setup"], samples=samples, intrinsics=intr,
                          target=spec), len(meta["samples"])


def ours_fit(options: SolveOptions):
    """``holdout_reprojection`` fit of our solve: (X, Y, intrinsics used)."""
    def fit(problem: HandEyeProblem):
        res = calibrate(problem, options)
        return res.X, res.Y, res.intrinsics
    return fit


def opencv_fit(method: str):
    """``holdout_reprojection`` fit of one OpenCV method."""
    return lambda problem: opencv_solve(problem, method)


REAL_OURS: dict[str, SolveOptions] = {
    "ours: default": SolveOptions(),
    "ours: intrinsics kept as given": SolveOptions(refine_intrinsics=False),
    "ours: intrinsics always refined": SolveOptions(refine_intrinsics=True),
    "ours: refined, robot exact": SolveOptions(model_robot_noise=False),
    "ours: robot noise (VCE)": SolveOptions(robot_prior="estimated"),
    "ours: robot-error field": SolveOptions(robot_error="field"),
}

JUDGED = {"robot_error": "gates"}
"""Options of the solve the real-data judgement scores (``--robot-error``)."""


SPLIT_LIMIT = 200
"""A real set with at most this many 4-fold splits is also scored on all of them."""


def real_table(seeds: list[int]) -> None:
    """4-fold held-out reprojection RMS on each real dataset: per fold
    shuffle and, for a set with few views, the mean over every split (the
    exact expectation over the shuffle, with its spread)."""
    if not DATASETS.is_dir():
        print(f"\nno real datasets at {DATASETS}")
        return
    try:
        import solver.detection  # noqa: F401
    except ImportError:
        print("\nsolver.detection is missing: real-data part skipped")
        return
    for folder in sorted(p for p in DATASETS.iterdir() if (p / "dataset.yaml").exists()):
        problem, total = load_dataset_problem(folder)
        splits = fold_partitions(len(problem.samples), 4, limit=SPLIT_LIMIT)
        every = f"all {len(splits)} splits" if splits else None
        print(f"\n{folder.name} ({problem.setup}): {len(problem.samples)} of {total} views "
              f"with the target; 4-fold held-out reprojection RMS [px], fold seeds {seeds}"
              + (f"; {every}: mean and sd over the splits" if every else ""))
        extra = [every, "sd"] if every else []
        print(_fmt_row("method", ["mean", *[f"seed {s}" for s in seeds], *extra]))
        fits = {name: ours_fit(o) for name, o in REAL_OURS.items()}
        fits.update({f"opencv {m}": opencv_fit(m) for m in ALL_METHODS})
        for name, fit in fits.items():
            vals = []
            for s in seeds:
                try:
                    vals.append(holdout_reprojection(problem, fit, k=4, seed=s).rms_px)
                except Exception as exc:  # noqa: BLE001 - a failing method is reported
                    print(f"  {name}: {exc}")
                    vals.append(float("nan"))
            cells = [f"{np.mean(vals):.3f}", *[f"{v:.3f}" for v in vals]]
            if splits:
                try:
                    r = holdout_over_splits(problem, fit, splits)
                    cells += [f"{r.mean_rms_px:.3f}", f"{r.sd_rms_px:.3f}"]
                except Exception as exc:  # noqa: BLE001 - a failing method is reported
                    print(f"  {name}: {exc}")
                    cells += ["nan", "nan"]
            print(_fmt_row(name, cells))


JUDGED_SHUFFLES = 3
"""Fold shuffles (seeds 0, 1, 2) judging a set with more than :data:`SPLIT_LIMIT` splits."""


def judged_splits(n: int) -> list[np.ndarray]:
    """The 4-fold splits the real-data judgement uses for ``n`` views: every
    split when there are at most :data:`SPLIT_LIMIT` (the exact expectation
    over the fold shuffle), else the shuffles of seeds 0..JUDGED_SHUFFLES-1."""
    return (fold_partitions(n, 4, limit=SPLIT_LIMIT)
            or [fold_assignment(n, 4, s) for s in range(JUDGED_SHUFFLES)])


def held_out_judgement(problem: HandEyeProblem,
                       splits: list[np.ndarray]) -> tuple[float, dict[str, float]]:
    """Mean held-out reprojection RMS [px] over ``splits`` of our default solve
    and of every OpenCV method: ``(ours, {method: theirs})``."""
    def mean_rms(fit) -> float:
        return holdout_over_splits(problem, fit, splits).mean_rms_px

    return (mean_rms(ours_fit(SolveOptions(**JUDGED))),
            {m: mean_rms(opencv_fit(m)) for m in ALL_METHODS})


def real_judgement() -> bool:
    """Whether our default solve predicts held-out views at least as well as
    the best OpenCV method on every real dataset, judged on
    :func:`judged_splits`; prints one line per dataset."""
    if not DATASETS.is_dir():
        print(f"\nno real datasets at {DATASETS}")
        return True
    print("\nreal-data judgement: ours (default) against the best OpenCV method, mean "
          "4-fold held-out reprojection RMS [px] (all splits, or seeds "
          f"0..{JUDGED_SHUFFLES - 1} for a set of many views)")
    ok = True
    for folder in sorted(p for p in DATASETS.iterdir() if (p / "dataset.yaml").exists()):
        problem, _ = load_dataset_problem(folder)
        splits = judged_splits(len(problem.samples))
        ours, theirs = held_out_judgement(problem, splits)
        best = min(theirs, key=theirs.get)
        passed = ours <= theirs[best]
        ok &= passed
        print(f"  {folder.name}: ours {ours:.3f} px, best OpenCV {best} {theirs[best]:.3f} px "
              f"on {len(splits)} splits: {'PASS' if passed else 'FAIL'}")
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=12, help="synthetic scenes per setup")
    ap.add_argument("--seeds", type=int, default=10, help="fold shuffles for the real data")
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--check", action="store_true",
                    help="only the real-data judgement; exit 1 if ours loses on a dataset")
    ap.add_argument("--robot-error", choices=("gates", "field"), default="gates",
                    help="the robot-error model of the solve the judgement scores")
    args = ap.parse_args(argv)
    JUDGED["robot_error"] = args.robot_error
    if args.check:
        return 0 if real_judgement() else 1
    if not args.skip_synthetic:
        synthetic_table(args.scenes)
        timing_table()
    if not args.skip_real:
        real_table(list(range(args.seeds)))
        return 0 if real_judgement() else 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
