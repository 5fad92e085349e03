"""Correspondence quality by the Princeton protocol (Kim, Lipman and Funkhouser, "Blended
intrinsic maps", SIGGRAPH 2011).

A prediction maps each vertex of a query shape to a vertex of the reference shape. Its error
at a vertex is the geodesic distance on the reference between the predicted and the true
vertex, divided by a normaliser of the reference: the square root of its surface area (the
usual choice) or its geodesic diameter. The curve reports, for each error threshold, the
fraction of vertices whose error is at most that threshold. A symmetry-aware variant forgives
a prediction that lands on the mirror image of the true vertex.

Distances come from :meth:`shapecorr_rs.Mesh.geodesic_distances` (fast marching) and are
cached on disk as ``.npy`` files keyed by a SHA-256 of the mesh arrays, and memory-mapped
when read back, so evaluating many shapes against one reference computes its distances once.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

import shapecorr_rs as sc
from shapecorr.runtime.atomic import write_atomic_bytes, write_atomic_npy

GEODESICS_FORMAT_VERSION = 1
NORMALISERS = ("sqrt_area", "diameter")
DEFAULT_THRESHOLDS = np.linspace(0.0, 0.25, 101)
_AXIS_LABELS = {
    "sqrt_area": "geodesic error / \u221aarea of the reference",
    "diameter": "geodesic error / geodesic diameter of the reference",
}


def geodesics_key(vertices: np.ndarray, faces: np.ndarray, sources: np.ndarray | None) -> str:
    """SHA-256 (hex) over the mesh arrays (float64 vertices, int64 faces, with their shapes),
    the source vertices (``None``: all) and the file format version."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    h = hashlib.sha256()
    h.update(repr(("geodesics", GEODESICS_FORMAT_VERSION, v.shape, f.shape)).encode())
    h.update(v.tobytes())
    h.update(f.tobytes())
    if sources is not None:
        h.update(b"sources")
        h.update(np.ascontiguousarray(sources, dtype=np.int64).tobytes())
    return h.hexdigest()


def _as_index_array(name: str, x, n: int | None = None, allow_unknown: bool = False) -> np.ndarray:
    """``x`` as a 1-d int64 array, checked against ``0 <= x < n`` (or ``-1`` if allowed)."""
    a = np.asarray(x)
    if a.ndim != 1 or not (np.issubdtype(a.dtype, np.integer) or a.size == 0):
        raise ValueError(f"{name} must be a 1-d integer array, got shape {a.shape} {a.dtype}")
    a = a.astype(np.int64, copy=False)
    low = -1 if allow_unknown else 0
    bad = np.flatnonzero(a < low) if n is None else np.flatnonzero((a < low) | (a >= n))
    if bad.size:
        i = bad[0]
        allowed = f"[{low}, {n})" if n is not None else f">= {low}"
        raise ValueError(
            f"{name}[{i}] = {a[i]} is not a valid index {allowed} ({bad.size} bad entries in all)"
        )
    return a


