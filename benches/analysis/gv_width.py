"""How many B-splines should the geometry vector have? A random forest on it tells.

The geometry vector (Litman & Bronstein 2014) of a vertex x is g_j(x) = Σ_i β_j(λ_i) φ_i(x)²
with ``n_basis`` cubic B-splines β_j on uniform knots over [0, λ_max] (``spectral.
geometry_vector``); the thesis uses 150 over the first 300 eigenvalues. This script
recomputes it at several widths from a precomputed cache's own eigenpairs (the kept spectra
of its training shapes, the test shapes solved again) and asks how much of the
correspondence each width holds: a forest (``forest.DescriptorForest``, as ``shapecorr
baseline forest``) is trained on the training shapes' geometry vectors and scored by exact
matches on the test shapes. The thesis's 150 splines over 300 eigenvalues run first, as the
peer, and every other width is printed beside it with the ratio.

    python benches/analysis/gv_width.py [--cache cache/tosca_mixed_7k] [--trees 8] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benches/common.py
from common import machine_info, write_json

from shapecorr import cache
from shapecorr.baselines import forest
from shapecorr.cache import precompute
from shapecorr.data import datasets
from shapecorr.evaluation import metrics
from shapecorr.features import spectral

THESIS = (300, 150)  # eigenvalues, B-splines
WIDTHS = ((300, 50), (300, 30), (300, 20), (300, 10), (100, 150), (100, 50))


def _shapes(cache_dir: Path) -> list[dict]:
    """Each cached shape's meta, labels and spectrum: the cache's (k,) eigenvalues (in its
    spectral units) with the (V, k) squared eigenvectors of the kept (training) or solved
    (test) eigenpairs. Those are in mesh units, a constant factor per shape that the
    geometry vector's row normalisation removes."""
    shapes = []
    for path in sorted(cache_dir.glob("*.npz")):
        with np.load(path, allow_pickle=False) as z:
            shapes.append(
                {"meta": json.loads(str(z["meta"])), "evals": z["evals"], "labels": z["labels"]}
            )
    config = cache.config_from_meta(shapes[0]["meta"]["config"])
    samples = {s.name: s for s in datasets.by_name(shapes[0]["meta"]["dataset"]).samples}
    for shape in shapes:
        sample = samples[shape["meta"]["name"]]
        solved = precompute.sample_spectrum(sample, cache_dir, config, keep=False)
        shape["spectrum"] = spectral.Spectrum.from_squares(shape["evals"], solved.phi2)
    return shapes


def _geometry_vectors(shapes: list[dict], k: int, n_basis: int) -> list[np.ndarray]:
    """(V, n_basis) float32 per shape over the first k eigenvalues, λ_max fitted on the
    training shapes' first k as precompute fits it."""
    first_k = [
        spectral.Spectrum.from_squares(s["spectrum"].evals[:k], s["spectrum"].phi2[:, :k])
        for s in shapes
    ]
    train = [f for f, s in zip(first_k, shapes, strict=True) if s["meta"]["split"] == "train"]
    lam_max = spectral.fit_geometry_vector_range(train)
    return [spectral.geometry_vector(f, lam_max, n_basis).astype(np.float32) for f in first_k]


def _forest_accuracy(shapes, features, trees: int, jobs: int, reference: np.ndarray) -> dict:
    train = [i for i, s in enumerate(shapes) if s["meta"]["split"] == "train"]
    test = [i for i, s in enumerate(shapes) if s["meta"]["split"] == "test"]
    t0 = time.perf_counter()
    model = forest.DescriptorForest(forest.ForestConfig(n_trees=trees), n_jobs=jobs).fit(
        np.concatenate([features[i] for i in train]),
        np.concatenate([shapes[i]["labels"] for i in train]),
        reference,
    )
    preds = {i: model.predict(features[i]) for i in test}
    pooled = metrics.accuracy_at_zero(
        np.concatenate(list(preds.values())), np.concatenate([shapes[i]["labels"] for i in test])
    )
    per_shape = {
        shapes[i]["meta"]["name"]: round(100 * metrics.accuracy_at_zero(p, shapes[i]["labels"]), 2)
        for i, p in preds.items()
    }
    return {
        "exact_percent": round(100 * pooled, 2),
        "per_shape": per_shape,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", default="cache/tosca_mixed_7k", help="a precomputed cache")
    ap.add_argument("--trees", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()
    cache_dir = Path(args.cache)
    shapes = _shapes(cache_dir)
    reference, _ = cache.read_reference(cache_dir)
    rows = []
    for k, n_basis in (THESIS, *WIDTHS):
        features = _geometry_vectors(shapes, k, n_basis)
        row = {"eigenvalues": k, "n_basis": n_basis}
        row |= _forest_accuracy(shapes, features, args.trees, args.jobs, reference)
        rows.append(row)
        ratio = row["exact_percent"] / rows[0]["exact_percent"]
        print(
            f"gv {n_basis:3d} splines over {k:3d} eigenvalues: {row['exact_percent']:6.2f} % "
            f"exact ({ratio:.2f}× the thesis's 150 over 300) {row['per_shape']} "
            f"[{row['seconds']:.0f} s]",
            flush=True,
        )
    if args.json:
        write_json(
            {
                "machine": machine_info(),
                "cache": str(cache_dir),
                "trees": args.trees,
                "test": [s["meta"]["name"] for s in shapes if s["meta"]["split"] == "test"],
                "rows": rows,
            },
            args.json,
        )


if __name__ == "__main__":
    main()
