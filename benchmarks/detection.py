"""Checkerboard detection speed and accuracy, and rendering speed (run by hand).

    .venv/bin/python benchmarks/detection.py [--frames N] [--repeat R]

One core (``cv2.setNumThreads(1)``). Methods:

- ``handeye``: :func:`solver.detection.detect_target` (downscaled
  ``findChessboardCorners`` + point-symmetry refinement at full resolution).
- ``handeye/subpix``: the same grid refined with windowed ``cornerSubPix``.
- ``FC+subpix11``: full-resolution ``findChessboardCorners`` and the classic
  ``cornerSubPix(11x11)``.
- ``SB``, ``SB+ACC``, ``SB+ACC+NORM``, ``SB+ACC+EXH``: ``findChessboardCornersSB``
  with no flag, ``CALIB_CB_ACCURACY``, plus ``CALIB_CB_NORMALIZE_IMAGE``, plus
  ``CALIB_CB_EXHAUSTIVE``.

Columns: median time per 1920x1200 frame on rendered and on real frames;
corner RMS error against the true projection on rendered frames (25x18
board, random poses, blur/noise/vignetting); RMS difference to SB+ACC on the
real ``rwhe-kuka2-eye-in-hand`` frames, and the reprojection RMS of
``cv2.calibrateCamera`` fitted to each method's real corners (lower means more
self-consistent corners). OpenCV's outputs are matched to the true / handeye
corners by nearest neighbour, so their orientation does not matter here.

Last, ``handeye`` on frames without a board (a shaded plain scene with sensor
noise, as the simulated cell serves when the target is out of view): the time
to say the board is not there, per noise level, for the simulated cell's 9x6
board and the 25x18 one.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from solver.detection import (  # noqa: E402
    detect_target,
    find_chessboard_grid,
    local_spacing,
    orient_grid,
    refine_corners,
)
from solver.problem import Intrinsics, TargetSpec  # noqa: E402
from solver.projection import project_points  # noqa: E402
from solver.render import RenderOptions, render_target  # noqa: E402
from solver.targets import target_center, target_outline, target_points  # noqa: E402
from solver.transforms import make_transform, rotvec_to_matrix  # noqa: E402

REAL = ROOT.parent / "shared" / "datasets" / "rwhe-kuka2-eye-in-hand"
SPEC = TargetSpec("checkerboard", squares_x=25, squares_y=18, square_size_m=0.015)
PATTERN = (24, 17)
NO_BOARD_SPEC = TargetSpec("checkerboard", squares_x=9, squares_y=6, square_size_m=0.03)
"""The simulated cell's board (configs/sim.yaml), for the frames without a board."""
CAMERA = Intrinsics(
    np.array([[1056.0, 0, 961], [0, 1056.5, 587], [0, 0, 1]]),
    np.array([-0.13, 0.105, 0.0001, 0.0007, -0.06]), 1920, 1200,
)


def _handeye(img: np.ndarray) -> np.ndarray | None:
    det = detect_target(img, SPEC)
    return None if det is None else det.corners_px


def _handeye_subpix(img: np.ndarray) -> np.ndarray | None:
    grid = find_chessboard_grid(img, *PATTERN)
    if grid is None:
        return None
    grid = orient_grid(img, grid)
    out, ok = refine_corners(
        img, grid.reshape(-1, 2), local_spacing(grid), window_fraction=0.45, method="subpix"
    )
    return out if ok.all() else None


def _fc_subpix(img: np.ndarray) -> np.ndarray | None:
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    ok, c = cv2.findChessboardCorners(img, PATTERN, flags=flags)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 1e-3)
    return cv2.cornerSubPix(img, c, (11, 11), (-1, -1), crit).reshape(-1, 2)


def _sb(flags: int) -> Callable[[np.ndarray], np.ndarray | None]:
    def run(img: np.ndarray) -> np.ndarray | None:
        ok, c = cv2.findChessboardCornersSB(img, PATTERN, flags=flags)
        return c.reshape(-1, 2) if ok else None

    return run


