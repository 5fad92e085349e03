"""Pictures of a correspondence, for ``shapecorr match A B``.

The reference shape is coloured smoothly by its own position (normalised coordinates in its
principal-axis frame, so the colour changes along the body), and the query shape takes the
colour of the reference vertex it is matched to: a good map shows the same colours in the
same places on both. Output is a coloured PLY per shape and a side-by-side PNG, labelled A
and B, drawn with matplotlib's Agg renderer: an orthographic view of each shape with its own
up axis, faces painted far to near and flat-shaded by their normals.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from shapecorr.runtime.atomic import write_atomic_bytes

MISSING_COLOR = (160, 160, 160)
# Plot axes from mesh axes for each "up" axis: proper rotations, so the view stays unmirrored.
_UP = {
    "z": (np.eye(3)),
    "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),  # (x, y, z) -> (x, -z, y)
    "x": np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]]),  # (x, y, z) -> (y, z, x)
}


def _check_vertices(name: str, v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty (V, 3) array, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError(
            f"{name} has a non-finite coordinate at row {np.argwhere(~np.isfinite(v))[0, 0]}"
        )
    return v


def _check_faces(name: str, f, n_vertices: int) -> np.ndarray:
    f = np.asarray(f)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{name} must be an integer (F, 3) array, got shape {f.shape} {f.dtype}")
    if f.size and (f.min() < 0 or f.max() >= n_vertices):
        raise ValueError(f"{name} index out of range [0, {n_vertices}): {f.min()}..{f.max()}")
    return f.astype(np.int64, copy=False)


def _check_colors(name: str, c, n_vertices: int) -> np.ndarray:
    c = np.asarray(c)
    if c.shape not in ((n_vertices, 3), (n_vertices, 4)) or c.dtype != np.uint8:
        raise ValueError(
            f"{name} must be uint8 ({n_vertices}, 3) or ({n_vertices}, 4), got {c.dtype} {c.shape}"
        )
    return c


def correspondence_colors(reference_vertices) -> np.ndarray:
    """Smooth per-vertex colours of the reference: (V, 3) uint8.

    reference_vertices: (V, 3) float, any units. Each coordinate in the principal-axis frame
    (largest spread first → red, green, blue) is scaled to [0, 1] over the shape and mapped
    to 40..255, so no vertex is black. Axis signs are fixed by the third moment, so the
    colouring does not flip with the numerical sign of an eigenvector.
    """
    v = _check_vertices("reference_vertices", reference_vertices)
    x = v - v.mean(axis=0)
    _, vecs = np.linalg.eigh(x.T @ x)
    p = x @ vecs[:, ::-1]
    p *= np.where(np.sum(p**3, axis=0) < 0, -1.0, 1.0)
    span = np.ptp(p, axis=0)
    t = (p - p.min(axis=0)) / np.where(span > 0, span, 1.0)
    return np.round(40 + 215 * t).astype(np.uint8)


def transfer_colors(pred, ref_colors, missing=MISSING_COLOR) -> np.ndarray:
    """Colours of the query shape: query vertex i takes ``ref_colors[pred[i]]``.

    pred: (Vq,) int reference vertex per query vertex, or -1 for "no prediction" (coloured
    ``missing``); ref_colors: (V_ref, 3 or 4) uint8. Returns (Vq, C) uint8.
    """
    ref_colors = np.asarray(ref_colors)
    if ref_colors.ndim != 2 or ref_colors.shape[1] not in (3, 4) or ref_colors.dtype != np.uint8:
        raise ValueError(
            f"ref_colors must be uint8 (V_ref, 3 or 4), got {ref_colors.dtype} {ref_colors.shape}"
        )
    pred = np.asarray(pred)
    if pred.ndim != 1 or not (np.issubdtype(pred.dtype, np.integer) or pred.size == 0):
        raise ValueError(f"pred must be a 1-d integer array, got shape {pred.shape} {pred.dtype}")
    pred = pred.astype(np.int64, copy=False)
    bad = np.flatnonzero((pred < -1) | (pred >= len(ref_colors)))
    if bad.size:
        raise ValueError(
            f"pred[{bad[0]}] = {pred[bad[0]]} is not a reference vertex in [0, {len(ref_colors)})"
            " or -1"
        )
    out = ref_colors[np.maximum(pred, 0)].copy()
    fill = np.array(list(missing) + [255] * (ref_colors.shape[1] - len(missing)), dtype=np.uint8)
    out[pred < 0] = fill[: ref_colors.shape[1]]
    return out


def write_colored_ply(path: str | Path, vertices, faces, colors) -> None:
    """Write a binary PLY with per-vertex colours, vertex order kept, atomically.

    vertices: (V, 3) float; faces: (F, 3) int; colors: (V, 3 or 4) uint8.
    """
    import trimesh

    v = _check_vertices("vertices", vertices)
    f = _check_faces("faces", faces, len(v))
    c = _check_colors("colors", colors, len(v))
    mesh = trimesh.Trimesh(v, f, vertex_colors=c, process=False, validate=False)
    write_atomic_bytes(Path(path), mesh.export(file_type="ply"))


def up_axis(vertices) -> str:
    """The mesh axis (``"x"``, ``"y"`` or ``"z"``) along which a shape is tallest: the axis
    to draw vertically for a standing figure (FAUST and TOSCA scans are y-up, many meshes
    z-up)."""
    v = _check_vertices("vertices", vertices)
    return "xyz"[int(np.argmax(np.ptp(v, axis=0)))]


def _up_axes(up, shapes) -> tuple[str, str]:
    """One up axis per shape from ``up``: an axis, ``"auto"`` (:func:`up_axis` of each
    shape) or a pair of those."""
    pair = (up, up) if isinstance(up, str) else tuple(up)
    if len(pair) != 2 or any(u not in (*_UP, "auto") for u in pair):
        raise ValueError(f"up must be auto, one of {sorted(_UP)} or a pair of them, got {up!r}")
    return tuple(up_axis(s[0]) if u == "auto" else u for u, s in zip(pair, shapes, strict=True))


def _camera(elev: float, azim: float) -> np.ndarray:
    """(3, 3) rows: screen right, screen up, and the direction towards the camera, in the
    frame where z is up (matplotlib's ``elev``/``azim`` convention, degrees)."""
    e, a = np.radians(elev), np.radians(azim)
    toward = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    return np.stack([right, np.cross(toward, right), toward])


def project(vertices, up: str, elev: float = 10.0, azim: float = -90.0) -> np.ndarray:
    """(V, 3) screen coordinates of a shape seen with mesh axis ``up`` vertical: x right,
    y up, and depth (larger is nearer the camera), orthographic, centred on the bounding box
    of the screen x and y."""
    v = _check_vertices("vertices", vertices)
    if up not in _UP:
        raise ValueError(f"up must be one of {sorted(_UP)}, got {up!r}")
    p = v @ _UP[up].T @ _camera(elev, azim).T
    lo, hi = p.min(axis=0), p.max(axis=0)
    return p - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])


