"""Fold splits for held-out reprojection: every split of a small set, and the
mean over several splits fitting each training set once."""

from __future__ import annotations

import numpy as np
import pytest

from solver.crossval import (
    fold_assignment,
    fold_partitions,
    holdout_over_splits,
    holdout_reprojection,
)
from solver.synthetic import realistic_scene


def _blocks(folds: np.ndarray) -> frozenset[frozenset[int]]:
    return frozenset(frozenset(np.flatnonzero(folds == f).tolist())
                     for f in range(folds.max() + 1))


def test_eight_samples_split_into_four_folds_of_two_in_105_ways():
    splits = fold_partitions(8, 4)
    assert len(splits) == 105
    assert len({_blocks(f) for f in splits}) == 105
    assert all(sorted(np.bincount(f)) == [2, 2, 2, 2] for f in splits)


def test_splits_have_the_fold_sizes_of_a_shuffle():
    splits = fold_partitions(9, 4, limit=2000)
    assert len(splits) == 1260
    assert all(sorted(np.bincount(f)) == sorted(np.bincount(fold_assignment(9, 4))) for f in splits)


def test_every_shuffle_is_one_of_the_splits():
    splits = {_blocks(f) for f in fold_partitions(8, 4)}
    assert all(_blocks(fold_assignment(8, 4, seed)) in splits for seed in range(20))


def test_too_many_splits_give_none():
    assert fold_partitions(28, 4, limit=1000) is None
    assert fold_partitions(10, 4, limit=6299) is None
    assert len(fold_partitions(10, 4, limit=6300)) == 6300


def test_over_splits_each_training_set_is_fitted_once():
    scene = realistic_scene("eye_to_hand", 8, np.random.default_rng(3))
    fitted = []

    def fit(p):
        fitted.append(frozenset(s.index for s in p.samples))
        return scene.X_true, scene.Y_true

    out = holdout_over_splits(scene.problem, fit, fold_partitions(8, 4))
    assert out.n_fits == len(fitted) == len(set(fitted)) == 28
    assert len(out.per_split_rms_px) == 105


def test_over_splits_scores_each_split_as_one_holdout_does():
    scene = realistic_scene("eye_in_hand", 8, np.random.default_rng(4))

    def fit(p):
        X = scene.X_true.copy()
        X[0, 3] += 1e-4 * sum(s.index for s in p.samples)
        return X, scene.Y_true

    splits = [fold_assignment(8, 4, seed) for seed in range(3)]
    out = holdout_over_splits(scene.problem, fit, splits)
    alone = [holdout_reprojection(scene.problem, fit, folds=f).rms_px for f in splits]
    np.testing.assert_allclose(out.per_split_rms_px, alone)
    assert out.mean_rms_px == pytest.approx(np.mean(alone))
    assert len(set(np.round(alone, 9))) == 3