METHODS: dict[str, Callable[[np.ndarray], np.ndarray | None]] = {
    "handeye": _handeye,
    "handeye/subpix": _handeye_subpix,
    "FC+subpix11": _fc_subpix,
    "SB": _sb(0),
    "SB+ACC": _sb(cv2.CALIB_CB_ACCURACY),
    "SB+ACC+NORM": _sb(cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE),
    "SB+ACC+EXH": _sb(cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_EXHAUSTIVE),
}
QUICK = ("handeye", "handeye/subpix", "FC+subpix11", "SB+ACC")


def rendered_frames(n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` images of the whole board at random poses with their true corners."""
    _, pts = target_points(SPEC)
    frames = []
    while len(frames) < n:
        k = len(frames)
        R = rotvec_to_matrix([0, 0, rng.uniform(-np.pi, np.pi)]) @ rotvec_to_matrix(
            [*rng.uniform(-0.6, 0.6, 2), 0]
        )
        centre = np.array([*rng.uniform(-0.06, 0.06, 2), rng.uniform(0.45, 0.8)])
        T = make_transform(R, centre - R @ target_center(SPEC))
        outline = project_points(target_outline(SPEC), T, CAMERA)
        if outline.min() < 20 or (outline.max(axis=0) > [1900, 1180]).any():
            continue
        opts = RenderOptions(
            blur_sigma_px=[0.0, 0.6, 1.0, 1.6][k % 4], noise_std=[0.0, 2.0, 4.0][k % 3],
            gain=rng.uniform(0.6, 0.9), offset=rng.uniform(10, 40), vignetting=0.3,
        )
        frames.append((render_target(SPEC, CAMERA, T, opts, rng), project_points(pts, T, CAMERA)))
    return frames


def frames_without_board(n: int, noise_std: float, rng: np.random.Generator,
                         size: tuple[int, int] = (1280, 1024)) -> list[np.ndarray]:
    """``n`` frames of a shaded plain scene with Gaussian sensor noise, no board."""
    w, h = size
    ramp = np.linspace(60.0, 160.0, w)[None, :] + np.linspace(0.0, 30.0, h)[:, None]
    return [np.clip(ramp + rng.normal(0.0, noise_std, (h, w)), 0, 255).astype(np.uint8)
            for _ in range(n)]


def timed(fn: Callable, img: np.ndarray, repeat: int) -> tuple[np.ndarray | None, float, float]:
    """Output, best wall time and best CPU time [s] of ``repeat`` calls."""
    wall = cpu = np.inf
    out = None
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn(img)
        wall = min(wall, time.perf_counter() - t)
        cpu = min(cpu, time.process_time() - c)
    return out, wall, cpu


def matched(found: np.ndarray, reference: np.ndarray) -> np.ndarray | None:
    """``found`` re-ordered like ``reference`` (nearest neighbours), or None."""
    d, i = cKDTree(found).query(reference)
    if len(set(i.tolist())) != len(reference) or d.max() > 3.0:
        return None
    return found[i]


def rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def calibration_rms(corner_sets: list[np.ndarray], size: tuple[int, int]) -> float:
    _, pts = target_points(SPEC)
    obj = [pts.astype(np.float32)] * len(corner_sets)
    img = [c.astype(np.float32).reshape(-1, 1, 2) for c in corner_sets]
    rms_px, *_ = cv2.calibrateCamera(obj, img, size, None, None)
    return float(rms_px)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12, help="rendered frames")
    ap.add_argument("--repeat", type=int, default=3, help="timing repeats (best kept)")
    ap.add_argument("--slow-repeat", type=int, default=1, help="repeats for SB methods")
    ap.add_argument("--no-board", type=int, default=6, help="frames without a board per noise")
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    rng = np.random.default_rng(2024)

    render_ms = {}
    for w, h in [(1280, 1024), (1920, 1200)]:
        cam = Intrinsics(CAMERA.K * [[w / 1920], [h / 1200], [1]], CAMERA.dist, w, h)
        T = make_transform(rotvec_to_matrix([0.3, -0.2, 0.4]), [-0.2, -0.13, 0.6])
        opts = RenderOptions(blur_sigma_px=0.8, noise_std=2.0, vignetting=0.2)
        _, wall, cpu = timed(
            lambda _, c=cam, p=T, o=opts: render_target(SPEC, c, p, o, rng), None, 5
        )
        render_ms[(w, h)] = (1000 * wall, 1000 * cpu)

    frames = rendered_frames(args.frames, rng)
    real = sorted((REAL / "images").glob("*.png")) if REAL.is_dir() else []
    real_imgs = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in real]

    rows = []
    results_real: dict[str, list[np.ndarray | None]] = {}
    methods = {k: v for k, v in METHODS.items() if not args.quick or k in QUICK}
    for name, fn in methods.items():
        repeat = args.slow_repeat if name.startswith("SB") else args.repeat
        t_r, errs, misses = [], [], 0
        for img, truth in frames:
            out, dt, dc = timed(fn, img, repeat)
            t_r.append((dt, dc))
            m = None if out is None else matched(out, truth)
            if m is None:
                misses += 1
            else:
                errs.append(rms(m, truth))
        t_real, outs = [], []
        for img in real_imgs:
            out, dt, dc = timed(fn, img, repeat)
            t_real.append((dt, dc))
            outs.append(out)
        results_real[name] = outs
        rows.append([name, t_r, errs, misses, t_real])

    ours = results_real["handeye"]
    reference = results_real["SB+ACC"]
    size = (1920, 1200)
    print(f"\nrendered: {len(frames)} frames 1920x1200, 25x18 board; real: {len(real)} rwhe frames")
    print("times: median over frames of the best of the repeats, wall / CPU [ms]")
    print(f"{'':<15} {'rendered':>13} {'real':>13} {'err px':>7} {'err px':>7} {'':>4}"
          f" {'vs SB+ACC':>9} {'calib':>7} {'found':>5}")
    print(f"{'method':<15} {'wall/cpu ms':>13} {'wall/cpu ms':>13} {'RMS':>7} {'max':>7}"
          f" {'miss':>4} {'RMS px':>9} {'RMS px':>7} {'real':>5}")
    for name, t_r, errs, misses, t_real in rows:
        outs = results_real[name]
        aligned = [
            None if o is None or r is None else matched(o, r)
            for o, r in zip(outs, ours, strict=True)
        ]
        diffs = []
        for a, sb, r in zip(aligned, reference, ours, strict=True):
            ref = None if sb is None or r is None else matched(sb, r)
            if a is not None and ref is not None:
                diffs.append(rms(a, ref))
        good = [a for a in aligned if a is not None]
        calib = calibration_rms(good, size) if len(good) >= 3 else float("nan")
        tr = np.median(np.array(t_r), axis=0) * 1000
        tq = np.median(np.array(t_real), axis=0) * 1000 if t_real else [np.nan, np.nan]
        print(
            f"{name:<15} {tr[0]:6.0f}/{tr[1]:<6.0f} {tq[0]:6.0f}/{tq[1]:<6.0f} "
            f"{np.sqrt(np.mean(np.square(errs))) if errs else float('nan'):7.3f} "
            f"{max(errs) if errs else float('nan'):7.3f} {misses:4d} "
            f"{np.sqrt(np.mean(np.square(diffs))) if diffs else float('nan'):9.3f} "
            f"{calib:7.3f} {sum(o is not None for o in outs):5d}"
        )
    print(f"\nhandeye on {args.no_board} frames 1280x1024 without a board (wall ms):")
    boards = {"9x6 squares": NO_BOARD_SPEC, "25x18 squares": SPEC}
    print(f"{'noise std':>9}" + "".join(f" {name + ' median/max':>25}" for name in boards)
          + f" {'found':>5}")
    for noise in (2.0, 3.0, 6.0, 12.0):
        cells, found = [], 0
        frames = frames_without_board(args.no_board, noise, rng)
        for spec in boards.values():
            times = []
            for img in frames:
                out, dt, _ = timed(lambda i, s=spec: detect_target(i, s), img, 1)
                times.append(dt)
                found += out is not None
            cells.append(f"{1000 * np.median(times):.0f}/{1000 * max(times):.0f}")
        print(f"{noise:9.0f}" + "".join(f" {c:>25}" for c in cells) + f" {found:5d}")
    print("\nrender_target (blur, noise, vignetting, supersample 3):")
    for (w, h), (wall, cpu) in render_ms.items():
        print(f"  {w}x{h}: {wall:.0f} ms wall, {cpu:.0f} ms CPU (best of 5)")


if __name__ == "__main__":
    main()