@dataclass(frozen=True, eq=False)
class ReferenceGeodesics:
    """Geodesic distances on a reference shape, for computing correspondence errors.

    distances: (S, V) float32, mesh units, ``inf`` between components; row ``r`` holds the
      distances from vertex ``sources[r]`` to every vertex. Normally all pairs (S = V, row
      ``i`` is vertex ``i``); may be a ``numpy.memmap`` of the cache file.
    sources: (S,) int64 source vertices, or ``None`` for all vertices in order.
    area: total surface area of the reference (mesh units²).
    path: the cache file the distances were read from or written to, if any.
    """

    distances: np.ndarray
    area: float
    sources: np.ndarray | None = None
    path: Path | None = None
    _rows: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        d = self.distances
        if d.ndim != 2:
            raise ValueError(f"distances must be a 2-d (S, V) array, got shape {d.shape}")
        n_src, n = d.shape
        if self.sources is None:
            if n_src != n:
                raise ValueError(f"all-pairs distances must be square (V, V), got {d.shape}")
            rows = np.arange(n, dtype=np.int64)
        else:
            src = _as_index_array("sources", self.sources, n)
            if src.shape != (n_src,):
                raise ValueError(f"sources must have shape ({n_src},), got {src.shape}")
            if np.unique(src).size != src.size:
                raise ValueError("sources must not repeat a vertex")
            rows = np.full(n, -1, dtype=np.int64)
            rows[src] = np.arange(n_src)
            object.__setattr__(self, "sources", src)
        if not (np.isfinite(self.area) and self.area > 0):
            raise ValueError(f"area must be positive and finite, got {self.area}")
        object.__setattr__(self, "_rows", rows)

    @classmethod
    def from_mesh(
        cls,
        mesh: sc.Mesh,
        cache_dir: str | Path | None = None,
        *,
        sources=None,
        threads: int | None = None,
        mmap: bool = True,
    ) -> ReferenceGeodesics:
        """Distances on ``mesh`` from ``sources`` (default: all vertices) to every vertex,
        read from ``cache_dir`` when a file for this exact mesh is there, otherwise computed
        by fast marching and, if ``cache_dir`` is given, written there atomically.

        The file is ``geodesics-<sha256>.npy`` (see :func:`geodesics_key`), so a changed mesh
        never reuses another's distances. A file of the wrong shape or dtype raises
        ``ValueError``. With ``mmap`` the file is memory-mapped read-only rather than read.
        All pairs are V² float32: 190 MB for a 6890-vertex FAUST shape.
        """
        src = None if sources is None else _as_index_array("sources", sources, mesh.n_vertices)
        n_src = mesh.n_vertices if src is None else src.size
        expected = (n_src, mesh.n_vertices)
        path = None
        if cache_dir is not None:
            key = geodesics_key(mesh.vertices, mesh.faces, src)
            path = Path(cache_dir) / f"geodesics-{key}.npy"
            if path.is_file():
                d = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
                if d.shape != expected or d.dtype != np.float32:
                    raise ValueError(
                        f"{path}: cached geodesics are {d.dtype} {d.shape}, expected float32 "
                        f"{expected}; the file is damaged, delete it to recompute"
                    )
                return cls(d, float(mesh.area), src, path)
        d = mesh.geodesic_distances(src, threads=threads)
        if d.shape != expected:  # defensive: the core promises (S, V)
            raise RuntimeError(f"geodesic_distances returned {d.shape}, expected {expected}")
        if path is not None:
            write_atomic_npy(path, np.ascontiguousarray(d, dtype=np.float32))
        return cls(d, float(mesh.area), src, path)

    @property
    def n_vertices(self) -> int:
        """Number of reference vertices V."""
        return self.distances.shape[1]

    @property
    def all_pairs(self) -> bool:
        """Whether every vertex has a row."""
        return self.distances.shape[0] == self.distances.shape[1] and bool(np.all(self._rows >= 0))

    @property
    def sqrt_area(self) -> float:
        """√(total surface area), mesh units: the Princeton protocol's normaliser."""
        return float(np.sqrt(self.area))

    @cached_property
    def diameter(self) -> float:
        """Geodesic diameter, mesh units: the largest finite entry of ``distances``.

        For all pairs this is the exact maximum over all vertex pairs of these fast-marching
        distances (not the sampled estimate of :meth:`shapecorr_rs.Mesh.geodesic_diameter`);
        from a subset of sources it is a lower bound.
        """
        best = 0.0
        for start in range(0, self.distances.shape[0], 1024):  # bounded memory on a memmap
            block = np.asarray(self.distances[start : start + 1024])
            finite = block[np.isfinite(block)]
            if finite.size:
                best = max(best, float(finite.max()))
        return best

    def normaliser(self, normalise: str) -> float:
        """The value, in mesh units, that errors are divided by: ``"sqrt_area"`` or
        ``"diameter"``."""
        if normalise == "sqrt_area":
            return self.sqrt_area
        if normalise == "diameter":
            return self.diameter
        raise ValueError(f"normalise must be one of {NORMALISERS}, got {normalise!r}")

    def distance(self, from_vertices: np.ndarray, to_vertices: np.ndarray) -> np.ndarray:
        """Distances (mesh units) from ``from_vertices`` (N,) to ``to_vertices`` (N,),
        elementwise: float64 (N,). Every ``from_vertices`` entry needs a row."""
        rows = self._rows[from_vertices]
        missing = np.flatnonzero(rows < 0)
        if missing.size:
            raise ValueError(
                f"vertex {from_vertices[missing[0]]} has no row in these geodesics (computed "
                f"from {self.distances.shape[0]} sources, {missing.size} vertices missing); "
                "compute them with sources=None for all pairs"
            )
        if rows.size == 0:
            return np.zeros(0)
        return np.asarray(self.distances[rows, to_vertices], dtype=np.float64)


