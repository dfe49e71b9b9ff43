"""Held-out reprojection error: how well a calibration predicts views it did not use.

Real data has no ground truth. A calibration is judged instead by k-fold
cross-validation: fit on k-1 folds, then for every held-out view ``j`` predict
``C_j = inv(X) @ M_j @ Y`` from its reported robot pose alone, reproject the
target points and compare with the detected corners.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from itertools import combinations

import numpy as np

from solver.problem import HandEyeProblem, Intrinsics
from solver.quality import predicted_camera_target, reprojection_errors
from solver.transforms import Array

FitResult = tuple[Array, Array] | tuple[Array, Array, Intrinsics]


@dataclass
class CrossValResult:
    """Held-out reprojection RMS [px].

    Attributes
    ----------
    rms_px : RMS over all held-out corners of all folds.
    per_fold_rms_px : RMS over the held-out corners of each fold.
    per_view_rms_px : ``{sample index: RMS}`` of every held-out view.
    """

    rms_px: float
    per_fold_rms_px: list[float]
    per_view_rms_px: dict[int, float] = field(default_factory=dict)


def fold_assignment(n: int, k: int, seed: int = 0) -> np.ndarray:
    """Fold number (0..k-1) of each of ``n`` samples: a seeded shuffle dealt round-robin."""
    order = np.random.default_rng(seed).permutation(n)
    folds = np.empty(n, dtype=int)
    folds[order] = np.arange(n) % k
    return folds


def fold_partitions(n: int, k: int, limit: int = 1000) -> list[np.ndarray] | None:
    """Every split of ``n`` samples into ``k`` folds of the sizes
    :func:`fold_assignment` deals (``n // k`` or one more), as fold-number
    arrays; None when there are more than ``limit``.

    The folds are unlabelled: each split appears once (8 samples into 4 folds
    of two: 105 splits).
    """
    if not 1 <= k <= n:
        raise ValueError(f"k must be in 1..{n} for {n} samples, got {k}")
    sizes = sorted(np.bincount(np.arange(n) % k).tolist())
    out: list[np.ndarray] = []

    def place(rest: tuple[int, ...], sizes: list[int], folds: np.ndarray, f: int) -> bool:
        if not rest:
            out.append(folds.copy())
            return len(out) <= limit
        first, others = rest[0], rest[1:]
        for size in sorted(set(sizes)):
            left = list(sizes)
            left.remove(size)
            for mates in combinations(others, size - 1):
                block = (first, *mates)
                folds[list(block)] = f
                if not place(tuple(i for i in others if i not in mates), left, folds, f + 1):
                    return False
        return True

    complete = place(tuple(range(n)), sizes, np.zeros(n, dtype=int), 0)
    return out if complete else None


def _held_out_errors(problem: HandEyeProblem, motions: list[Array], out: FitResult,
                     test: list[int]) -> dict[int, tuple[float, int]]:
    """``{position in problem.samples: (square sum [px^2], corners)}`` of the
    held-out views ``test`` that have a detection, predicted by a fit's result."""
    X, Y = out[0], out[1]
    intr = out[2] if len(out) > 2 else problem.intrinsics
    errors = {}
    for i in test:
        s = problem.samples[i]
        if s.detection is None:
            continue
        e = reprojection_errors(s.detection, predicted_camera_target(X, Y, motions[i]), intr)
        errors[i] = (float(np.sum(e**2)), len(s.detection))
    return errors


def _fold_errors(problem: HandEyeProblem, fit: Callable[[HandEyeProblem], FitResult],
                 motions: list[Array], folds: np.ndarray, f: int,
                 cache: dict[frozenset[int], dict[int, tuple[float, int]]] | None = None,
                 ) -> dict[int, tuple[float, int]]:
    train = frozenset(i for i, g in enumerate(folds) if g != f)
    if cache is not None and train in cache:
        return cache[train]
    out = fit(replace(problem, samples=[problem.samples[i] for i in sorted(train)]))
    errors = _held_out_errors(problem, motions, out, [i for i, g in enumerate(folds) if g == f])
    if cache is not None:
        cache[train] = errors
    return errors


def _rms(errors: list[tuple[float, int]]) -> float:
    total = sum(c for _, c in errors)
    return float(np.sqrt(sum(sq for sq, _ in errors) / total)) if total else float("nan")


def holdout_reprojection(
    problem: HandEyeProblem,
    fit: Callable[[HandEyeProblem], FitResult],
    k: int = 4,
    seed: int = 0,
    folds: np.ndarray | None = None,
    cache: dict | None = None,
) -> CrossValResult:
    """k-fold held-out reprojection RMS of a fitting method.

    Parameters
    ----------
    problem : samples to split (those without a detection are never held out
        for scoring but are used for fitting).
    fit : maps the training problem to ``(X, Y)`` or ``(X, Y, intrinsics)``
        (the intrinsics to predict with, e.g. when the fit refines them).
    k : number of folds (at least 2, at most the number of samples).
    seed : fold shuffle.
    folds : fold number of each sample (overrides ``k`` and ``seed``).
    cache : a dict kept between calls with the same ``problem`` and ``fit``:
        a training set already fitted is not fitted again.
    """
    n = len(problem.samples)
    if folds is None:
        if not 2 <= k <= n:
            raise ValueError(f"k must be in 2..{n} for {n} samples, got {k}")
        folds = fold_assignment(n, k, seed)
    folds = np.asarray(folds, dtype=int)
    motions = problem.motions()
    fold_rms: list[float] = []
    per_view: dict[int, float] = {}
    every: list[tuple[float, int]] = []
    for f in range(int(folds.max()) + 1):
        errors = _fold_errors(problem, fit, motions, folds, f, cache)
        for i, (sq, cnt) in errors.items():
            per_view[problem.samples[i].index] = float(np.sqrt(sq / cnt))
        fold_rms.append(_rms(list(errors.values())))
        every.extend(errors.values())
    return CrossValResult(rms_px=_rms(every), per_fold_rms_px=fold_rms, per_view_rms_px=per_view)


@dataclass
class SplitsResult:
    """Held-out reprojection RMS [px] over several fold splits.

    Attributes
    ----------
    mean_rms_px : mean over the splits of each split's held-out RMS.
    sd_rms_px : its standard deviation over the splits.
    per_split_rms_px : held-out RMS of every split, in the given order.
    n_fits : distinct training sets fitted.
    """

    mean_rms_px: float
    sd_rms_px: float
    per_split_rms_px: list[float]
    n_fits: int


def holdout_over_splits(
    problem: HandEyeProblem,
    fit: Callable[[HandEyeProblem], FitResult],
    splits: list[np.ndarray],
) -> SplitsResult:
    """:func:`holdout_reprojection` over each of ``splits`` (fold-number
    arrays, e.g. every split from :func:`fold_partitions`), fitting each
    distinct training set once. On few views the held-out RMS of one split is
    a noisy judge; the mean over every split is its exact expectation over
    the fold shuffle."""
    cache: dict = {}
    rms = [holdout_reprojection(problem, fit, folds=f, cache=cache).rms_px for f in splits]
    return SplitsResult(mean_rms_px=float(np.mean(rms)), sd_rms_px=float(np.std(rms)),
                        per_split_rms_px=rms, n_fits=len(cache))
