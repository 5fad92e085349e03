"""Functional maps, ICP and ZoomOut on synthetic shapes with known correspondence."""

from __future__ import annotations

import numpy as np
import pytest

import shapecorr_rs as sc
from conftest import bumpy_ellipsoid
from shapecorr.data import datasets
from shapecorr.evaluation import metrics
from shapecorr.features import fmaps

K = 60


@pytest.fixture(scope="module")
def pair():
    """Two near-isometric poses of the synthetic figure (identity ground truth) and the
    reference geodesics."""
    ds = datasets.synthetic(n_shapes=3, n_test=1, n_vertices=1500, seed=1)
    (vt, ft), (vs, fs) = ds.samples[0].arrays(), ds.samples[2].arrays()
    target = fmaps.Basis.from_arrays(vt, ft, K)
    source = fmaps.Basis.from_arrays(vs, fs, K)
    geo = metrics.ReferenceGeodesics.from_mesh(sc.Mesh(vt, ft))
    return source, target, ds.samples[2].labels(), geo


def _error(p2p, labels, geo):
    return float(metrics.geodesic_errors(p2p, labels, geo, "sqrt_area").mean())


def test_basis_is_mass_orthonormal_at_unit_area(pair):
    source, _, _, _ = pair
    assert source.mass.sum() == pytest.approx(1.0)
    gram = source.evecs.T @ (source.mass[:, None] * source.evecs)
    np.testing.assert_allclose(gram, np.eye(K), atol=1e-8)


def test_gradient_of_a_linear_function_is_its_tangent_part():
    v, f = bumpy_ellipsoid(3)
    b = fmaps.Basis.from_arrays(v, f, 10)
    grad, normals = fmaps._face_gradients(b)
    g = (grad @ b.vertices[:, 0]).reshape(-1, 3)
    expect = np.array([1.0, 0.0, 0.0]) - normals[:, :1] * normals
    np.testing.assert_allclose(g, expect, atol=1e-10)


def test_the_true_map_survives_the_round_trip_through_its_functional_map(pair):
    source, target, labels, geo = pair
    c = fmaps.p2p_to_fmap(labels, source, target, K, K)
    back = fmaps.fmap_to_p2p(c, source, target)
    assert _error(back, labels, geo) < 0.02
    # with the identity connectivity the exact vertex comes back for many vertices
    assert np.mean(back == labels) > 0.2


def test_zoomout_repairs_a_noisy_map(pair):
    source, target, labels, geo = pair
    rng = np.random.default_rng(0)
    noisy = labels.copy()
    hit = rng.random(len(labels)) < 0.3
    noisy[hit] = rng.integers(0, len(labels), hit.sum())  # 30 % of the vertices anywhere
    refined = fmaps.refine_p2p(noisy, source, target, k_start=10, k_final=K)
    assert _error(refined, labels, geo) < 0.5 * _error(noisy, labels, geo)


def test_the_descriptor_pipeline_finds_a_good_map(pair):
    source, target, labels, geo = pair
    config = fmaps.FmapConfig(k=20, zoomout_to=K, n_eigen=K)
    p2p = fmaps.match(
        source, target, fmaps.default_descriptors(source), fmaps.default_descriptors(target), config
    )
    # a random map is off by about half the shape; symmetric flips are possible
    assert _error(p2p, labels, geo) < 0.15, _error(p2p, labels, geo)