def geodesic_errors(
    pred,
    labels,
    geodesics: ReferenceGeodesics,
    normalise: str = "sqrt_area",
    sym=None,
) -> np.ndarray:
    """Normalised geodesic errors of a predicted correspondence.

    pred: (Vq,) int, the predicted reference vertex of each query vertex, in [0, V_ref).
    labels: (Vq,) int, the true reference vertex, or -1 where unknown (ignored).
    geodesics: distances on the reference (row = true vertex, column = predicted vertex).
    normalise: ``"sqrt_area"`` (Princeton protocol) or ``"diameter"``.
    sym: optional (V_ref,) int symmetry map of the reference (e.g. left↔right); the error is
      then min(d(true, pred), d(sym[true], pred)).

    Returns (n_known,) float64 errors (unitless), in query-vertex order of the known labels;
    ``inf`` where the predicted vertex is on another component than the true one.
    """
    n_ref = geodesics.n_vertices
    pred = _as_index_array("pred", pred, n_ref)
    labels = _as_index_array("labels", labels, n_ref, allow_unknown=True)
    if pred.shape != labels.shape:
        raise ValueError(f"pred {pred.shape} and labels {labels.shape} must have the same shape")
    scale = geodesics.normaliser(normalise)
    known = labels >= 0
    true, p = labels[known], pred[known]
    d = geodesics.distance(true, p)
    if sym is not None:
        sym = _as_index_array("sym", sym, n_ref)
        if sym.shape != (n_ref,):
            raise ValueError(f"sym must have shape ({n_ref},), got {sym.shape}")
        d = np.minimum(d, geodesics.distance(sym[true], p))
    return d / scale


def princeton_curve(errors, thresholds=None) -> np.ndarray:
    """Fraction of ``errors`` (N,) at most each of ``thresholds`` (T,) (default
    ``linspace(0, 0.25, 101)``): float64 (T,) in [0, 1], non-decreasing for sorted
    thresholds."""
    e = np.asarray(errors, dtype=np.float64)
    t = DEFAULT_THRESHOLDS if thresholds is None else np.asarray(thresholds, dtype=np.float64)
    if e.ndim != 1 or e.size == 0:
        raise ValueError(f"errors must be a non-empty 1-d array, got shape {e.shape}")
    if np.isnan(e).any():
        raise ValueError(f"errors contain NaN at index {np.flatnonzero(np.isnan(e))[0]}")
    if t.ndim != 1:
        raise ValueError(f"thresholds must be 1-d, got shape {t.shape}")
    return np.searchsorted(np.sort(e), t, side="right") / e.size


def _exact_hits(pred, labels, sym=None) -> np.ndarray:
    """(n_known,) bool: pred == label (or == sym[label]) at the known labels."""
    pred = _as_index_array("pred", pred)
    labels = _as_index_array("labels", labels, allow_unknown=True)
    if pred.shape != labels.shape:
        raise ValueError(f"pred {pred.shape} and labels {labels.shape} must have the same shape")
    known = labels >= 0
    hit = pred[known] == labels[known]
    if sym is not None:
        sym = _as_index_array("sym", sym)
        if known.any() and labels.max() >= sym.size:
            raise ValueError(f"labels reach {labels.max()}, beyond sym of size {sym.size}")
        hit |= pred[known] == sym[labels[known]]
    return hit


def accuracy_at_zero(pred, labels, sym=None) -> float:
    """Fraction of known vertices (labels >= 0) predicted exactly: pred == label (or, with a
    symmetry map ``sym`` (V_ref,), pred == sym[label]). pred, labels: (Vq,) int."""
    hit = _exact_hits(pred, labels, sym)
    if hit.size == 0:
        raise ValueError("no known labels (all are -1): accuracy is undefined")
    return float(hit.mean())


def mean_error(errors) -> float:
    """Mean of normalised errors (N,), N > 0 (``inf`` if any error is infinite)."""
    e = np.asarray(errors, dtype=np.float64)
    if e.ndim != 1 or e.size == 0:
        raise ValueError(f"errors must be a non-empty 1-d array, got shape {e.shape}")
    return float(e.mean())


