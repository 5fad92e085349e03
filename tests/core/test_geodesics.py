"""Local geodesic distances by fast marching: accuracy, truncation, threads."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import shapecorr_rs as sc
from conftest import bumpy_ellipsoid, flat_grid, sphere


def great_circle(v, i, j):
    a, b = v[i] / np.linalg.norm(v[i]), v[j] / np.linalg.norm(v[j], axis=-1, keepdims=True)
    return np.arccos(np.clip(b @ a, -1, 1))


def test_sphere_distances_match_great_circles():
    v, f = sphere(5)
    v /= np.linalg.norm(v, axis=1, keepdims=True)  # exactly on the unit sphere
    m = sc.Mesh(v, f)
    d = m.local_geodesics(0.3, "absolute").tocsr()
    errs = []
    for i in range(0, m.n_vertices, 97):
        row = d[[i]].tocoo()
        keep = row.col != i
        exact = great_circle(v, i, row.col[keep])
        errs.append(np.abs(row.data[keep] - exact) / exact)
    errs = np.concatenate(errs)
    # The mesh is a polyhedron inscribed in the sphere, so some error is geometric, not ours.
    assert errs.mean() < 0.01, errs.mean()


def test_flat_plane_distances_are_euclidean():
    v, f = flat_grid(25, jitter=0.3)
    m = sc.Mesh(v, f)
    d = m.local_geodesics(5.0, "absolute").tocoo()
    keep = d.row != d.col
    exact = np.linalg.norm(v[d.row[keep]] - v[d.col[keep]], axis=1)
    rel = np.abs(d.data[keep] - exact) / exact
    assert rel.mean() < 0.005 and np.quantile(rel, 0.99) < 0.03, (rel.mean(), rel.max())


def test_disks_are_truncated_at_the_radius_and_hold_the_one_ring_exactly():
    v, f = bumpy_ellipsoid(4)
    m = sc.Mesh(v, f)
    r = 0.05 * m.geodesic_diameter()
    d = m.local_geodesics(r, "absolute").tocsr()
    assert d.max() <= r
    assert np.all(d.diagonal() == 0)
    for a, b in f[::50, :2]:
        edge = np.linalg.norm(v[a] - v[b])
        if edge <= r:
            assert d[a, b] == pytest.approx(edge, rel=1e-12)


def test_thread_count_does_not_change_results():
    v, f = bumpy_ellipsoid(3)
    m = sc.Mesh(v, f)
    one = m.geodesic_polar(0.1, threads=1)
    two = m.geodesic_polar(0.1, threads=2)
    assert (one.dist != two.dist).nnz == 0
    assert (one.angle != two.angle).nnz == 0


def test_geodesic_diameter_of_a_sphere_is_half_its_circumference():
    v, f = sphere(4)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    # Measured: 3.109 against the polyhedron's exact 3.140 (MMP) and π. Point-source fast
    # marching is biased low over long paths on convex surfaces (docs/geometry.md).
    assert sc.Mesh(v, f).geodesic_diameter() == pytest.approx(np.pi, rel=0.015)


def test_bad_radius_is_rejected():
    m = sc.Mesh(*sphere(1))
    for r in [0.0, -1.0, np.nan, np.inf]:
        with pytest.raises(ValueError, match="radius"):
            m.local_geodesics(r)
    with pytest.raises(ValueError, match="radius_unit"):
        m.local_geodesics(0.1, "metres")


def test_faust_against_exact_geodesics(faust_path):
    gdist = pytest.importorskip("gdist")
    m = sc.load_mesh(faust_path)
    r = 0.01 * m.geodesic_diameter()
    exact = gdist.local_gdist_matrix(m.vertices, m.faces.astype(np.int32), max_distance=r).tocoo()
    ours = m.local_geodesics(r, "absolute").tocsr()
    keep = exact.row != exact.col
    rows, cols, ex = exact.row[keep], exact.col[keep], exact.data[keep]
    got = np.asarray(ours[rows, cols]).ravel()
    found = got > 0
    rel = np.abs(got[found] - ex[found]) / ex[found]
    assert found.mean() > 0.995  # pairs at the rim may fall either side of the radius
    assert rel.mean() <= 0.01, rel.mean()


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), amplitude=st.floats(0.0, 0.2))
def test_distances_are_bounded_by_chord_and_radius_on_random_meshes(seed, amplitude):
    v, f = sphere(2)
    rng = np.random.default_rng(seed)
    v = v * (1 + amplitude * rng.uniform(-1, 1, size=(len(v), 1)))
    m = sc.Mesh(v, f)
    r = float(rng.uniform(0.2, 1.0))
    d = m.local_geodesics(r, "absolute").tocoo()
    chord = np.linalg.norm(v[d.row] - v[d.col], axis=1)
    assert np.all(d.data <= r)
    # A surface path is never shorter than the straight chord (up to rounding).
    assert np.all(d.data >= chord * (1 - 1e-9))
    # Every vertex's disk contains itself.
    assert np.all(np.diff(d.tocsr().indptr) >= 1)


def dimpled_sphere(seed: int = 3):
    """An icosphere with a slightly raised valence-3 vertex in every other face: many obtuse
    corners whose split by unfolding used to give distances below the straight chord."""
    rng = np.random.default_rng(seed)
    v, f = sphere(2)
    verts, faces = list(v), []
    for i, t in enumerate(f):
        if i % 2:
            faces.append(t)
            continue
        p = rng.dirichlet([0.6] * 3) @ v[t]
        p = p / np.linalg.norm(p) * (1 + rng.uniform(-0.02, 0.05))
        c = len(verts)
        verts.append(p)
        faces += [[t[0], t[1], c], [t[1], t[2], c], [t[2], t[0], c]]
    return np.array(verts), np.array(faces)


def test_no_distance_is_shorter_than_the_chord_on_obtuse_meshes():
    v, f = dimpled_sphere()
    d = sc.Mesh(v, f).local_geodesics(10.0, "absolute").tocoo()
    chord = np.linalg.norm(v[d.row] - v[d.col], axis=1)
    assert np.all(d.data >= chord * (1 - 1e-9))


def test_truncation_at_the_radius_neither_drops_nor_inflates():
    from scipy.spatial import ConvexHull

    p = np.random.default_rng(1).normal(size=(60, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    f = ConvexHull(p).simplices.copy()
    n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    inward = (n * p[f].mean(1)).sum(1) < 0
    f[inward] = f[inward][:, [0, 2, 1]]
    m = sc.Mesh(p, f)
    near = m.local_geodesics(1.0, "absolute")
    far = m.local_geodesics(10.0, "absolute")
    far = far.tocsr()
    far.data[far.data > 1.0] = 0
    far.eliminate_zeros()
    near = near.tocsr()
    near.eliminate_zeros()  # the stored zero diagonal
    assert (near != far).nnz == 0


def test_polar_angles_lie_in_zero_to_two_pi():
    v, f = flat_grid(25, jitter=0.0)
    a = sc.Mesh(v, f).geodesic_polar(3.0, "absolute").angle
    assert a.data.min() >= 0 and a.data.max() < 2 * np.pi
