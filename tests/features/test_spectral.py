"""Laplace–Beltrami eigenpairs and the spectral descriptors built on them."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import shapecorr_rs as sc
from conftest import bumpy_ellipsoid, sphere
from shapecorr.features import spectral


@pytest.fixture(scope="module")
def unit_sphere():
    v, f = sphere(4)
    return sc.Mesh(v / np.linalg.norm(v, axis=1, keepdims=True), f)


def test_laplacian_rows_sum_to_zero_and_mass_tiles_the_area(unit_sphere):
    for mass in ["voronoi", "barycentric"]:
        stiffness, m = unit_sphere.laplacian(mass)
        np.testing.assert_allclose(stiffness.sum(axis=1), 0.0, atol=1e-10)
        assert (stiffness - stiffness.T).count_nonzero() == 0
        assert m.sum() == pytest.approx(unit_sphere.area, rel=1e-10)


def test_eigenvectors_are_mass_orthonormal(unit_sphere):
    s = spectral.laplace_beltrami(unit_sphere, k=30)
    gram = s.evecs.T @ (s.mass[:, None] * s.evecs)
    np.testing.assert_allclose(gram, np.eye(30), atol=1e-8)
    assert np.all(np.diff(s.evals) >= 0) and s.evals[0] == pytest.approx(0.0, abs=1e-8)


def test_sphere_spectrum_is_l_times_l_plus_one(unit_sphere):
    s = spectral.laplace_beltrami(unit_sphere, k=16)
    expected = np.repeat([0, 2, 6, 12], [1, 3, 5, 7])
    np.testing.assert_allclose(s.evals, expected, rtol=0.01, atol=1e-6)


def test_hks_and_geometry_vector_are_invariant_to_rigid_motion():
    v, f = bumpy_ellipsoid(3)
    moved = v @ Rotation.from_euler("zyx", [0.4, 1.2, -0.7]).as_matrix().T + 5.0
    a = spectral.laplace_beltrami(sc.Mesh(v, f), k=40)
    b = spectral.laplace_beltrami(sc.Mesh(moved, f), k=40)
    np.testing.assert_allclose(b.evals, a.evals, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(spectral.hks(b), spectral.hks(a), rtol=1e-5, atol=1e-8)
    # λ_max inside the spectrum, as fitted on training shapes; rounding can rotate the basis
    # within near-degenerate eigenspaces, which the B-spline weights see at the 1e-5 level.
    lmax = float(np.percentile(a.evals, 90))
    ga, gb = spectral.geometry_vector(a, lmax), spectral.geometry_vector(b, lmax)
    np.testing.assert_allclose(gb, ga, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(ga, axis=1), 1.0, atol=1e-12)
    assert spectral.hks(a).shape == (len(v), 101) and ga.shape == (len(v), 150)


def test_bspline_basis_is_a_partition_of_unity_inside_the_range():
    x = np.linspace(0, 10, 201)[:-1]
    basis = spectral.bspline_basis(x, 150, 10.0)
    np.testing.assert_allclose(basis.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(basis >= 0)
    assert np.all(spectral.bspline_basis(np.array([10.5]), 150, 10.0) == 0)


def test_geometry_vector_range_is_fitted_on_training_spectra(unit_sphere):
    s = spectral.laplace_beltrami(unit_sphere, k=16)
    assert spectral.fit_geometry_vector_range([s, s], 100) == pytest.approx(s.evals.max())


def test_bad_k_is_rejected(unit_sphere):
    with pytest.raises(ValueError, match="k must be"):
        spectral.laplace_beltrami(unit_sphere, k=unit_sphere.n_vertices)