def finite_or_none(x: float) -> float | None:
    """``x`` as a float, or None where it is inf or NaN (JSON has neither)."""
    return float(x) if np.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Scores of a set of query shapes, each against its reference.

    names: N shape names; n_known (N,) int64: vertices with a known label per shape;
    accuracy (N,), mean_error (N,) float64; curves (N, T) float64 fractions at
    ``thresholds`` (T,). Pooled values are over all known vertices of all shapes together
    (shapes weighted by their number of known vertices). ``normaliser`` names what errors
    were divided by; ``symmetric`` whether errors forgave the reference's symmetry.
    """

    normaliser: str
    symmetric: bool
    thresholds: np.ndarray
    names: tuple[str, ...]
    n_known: np.ndarray
    accuracy: np.ndarray
    mean_error: np.ndarray
    curves: np.ndarray
    pooled_accuracy: float
    pooled_mean_error: float
    pooled_curve: np.ndarray

    def within(self, r: float) -> float:
        """The fraction of the pooled correspondences with a normalised error of at most
        ``r`` (the pooled curve, interpolated linearly between its thresholds)."""
        return float(np.interp(r, self.thresholds, self.pooled_curve))

    def to_dict(self) -> dict:
        """Plain JSON-ready data (non-finite means become ``None``)."""
        return {
            "normaliser": self.normaliser,
            "symmetric": self.symmetric,
            "thresholds": self.thresholds.tolist(),
            "pooled": {
                "n_known": int(self.n_known.sum()),
                "accuracy": self.pooled_accuracy,
                "mean_error": finite_or_none(self.pooled_mean_error),
                "curve": self.pooled_curve.tolist(),
            },
            "shapes": [
                {
                    "name": name,
                    "n_known": int(self.n_known[i]),
                    "accuracy": float(self.accuracy[i]),
                    "mean_error": finite_or_none(self.mean_error[i]),
                    "curve": self.curves[i].tolist(),
                }
                for i, name in enumerate(self.names)
            ],
        }

    def to_json(self, path: str | Path | None = None) -> str:
        """The evaluation as JSON text (see :meth:`to_dict`), also written atomically to
        ``path`` if given."""
        text = json.dumps(self.to_dict(), indent=1)
        if path is not None:
            write_atomic_bytes(Path(path), text.encode())
        return text

    @classmethod
    def from_json(cls, text_or_path: str | Path) -> Evaluation:
        """Read back :meth:`to_json` output (JSON text or a file path)."""
        if isinstance(text_or_path, Path) or not str(text_or_path).lstrip().startswith("{"):
            text_or_path = Path(text_or_path).read_text()
        d = json.loads(text_or_path)

        def num(x):
            return np.inf if x is None else float(x)

        shapes = d["shapes"]
        n_t = len(d["thresholds"])
        return cls(
            normaliser=d["normaliser"],
            symmetric=bool(d["symmetric"]),
            thresholds=np.array(d["thresholds"], dtype=np.float64),
            names=tuple(s["name"] for s in shapes),
            n_known=np.array([s["n_known"] for s in shapes], dtype=np.int64),
            accuracy=np.array([s["accuracy"] for s in shapes], dtype=np.float64),
            mean_error=np.array([num(s["mean_error"]) for s in shapes], dtype=np.float64),
            curves=np.array([s["curve"] for s in shapes], dtype=np.float64).reshape(-1, n_t),
            pooled_accuracy=float(d["pooled"]["accuracy"]),
            pooled_mean_error=num(d["pooled"]["mean_error"]),
            pooled_curve=np.array(d["pooled"]["curve"], dtype=np.float64),
        )

    @classmethod
    def combined(cls, evaluations: Mapping[str, Evaluation]) -> Evaluation:
        """Several evaluations as one: each one's shapes, named ``KEY/shape``, pooled
        together exactly as :func:`evaluate` pools (weighted by known vertices). All must
        share normaliser, symmetry and thresholds."""
        if not evaluations:
            raise ValueError("evaluations is empty: nothing to combine")
        evs = list(evaluations.values())
        first = evs[0]
        for key, ev in evaluations.items():
            same = ev.normaliser == first.normaliser and ev.symmetric == first.symmetric
            if not same or not np.array_equal(ev.thresholds, first.thresholds):
                raise ValueError(f"evaluation {key!r} was scored otherwise than the first")
        n = np.concatenate([ev.n_known for ev in evs])
        accuracy = np.concatenate([ev.accuracy for ev in evs])
        mean = np.concatenate([ev.mean_error for ev in evs])
        curves = np.concatenate([ev.curves for ev in evs])
        w = n / n.sum()
        return cls(
            normaliser=first.normaliser,
            symmetric=first.symmetric,
            thresholds=first.thresholds.copy(),
            names=tuple(f"{k}/{name}" for k, ev in evaluations.items() for name in ev.names),
            n_known=n,
            accuracy=accuracy,
            mean_error=mean,
            curves=curves,
            pooled_accuracy=float(w @ accuracy),
            pooled_mean_error=float(w @ mean) if np.all(np.isfinite(mean)) else np.inf,
            pooled_curve=w @ curves,
        )

    def to_csv(self, path: str | Path | None = None) -> str:
        """The curves as CSV text, one row per threshold: ``threshold,pooled,<shape>...``
        (fractions in [0, 1]); also written atomically to ``path`` if given."""
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(["threshold", "pooled", *self.names])
        for j, t in enumerate(self.thresholds):
            row = [t, self.pooled_curve[j], *self.curves[:, j]]
            w.writerow([f"{x:.6g}" for x in row])
        text = out.getvalue()
        if path is not None:
            write_atomic_bytes(Path(path), text.encode())
        return text


def evaluate(
    predictions: Mapping[str, tuple[np.ndarray, np.ndarray]],
    geodesics: ReferenceGeodesics | Mapping[str, ReferenceGeodesics],
    normalise: str = "sqrt_area",
    sym=None,
    thresholds=None,
) -> Evaluation:
    """Score each shape's ``(pred, labels)`` (both (Vq,) int, labels -1 where unknown).

    ``geodesics`` is one reference for all shapes or a mapping name → reference; ``sym`` is
    ``None``, one (V_ref,) symmetry map, or a mapping name → map. Shapes without any known
    label raise ``ValueError``.
    """
    if not predictions:
        raise ValueError("predictions is empty: nothing to evaluate")
    t = DEFAULT_THRESHOLDS if thresholds is None else np.asarray(thresholds, dtype=np.float64)

    def pick(x, name):
        return x[name] if isinstance(x, Mapping) else x

    names, n_known, acc, mean, curves, pooled_err, pooled_hits = [], [], [], [], [], [], 0
    for name, (pred, labels) in predictions.items():
        s = pick(sym, name)
        e = geodesic_errors(pred, labels, pick(geodesics, name), normalise, sym=s)
        if e.size == 0:
            raise ValueError(f"shape {name!r} has no known labels (all -1)")
        hits = _exact_hits(pred, labels, sym=s)
        names.append(str(name))
        n_known.append(e.size)
        acc.append(float(hits.mean()))
        mean.append(mean_error(e))
        curves.append(princeton_curve(e, t))
        pooled_err.append(e)
        pooled_hits += int(hits.sum())
    pooled = np.concatenate(pooled_err)
    return Evaluation(
        normaliser=normalise,
        symmetric=sym is not None,
        thresholds=t.copy(),
        names=tuple(names),
        n_known=np.array(n_known, dtype=np.int64),
        accuracy=np.array(acc),
        mean_error=np.array(mean),
        curves=np.stack(curves),
        pooled_accuracy=pooled_hits / pooled.size,
        pooled_mean_error=mean_error(pooled),
        pooled_curve=princeton_curve(pooled, t),
    )


def plot_curves(
    evaluations: Mapping[str, Evaluation], path_png: str | Path, title: str | None = None
) -> None:
    """Plot the pooled curve of each evaluation (legend: its name and mean error) to a PNG,
    written atomically. x: normalised geodesic error (the normaliser named in the label),
    y: % of correspondences within it. All evaluations must share a normaliser."""
    from matplotlib.figure import Figure  # no pyplot: no global figure state, Agg canvas

    if not evaluations:
        raise ValueError("evaluations is empty: nothing to plot")
    normalisers = {e.normaliser for e in evaluations.values()}
    if len(normalisers) != 1:
        raise ValueError(f"evaluations mix normalisers {sorted(normalisers)}; plot them apart")
    (normaliser,) = normalisers
    fig = Figure(figsize=(6, 4.5), dpi=120)
    ax = fig.add_subplot()
    for i, (name, ev) in enumerate(evaluations.items()):
        label = f"{name} (mean {ev.pooled_mean_error:.3g})"
        style = ("-", "--", ":")[i // 10 % 3]  # the colour cycle repeats after 10
        ax.plot(ev.thresholds, 100 * ev.pooled_curve, style, label=label, lw=1.8)
    symmetric = any(e.symmetric for e in evaluations.values())
    xlabel = _AXIS_LABELS.get(normaliser, f"geodesic error / {normaliser}")
    ax.set_xlabel(xlabel + (" (symmetry-aware)" if symmetric else ""))
    ax.set_ylabel("% correspondences")
    ax.set_ylim(0, 100)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)
    # Below the axes, not over the curves: a table's plot has more than a dozen long labels.
    ax.legend(loc="upper left", bbox_to_anchor=(0, -0.14), fontsize="small", frameon=False)
    if title:
        ax.set_title(title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")  # the canvas grows to hold the legend
    write_atomic_bytes(Path(path_png), buf.getvalue())
