"""Functional maps on TOSCA within one class and across classes, with the same settings.

Table 4.5's functional-map row (``shapecorr experiment t4.5-fmap``) maps each held-out cat,
dog and horse into the one reference shape, dog0, and scores 5.52 % exact against the
thesis's 30.22 %. This script asks whether the method fails on TOSCA or only across classes:
it maps the same test shapes into a reference of their own class (cat2, cat7 → cat0,
horse6 → horse0, dog6 → dog0; vertex k corresponds to vertex k within a class) and, in the
same run, cat2 → dog0 across classes (ground truth from the cross-class template maps, as
in the cache's labels). Each pair runs ``fmaps.match`` with the FmapConfig of t4.5-fmap
(k = 30, ICP 10, ZoomOut to 100 on 5000 area samples) on the cached HKS + SHOT.

Errors are geodesic on the target (fast marching from the true points of 2000 randomly
drawn source vertices), divided by √area of the target, as in ``shapecorr evaluate``; exact
matches are counted over every vertex with a known label.

    python benches/analysis/tosca_fmap_classes.py [--cache cache/tosca_mixed] [--json OUT]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benches/common.py
from common import machine_info, write_json

import shapecorr_rs as sc
from shapecorr import cache
from shapecorr.data import datasets
from shapecorr.evaluation import metrics
from shapecorr.features import fmaps

PAIRS = (
    ("cat2", "cat0"),
    ("cat7", "cat0"),
    ("horse6", "horse0"),
    ("dog6", "dog0"),
    ("cat2", "dog0"),
)
N_SCORED = 2000


def _class(name: str) -> str:
    return name.rstrip("0123456789")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", default="cache/tosca_mixed")
    parser.add_argument("--json", help="write the results as JSON to this file ('-': stdout)")
    args = parser.parse_args()

    config = fmaps.FmapConfig(zoomout_samples=5000)
    files = {cache.read_meta(p)["name"]: p for p in sorted(Path(args.cache).glob("*.npz"))}
    if not files:
        raise SystemExit(f"no cache in {args.cache}: shapecorr precompute tosca_mixed --out it")
    reference = cache.read_meta(next(iter(files.values())))["reference"]
    meshes = {s.name: s for s in datasets.by_name("tosca_mixed").samples}
    rows = []
    for source, target in PAIRS:
        t0 = time.perf_counter()
        d_s, names, labels_s, _ = cache.read_descriptors(files[source])
        d_t, _, _, _ = cache.read_descriptors(files[target])
        cols = np.isin(names, ("hks", "shot"))
        v_s, f_s = meshes[source].arrays()
        v_t, f_t = meshes[target].arrays()
        p2p = fmaps.match(
            fmaps.Basis.from_arrays(v_s, f_s, config.n_eigen),
            fmaps.Basis.from_arrays(v_t, f_t, config.n_eigen),
            d_s[:, cols].astype(np.float64),
            d_t[:, cols].astype(np.float64),
            config,
        )
        if _class(source) == _class(target):
            truth = np.arange(len(v_s))
        elif target == reference:
            truth = labels_s  # the cache's cross-class labels into its reference
        else:
            raise SystemExit(f"no ground truth for {source} → {target}")
        known = np.flatnonzero(truth >= 0)
        rng = np.random.default_rng(0)
        scored = rng.choice(known, size=min(N_SCORED, known.size), replace=False)
        geo = metrics.ReferenceGeodesics.from_mesh(
            sc.Mesh(v_t, f_t), sources=np.unique(truth[scored])
        )
        err = metrics.geodesic_errors(p2p[scored], truth[scored], geo, "sqrt_area")
        row = {
            "source": source,
            "target": target,
            "same_class": _class(source) == _class(target),
            "exact_pct": 100 * float(np.mean(p2p[known] == truth[known])),
            "within_0.05_pct": 100 * float(np.mean(err <= 0.05)),
            "mean_error_sqrt_area": float(np.mean(err)),
            "seconds": round(time.perf_counter() - t0, 1),
        }
        rows.append(row)
        print(
            f"{source:>7} → {target:<7} {'same class' if row['same_class'] else 'across':<11}"
            f" exact {row['exact_pct']:5.2f} %  ≤ 0.05 √area {row['within_0.05_pct']:5.1f} %  "
            f"mean error {row['mean_error_sqrt_area']:.3f}  ({row['seconds']:.0f} s)",
            flush=True,
        )
    if args.json:
        doc = {
            "machine": machine_info(),
            "cache": args.cache,
            "settings": {**dataclasses.asdict(config), "descriptors": ["hks", "shot"]},
            "scored_vertices": N_SCORED,
            "pairs": rows,
        }
        write_json(doc, args.json)


if __name__ == "__main__":
    main()
