"""Scoring a correspondence by the Princeton protocol, and the one writer of evaluation
records.

Predictions (name → predicted reference vertex per vertex, and the cached labels) are scored
against geodesic distances on the reference shape (``CACHE/reference/mesh.npz``, all pairs by
fast marching, cached under ``CACHE/geodesics``): accuracy at zero error, mean error and the
curve of the fraction of correspondences within r for r in [0, 0.25], normalised both by
√area and by the geodesic diameter of the reference. Results: ``evaluation.json``,
``curve_<normaliser>.csv`` and ``curve_<normaliser>.png`` in the output folder. The network
(:mod:`shapecorr.evaluation.predict`) and every baseline are scored by :func:`write_evaluation`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

import shapecorr_rs as sc
from shapecorr import cache
from shapecorr.cache.reader import CacheDir
from shapecorr.evaluation import metrics
from shapecorr.runtime import atomic, provenance

NORMALISERS = ("sqrt_area", "diameter")


def reference_mesh(cache_dir: str | os.PathLike) -> sc.Mesh:
    """The reference shape a cache's labels index, from ``CACHE/reference/mesh.npz``."""
    return sc.Mesh(*cache.read_reference(cache_dir))


def curve_title(label: str, summary: dict, cache_dir: str | os.PathLike) -> str:
    """The title of an evaluation's curve plot: what was scored (the model file, or the
    baseline) and on which shapes, e.g. ``runs/full/model.pt: test shapes of cache/faust``."""
    what = summary.get("model") or (f"{label} baseline" if summary.get("baseline") else label)
    split = summary.get("split")
    shapes = f"{split} shapes" if split else "all shapes"
    return f"{what}: {shapes} of {cache_dir}"


def write_evaluation(
    predictions: dict[str, tuple[np.ndarray, np.ndarray]],
    cache_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    label: str,
    summary: dict,
    *,
    threads: int | None = None,
    command: str | None = None,
) -> dict[str, metrics.Evaluation]:
    """Score ``predictions`` (name → (predicted reference vertex, labels)) against the
    reference geodesics of ``cache_dir``; write ``evaluation.json`` (``summary``, the
    ``command`` that asked for it, machine, commit, the cache's ``spectral_scale``, and one
    entry per normaliser) and the curves to ``out_dir``; return normaliser → evaluation."""
    ref = reference_mesh(cache_dir)
    geodesics = metrics.ReferenceGeodesics.from_mesh(
        ref, Path(cache_dir) / "geodesics", threads=threads
    )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    precomputed = cache.read_meta(CacheDir(cache_dir).files()[0])["config"]
    summary = {
        "method": label,
        "cache": str(cache_dir),
        "spectral_scale": cache.config_from_meta(precomputed).spectral_scale,
        **summary,
        **provenance.stamp(command),
    }
    title = curve_title(label, summary, cache_dir)
    for normaliser in NORMALISERS:
        ev = metrics.evaluate(predictions, geodesics, normaliser)
        results[normaliser] = ev
        summary[normaliser] = ev.to_dict()
        ev.to_csv(out / f"curve_{normaliser}.csv")
        metrics.plot_curves({label: ev}, out / f"curve_{normaliser}.png", title=title)
    atomic.write_atomic_bytes(out / "evaluation.json", json.dumps(summary, indent=1).encode())
    return results
