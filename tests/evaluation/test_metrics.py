"""Princeton-protocol metrics on hand-made maps with known errors.

On a regular planar grid (unit spacing, two triangles per cell, diagonals along i = j) fast
marching is exact: distances along grid lines and along the diagonals are sums of edges.
"""

from __future__ import annotations

import json

import matplotlib.image as mpimg
import numpy as np
import pytest

import shapecorr_rs as sc
from conftest import flat_grid
from shapecorr.evaluation import metrics
from shapecorr.evaluation.metrics import Evaluation, ReferenceGeodesics

N = 9  # grid side: 81 vertices, area (N - 1)² = 64, diameter (N - 1)·√2


@pytest.fixture(scope="module")
def grid():
    v, f = flat_grid(N, jitter=0.0)
    mesh = sc.Mesh(v, f)
    return mesh, ReferenceGeodesics.from_mesh(mesh)


def ij(k):
    return np.divmod(np.asarray(k), N)


def column_shift():
    """Labels: identity; prediction one column over (j + 1), except on the last column."""
    labels = np.arange(N * N)
    i, j = ij(labels)
    pred = np.where(j < N - 1, labels + 1, labels)
    return pred, labels, j < N - 1


def mirror():
    """The grid's symmetry j -> N - 1 - j."""
    i, j = ij(np.arange(N * N))
    return i * N + (N - 1 - j)


def test_grid_normalisers_are_sqrt_area_and_the_exact_diagonal(grid):
    _, g = grid
    assert g.all_pairs
    assert g.sqrt_area == pytest.approx(N - 1, rel=1e-12)
    assert g.diameter == pytest.approx((N - 1) * np.sqrt(2), rel=1e-6)
    assert g.normaliser("sqrt_area") == g.sqrt_area
    assert g.normaliser("diameter") == g.diameter


def test_identity_map_has_zero_error_full_accuracy_and_a_curve_of_ones(grid):
    _, g = grid
    labels = np.arange(N * N)
    e = metrics.geodesic_errors(labels, labels, g)
    assert e.shape == (N * N,) and np.all(e == 0)
    assert metrics.accuracy_at_zero(labels, labels) == 1.0
    assert metrics.mean_error(e) == 0.0
    curve = metrics.princeton_curve(e)
    assert curve.shape == (101,) and np.all(curve == 1.0)


def test_one_column_shift_has_error_one_edge_over_the_normaliser(grid):
    _, g = grid
    pred, labels, moved = column_shift()
    e = metrics.geodesic_errors(pred, labels, g, normalise="sqrt_area")
    np.testing.assert_allclose(e, np.where(moved, 1 / (N - 1), 0.0), rtol=1e-6)
    e_diam = metrics.geodesic_errors(pred, labels, g, normalise="diameter")
    np.testing.assert_allclose(e_diam, np.where(moved, 1 / ((N - 1) * np.sqrt(2)), 0), rtol=1e-6)
    assert metrics.accuracy_at_zero(pred, labels) == pytest.approx(1 / N)
    assert metrics.mean_error(e) == pytest.approx((N - 1) / N / (N - 1), rel=1e-6)
    # The curve is a step: the unmoved column below one edge, everything from it on.
    t = np.array([0.0, 0.5 / (N - 1), 0.999 / (N - 1), 1.001 / (N - 1), 0.25])
    np.testing.assert_allclose(metrics.princeton_curve(e, t), [1 / N, 1 / N, 1 / N, 1, 1])


def test_unknown_labels_are_ignored(grid):
    _, g = grid
    pred, labels, moved = column_shift()
    labels = labels.copy()
    labels[moved] = -1  # only the unmoved last column is known
    e = metrics.geodesic_errors(pred, labels, g)
    assert e.shape == (N,) and np.all(e == 0)
    assert metrics.accuracy_at_zero(pred, labels) == 1.0
    with pytest.raises(ValueError, match="no known labels"):
        metrics.accuracy_at_zero(pred, np.full(N * N, -1))


def test_symmetric_errors_forgive_a_mirrored_map(grid):
    _, g = grid
    sym = mirror()
    labels = np.arange(N * N)
    pred = sym[labels]  # every vertex sent to its mirror image
    _, j = ij(labels)
    plain = metrics.geodesic_errors(pred, labels, g)
    np.testing.assert_allclose(plain, np.abs(N - 1 - 2 * j) / (N - 1), rtol=1e-6)
    assert metrics.accuracy_at_zero(pred, labels) == pytest.approx(1 / N)  # the middle column
    aware = metrics.geodesic_errors(pred, labels, g, sym=sym)
    assert np.all(aware == 0)
    assert metrics.accuracy_at_zero(pred, labels, sym=sym) == 1.0
    # A one-column shift is still one column off whichever of the pair is nearer.
    shift, labels, moved = column_shift()
    e = metrics.geodesic_errors(shift, labels, g, sym=sym)
    assert np.all(e <= metrics.geodesic_errors(shift, labels, g) + 1e-12)
    np.testing.assert_allclose(e[moved], 1 / (N - 1), rtol=1e-6)