def _shaded_polygons(p, f, colors):
    """(F, 3, 2) screen triangles drawn far to near (painter's order) and (F, 4) RGBA face
    colours: mean vertex colour times a two-sided Lambert factor for a light at the
    camera."""
    tri = p[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    shade = 0.35 + 0.65 * np.abs(n[:, 2])  # the camera looks along the screen's depth axis
    rgb = colors[:, :3].astype(np.float64)[f].mean(axis=1) / 255.0
    rgba = np.ones((len(f), 4))
    rgba[:, :3] = np.clip(rgb * shade[:, None], 0, 1)
    order = np.argsort(tri[:, :, 2].mean(axis=1), kind="stable")
    return tri[order, :, :2], rgba[order]


#: Figure space kept free around the drawings (fraction of the figure), and above them for
#: the title and the panel labels.
_MARGIN = 0.03
_TITLE_SPACE = 0.07
_LABEL_SPACE = 0.06


def pair_figure(
    shape_a: tuple,
    shape_b: tuple,
    title: str = "",
    *,
    labels: tuple[str, str] = ("A", "B"),
    up="auto",
    elev: float = 10.0,
    azim: float = -90.0,
    size: tuple[float, float] = (9.0, 6.0),
    dpi: int = 100,
):
    """The matplotlib Figure of :func:`render_pair_png`: two panels, each with its label
    above it, each shape drawn whole (every projected vertex inside its panel) at one scale
    common to both, aspect kept."""
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure  # no pyplot: no global figure state, Agg canvas

    shapes = []
    for name, s in (("shape_a", shape_a), ("shape_b", shape_b)):
        if len(s) != 3:
            raise ValueError(f"{name} must be (vertices, faces, colors)")
        v = _check_vertices(f"{name} vertices", s[0])
        f = _check_faces(f"{name} faces", s[1], len(v))
        shapes.append((v, f, _check_colors(f"{name} colors", s[2], len(v))))
    ups = _up_axes(up, shapes)
    projected = [project(v, u, elev, azim) for (v, _, _), u in zip(shapes, ups, strict=True)]
    # One scale for both: the larger half-width and half-height of the two drawings.
    half = np.max([np.ptp(p[:, :2], axis=0) / 2 for p in projected], axis=0)
    half = np.maximum(half, 1e-9 * max(half.max(), 1e-300))

    fig = Figure(figsize=size, dpi=dpi)
    top = 1 - (_TITLE_SPACE if title else 0) - _LABEL_SPACE
    panel_w, panel_h = 0.5 - 2 * _MARGIN, top - 2 * _MARGIN
    # Panel size in inches; data limits that fit the drawing with equal aspect.
    width_in, height_in = panel_w * size[0], panel_h * size[1]
    scale = min(width_in / (2 * half[0]), height_in / (2 * half[1]))
    xlim, ylim = width_in / (2 * scale), height_in / (2 * scale)
    for k, ((_, f, c), p, label) in enumerate(zip(shapes, projected, labels, strict=True)):
        ax = fig.add_axes((k * 0.5 + _MARGIN, _MARGIN, panel_w, panel_h))
        tri, rgba = _shaded_polygons(p, f, c)
        poly = PolyCollection(tri, facecolors=rgba, edgecolors="none", linewidths=0)
        poly.set_antialiased(False)  # antialiased edges leave light seams between faces
        ax.add_collection(poly)
        ax.set_xlim(-xlim, xlim)
        ax.set_ylim(-ylim, ylim)
        ax.set_axis_off()
        fig.text(k * 0.5 + 0.25, top + _LABEL_SPACE / 3, label, ha="center", fontsize=14)
    if title:
        fig.suptitle(title, y=1 - _TITLE_SPACE / 4, va="top")
    return fig


def render_pair_png(path: str | Path, shape_a: tuple, shape_b: tuple, title: str = "", **view):
    """Draw two coloured meshes side by side, from the same viewpoint, to a PNG (atomic).

    shape_a, shape_b: ``(vertices (V, 3) float, faces (F, 3) int, colors (V, 3|4) uint8)``.
    ``labels`` are written above the panels. ``up`` is the mesh axis drawn vertically:
    ``"x"``, ``"y"`` (FAUST and TOSCA scans), ``"z"``, ``"auto"`` (each shape's tallest axis,
    :func:`up_axis`), or a pair, one per shape. ``elev`` and ``azim`` (degrees) are the view
    angles as matplotlib's. Both shapes are centred and drawn whole, at one common scale with
    equal aspect (an orthographic view, faces painted far to near, flat-shaded by their
    normals), axes hidden. ``view`` holds these keywords and ``size`` (inches) and ``dpi``,
    as :func:`pair_figure` takes them.
    """
    fig = pair_figure(shape_a, shape_b, title, **view)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    write_atomic_bytes(Path(path), buf.getvalue())
