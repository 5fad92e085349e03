"""Our functional maps beside pyFM (pyfmaps) on the same FAUST pairs.

Two comparisons, each test shape S mapped into the reference T = tr_reg_000:

1. **ZoomOut, same input**: the same initial functional map and the same eigenbases go
   through our ``fmaps.zoomout`` and pyFM's ``zoomout_refine``; prints the fraction of
   vertices on which the two final point maps agree (1.0 expected, up to nearest-neighbour
   ties) and both times.
2. **Whole pipeline**: ours (the cached HKS + SHOT, descriptor preservation, Laplacian and
   descriptor commutativity solved exactly, ICP, ZoomOut 30 → 100); pyFM on the same
   descriptors (its L-BFGS fit with its default weights, ICP, ZoomOut to 100); and pyFM
   with its own default WKS descriptors. Prints exact-match accuracy and mean geodesic
   error (÷ √area of the reference), all scored on the same reference geodesics.

Needs the FAUST precompute cache (``shapecorr precompute faust --out cache/faust``).

    python benches/timing/fmaps_peer.py [--cache cache/faust] [--shapes 5]
        [--json docs/benches/fmaps_peer.json]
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

import shapecorr_rs as sc
from shapecorr import cache
from shapecorr.data import datasets
from shapecorr.evaluation import metrics
from shapecorr.features import fmaps


def _pyfm_pipeline(v_t, f_t, v_s, f_s, k_init: int, k_final: int, descr=None) -> np.ndarray:
    """pyFM from T to S: its WKS, or ``descr`` = (target, source) descriptors."""
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh

    mesh_t = TriMesh(v_t, f_t, area_normalize=True)
    mesh_s = TriMesh(v_s, f_s, area_normalize=True)
    fm = FunctionalMapping(mesh_t, mesh_s)
    if descr is None:
        fm.preprocess(n_descr=100, descr_type="WKS", subsample_step=5, k_process=k_final)
    else:
        fm.preprocess(descr_type=None, k_process=k_final)
        fm.add_descriptors(*descr)
    fm.fit(K=(k_init, k_init))
    fm.icp_refine(nit=10)
    fm.zoomout_refine(nit=k_final - k_init, step=1)
    return np.asarray(fm.get_p2p())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shapes", type=int, default=5, help="FAUST test shapes, from tr_reg_080")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--cache", default="cache/faust", help="FAUST precompute cache")
    ns = ap.parse_args()
    try:
        from pyFM.refine.zoomout import zoomout_refine
    except ImportError:
        print("pyfmaps is not installed: pip install -e '.[peers]'", file=sys.stderr)
        return 2
    ds = datasets.faust()
    by_name = {s.name: s for s in ds.samples}
    v_t, f_t = by_name["tr_reg_000"].arrays()
    config = fmaps.FmapConfig()
    target = fmaps.Basis.from_arrays(v_t, f_t, config.n_eigen)
    cached = {}
    for path in Path(ns.cache).glob("tr_reg_*.npz"):
        d, names, _, meta = cache.read_descriptors(path)
        cached[meta["name"]] = d[:, np.isin(names, ("hks", "shot"))].astype(np.float64)
    if "tr_reg_000" not in cached:
        print(f"no FAUST cache at {ns.cache}: run shapecorr precompute faust", file=sys.stderr)
        return 2
    desc_t = cached["tr_reg_000"]
    geo = metrics.ReferenceGeodesics.from_mesh(sc.Mesh(v_t, f_t), None)
    rows = []
    for i in range(80, 80 + ns.shapes):
        name = f"tr_reg_{i:03d}"
        v_s, f_s = by_name[name].arrays()
        labels = by_name[name].labels()
        t0 = time.perf_counter()
        source = fmaps.Basis.from_arrays(v_s, f_s, config.n_eigen)
        desc_s = cached[name]
        c0 = fmaps.descriptor_fmap(source, target, desc_s, desc_t, config.k)
        c0 = fmaps.icp_refine(c0, source, target, config.icp)
        t1 = time.perf_counter()
        ours_zo = fmaps.fmap_to_p2p(
            fmaps.zoomout(c0, source, target, config.zoomout_to), source, target
        )
        t_ours_zo = time.perf_counter() - t1
        t_ours = time.perf_counter() - t0
        t1 = time.perf_counter()
        _, peer_zo = zoomout_refine(
            c0,
            target.evecs,
            source.evecs,
            nit=config.zoomout_to - config.k,
            step=1,
            A2=source.mass,
            return_p2p=True,
            n_jobs=1,
        )
        t_peer_zo = time.perf_counter() - t1
        t1 = time.perf_counter()
        peer_same = _pyfm_pipeline(
            v_t, f_t, v_s, f_s, config.k, config.zoomout_to, (desc_t, desc_s)
        )
        t_peer_same = time.perf_counter() - t1
        t1 = time.perf_counter()
        peer = _pyfm_pipeline(v_t, f_t, v_s, f_s, config.k, config.zoomout_to)
        t_peer = time.perf_counter() - t1

        def score(p2p, labels=labels):
            e = metrics.geodesic_errors(p2p, labels, geo, "sqrt_area")
            acc = float(metrics.accuracy_at_zero(p2p, labels))
            return {"accuracy": acc, "mean_error": float(e.mean())}

        row = {
            "shape": name,
            "zoomout_agreement": float(np.mean(ours_zo == np.asarray(peer_zo))),
            "zoomout_seconds": {"ours": t_ours_zo, "pyfm": t_peer_zo},
            "ours": {**score(ours_zo), "seconds": t_ours},
            "pyfm_same_descriptors": {**score(peer_same), "seconds": t_peer_same},
            "pyfm_wks": {**score(peer), "seconds": t_peer},
        }
        rows.append(row)
        print(
            f"{name}: ZoomOut agreement {row['zoomout_agreement']:.4f} "
            f"({t_ours_zo:.1f} s ours, {t_peer_zo:.1f} s pyFM) | pipeline exact / mean error: "
            f"ours {row['ours']['accuracy']:.2%} / {row['ours']['mean_error']:.4f} "
            f"({t_ours:.1f} s), pyFM same descriptors "
            f"{row['pyfm_same_descriptors']['accuracy']:.2%} / "
            f"{row['pyfm_same_descriptors']['mean_error']:.4f} ({t_peer_same:.1f} s), "
            f"pyFM WKS {row['pyfm_wks']['accuracy']:.2%} / "
            f"{row['pyfm_wks']['mean_error']:.4f} ({t_peer:.1f} s)",
            flush=True,
        )
    summary = {
        "machine": machine_info(),
        "config": config.__dict__,
        "mean_zoomout_agreement": float(np.mean([r["zoomout_agreement"] for r in rows])),
        "mean": {
            who: {
                key: float(np.mean([r[who][key] for r in rows]))
                for key in ("accuracy", "mean_error", "seconds")
            }
            for who in ("ours", "pyfm_same_descriptors", "pyfm_wks")
        },
        "rows": rows,
    }
    print(json.dumps({k: summary[k] for k in ("mean_zoomout_agreement", "mean")}, indent=1))
    if ns.json:
        write_json(summary, ns.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
