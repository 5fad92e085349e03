"""SHOT descriptors through the Python API: dimensions, norm, invariances."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import shapecorr_rs as sc
from conftest import bumpy_ellipsoid


@pytest.fixture(scope="module")
def shape():
    return bumpy_ellipsoid(4, seed=3)


@pytest.mark.parametrize(("n_bins", "dim"), [(10, 352), (16, 544)])
def test_shot_dimensions_and_unit_norm(shape, n_bins, dim):
    s = sc.Mesh(*shape).shot(0.08, n_bins=n_bins)
    d = s.descriptors
    assert s.sparse_support.size == 0
    np.testing.assert_array_equal(np.asarray(s), d)
    assert d.shape == (len(shape[0]), dim) and d.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)


def test_shot_invariant_to_rigid_motion(shape):
    v, f = shape
    rot = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    moved = v @ rot.T + np.array([3.0, -2.0, 0.5])
    a = sc.Mesh(v, f).shot(0.08).descriptors
    b = sc.Mesh(moved, f).shot(0.08).descriptors
    close = np.linalg.norm(a - b, axis=1) < 1e-3
    assert close.mean() > 0.99, close.mean()


def test_shot_invariant_to_vertex_reordering(shape):
    v, f = shape
    perm = np.random.default_rng(1).permutation(len(v))
    inverse = np.argsort(perm)
    a = sc.Mesh(v, f).shot(0.08).descriptors
    b = sc.Mesh(v[perm], inverse[f]).shot(0.08).descriptors
    np.testing.assert_allclose(b[inverse], a, atol=1e-4)


def test_shot_rejects_bad_parameters(shape):
    m = sc.Mesh(*shape)
    with pytest.raises(ValueError):
        m.shot(0.08, n_bins=0)
    with pytest.raises(ValueError):
        m.shot(-1.0)
