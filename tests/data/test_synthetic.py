"""The built-in synthetic dataset: a valid, deterministic, near-isometric set of poses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import shapecorr_rs as sc
from shapecorr.data import synthetic
from shapecorr.data.synthetic import (
    SyntheticShape,
    edge_length_distortion,
    synthetic_dataset,
    template,
    train_test_split,
    write_dataset,
)


@pytest.fixture(scope="module")
def tmpl():
    return template()


@pytest.fixture(scope="module")
def shapes():
    return synthetic_dataset()


def _min_angle_deg(v, f):
    angles = []
    for k in range(3):
        x = v[f[:, (k + 1) % 3]] - v[f[:, k]]
        y = v[f[:, (k + 2) % 3]] - v[f[:, k]]
        cos = np.einsum("ij,ij->i", x, y) / (np.linalg.norm(x, axis=1) * np.linalg.norm(y, axis=1))
        angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return float(np.min(angles))


def test_template_is_a_clean_closed_figure(tmpl):
    v, f = tmpl
    assert v.shape == (3000, 3) and v.dtype == np.float64
    assert f.shape == (5996, 3) and f.dtype == np.int64  # closed genus 0: F = 2V - 4
    mesh = sc.Mesh(v, f, allow_boundary=False)
    assert mesh.boundary_vertices.size == 0
    # about 1.72 units tall, soles at z = 0, arms spread in an A-pose
    assert np.ptp(v[:, 2]) == pytest.approx(1.72, abs=0.03)
    assert v[:, 2].min() == pytest.approx(0.0, abs=0.01)
    assert 1.2 < np.ptp(v[:, 0]) < 1.45
    # outward orientation: positive enclosed volume (a person is about 0.07 m^3)
    volume = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    assert 0.05 < volume < 0.08
    # near-equilateral triangles (measured 31.5 degrees)
    assert _min_angle_deg(v, f) > 20.0
    edges = np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=2).ravel()
    assert edges.max() / edges.min() < 3.0


def test_template_is_fine_enough_for_patches(tmpl):
    op = sc.Mesh(*tmpl).patch_operator(0.05)
    assert op.empty.size == 0
    assert op.truncated.size == 0


def test_template_is_not_mirror_symmetric(tmpl):
    v, _ = tmpl
    tree = cKDTree(v)
    for axis, at_least in ((0, 0.03), (1, 0.08)):  # left-right (arm, bump); front-back (nose)
        mirrored = v.copy()
        mirrored[:, axis] *= -1
        assert tree.query(mirrored)[0].max() > at_least


def test_template_sizes_seeds_and_determinism(tmpl):
    v, f = template(1500, seed=1)  # another size, another triangulation of the same figure
    assert len(v) == 1500
    sc.Mesh(v, f, allow_boundary=False)
    assert np.ptp(v[:, 2]) == pytest.approx(np.ptp(tmpl[0][:, 2]), abs=0.01)
    v2, f2 = synthetic._template_cached.__wrapped__(1500, 1)  # from scratch: bit-identical
    assert np.array_equal(v, v2) and np.array_equal(f, f2)
    with pytest.raises(ValueError):
        template(500)


def test_template_returns_copies(tmpl):
    v, _ = template()
    assert np.array_equal(v, tmpl[0])
    v[:] = 0.0
    assert np.array_equal(template()[0], tmpl[0])


def test_dataset_shapes_and_labels(tmpl, shapes):
    v0, f0 = tmpl
    assert len(shapes) == 12
    assert [s.name for s in shapes] == [f"pose_{i:03d}" for i in range(12)]
    for s in shapes:
        assert isinstance(s, SyntheticShape)
        assert s.vertices.shape == v0.shape and s.vertices.dtype == np.float64
        assert s.faces.dtype == np.int64 and np.array_equal(s.faces, f0)
        assert s.labels.dtype == np.int64 and np.array_equal(s.labels, np.arange(len(v0)))
        assert np.all(np.isfinite(s.vertices))
        sc.Mesh(s.vertices, s.faces, allow_boundary=False)
        assert not np.allclose(s.vertices, v0, atol=1e-3)  # actually posed


def test_dataset_is_deterministic(shapes):
    again = synthetic_dataset(4)
    for a, b in zip(again, shapes[:4], strict=True):  # pose i depends on (seed, i) only
        assert a.name == b.name
        assert np.array_equal(a.vertices, b.vertices)
        assert np.array_equal(a.faces, b.faces) and np.array_equal(a.labels, b.labels)
    other = synthetic_dataset(4, seed=1)
    for a, b in zip(other, shapes[:4], strict=True):
        assert np.array_equal(a.faces, b.faces)  # same template, same label space
        assert not np.allclose(a.vertices, b.vertices, atol=1e-2)


def test_near_isometric(tmpl, shapes):
    # Measured at 3000 vertices, 50 degrees: mean 1.2-2.5 % per pose (1.8 % over all),
    # worst single edge 93 % (the outside of a sharply bent joint).
    v0, f0 = tmpl
    d = np.array([edge_length_distortion(v0, s.vertices, s.faces) for s in shapes])
    assert np.all(d[:, 0] < 0.035)
    assert d[:, 0].mean() < 0.025
    assert np.all(d[:, 1] < 1.5)
    area0 = sc.Mesh(v0, f0).area
    for s in shapes:
        assert sc.Mesh(s.vertices, s.faces).area == pytest.approx(area0, rel=0.02)
    # smaller angles deform less; no bending is (up to the rigid motion) an isometry
    small = synthetic_dataset(4, max_angle_deg=20.0)
    d_small = [edge_length_distortion(v0, s.vertices, s.faces)[0] for s in small]
    assert np.mean(d_small) < d[:4, 0].mean()
    rigid = synthetic_dataset(2, max_angle_deg=0.0)
    for s in rigid:
        assert edge_length_distortion(v0, s.vertices, s.faces)[1] < 1e-9


def test_geodesic_diameter_is_nearly_constant(tmpl, shapes):
    # Measured: poses within -3.8 % .. +0.1 % of the template's 2.09 units.
    d0 = sc.Mesh(*tmpl).geodesic_diameter()
    assert 2.0 < d0 < 2.2
    for s in shapes:
        assert sc.Mesh(s.vertices, s.faces).geodesic_diameter() == pytest.approx(d0, rel=0.05)


def test_train_test_split(shapes):
    train, test = train_test_split(shapes, 3)
    assert [s.name for s in test] == ["pose_009", "pose_010", "pose_011"]
    assert [s.name for s in train] == [f"pose_{i:03d}" for i in range(9)]
    assert train_test_split(shapes, 0) == (list(shapes), [])
    with pytest.raises(ValueError):
        train_test_split(shapes, 13)


def test_write_dataset_round_trip(tmp_path, shapes):
    write_dataset(tmp_path / "synthetic", shapes[:3])
    names = sorted(p.name for p in (tmp_path / "synthetic").iterdir())
    assert names == sorted(
        [f"pose_{i:03d}.off" for i in range(3)] + [f"pose_{i:03d}.labels.txt" for i in range(3)]
    )
    for s in shapes[:3]:
        mesh = sc.load_mesh(tmp_path / "synthetic" / f"{s.name}.off")
        assert np.array_equal(mesh.faces, s.faces)
        np.testing.assert_allclose(mesh.vertices, s.vertices, rtol=0, atol=1e-8)
        labels = np.loadtxt(tmp_path / "synthetic" / f"{s.name}.labels.txt", dtype=np.int64)
        assert np.array_equal(labels, s.labels)
