"""The spectrum solved in slices (``laplace_beltrami(..., slice_pairs=75)``, what precompute
uses since 2026-12-22) against one shift-invert solve of all k pairs (``slice_pairs=None``,
what it used before): the same eigenvalues and, within a stated tolerance, the same HKS,
geometry vector and cached descriptors.

Tolerances (measured on FAUST tr_reg_000/017/093, k = 300, scipy 1.17.1: eigenvalues 1.5e-14
relative, HKS 3e-15 and geometry vector 2e-13 relative L2; docs/precompute.md): eigenvalues
1e-10 relative, HKS and geometry vector 1e-8 relative L2, the float32 descriptors of a cache
sample 1e-6 relative L2 and 1e-5 absolute. Near-equal eigenvalues may be returned in another
rotation of their eigenspace by another solve (as by another ``v0``), which HKS and the
geometry vector see only through weights that differ by the eigenvalues' tiny difference."""

from __future__ import annotations

import numpy as np
import pytest

import shapecorr_rs as sc
from conftest import bumpy_ellipsoid, data_root, one_blas_thread, sphere
from shapecorr import cache
from shapecorr.cache import format as cache_format
from shapecorr.features import spectral

FAUST_000 = data_root() / "MPI-FAUST" / "training" / "registrations" / "tr_reg_000.ply"


def _rel(a, b) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def _solves(monkeypatch) -> list[int]:
    """The number of pairs of each eigsh call laplace_beltrami makes, recorded."""
    calls: list[int] = []
    solve = spectral._eigsh

    def counted(stiffness, massm, k, *rest):
        calls.append(k)
        return solve(stiffness, massm, k, *rest)

    monkeypatch.setattr(spectral, "_eigsh", counted)
    return calls


def _assert_same_spectral_descriptors(sliced, whole, lambda_max):
    lam, ref = sliced.evals[1:], whole.evals[1:]
    assert np.max(np.abs(lam - ref) / ref) < 1e-10
    assert _rel(spectral.hks(sliced), spectral.hks(whole)) < 1e-8
    gv = spectral.geometry_vector(sliced, lambda_max)
    assert _rel(gv, spectral.geometry_vector(whole, lambda_max)) < 1e-8


def test_sliced_spectrum_matches_one_solve_on_a_shape_without_symmetries(monkeypatch):
    mesh = sc.Mesh(*bumpy_ellipsoid(4))  # 2562 vertices
    calls = _solves(monkeypatch)
    with one_blas_thread():
        sliced = spectral.laplace_beltrami(mesh, 150, slice_pairs=40)
        assert len(calls) >= 4, f"solved in {calls}: not sliced"
        whole = spectral.laplace_beltrami(mesh, 150, slice_pairs=None)
    assert calls[-1] == 150
    _assert_same_spectral_descriptors(sliced, whole, float(np.percentile(whole.evals, 99)))
    gram = sliced.evecs.T @ (sliced.mass[:, None] * sliced.evecs)
    np.testing.assert_allclose(gram, np.eye(150), atol=1e-8)


def test_sliced_spectrum_keeps_whole_eigenspaces_of_the_sphere():
    """The unit sphere's eigenvalues l(l + 1) come 2l + 1 at a time (up to the mesh's
    error): a cut inside such a cluster would mix two solves' rotations of it."""
    v, f = sphere(4)
    mesh = sc.Mesh(v / np.linalg.norm(v, axis=1, keepdims=True), f)
    with one_blas_thread():
        sliced = spectral.laplace_beltrami(mesh, 140, slice_pairs=40)
        whole = spectral.laplace_beltrami(mesh, 140, slice_pairs=None)
    # λ_max inside a cluster-free stretch: where the 99th percentile falls (l = 11, 12)
    lambda_max = float(np.percentile(whole.evals, 99))
    lam, ref = sliced.evals[1:], whole.evals[1:]
    assert np.max(np.abs(lam - ref) / ref) < 1e-10
    # HKS weights within a cluster differ by its eigenvalues' spread, 1e-3 relative here
    assert _rel(spectral.hks(sliced), spectral.hks(whole)) < 1e-4
    gv, gv_whole = (spectral.geometry_vector(s, lambda_max) for s in (sliced, whole))
    assert _rel(gv, gv_whole) < 1e-3


@pytest.mark.skipif(not FAUST_000.is_file(), reason=f"FAUST not found under {data_root()}")
def test_sliced_spectrum_gives_the_cached_descriptors_of_one_solve_on_faust():
    import trimesh

    m = trimesh.load(FAUST_000, process=False)
    mesh = sc.Mesh(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces))
    config = cache.PrecomputeConfig()
    with one_blas_thread():
        whole = spectral.laplace_beltrami(mesh, config.n_eigen, slice_pairs=None)
        sliced = spectral.laplace_beltrami(mesh, config.n_eigen)
    length = cache.spectral_length(mesh, config.spectral_scale)
    a, b = whole.rescaled(length), sliced.rescaled(length)
    lambda_max = float(np.percentile(a.evals, 99))
    _assert_same_spectral_descriptors(b, a, lambda_max)
    old, _, _ = cache.shape_descriptors(mesh, config, lambda_max, 1, whole)
    new, names, _ = cache.shape_descriptors(mesh, config, lambda_max, 1, sliced)
    spectral_columns = np.isin(names, cache_format.SPECTRAL_BLOCKS)
    assert _rel(new[:, spectral_columns], old[:, spectral_columns]) < 1e-6
    assert np.abs(new - old).max() < 1e-5