def test_bad_inputs_are_rejected_with_the_argument_named(grid):
    _, g = grid
    labels = np.arange(N * N)
    too_far = labels.copy()
    too_far[5] = N * N
    with pytest.raises(ValueError, match=r"pred\[5\]"):
        metrics.geodesic_errors(too_far, labels, g)
    with pytest.raises(ValueError, match=r"pred\[0\]"):
        metrics.geodesic_errors(labels - 1, labels, g)
    with pytest.raises(ValueError, match="labels"):
        metrics.geodesic_errors(labels, labels - 2, g)
    with pytest.raises(ValueError, match="same shape"):
        metrics.geodesic_errors(labels[:-1], labels, g)
    with pytest.raises(ValueError, match="integer"):
        metrics.geodesic_errors(labels.astype(float), labels, g)
    with pytest.raises(ValueError, match="normalise"):
        metrics.geodesic_errors(labels, labels, g, normalise="area")
    with pytest.raises(ValueError, match="sym must have shape"):
        metrics.geodesic_errors(labels, labels, g, sym=labels[:10])
    with pytest.raises(ValueError, match="non-empty"):
        metrics.princeton_curve([])


def test_cache_round_trip_memory_maps_and_does_not_recompute(grid, tmp_path, monkeypatch):
    mesh, g = grid
    first = ReferenceGeodesics.from_mesh(mesh, tmp_path)
    assert first.path is not None and first.path.parent == tmp_path
    assert (
        first.path.name == f"geodesics-{metrics.geodesics_key(mesh.vertices, mesh.faces, None)}.npy"
    )
    assert [p.name for p in tmp_path.iterdir()] == [first.path.name]  # no temp files left

    def fail(*args, **kwargs):
        raise AssertionError("recomputed instead of reading the cache")

    monkeypatch.setattr(sc.Mesh, "geodesic_distances", fail)
    again = ReferenceGeodesics.from_mesh(mesh, tmp_path)
    assert isinstance(again.distances, np.memmap)
    np.testing.assert_array_equal(np.asarray(again.distances), g.distances)
    assert again.diameter == g.diameter and again.sqrt_area == g.sqrt_area
    pred, labels, _ = column_shift()
    np.testing.assert_array_equal(
        metrics.geodesic_errors(pred, labels, again), metrics.geodesic_errors(pred, labels, g)
    )
    read = ReferenceGeodesics.from_mesh(mesh, tmp_path, mmap=False)
    assert not isinstance(read.distances, np.memmap)


def test_changed_mesh_gets_a_new_cache_file(grid, tmp_path):
    mesh, _ = grid
    a = ReferenceGeodesics.from_mesh(mesh, tmp_path)
    v = mesh.vertices.copy()
    v[N + 1, 2] += 0.1  # lift one inner vertex
    b = ReferenceGeodesics.from_mesh(sc.Mesh(v, mesh.faces), tmp_path)
    assert a.path != b.path and a.path.is_file() and b.path.is_file()
    assert not np.array_equal(np.asarray(a.distances), np.asarray(b.distances))
    subset = ReferenceGeodesics.from_mesh(mesh, tmp_path, sources=[0, 1])
    assert subset.path not in (a.path, b.path)


