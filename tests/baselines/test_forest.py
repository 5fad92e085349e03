"""The random-forest baseline on descriptors with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("sklearn")

from shapecorr.baselines import forest  # noqa: E402


def _data(n_classes=200, n_shapes=6, noise=0.05, seed=0):
    rng = np.random.default_rng(seed)
    positions = rng.normal(size=(n_classes, 3))
    centres = rng.normal(size=(n_classes, 16))
    x = [centres + noise * rng.normal(size=centres.shape) for _ in range(n_shapes)]
    y = [np.arange(n_classes) for _ in range(n_shapes)]
    return np.concatenate(x).astype(np.float32), np.concatenate(y), positions, centres, rng


def test_forest_recognises_noisy_descriptors():
    x, y, positions, centres, rng = _data()
    model = forest.DescriptorForest(forest.ForestConfig(n_trees=8, seed=1), n_jobs=1)
    model.fit(x, y, positions)
    test = (centres + 0.05 * rng.normal(size=centres.shape)).astype(np.float32)
    pred = model.predict(test)
    assert np.mean(pred == np.arange(len(centres))) > 0.8
    votes = model.votes(test)
    np.testing.assert_allclose(np.asarray(votes.sum(axis=1)).ravel(), 1.0)


def test_forest_is_reproducible_and_drops_unknown_labels():
    x, y, positions, centres, _ = _data(n_classes=50)
    y = y.copy()
    y[::7] = -1
    a = forest.DescriptorForest(forest.ForestConfig(n_trees=3, seed=4), n_jobs=1)
    b = forest.DescriptorForest(forest.ForestConfig(n_trees=3, seed=4), n_jobs=1)
    q = centres.astype(np.float32)
    pa, pb = a.fit(x, y, positions).predict(q), b.fit(x, y, positions).predict(q)
    np.testing.assert_array_equal(pa, pb)


def test_forest_rejects_bad_input():
    x, y, positions, _, _ = _data(n_classes=20)
    model = forest.DescriptorForest(forest.ForestConfig(n_trees=2))
    with pytest.raises(RuntimeError, match="fit"):
        model.predict(x)
    bad = x.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        model.fit(bad, y, positions)
    with pytest.raises(ValueError, match="classes"):
        model.fit(x, y, positions[:10])
    with pytest.raises(ValueError, match="match"):
        model.fit(x, y[:-1], positions)
