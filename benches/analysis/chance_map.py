"""What a map that knows nothing scores: the floor under every row of a table.

A uniformly random map sends each test vertex to any of the reference's V vertices with
probability 1/V. Its expected scores follow from the reference's all-pairs geodesics
(``metrics.ReferenceGeodesics``, the same distances ``shapecorr evaluate`` uses), without
sampling: for a test vertex whose true reference vertex is t,

- exact match: 1/V;
- within τ: the fraction of reference vertices j with d(t, j) / √area ≤ τ;
- mean error: the mean of d(t, j) / √area over j.

Each is averaged over the known labels of the cache's test shapes, per shape and pooled, as
the evaluation pools them. Useful where the methods are near the floor (an unseen class,
``t4.5-horses*``): it says how far above chance they are.

    python benches/analysis/chance_map.py --cache cache/tosca_horses_7k_r2_toolbox [--json OUT]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benches/common.py
from common import machine_info, write_json

from shapecorr.cache import CacheDir
from shapecorr.evaluation import metrics
from shapecorr.evaluation.scoring import reference_mesh

THRESHOLDS = (0.01, 0.05, 0.1)  # × √area of the reference


def chance_scores(labels: np.ndarray, geodesics: metrics.ReferenceGeodesics) -> dict:
    """Expected scores of a uniformly random map for the known ``labels`` ((V_q,) int,
    -1 unknown): exact, within each of :data:`THRESHOLDS` (fractions) and the mean error
    (× √area)."""
    if not geodesics.all_pairs:
        raise ValueError("needs all-pairs geodesics (row i = reference vertex i)")
    known = labels[labels >= 0]
    if known.size == 0:
        raise ValueError("no known labels")
    targets, counts = np.unique(known, return_counts=True)
    scale = geodesics.sqrt_area
    within = np.zeros(len(THRESHOLDS))
    mean = 0.0
    for start in range(0, targets.size, 1024):  # bounded memory on a memmap
        t, c = targets[start : start + 1024], counts[start : start + 1024]
        d = np.asarray(geodesics.distances[t], dtype=np.float64) / scale
        mean += float(c @ d.mean(axis=1))
        within += np.array([c @ (d <= tau).mean(axis=1) for tau in THRESHOLDS])
    n = float(known.size)
    return {
        "n_known": int(known.size),
        "exact": 1.0 / geodesics.n_vertices,
        "within": {f"{tau:g}": w / n for tau, w in zip(THRESHOLDS, within, strict=True)},
        "mean_error": mean / n,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", required=True, help="a precomputed cache with test shapes")
    ap.add_argument("--json", help="write the scores here")
    args = ap.parse_args()
    cache_dir = Path(args.cache)
    geodesics = metrics.ReferenceGeodesics.from_mesh(
        reference_mesh(cache_dir), cache_dir / "geodesics"
    )
    # The test shapes' labels, read as the baselines read them (one setup, each shape once).
    shapes = {meta["name"]: labels for *_, labels, meta in CacheDir(cache_dir).descriptors("test")}
    per_shape = {name: chance_scores(lab, geodesics) for name, lab in sorted(shapes.items())}
    pooled = chance_scores(np.concatenate(list(shapes.values())), geodesics)
    cols = "  ".join(f"≤{tau:g}" for tau in THRESHOLDS)
    print(f"uniformly random map into the reference ({geodesics.n_vertices} vertices), ×√area")
    print(f"{'shape':>10}  exact %   {cols} (%)   mean error")
    for name, s in [*per_shape.items(), ("pooled", pooled)]:
        w = "  ".join(f"{100 * v:5.2f}" for v in s["within"].values())
        print(f"{name:>10}  {100 * s['exact']:7.4f}   {w}   {s['mean_error']:.3f}")
    if args.json:
        doc = {"cache": str(cache_dir), "pooled": pooled, "shapes": per_shape}
        write_json({**doc, "machine": machine_info()}, args.json)


if __name__ == "__main__":
    main()