def test_descriptor_map_rejects_bad_descriptors(pair):
    source, target, _, _ = pair
    d_s, d_t = fmaps.default_descriptors(source), fmaps.default_descriptors(target)
    d_s[3, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fmaps.descriptor_fmap(source, target, d_s, d_t)
    with pytest.raises(ValueError, match="widths"):
        fmaps.descriptor_fmap(source, target, d_t[:, :5], d_t)
    with pytest.raises(ValueError, match="bases' sizes"):
        fmaps.descriptor_fmap(source, target, d_t, d_t, k=K + 1)


def test_zoomout_agrees_with_pyfm(pair):
    refine = pytest.importorskip("pyFM.refine.zoomout")
    source, target, labels, _ = pair
    c = fmaps.p2p_to_fmap(labels, source, target, 15, 15)
    ours = fmaps.fmap_to_p2p(fmaps.zoomout(c, source, target, 40), source, target)
    _, peer = refine.zoomout_refine(
        c, target.evecs, source.evecs, nit=25, step=1, A2=source.mass, return_p2p=True, n_jobs=1
    )
    assert np.mean(ours == np.asarray(peer)) > 0.99


def test_commutator_normal_equations_match_the_energy():
    rng = np.random.default_rng(3)
    a, b, c = (rng.normal(size=(5, 5)) for _ in range(3))
    h = fmaps._commutator_normal(a, b)
    energy = np.linalg.norm(c @ a - b @ c) ** 2
    assert c.ravel() @ h @ c.ravel() == pytest.approx(energy, rel=1e-12)


def test_descriptor_map_solves_its_least_squares_problem(pair):
    """The normal-equation solve equals a direct least-squares solve of the stacked terms."""
    source, target, _, _ = pair
    k, w_lap, w_dcomm = 6, 0.3, 0.2
    d_s, d_t = (
        fmaps.default_descriptors(source)[:, ::40],
        fmaps.default_descriptors(target)[:, ::40],
    )
    c = fmaps.descriptor_fmap(
        source, target, d_s, d_t, k, w_lap=w_lap, w_dcomm=w_dcomm, operator_step=1
    )
    ds, dt = fmaps._normalised_pair(source, target, d_s, d_t)
    a_s, a_t = source.project(ds, k), target.project(dt, k)
    scale = target.evals[k - 1]
    lam_s, lam_t = source.evals[:k] / scale, target.evals[:k] / scale
    eye = np.eye(k)
    rows = [np.kron(eye, a_t.T)]  # vec(C A_t) for row-major vec(C)
    rhs = [a_s.ravel()]
    rows.append(np.sqrt(w_lap) * np.diag(np.abs(lam_t[None, :] - lam_s[:, None]).ravel()))
    rhs.append(np.zeros(k * k))
    ops = zip(
        fmaps.multiplication_operators(target, dt, k),
        fmaps.multiplication_operators(source, ds, k),
        strict=True,
    )
    for o_t, o_s in ops:
        rows.append(np.sqrt(w_dcomm) * (np.kron(eye, o_t.T) - np.kron(o_s, eye)))
        rhs.append(np.zeros(k * k))
    direct = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    np.testing.assert_allclose(c.ravel(), direct, atol=1e-8)


def test_refine_rejects_bad_point_maps(pair):
    source, target, labels, _ = pair
    with pytest.raises(ValueError, match="index"):
        fmaps.refine_p2p(np.full_like(labels, -1), source, target)
    with pytest.raises(ValueError, match="one per source vertex"):
        fmaps.refine_p2p(labels[:-1], source, target)
    with pytest.raises(ValueError, match="k_start"):
        fmaps.refine_p2p(labels, source, target, k_start=30, k_final=20)
    with pytest.raises(ValueError, match="step"):
        fmaps.zoomout(np.eye(5), source, target, 10, step=0)


def test_subsampled_zoomout_is_close_to_the_full_one(pair):
    source, target, labels, geo = pair
    rng = np.random.default_rng(1)
    noisy = labels.copy()
    hit = rng.random(len(labels)) < 0.3
    noisy[hit] = rng.integers(0, len(labels), hit.sum())
    c = fmaps.p2p_to_fmap(noisy, source, target, 10, 10)
    full = fmaps.fmap_to_p2p(fmaps.zoomout(c, source, target, K), source, target)
    samples = fmaps.area_samples(source, 500)
    assert samples.shape == (500,) and len(np.unique(samples)) == 500
    sub = fmaps.fmap_to_p2p(fmaps.zoomout(c, source, target, K, samples=samples), source, target)
    assert _error(sub, labels, geo) < 1.5 * _error(full, labels, geo) + 0.01
    assert _error(sub, labels, geo) < 0.5 * _error(noisy, labels, geo)
    assert fmaps.area_samples(source, 0) is None and fmaps.area_samples(source, 10**6) is None
