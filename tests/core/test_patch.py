"""Patch operators: layout, normalisation, what they do to simple functions, zero-copy hand-off."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import shapecorr_rs as sc
from conftest import bumpy_ellipsoid, flat_grid, sphere


@pytest.fixture(scope="module")
def ellipsoid():
    return sc.Mesh(*bumpy_ellipsoid(4))


@pytest.mark.parametrize("interpolation", ["soft", "barycentric"])
def test_patch_rows_sum_to_one(ellipsoid, interpolation):
    op = ellipsoid.patch_operator(0.05, interpolation=interpolation)
    n = ellipsoid.n_vertices
    assert op.matrix.shape == (n * 80, n)
    assert op.matrix.indices.dtype == np.int32 and op.matrix.data.dtype == np.float32
    np.testing.assert_allclose(op.matrix.sum(axis=1), 1.0, atol=1e-5)
    assert np.all(op.matrix.data > 0)
    assert op.truncated.size == 0 and op.empty.size == 0


@pytest.mark.parametrize("interpolation", ["soft", "barycentric"])
def test_constant_function_gives_constant_patches(ellipsoid, interpolation):
    op = ellipsoid.patch_operator(0.05, interpolation=interpolation)
    patches = op.apply(np.full((ellipsoid.n_vertices, 2), 3.5))
    assert patches.shape == (ellipsoid.n_vertices, 5, 16, 2)
    np.testing.assert_allclose(patches, 3.5, rtol=1e-5)


def interior(v, margin):
    lo, hi = v[:, :2].min(0) + margin, v[:, :2].max(0) - margin
    return np.where(np.all((v[:, :2] > lo) & (v[:, :2] < hi), axis=1))[0]


def test_barycentric_patches_of_a_linear_function_are_exact_sinusoids():
    # On a plane the polar chart is an isometry, so barycentric interpolation of a linear
    # function is exact: ring r of the patch at i is f(x_i) + rho_r |grad f| cos(theta_t + phase).
    v, f = flat_grid(31, jitter=0.25)
    m = sc.Mesh(v, f)
    radius = 3.0
    op = m.patch_operator(radius, "absolute", interpolation="barycentric")
    g = np.array([0.6, -0.8])  # unit gradient
    fun = v[:, :2] @ g + 2.0
    patches = op.apply(fun)
    theta = 2 * np.pi * np.arange(16) / 16
    basis = np.stack([np.ones(16), np.cos(theta), np.sin(theta)], 1)
    for i in interior(v, radius + 1)[::7]:
        for r in range(5):
            rho = (r + 0.5) * radius / 5
            coef, *_ = np.linalg.lstsq(basis, patches[i, r], rcond=None)
            assert coef[0] == pytest.approx(fun[i], abs=1e-3)
            assert np.hypot(coef[1], coef[2]) == pytest.approx(rho, rel=0.02)
            np.testing.assert_allclose(basis @ coef, patches[i, r], atol=0.02 * rho + 1e-3)


def test_soft_patches_of_a_linear_function_are_centred_smoothed_sinusoids():
    v, f = flat_grid(31, jitter=0.25)
    m = sc.Mesh(v, f)
    radius = 3.0
    op = m.patch_operator(radius, "absolute", interpolation="soft")
    fun = v[:, 0] - 0.5 * v[:, 1]
    patches = op.apply(fun)
    for i in interior(v, radius + 1)[::7]:
        outer = patches[i, 4]
        # Mean over a ring ≈ the centre value; the variation follows a single period.
        assert outer.mean() == pytest.approx(fun[i], abs=0.15 * radius)
        spectrum = np.abs(np.fft.rfft(outer - outer.mean()))
        assert spectrum[1] > 5 * spectrum[2:].max()


def test_empty_and_truncated_disks_are_counted_and_listed():
    v, f = flat_grid(8, jitter=0.0)
    m = sc.Mesh(v, f)
    tiny = m.patch_operator(0.5, "absolute")
    assert tiny.empty.size == m.n_vertices  # no neighbour closer than 1
    np.testing.assert_allclose(tiny.matrix.sum(axis=1), 1.0, atol=1e-6)
    op = m.patch_operator(2.0, "absolute")
    assert set(m.boundary_vertices.tolist()) <= set(op.truncated.tolist())
    bary = m.patch_operator(2.0, "absolute", interpolation="barycentric")
    assert bary.outside_bins > 0  # bins beyond the boundary had no triangle


def test_operator_hands_off_without_copies():
    m = sc.Mesh(*sphere(3))
    raw = m._native.patch_operator(0.3, 5, 16, "soft", 1.0, 1.0, 0.01, None)
    mat = sp.csr_array((raw["data"], raw["indices"], raw["indptr"]), shape=raw["shape"])
    assert np.shares_memory(mat.data, raw["data"])
    assert np.shares_memory(mat.indices, raw["indices"])
    assert np.shares_memory(mat.indptr, raw["indptr"])
    op = m.patch_operator(0.1)
    torch = pytest.importorskip("torch")
    t = op.to_torch()
    assert t.layout == torch.sparse_csr
    assert t.col_indices().data_ptr() == op.matrix.indices.ctypes.data
    assert t.values().data_ptr() == op.matrix.data.ctypes.data
    x = np.random.default_rng(0).normal(size=(m.n_vertices, 3)).astype(np.float32)
    np.testing.assert_allclose(
        (t @ torch.from_numpy(x)).numpy(), op.matrix @ x, rtol=1e-5, atol=1e-6
    )


def test_bad_parameters_raise_clear_errors():
    m = sc.Mesh(*sphere(1))
    with pytest.raises(ValueError, match="interpolation"):
        m.patch_operator(0.1, interpolation="nearest")
    with pytest.raises(ValueError, match="n_rho"):
        m.patch_operator(0.1, n_rho=0)
    with pytest.raises(ValueError, match="prune"):
        m.patch_operator(0.1, prune=1.5)


def test_faust_soft_operator_at_one_percent(faust_path):
    m = sc.load_mesh(faust_path)
    op = m.patch_operator()
    assert op.matrix.shape == (6890 * 80, 6890)
    np.testing.assert_allclose(op.matrix.sum(axis=1), 1.0, atol=1e-5)
    # FAUST has long edges in places: disks of 1 % of the diameter can hold only their centre.
    assert op.empty.size < 0.1 * m.n_vertices


def test_barycentric_weights_are_finite_next_to_a_straight_boundary():
    v, f = flat_grid(25, jitter=0.0)
    op = sc.Mesh(v, f).patch_operator(1.0, "absolute", interpolation="barycentric")
    assert np.all(np.isfinite(op.matrix.data))
    np.testing.assert_allclose(op.matrix.sum(axis=1), 1.0, atol=1e-5)


def test_soft_rows_survive_underflowing_memberships(ellipsoid):
    op = ellipsoid.patch_operator(0.05, sigma_rho=1e-3, sigma_theta=1e-3)
    np.testing.assert_allclose(op.matrix.sum(axis=1), 1.0, atol=1e-5)


def test_absurd_bin_counts_are_refused_not_allocated():
    m = sc.Mesh(*sphere(1))
    with pytest.raises(ValueError, match="n_rho"):
        m.patch_operator(0.1, n_rho=10**7, n_theta=10**7)
    with pytest.raises(ValueError, match="threads"):
        m.patch_operator(0.1, threads=10**6)


def _toolbox_reference(mesh, radius, n_rho=5, n_theta=16, fhs=0.2, fha=0.01, reach=1.5):
    """The toolbox operator written again from its description, vectorised over the disk
    entries of ``geodesic_polar`` at ``reach`` radii (absolute ``radius``)."""
    polar = mesh.geodesic_polar(reach * radius, "absolute")
    d, a = polar.dist.tocoo(), polar.angle.tocoo()
    i, j, rho, theta = d.row, d.col, np.maximum(d.data, 1e-3 * radius), a.data
    other = i != j
    i, j, rho, theta = i[other], j[other], rho[other], theta[other]
    step = radius / n_rho
    mids = (np.arange(n_rho) + 0.5) * step
    log_ring = -(((rho[:, None] - mids) / (fhs * step)) ** 2)
    log_ring[:, 0] = -np.logaddexp(0.0, (rho - mids[0]) / (fhs * mids[0]))
    ring = np.exp(log_ring - log_ring.max(1, keepdims=True))
    ring /= ring.sum(1, keepdims=True)
    ring[ring <= 1e-3] = 0.0
    rays = 2 * np.pi * np.arange(n_theta) / n_theta
    along, across = (
        rho[:, None] * np.cos(theta[:, None] - rays),
        rho[:, None] * np.abs(np.sin(theta[:, None] - rays)),
    )
    gap = np.where(along <= 0, rho[:, None], np.hypot(across, np.maximum(along - radius, 0)))
    log_ray = -((gap / rho[:, None]) ** 2) / fha
    ray = np.exp(log_ray - log_ray.max(1, keepdims=True))
    ray /= ray.sum(1, keepdims=True)
    area = (mesh.vertex_areas()[j] * (0.01 / radius) ** 2).astype(np.float32)
    w = area[:, None, None] * ring.astype(np.float32)[:, :, None] * ray.astype(np.float32)[:, None]
    rows = (i[:, None, None] * n_rho + np.arange(n_rho)[:, None]) * n_theta + np.arange(n_theta)
    rows, cols = np.broadcast_to(rows, w.shape).ravel(), np.broadcast_to(j[:, None, None], w.shape)
    m = sp.csr_array(
        (w.ravel().astype(np.float64), (rows, cols.ravel())),
        shape=(mesh.n_vertices * n_rho * n_theta, mesh.n_vertices),
    )
    m.sum_duplicates()
    m.eliminate_zeros()
    counts = np.diff(m.indptr)
    top = np.zeros(m.shape[0])
    top[counts > 0] = np.maximum.reduceat(m.data, m.indptr[:-1][counts > 0])
    m.data[m.data <= 0.01 * np.repeat(top, counts)] = 0.0
    m.eliminate_zeros()
    total = np.asarray(m.sum(axis=1)).ravel()
    return sp.csr_array(sp.diags_array(np.divide(1.0, total, where=total > 0, out=total * 0)) @ m)


def test_toolbox_operator_matches_its_description_written_in_numpy(ellipsoid):
    r = 1.5 * ellipsoid.mean_edge_length  # sparse disks, as FAUST's at 1 %
    op = ellipsoid.patch_operator(r, "absolute", interpolation="toolbox")
    expected = _toolbox_reference(ellipsoid, r)
    got = op.matrix.astype(np.float64)
    # Rows whose only candidates' f32 products sit at the edge of underflow may come out
    # filled in one and empty in the other; measured: 22 entries of 166217 here.
    pattern = abs((got != 0).astype(np.int8) - (expected != 0).astype(np.int8))
    unsure = np.unique(pattern.tocoo().row)
    assert len(unsure) < 1e-3 * got.shape[0]
    keep = np.setdiff1d(np.arange(got.shape[0]), unsure)
    assert abs(got[keep] - expected[keep]).max() < 1e-5
    sums = np.asarray(got.sum(axis=1)).ravel()
    assert np.all((sums == 0) | (np.abs(sums - 1) < 1e-5))
    assert 0 < (sums == 0).mean() < 0.5  # some bins nothing reaches stay empty
    coo = got.tocoo()
    assert np.all(coo.col != coo.row // 80)  # the centre takes no part


def test_faust_toolbox_operator_fills_its_first_ring_from_beyond_the_radius(faust_path):
    m = sc.load_mesh(faust_path)
    op = m.patch_operator(interpolation="toolbox")
    sums = op.matrix.sum(axis=1)
    assert np.all((sums == 0) | (np.abs(sums - 1) < 1e-5))
    coo = op.matrix.tocoo()
    polar = m.geodesic_polar(0.015)
    dist = polar.dist.tocsr()[coo.row // 80, coo.col]
    first = (coo.row // 16) % 5 == 0
    beyond = dist > op.radius
    # measured: 92 % of the first ring's weight comes from between 1 and 1.5 radii
    assert coo.data[first & beyond].sum() > 0.8 * coo.data[first].sum()
    assert dist.max() <= 1.5 * op.radius * (1 + 1e-9)
