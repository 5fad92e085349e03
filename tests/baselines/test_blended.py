"""Blended intrinsic maps: Möbius maps, the conformal flattening, the blended map on
synthetic shapes and the ``blended`` baseline end to end (CPU, seconds)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import shapecorr_rs as sc
from conftest import bumpy_ellipsoid, flat_grid, precomputed_cache, sphere
from shapecorr.baselines import blended
from shapecorr.data import datasets
from shapecorr.lab import experiments

SMALL = blended.BlendedConfig(n_samples=64, max_candidates=5000, n_dense=100)


def _corner_angles(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) interior angles (radians) of each face, for (V, 3) or complex (V,) points."""
    out = []
    for k in range(3):
        a, b, c = (points[faces[:, (k + j) % 3]] for j in range(3))
        if np.iscomplexobj(points):
            out.append(np.abs(np.angle((c - a) / (b - a))))
        else:
            u, w = b - a, c - a
            cos = (u * w).sum(1) / np.linalg.norm(u, axis=1) / np.linalg.norm(w, axis=1)
            out.append(np.arccos(np.clip(cos, -1, 1)))
    return np.stack(out, axis=1)


@pytest.fixture(scope="module")
def figure():
    """A synthetic figure of 1000 vertices, its all-pairs geodesics and its flattening."""
    v, f = datasets.synthetic(n_shapes=1, n_test=0, n_vertices=1000, seed=5).samples[0].arrays()
    mesh = sc.Mesh(v, f)
    return v, f, mesh.geodesic_distances(threads=1), np.sqrt(mesh.area)


def test_mobius_maps_the_three_points_exactly():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(50, 3)) + 1j * rng.normal(size=(50, 3))
    w = rng.normal(size=(50, 3)) * 10 + 1j * rng.normal(size=(50, 3))
    m = blended.mobius_from_triplets(z, w)
    det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
    np.testing.assert_allclose(det, 1.0, atol=1e-9)
    got = np.stack([blended.apply_mobius(m[i], z[i]) for i in range(50)])
    np.testing.assert_allclose(got, w, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="distinct"):
        blended.mobius_from_triplets(np.array([0, 0, 1j]), np.array([0, 1, 2]))


def test_mobius_log_scale_is_the_derivative():
    m = blended.mobius_from_triplets(np.array([0, 1, 1j]), np.array([2, -1j, 3 + 1j]))
    z, h = np.array([0.3 + 0.2j, -1.5 + 2j]), 1e-6
    numeric = np.abs((blended.apply_mobius(m, z + h) - blended.apply_mobius(m, z)) / h) ** 2
    np.testing.assert_allclose(np.exp(blended.mobius_log_scale(m, z)), numeric, rtol=1e-5)


@pytest.mark.parametrize(
    "shape, mean_limit", [(sphere(4), 2.5), (bumpy_ellipsoid(4), 3.0)], ids=["sphere", "bumpy"]
)
def test_flattening_preserves_angles_away_from_the_puncture(shape, mean_limit):
    v, f = shape
    z = blended.conformal_flattening(v, f, puncture=0)
    others = np.arange(len(f)) != 0
    assert (blended.face_areas(z, f[others]) > 0).all()  # no face flipped, all CCW
    err = np.degrees(np.abs(_corner_angles(v, f) - _corner_angles(z, f)))[others]
    centre = v[f].mean(axis=1)
    far = np.linalg.norm(centre - centre[0], axis=1)[others] > 0.5  # of a radius ~1
    # measured: mean 2.0° (sphere) and 1.9° (bumpy) away from the puncture, p95 6.6° and 5.7°
    assert err[far].mean() < mean_limit
    assert np.percentile(err[far], 95) < 8.0


def test_flattening_refuses_open_or_non_spherical_meshes():
    with pytest.raises(ValueError, match="closed"):
        blended.conformal_flattening(*flat_grid(6))


def test_blended_map_of_a_shape_to_itself_is_the_identity(figure):
    v, f, dist, _ = figure
    shape = blended.FlatShape.from_arrays(v, f)
    assert shape.n_extremities >= 4  # hands, feet, head
    p = blended.blended_map(shape, shape, dist, SMALL)
    assert np.mean(p == np.arange(len(v))) > 0.99  # measured 1.000


@pytest.mark.xfail(
    strict=False,
    reason="a knife-edge that the machine decides, with no code change to blended.py or "
    "synthetic.py: on this figure bent alone the family of maps turned round (mean error 0.46 "
    "√area) and the true family cover nearly the same area with confidence (0.700 against "
    "0.650 on the 2-vCPU AMD EPYC machine of 2026-12-14, where the rule picks the flip and "
    "this test fails, the failure mode that 8 of the 20 FAUST test shapes show); on the "
    "2-vCPU Intel Xeon machine of 2026-12-15 it picks the true family and the test passes. "
    "No vote or distortion score separates the two families (benches/analysis/blended_families.py, "
    "docs/baselines.md), so neither outcome is a fix or a regression",
)
def test_blended_map_survives_a_near_isometric_deformation(figure):
    v, f, dist, sqrt_area = figure
    bend = 0.05 * np.stack([np.sin(3 * v[:, 2]), np.cos(2 * v[:, 2] + v[:, 0]), 0 * v[:, 0]], 1)
    rotation = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    rotation *= np.sign(np.linalg.det(rotation))  # proper: keep the orientation
    deformed = 1.3 * (v + bend) @ rotation.T + 2.0  # and scaled and moved
    p = blended.blended_map(
        blended.FlatShape.from_arrays(deformed, f), blended.FlatShape.from_arrays(v, f), dist, SMALL
    )
    err = dist[np.arange(len(v)), p] / sqrt_area
    # measured: 58 % exact, 88 % within 0.05 √area, mean error 0.027
    assert np.mean(p == np.arange(len(v))) > 0.4
    assert np.mean(err < 0.05) > 0.8
    assert err.mean() < 0.05


def test_blended_baseline_writes_an_evaluation(tmp_path_factory, tmp_path):
    pytest.importorskip("torch")
    from shapecorr.baselines import runner as baselines

    dataset = datasets.synthetic(n_shapes=3, n_test=1, n_vertices=1000, seed=5)
    cache_dir = precomputed_cache(tmp_path_factory, dataset)
    results = baselines.run_baseline(
        "blended", cache_dir, tmp_path / "bim", split=None, dataset=dataset, blended_config=SMALL
    )
    ev = results["sqrt_area"]
    assert len(ev.names) == 3
    # the reference maps onto itself exactly; the two poses may come out turned round
    assert ev.accuracy[list(ev.names).index(dataset.reference)] > 0.99
    record = json.loads((tmp_path / "bim" / "evaluation.json").read_text())
    assert record["baseline"] == "blended" and record["settings"]["n_dense"] == 100
    assert (tmp_path / "bim" / "curve_sqrt_area.png").is_file()


def test_the_blended_experiment_row_runs_the_baseline():
    exp = experiments.select("t4.1-blended")[0]
    final = experiments.commands(exp)[-1]
    assert final[:2] == ["baseline", "blended"] and final[-2:] == ["--out", "runs/t4.1-blended"]
