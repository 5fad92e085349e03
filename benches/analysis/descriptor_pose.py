"""Spectral descriptors across poses of one shape: unit area against unit geodesic diameter.

Before its geometry vector and HKS are computed, a shape is scaled by one length
(``PrecomputeConfig.spectral_scale``): √area (the default) or its geodesic diameter (every
cache before format 4). This script asks which length keeps the descriptors of one surface
in different poses alike. Each pair is two poses of one triangulation, so vertex k matches
vertex k: FAUST registrations (one subject, and two other subjects, all on tr_reg_000's
triangulation) and TOSCA's 6890-point cats, dogs and horses (``tosca_mixed_7k``, whose poses
of a class share one decimation). For each scale it prints:

- the ratio of the two poses' lengths (the factor between their eigenvalues is its square);
- the relative L2 difference of their HKS at matched vertices;
- how often the nearest descriptor finds the right place: each vertex of the second pose
  takes the vertex of the first whose standardised descriptor (gv or HKS, standardised by
  the first pose's columns, as the network's input is) is nearest, and we count the share
  within 0.05 √area of the truth (Euclidean, a lower bound of the geodesic error).

Eigenpairs (k = 300, as precompute) come from a cache's kept spectra where present
(``CACHE/spectra``, the training shapes), else they are solved.

    python benches/analysis/descriptor_pose.py [--json OUT]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benches/common.py
from common import machine_info, write_json

from shapecorr import cache
from shapecorr.cache import precompute
from shapecorr.data import datasets
from shapecorr.features import spectral

PAIRS = (
    ("faust", "tr_reg_000", "tr_reg_001"),  # one subject
    ("faust", "tr_reg_000", "tr_reg_005"),
    ("faust", "tr_reg_000", "tr_reg_012"),  # another subject
    ("faust", "tr_reg_000", "tr_reg_047"),
    ("tosca_mixed_7k", "dog0", "dog1"),
    ("tosca_mixed_7k", "dog0", "dog6"),
    ("tosca_mixed_7k", "cat0", "cat2"),
    ("tosca_mixed_7k", "horse0", "horse6"),
)
KEPT = {"faust": "cache/faust_r3", "tosca_mixed_7k": "cache/tosca_mixed_7k"}
SCALES = ("area", "diameter")


def _nearest_share(a: np.ndarray, b: np.ndarray, v: np.ndarray, unit: float) -> float:
    """Share of rows of b whose nearest row of a (standardised by a) lies within 0.05·unit
    of the same row's vertex, in vertex positions v."""
    mu, sd = a.mean(axis=0), a.std(axis=0) + 1e-12
    a, b = (a - mu) / sd, (b - mu) / sd
    nearest = ((b * b).sum(1)[:, None] - 2 * b @ a.T + (a * a).sum(1)[None, :]).argmin(axis=1)
    return float((np.linalg.norm(v[nearest] - v, axis=1) <= 0.05 * unit).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()
    config = cache.PrecomputeConfig()
    loaded: dict[str, datasets.Dataset] = {}
    spectra: dict[tuple[str, str], tuple] = {}

    def shape(ds_name: str, name: str):
        if (ds_name, name) not in spectra:
            ds = loaded.setdefault(ds_name, datasets.by_name(ds_name))
            sample = next(s for s in ds.samples if s.name == name)
            mesh = precompute.sample_mesh(sample)[0]
            s = precompute.sample_spectrum(sample, Path(KEPT[ds_name]), config, keep=False)
            spectra[ds_name, name] = (mesh, sample.arrays()[0], s)
        return spectra[ds_name, name]

    start = time.perf_counter()
    rows = []
    for ds_name, first, second in PAIRS:
        (m0, v0, s0), (m1, _, s1) = shape(ds_name, first), shape(ds_name, second)
        row = {"dataset": ds_name, "pair": [first, second]}
        for scale in SCALES:
            l0, l1 = cache.spectral_length(m0, scale), cache.spectral_length(m1, scale)
            u0, u1 = s0.rescaled(l0), s1.rescaled(l1)
            lam_max = spectral.fit_geometry_vector_range([u0, u1])
            h0, h1 = spectral.hks(u0), spectral.hks(u1)
            g0 = spectral.geometry_vector(u0, lam_max)
            g1 = spectral.geometry_vector(u1, lam_max)
            unit = float(np.sqrt(m0.area))
            row[scale] = {
                "length_ratio": l1 / l0,
                "hks_rel_l2": float(np.linalg.norm(h1 - h0) / np.linalg.norm(h0)),
                "hks_within_0.05": _nearest_share(h0, h1, v0, unit),
                "gv_within_0.05": _nearest_share(g0, g1, v0, unit),
            }
        rows.append(row)
        a, d = row["area"], row["diameter"]
        print(
            f"{ds_name:15s} {first}→{second}: length ratio {a['length_ratio']:.3f} / "
            f"{d['length_ratio']:.3f}; HKS rel. L2 {a['hks_rel_l2']:.3f} / {d['hks_rel_l2']:.3f}; "
            f"nearest within 0.05 √area: HKS {100 * a['hks_within_0.05']:.1f} / "
            f"{100 * d['hks_within_0.05']:.1f} %, gv {100 * a['gv_within_0.05']:.1f} / "
            f"{100 * d['gv_within_0.05']:.1f} %  (area / diameter)",
            flush=True,
        )
    if args.json:
        doc = {"machine": machine_info(), "seconds": time.perf_counter() - start, "pairs": rows}
        write_json({"k": config.n_eigen, **doc}, args.json)


if __name__ == "__main__":
    main()