def test_damaged_cache_file_is_reported(grid, tmp_path):
    mesh, _ = grid
    g = ReferenceGeodesics.from_mesh(mesh, tmp_path)
    np.save(g.path, np.zeros((3, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="damaged"):
        ReferenceGeodesics.from_mesh(mesh, tmp_path)


def test_rows_from_a_subset_of_sources_match_all_pairs(grid):
    mesh, g = grid
    sources = np.array([0, 40, 80, 3])
    s = ReferenceGeodesics.from_mesh(mesh, sources=sources)
    assert s.distances.shape == (4, N * N) and not s.all_pairs
    np.testing.assert_array_equal(s.distances, g.distances[sources])
    assert s.diameter == pytest.approx(g.diameter)  # corners 0 and 80 are sources
    pred = np.array([1, 2, 3, 4])
    np.testing.assert_array_equal(
        metrics.geodesic_errors(pred, sources, s), metrics.geodesic_errors(pred, sources, g)
    )
    with pytest.raises(ValueError, match="vertex 7 has no row"):
        metrics.geodesic_errors(pred, np.array([0, 40, 7, 3]), s)


def test_evaluation_pools_shapes_and_writes_json_csv_png(grid, tmp_path):
    _, g = grid
    identity = np.arange(N * N)
    shift, labels, _ = column_shift()
    ev = metrics.evaluate({"exact": (identity, identity), "shifted": (shift, labels)}, g)
    assert ev.names == ("exact", "shifted") and ev.normaliser == "sqrt_area"
    np.testing.assert_allclose(ev.accuracy, [1, 1 / N])
    np.testing.assert_allclose(ev.mean_error, [0, 1 / N], rtol=1e-6)
    assert ev.pooled_accuracy == pytest.approx((1 + 1 / N) / 2)
    assert ev.pooled_mean_error == pytest.approx(1 / N / 2, rel=1e-6)
    np.testing.assert_allclose(ev.pooled_curve, ev.curves.mean(axis=0))  # equal sizes

    text = ev.to_json(tmp_path / "eval.json")
    d = json.loads((tmp_path / "eval.json").read_text())
    assert d == json.loads(text) and d["normaliser"] == "sqrt_area"
    assert [s["name"] for s in d["shapes"]] == ["exact", "shifted"]
    back = Evaluation.from_json(tmp_path / "eval.json")
    np.testing.assert_allclose(back.curves, ev.curves)
    assert back.pooled_mean_error == pytest.approx(ev.pooled_mean_error)

    ev.to_csv(tmp_path / "curve.csv")
    rows = (tmp_path / "curve.csv").read_text().splitlines()
    assert rows[0] == "threshold,pooled,exact,shifted" and len(rows) == 1 + 101
    assert [float(x) for x in rows[-1].split(",")] == [0.25, 1, 1, 1]

    sym_ev = metrics.evaluate({"mirrored": (mirror(), identity)}, g, "diameter", sym=mirror())
    assert sym_ev.symmetric and sym_ev.pooled_accuracy == 1.0
    with pytest.raises(ValueError, match="mix normalisers"):
        metrics.plot_curves({"a": ev, "b": sym_ev}, tmp_path / "mixed.png")
    metrics.plot_curves({"ours": ev, "baseline": back}, tmp_path / "curves.png")
    img = mpimg.imread(tmp_path / "curves.png")
    assert img.shape[0] > 200 and img.shape[1] > 200 and img[..., :3].std() > 0.05


def test_combined_evaluations_pool_exactly_as_one_evaluation(grid):
    _, g = grid
    identity = np.arange(N * N)
    shift, labels, _ = column_shift()
    half = np.where(identity < 40, labels, -1)  # a shape with 40 known vertices
    a = metrics.evaluate({"exact": (identity, identity)}, g)
    b = metrics.evaluate({"shifted": (shift, labels), "half": (shift, half)}, g)
    both = metrics.evaluate(
        {"exact": (identity, identity), "shifted": (shift, labels), "half": (shift, half)}, g
    )
    ev = Evaluation.combined({"t1": a, "t2": b})
    assert ev.names == ("t1/exact", "t2/shifted", "t2/half")
    np.testing.assert_array_equal(ev.n_known, both.n_known)
    assert ev.pooled_accuracy == pytest.approx(both.pooled_accuracy)
    assert ev.pooled_mean_error == pytest.approx(both.pooled_mean_error)
    np.testing.assert_allclose(ev.pooled_curve, both.pooled_curve)
    diameter = metrics.evaluate({"exact": (identity, identity)}, g, "diameter")
    with pytest.raises(ValueError, match="otherwise"):
        Evaluation.combined({"t1": a, "t2": diameter})
    with pytest.raises(ValueError, match="empty"):
        Evaluation.combined({})


def test_faust_normalisers(faust_path):
    mesh = sc.load_mesh(faust_path)
    sources = np.arange(0, mesh.n_vertices, 23)  # 300 of 6890: the cheap lower bound
    g = ReferenceGeodesics.from_mesh(mesh, sources=sources, threads=2)
    assert g.sqrt_area == pytest.approx(1.331, abs=1e-3)
    assert g.diameter == pytest.approx(2.21, abs=0.03)
    assert g.diameter <= mesh.geodesic_diameter() * 1.01
    labels = sources.copy()
    e = metrics.geodesic_errors(np.roll(labels, 1), labels, g)
    assert 0 < e.mean() and e.max() <= g.diameter / g.sqrt_area + 1e-9


def test_curve_plots_name_the_model_or_the_baseline_they_score():
    from shapecorr.evaluation.scoring import curve_title

    model = {"model": "runs/full/model.pt", "split": "test"}
    assert (
        curve_title("full", model, "cache/faust")
        == "runs/full/model.pt: test shapes of cache/faust"
    )
    forest = {"baseline": "forest", "split": None}
    assert (
        curve_title("forest", forest, "cache/tosca") == "forest baseline: all shapes of cache/tosca"
    )
