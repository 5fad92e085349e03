"""Pictures of a correspondence, for ``shapecorr match A B``.

The reference shape is coloured smoothly by its own position (normalised coordinates in its
principal-axis frame, so the colour changes along the body), and the query shape takes the
colour of the reference vertex it is matched to: a good map shows the same colours in the
same places on both. Output is a coloured PLY per shape and a side-by-side PNG drawn with
matplotlib's Agg renderer, flat-shaded by each face's normal.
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


def _shaded_polygons(v, f, colors, light):
    """(F, 3, 3) triangle corners and (F, 4) RGBA face colours = mean vertex colour times a
    two-sided Lambert factor for a light from the camera."""
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    shade = 0.35 + 0.65 * np.abs(n @ light)
    rgb = colors[:, :3].astype(np.float64)[f].mean(axis=1) / 255.0
    rgba = np.ones((len(f), 4))
    rgba[:, :3] = np.clip(rgb * shade[:, None], 0, 1)
    return tri, rgba


def render_pair_png(
    path: str | Path,
    shape_a: tuple,
    shape_b: tuple,
    title: str = "",
    *,
    up: str = "y",
    elev: float = 10.0,
    azim: float = -90.0,
    size: tuple[float, float] = (9.0, 6.0),
    dpi: int = 100,
) -> None:
    """Draw two coloured meshes side by side, from the same viewpoint, to a PNG (atomic).

    shape_a, shape_b: ``(vertices (V, 3) float, faces (F, 3) int, colors (V, 3|4) uint8)``.
    ``up`` is the mesh axis drawn vertically (FAUST and TOSCA scans: ``"y"``); ``elev`` and
    ``azim`` (degrees) are matplotlib's view angles. Both shapes are centred and drawn at one
    common scale with equal aspect, axes hidden. About 1-2 s for two 7k-vertex meshes.
    """
    from matplotlib.figure import Figure  # no pyplot: no global figure state, Agg canvas
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if up not in _UP:
        raise ValueError(f"up must be one of {sorted(_UP)}, got {up!r}")
    rot = _UP[up]
    shapes = []
    for name, s in (("shape_a", shape_a), ("shape_b", shape_b)):
        if len(s) != 3:
            raise ValueError(f"{name} must be (vertices, faces, colors)")
        v = _check_vertices(f"{name} vertices", s[0])
        f = _check_faces(f"{name} faces", s[1], len(v))
        c = _check_colors(f"{name} colors", s[2], len(v))
        v = v @ rot.T
        lo, hi = v.min(axis=0), v.max(axis=0)
        shapes.append((v - (lo + hi) / 2, f, c, hi - lo))
    half = np.maximum(shapes[0][3], shapes[1][3]) / 2
    half = np.maximum(half, 1e-3 * half.max())
    e, a = np.radians(elev), np.radians(azim)
    light = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])

    fig = Figure(figsize=size, dpi=dpi)
    for k, (v, f, c, _) in enumerate(shapes):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        tri, rgba = _shaded_polygons(v, f, c, light)
        poly = Poly3DCollection(tri, facecolors=rgba, edgecolors="none", linewidths=0)
        poly.set_antialiased(False)  # antialiased edges leave light seams between faces
        ax.add_collection3d(poly)
        ax.set_xlim(-half[0], half[0])
        ax.set_ylim(-half[1], half[1])
        ax.set_zlim(-half[2], half[2])
        ax.set_box_aspect(tuple(half), zoom=1.35)  # the default leaves wide margins
        ax.view_init(elev=elev, azim=azim)
        ax.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.93 if title else 1, wspace=0)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    write_atomic_bytes(Path(path), buf.getvalue())
