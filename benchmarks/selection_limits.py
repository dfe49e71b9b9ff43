"""How far any choice of N stations can get below random 2N, by the planner's model.

``benchmarks/planning.py`` compares the planner's N stations with 2N random
ones. This asks whether a different selection could do better: for both
simulated cells, at several corner noise levels, it picks N stations from
the planner's feasible candidates together with the random visible views
(so every station either side could take is available) by

- ``planner (D joint)``: the planner's criterion, ``log det`` of the
  information of X and Y, on its own pool (:func:`planner.candidates.candidate_pool`);
- ``D joint, all views``: the same criterion on every candidate;
- ``A <column>``: the predicted 1-sigma of that one column itself (greedy,
  then single swaps while one lowers it), so each column gets the design
  that favours it most;

and prints, per column, the predicted 1-sigma of each design over that of
random 2N (median over trials; random 2N is the median over 20 draws from
the visible views). Below 1, some N stations beat random 2N in that column.

Last, the floor: with perfect corners and every other unknown known, each
station constrains a mount's translation only through the reported flange
position, so no N stations give it a 1-sigma below
``robot_trans_noise / sqrt(N)`` per axis; the ``floor`` row divides that
by random 2N's predicted translation 1-sigma. Rotations have no such
design-free floor (their information grows with the lever arms).

Run by hand::

    .venv/bin/python benchmarks/selection_limits.py [--trials 4] [--pixel-noise-px 0.005 0.05 0.2]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.planning import CONFIGS, SIZES, load_cell, visible_pool  # noqa: E402
from planner.candidates import candidate_pool  # noqa: E402
from planner.plan import PlanRequest, request_information  # noqa: E402
from planner.selection import (  # noqa: E402
    SIGMA_KEYS,
    d_optimal,
    information_factors,
    prior_information,
    sigma_from_information,
)

COLUMNS = ("X deg", "X mm", "Y deg", "Y mm")
_SCALE = np.array([np.degrees(1.0)] * 3 + [1000.0] * 3 + [np.degrees(1.0)] * 3 + [1000.0] * 3)


def sigmas(F: np.ndarray) -> np.ndarray:
    """Predicted 1-sigma of the four columns from an information (12, 12)."""
    s = sigma_from_information(F)
    return np.array([s[k] for k in SIGMA_KEYS])


def column_variance(column: int) -> Callable[[np.ndarray], np.ndarray]:
    """Mean variance of one column's three axes for a batch of informations (..., 12, 12)."""
    axes = slice(3 * column, 3 * column + 3)

    def value(F: np.ndarray) -> np.ndarray:
        d = np.diagonal(np.linalg.inv(F), axis1=-2, axis2=-1) * _SCALE**2
        return d[..., axes].mean(axis=-1)
    return value


def a_optimal(F_k: np.ndarray, n: int, prior: np.ndarray,
              value: Callable[[np.ndarray], np.ndarray], max_swaps: int = 200) -> list[int]:
    """``n`` of the stations ``F_k`` (K, 12, 12) minimising ``value``: greedy, then
    single swaps while one lowers it."""
    K = len(F_k)
    picked: list[int] = []
    free = np.ones(K, dtype=bool)
    F = prior.copy()
    for _ in range(n):
        v = np.where(free, value(F[None] + F_k), np.inf)
        best = int(np.argmin(v))
        picked.append(best)
        free[best] = False
        F = F + F_k[best]
    for _ in range(max_swaps):
        current = float(value(F))
        change = None
        for j, s in enumerate(picked):
            v = np.where(free, value((F - F_k[s])[None] + F_k), np.inf)
            c = int(np.argmin(v))
            if v[c] < current * (1 - 1e-9):
                current, change = float(v[c]), (j, c)
        if change is None:
            break
        j, c = change
        F = F - F_k[picked[j]] + F_k[c]
        free[picked[j]], free[c] = True, False
        picked[j] = c
    return picked


def limits(request: PlanRequest, n: int, trials: int) -> dict[str, np.ndarray]:
    """Median ratio to random 2N of each design's predicted 1-sigma, per column."""
    prior = prior_information(np.radians(request.X_guess_rot_err_deg), request.X_guess_trans_err_m,
                              np.radians(request.Y_guess_rot_err_deg), request.Y_guess_trans_err_m)
    rows: dict[str, list[np.ndarray]] = {}
    for trial in range(trials):
        pool = candidate_pool(dataclasses.replace(request, seed=trial))
        visible = visible_pool(request, trial)
        F_pool = request_information(request, pool.jacobians)
        F_visible = request_information(request, visible.jacobians)
        F_all = np.concatenate([F_pool, F_visible])
        rng = np.random.default_rng(trial)
        random2 = np.median([sigmas(F_visible[rng.choice(len(F_visible), 2 * n,
                                                         replace=False)].sum(axis=0))
                             for _ in range(20)], axis=0)
        planned = d_optimal(information_factors(F_pool), n, prior)
        rows.setdefault("planner (D joint)", []).append(sigmas(F_pool[planned].sum(axis=0))
                                                        / random2)
        joint = d_optimal(information_factors(F_all), n, prior)
        rows.setdefault("D joint, all views", []).append(sigmas(F_all[joint].sum(axis=0))
                                                         / random2)
        for c, name in enumerate(COLUMNS):
            pick = a_optimal(F_all, n, prior, column_variance(c))
            rows.setdefault(f"A {name}, all views", []).append(
                sigmas(F_all[pick].sum(axis=0)) / random2)
        floor_mm = 1000.0 * request.robot_trans_noise_m / np.sqrt(n)
        rows.setdefault("floor", []).append(
            np.array([np.nan, floor_mm / random2[1], np.nan, floor_mm / random2[3]]))
    return {k: np.median(v, axis=0) for k, v in rows.items()}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=4, help="candidate pools per cell and N")
    ap.add_argument("--pixel-noise-px", type=float, nargs="+", default=[0.005, 0.05, 0.2],
                    help="corner noise levels [px] (the rendered images have about 0.005)")
    args = ap.parse_args(argv)
    print("predicted 1-sigma of N stations / random 2N (median over trials; < 1: those N "
          "stations beat random 2N in that column); robot noise as the config's planner assumes")
    head = f"{'setup':<12} {'px':>6} {'N':>3} {'design':<20}" + "".join(f"{c:>8}" for c in COLUMNS)
    print(head)
    print("-" * len(head))
    for path in CONFIGS:
        cell = load_cell(path)
        for px in args.pixel_noise_px:
            # the information of X and Y alone (12 x 12): intrinsics known, any target size
            request = dataclasses.replace(cell.request, pixel_noise_px=px, intrinsics_sigma=None,
                                          min_target_px=0.0)
            for n in SIZES:
                for name, ratio in limits(request, n, args.trials).items():
                    cols = "".join(f"{'':>8}" if np.isnan(r) else f"{r:>8.2f}" for r in ratio)
                    print(f"{cell.name:<12} {px:>6g} {n:>3} {name:<20}{cols}")
                print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
