"""Correspondence pictures: colours, coloured PLY files and the side-by-side PNG."""

from __future__ import annotations

import time

import matplotlib.image as mpimg
import numpy as np
import pytest
import trimesh

import shapecorr_rs as sc
from conftest import bumpy_ellipsoid
from shapecorr.evaluation import render


@pytest.fixture(scope="module")
def shape():
    return bumpy_ellipsoid(4)  # 2562 vertices


def test_reference_colors_are_smooth_and_span_the_range(shape):
    v, f = shape
    c = render.correspondence_colors(v)
    assert c.shape == (len(v), 3) and c.dtype == np.uint8
    assert c.min() >= 40 and c.max() == 255
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    jump = np.abs(c[edges[:, 0]].astype(int) - c[edges[:, 1]].astype(int)).max(axis=1)
    assert np.quantile(jump, 0.99) < 30  # neighbours look alike
    assert len(np.unique(c, axis=0)) > len(v) // 2  # and far-apart vertices do not


def test_colors_do_not_depend_on_position_or_scale(shape):
    v, _ = shape
    c = render.correspondence_colors(v)
    moved = render.correspondence_colors(3.0 * v + np.array([10.0, -2.0, 5.0]))
    assert np.abs(c.astype(int) - moved.astype(int)).max() <= 1


def test_transfer_copies_the_predicted_vertex_color(shape):
    v, _ = shape
    ref = render.correspondence_colors(v)
    pred = np.array([0, 5, 5, -1, len(v) - 1])
    out = render.transfer_colors(pred, ref)
    np.testing.assert_array_equal(out[[0, 1, 2, 4]], ref[[0, 5, 5, len(v) - 1]])
    np.testing.assert_array_equal(out[3], render.MISSING_COLOR)
    np.testing.assert_array_equal(render.transfer_colors(np.arange(len(v)), ref), ref)
    with pytest.raises(ValueError, match=r"pred\[1\]"):
        render.transfer_colors(np.array([0, len(v)]), ref)
    with pytest.raises(ValueError, match="uint8"):
        render.transfer_colors(pred, ref.astype(float))


def test_colored_ply_round_trips_through_trimesh(shape, tmp_path):
    v, f = shape
    c = render.correspondence_colors(v)
    path = tmp_path / "colored.ply"
    render.write_colored_ply(path, v, f, c)
    assert [p.name for p in tmp_path.iterdir()] == ["colored.ply"]  # no temp file left
    back = trimesh.load(path, process=False)
    np.testing.assert_allclose(back.vertices, v, rtol=1e-6)
    np.testing.assert_array_equal(back.faces, f)
    np.testing.assert_array_equal(back.visual.vertex_colors[:, :3], c)
    # Our own reader keeps the vertex order too.
    np.testing.assert_allclose(sc.load_mesh(path).vertices, v, rtol=1e-6)
    with pytest.raises(ValueError, match="colors"):
        render.write_colored_ply(path, v, f, c[:-1])


def test_pair_png_is_written_and_not_blank(shape, tmp_path):
    v, f = shape
    ref = render.correspondence_colors(v)
    rng = np.random.default_rng(0)
    pred = np.arange(len(v))
    pred[rng.random(len(v)) < 0.1] = -1
    bent = v * np.array([1.0, 1.2, 0.9])
    path = tmp_path / "pair.png"
    start = time.perf_counter()
    render.render_pair_png(
        path, (v, f, ref), (bent, f, render.transfer_colors(pred, ref)), "A -> B"
    )
    assert time.perf_counter() - start < 10
    assert path.stat().st_size > 20_000
    img = mpimg.imread(path)
    assert img.shape[:2] == (600, 900)
    rgb = img[..., :3]
    painted = (rgb < 0.95).any(axis=2)
    assert 0.05 < painted.mean() < 0.9  # shapes drawn, background left
    left, right = painted[:, :450], painted[:, 450:]
    assert left.mean() > 0.02 and right.mean() > 0.02  # one shape on each side
    assert len(np.unique((rgb[painted] * 31).astype(int), axis=0)) > 100  # coloured, shaded
    with pytest.raises(ValueError, match="up"):
        render.render_pair_png(path, (v, f, ref), (v, f, ref), up="w")
