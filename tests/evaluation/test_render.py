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


def _tall(shape, axis: int, stretch: float = 3.0):
    """The shape stretched along mesh ``axis``: a figure standing along it."""
    v, f = shape
    scale = np.ones(3)
    scale[axis] = stretch
    return v * scale, f


def _drawn_extent(fig):
    """Per panel: (the panel's box in display pixels, (V, 2) display coordinates of every
    drawn triangle corner)."""
    out = []
    for ax in fig.axes:
        (poly,) = ax.collections
        corners = np.concatenate([p.vertices for p in poly.get_paths()])
        out.append((ax.get_window_extent(), ax.transData.transform(corners)))
    return out


@pytest.mark.parametrize("up", ["auto", "y"])
def test_every_projected_vertex_is_inside_its_panel_and_the_figure(shape, up):
    # A tall figure (the head-and-feet case) beside a wide one: nothing may be clipped.
    tall, wide = _tall(shape, 1, 4.0), _tall(shape, 0, 4.0)
    colors = render.correspondence_colors(tall[0])
    fig = render.pair_figure((*tall, colors), (*wide, colors), "title", up=up)
    fig.canvas.draw()
    width = fig.bbox.width
    title_bottom = min(t.get_window_extent().y0 for t in fig.texts)  # labels and title
    for box, xy in _drawn_extent(fig):
        assert (xy[:, 0] >= box.x0 - 0.5).all() and (xy[:, 0] <= box.x1 + 0.5).all()
        assert (xy[:, 1] >= box.y0 - 0.5).all() and (xy[:, 1] <= box.y1 + 0.5).all()
        assert box.x0 >= 0 and box.x1 <= width and box.y0 >= 0 and box.y1 <= title_bottom
    # At the largest scale that fits: one drawing spans its panel's height or width.
    fill = [
        max(np.ptp(xy[:, 0]) / b.width, np.ptp(xy[:, 1]) / b.height) for b, xy in _drawn_extent(fig)
    ]
    assert max(fill) > 0.9


def test_panels_are_labelled_a_and_b(shape):
    v, f = shape
    c = render.correspondence_colors(v)
    fig = render.pair_figure((v, f, c), (v, f, c))
    assert sorted(t.get_text() for t in fig.texts) == ["A", "B"]
    fig = render.pair_figure((v, f, c), (v, f, c), "t", labels=("A: x", "B: y"))
    assert {"A: x", "B: y"} <= {t.get_text() for t in fig.texts}


def test_the_up_axis_is_chosen_per_shape(shape):
    y_up, z_up = _tall(shape, 1, 5.0), _tall(shape, 2, 5.0)
    assert (render.up_axis(y_up[0]), render.up_axis(z_up[0])) == ("y", "z")
    colors = render.correspondence_colors(y_up[0])
    for up in ("auto", ("y", "z")):
        fig = render.pair_figure((*y_up, colors), (*z_up, colors), up=up)
        for _, xy in _drawn_extent(fig):
            assert np.ptp(xy[:, 1]) > 2 * np.ptp(xy[:, 0])  # both drawn standing
    # One axis for both, as before: the z-up shape is seen from above its "head".
    fig = render.pair_figure((*y_up, colors), (*z_up, colors), up="y")
    _, (_, z_xy) = _drawn_extent(fig)
    assert np.ptp(z_xy[:, 1]) < np.ptp(z_xy[:, 0])
    with pytest.raises(ValueError, match="up"):
        render.pair_figure((*y_up, colors), (*z_up, colors), up=("y", "w"))


def test_the_png_leaves_a_margin_on_every_side(shape, tmp_path):
    tall = _tall(shape, 1, 4.0)
    colors = render.correspondence_colors(tall[0])
    path = tmp_path / "pair.png"
    render.render_pair_png(path, (*tall, colors), (*tall, colors))
    painted = (mpimg.imread(path)[..., :3] < 0.95).any(axis=2)
    rows, cols = np.flatnonzero(painted.any(axis=1)), np.flatnonzero(painted.any(axis=0))
    assert rows[0] > 0 and rows[-1] < painted.shape[0] - 1  # neither head nor feet cut
    assert cols[0] > 0 and cols[-1] < painted.shape[1] - 1
