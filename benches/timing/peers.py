"""Side-by-side timings of shapecorr_rs against peer libraries on one mesh.

    python benches/timing/peers.py [--mesh PATH] [--repeat N] [--peer-repeat N] [--json PATH|-]

Peers (all single-threaded; ours runs on every core, and once more with ``threads=1``):

a. tvb-gdist ``local_gdist_matrix`` (exact MMP) vs ``Mesh.local_geodesics``, radius 1/3/5 %
   of the geodesic diameter, with our accuracy against the exact distances.
b. adobe-lagrange ``GeodesicEngineDGPC.single_source_geodesic`` looped over every vertex vs
   ``Mesh.geodesic_polar``, radius 1 and 5 %, with the agreement of both outputs.
c. potpourri3d fast marching (``MeshFastMarchingDistanceSolver``) and vector-heat log map
   (``MeshVectorHeatSolver.compute_log_map``): both compute the whole mesh from one source and
   take no radius, so a fixed, evenly spaced sample of sources is timed and the full loop is
   extrapolated (stated in the table) unless ``--pp3d-sample`` covers every vertex.
d. soft patch operator at 1 % (time, nnz, MB) against the lagrange DGPC loop, and SHOT-544
   on every vertex at 5 %.

Times are medians over ``--repeat`` runs for ours and ``--peer-repeat`` runs for the peers.
The FAUST mesh is read from ``$SHAPECORR_DATA`` (default ``<repo>/../shared/data``) and never
copied; without it a synthetic sphere is used and the output says so.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benches/common.py
from common import (
    load,
    machine_info,
    write_json,
)

import shapecorr_rs as sc


def versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for dist in ("shapecorr", "numpy", "scipy", "tvb-gdist", "adobe-lagrange", "potpourri3d"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = None
    return out


def timed(fn, repeat: int):
    """(median seconds, all runs, result of the last run)."""
    runs, result = [], None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        result = fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs), runs, result


def offdiag_coo(a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, values) of the off-diagonal stored entries, sorted by (row, col)."""
    c = sp.coo_array(a)
    c.sum_duplicates()
    keep = c.row != c.col
    r, k, v = c.row[keep].astype(np.int64), c.col[keep].astype(np.int64), c.data[keep]
    order = np.lexsort((k, r))
    return r[order], k[order], v[order]


def match(n: int, a, b):
    """Common pairs of two (rows, cols, values) triples: (ia, ib, only_a, only_b)."""
    ka = a[0] * n + a[1]
    kb = b[0] * n + b[1]
    _, ia, ib = np.intersect1d(ka, kb, assume_unique=True, return_indices=True)
    return ia, ib, len(ka) - len(ia), len(kb) - len(ib)


def one_ring_keys(m: sc.Mesh) -> np.ndarray:
    f = np.asarray(m.faces)
    n = m.n_vertices
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    return np.unique(e[:, 0] * n + e[:, 1])


def q(x: np.ndarray, p: float | str) -> float:
    """Percentile p of x, or "mean"/"max"; NaN when x is empty (a radius below one edge)."""
    if len(x) == 0:
        return float("nan")
    if p == "mean":
        return float(np.mean(x))
    if p == "max":
        return float(np.max(x))
    return float(np.percentile(x, p))


def rel_stats(ours: np.ndarray, exact: np.ndarray) -> dict:
    rel = np.abs(ours - exact) / exact
    return {
        "mean": q(rel, "mean"),
        "p99": q(rel, 99),
        "max": q(rel, "max"),
        "mean_signed": q((ours - exact) / exact, "mean"),
    }


def circ(x: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * x))


def row_aligned_residual(rows: np.ndarray, diff: np.ndarray, n: int) -> np.ndarray:
    """|diff - circular mean of diff over its row|, per entry (rows sorted)."""
    z = np.exp(1j * diff)
    sums = np.zeros(n, dtype=np.complex128)
    np.add.at(sums, rows, z)
    return np.abs(circ(diff - np.angle(sums[rows])))


# ----------------------------------------------------------------------------- peers


def lagrange_dgpc_loop(m: sc.Mesh, r: float):
    """Every vertex as a DGPC source; returns (total s, s inside the calls, dist csr, angle csr).

    The loop gathers the entries within ``r`` (lagrange also fills a band beyond the radius,
    and marks the rest -1) and assembles CSR, which is what ``geodesic_polar`` returns.
    """
    import lagrange

    v = np.array(m.vertices)
    f = np.array(m.faces)
    n = len(v)
    t_start = time.perf_counter()
    lm = lagrange.SurfaceMesh()
    lm.add_vertices(v)
    lm.add_triangles(f.astype(np.uint32))
    engine = lagrange.geodesic.GeodesicEngineDGPC(lm)
    # a face and corner per vertex; the corner's barycentric (u, v): p = (1-u-v)p0 + u p1 + v p2
    face = np.empty(n, dtype=np.int64)
    corner = np.empty(n, dtype=np.int64)
    for c in (2, 1, 0):
        face[f[:, c]] = np.arange(len(f))
        corner[f[:, c]] = c
    bcs = ([0.0, 0.0], [1.0, 0.0], [0.0, 1.0])
    indptr = np.zeros(n + 1, dtype=np.int64)
    cols, dists, angles = [], [], []
    in_calls = 0.0
    for s in range(n):
        t0 = time.perf_counter()
        d_id, a_id = engine.single_source_geodesic(int(face[s]), bcs[corner[s]], radius=r)
        in_calls += time.perf_counter() - t0
        d = lm.attribute(d_id).data
        a = lm.attribute(a_id).data
        j = np.flatnonzero((d >= 0) & (d <= r))
        cols.append(j)
        dists.append(d[j].copy())
        angles.append(np.mod(a[j], 2 * np.pi))
        indptr[s + 1] = indptr[s] + len(j)
    cols = np.concatenate(cols)
    dist = sp.csr_array((np.concatenate(dists), cols, indptr), shape=(n, n))
    angle = sp.csr_array((np.concatenate(angles), cols, indptr), shape=(n, n))
    return time.perf_counter() - t_start, in_calls, dist, angle


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mesh", help="mesh file (default: FAUST tr_reg_000 from the data root)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of ours (median); default 3")
    ap.add_argument("--peer-repeat", type=int, default=1, help="runs of each peer; default 1")
    ap.add_argument(
        "--pp3d-sample", type=int, default=200, help="potpourri3d sources timed (default 200)"
    )
    ap.add_argument("--json", help="also write the results as JSON to this path ('-': stdout)")
    args = ap.parse_args(argv)

    m, mesh_desc = load(args.mesh)
    n = m.n_vertices
    t0 = time.perf_counter()
    diam = m.geodesic_diameter()
    t_diam = time.perf_counter() - t0
    info = machine_info()
    res: dict = {
        "machine": info,
        "versions": versions(),
        "mesh": {"source": mesh_desc, "n_vertices": n, "n_faces": m.n_faces},
        "geodesic_diameter": diam,
        "geodesic_diameter_s": t_diam,
        "repeat_ours": args.repeat,
        "repeat_peers": args.peer_repeat,
        "rows": [],
    }
    rows = res["rows"]
    ring = one_ring_keys(m)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    def ours_both(fn):
        """ours on every core and on one thread: (median s, runs, median s 1t, runs 1t, out)."""
        t, runs, out = timed(lambda: fn(None), args.repeat)
        t1, runs1, _ = timed(lambda: fn(1), args.repeat)
        return t, runs, t1, runs1, out

    def add_row(task, peer, peer_s, ours_s, ours1_s, note="", **extra):
        row = {
            "task": task,
            "peer": peer,
            "peer_s": peer_s,
            "ours_s": ours_s,
            "ratio": peer_s / ours_s if ours_s else None,
            "ours_1t_s": ours1_s,
            "ratio_1t": peer_s / ours1_s if ours1_s else None,
            "note": note,
        }
        row.update(extra)
        rows.append(row)
        return row

    # a. local geodesic distances vs gdist (exact) --------------------------------------
    accuracy = {}
    gdist_5 = None
    try:
        import gdist
    except ImportError:
        gdist = None
        log("tvb-gdist not installed: part a skipped")
    if gdist is not None:
        v = np.array(m.vertices)
        f32 = np.array(m.faces).astype(np.int32)
        for frac in (0.01, 0.03, 0.05):
            r = frac * diam
            log(f"a. gdist vs local_geodesics at {frac:.0%} ...")
            tp, tp_runs, exact = timed(
                lambda r=r: gdist.local_gdist_matrix(v, f32, max_distance=r), args.peer_repeat
            )
            to, to_runs, to1, to1_runs, ours = ours_both(
                lambda th, r=r: m.local_geodesics(r, "absolute", threads=th)
            )
            e = offdiag_coo(exact)
            e = tuple(x[e[2] > 0] for x in e)  # gdist stores no diagonal; drop exact zeros too
            o = offdiag_coo(ours)
            ie, io, miss, extra = match(n, e, o)
            st = rel_stats(o[2][io], e[2][ie])
            if len(ie):
                worst = int(np.argmax(np.abs(o[2][io] - e[2][ie]) / e[2][ie]))
                st["worst_pair"] = [int(e[0][ie][worst]), int(e[1][ie][worst])]
                st["worst_exact_over_radius"] = float(e[2][ie][worst] / r)
            else:
                st["worst_pair"] = [-1, -1]
                st["worst_exact_over_radius"] = float("nan")
            missed = np.setdiff1d(np.arange(len(e[0])), ie)
            st.update(
                pairs_exact=len(e[0]),
                pairs_ours=len(o[0]),
                pairs_both=len(ie),
                missed_exact_pairs=int(miss),
                missed_within_1pct_of_radius=int(np.sum(e[2][missed] >= 0.99 * r)),
                extra_pairs_ours_only=int(extra),
            )
            accuracy[f"{frac:.0%}"] = st
            add_row(
                f"a. local geodesics r={frac:.0%}",
                "gdist.local_gdist_matrix",
                tp,
                to,
                to1,
                peer_runs=tp_runs,
                ours_runs=to_runs,
                ours_1t_runs=to1_runs,
                radius=r,
                accuracy=st,
            )
            if frac == 0.05:
                gdist_5 = e
            del exact, ours
    res["accuracy_vs_gdist"] = accuracy

    # b. polar coordinates vs lagrange DGPC -----------------------------------------------
    lag = {}
    polar_agreement = {}
    try:
        import lagrange  # noqa: F401

        have_lagrange = True
    except ImportError:
        have_lagrange = False
        log("adobe-lagrange not installed: part b skipped")
    if have_lagrange:
        for frac in (0.01, 0.05):
            r = frac * diam
            log(f"b. lagrange DGPC loop vs geodesic_polar at {frac:.0%} ...")
            runs, calls = [], []
            for _ in range(max(1, args.peer_repeat)):
                total, in_calls, ld, la = lagrange_dgpc_loop(m, r)
                runs.append(total)
                calls.append(in_calls)
            tp = statistics.median(runs)
            to, to_runs, to1, to1_runs, pol = ours_both(
                lambda th, r=r: m.geodesic_polar(r, "absolute", threads=th)
            )
            lag[frac] = tp
            # agreement: pattern, distances, angles aligned per disk beyond the one-ring
            a_l = offdiag_coo(ld)
            a_o = offdiag_coo(pol.dist)
            il, io, only_l, only_o = match(n, a_l, a_o)
            dst = rel_stats(a_o[2][io], np.maximum(a_l[2][il], 1e-300))
            # the angle matrices share their distance matrix's pattern, so the same order
            ang_l = offdiag_coo(la)[2][il]
            ang_o = offdiag_coo(pol.angle)[2][io]
            rr, cc = a_o[0][io], a_o[1][io]
            far = ~np.isin(rr * n + cc, ring)
            resid = row_aligned_residual(rr[far], circ(ang_l[far] - ang_o[far]), n)
            mirrored = row_aligned_residual(rr[far], circ(-ang_l[far] - ang_o[far]), n)
            agr = {
                "pairs_both": len(il),
                "only_lagrange": int(only_l),
                "only_ours": int(only_o),
                "dist_rel": dst,
                "angle_resid_beyond_one_ring": {
                    "median": q(resid, 50),
                    "p90": q(resid, 90),
                    "p99": q(resid, 99),
                    "max": q(resid, "max"),
                },
                "angle_resid_if_mirrored_median": q(mirrored, 50),
            }
            polar_agreement[f"{frac:.0%}"] = agr
            add_row(
                f"b. polar coords r={frac:.0%}",
                "lagrange DGPC x V",
                tp,
                to,
                to1,
                note=f"in calls {statistics.median(calls):.2f}s",
                peer_runs=runs,
                peer_in_calls_s=calls,
                ours_runs=to_runs,
                ours_1t_runs=to1_runs,
                radius=r,
                agreement=agr,
            )
            del ld, la, pol
    res["polar_agreement_vs_lagrange"] = polar_agreement

    # c. potpourri3d ----------------------------------------------------------------------
    try:
        import potpourri3d as pp3d
    except ImportError:
        pp3d = None
        log("potpourri3d not installed: part c skipped")
    if pp3d is not None:
        v = np.array(m.vertices)
        f = np.array(m.faces)
        k = min(args.pp3d_sample, n)
        sample = np.unique(np.linspace(0, n - 1, k).round().astype(np.int64))
        k = len(sample)
        extrap = k < n
        how = f"extrapolated from {k}/{n} sources" if extrap else "all sources"
        r5 = 0.05 * diam
        r1 = 0.01 * diam
        log(f"c. potpourri3d fast marching and log map, {how} ...")
        ours_r = {}
        for frac, r in ((0.01, r1), (0.05, r5)):
            ours_r[frac] = ours_both(lambda th, r=r: m.geodesic_polar(r, "absolute", threads=th))

        def pp3d_loop(make, per_source):
            t0 = time.perf_counter()
            solver = make()
            setup = time.perf_counter() - t0
            t0 = time.perf_counter()
            outs = [per_source(solver, int(s)) for s in sample]
            per = (time.perf_counter() - t0) / k
            return setup + per * n, setup, per, outs

        fm_runs, fm_out = [], None
        for _ in range(max(1, args.peer_repeat)):
            total, setup, per, fm_out = pp3d_loop(
                lambda: pp3d.MeshFastMarchingDistanceSolver(v, f),
                lambda s_, i: s_.compute_distance([[(i, [])]], sign=False),
            )
            fm_runs.append((total, setup, per))
        lm_runs, lm_out = [], None
        for _ in range(max(1, args.peer_repeat)):
            total, setup, per, lm_out = pp3d_loop(
                lambda: pp3d.MeshVectorHeatSolver(v, f),
                lambda s_, i: s_.compute_log_map(i),
            )
            lm_runs.append((total, setup, per))

        # accuracy on the sample within 5 %: fast marching vs exact, log map vs our polar
        pol5 = ours_r[0.05][4]
        acc_c = {}
        if gdist_5 is not None:
            ex = sp.csr_array((gdist_5[2], (gdist_5[0], gdist_5[1])), shape=(n, n))
            fm_all, ex_all = [], []
            for s, dfm in zip(sample, fm_out, strict=True):
                row = ex[[s]]
                fm_all.append(np.asarray(dfm)[row.indices])
                ex_all.append(row.data)
            acc_c["fast_marching_vs_gdist_within_5pct"] = rel_stats(
                np.concatenate(fm_all), np.concatenate(ex_all)
            )
        dl, do, rl = [], [], []
        for s, lg in zip(sample, lm_out, strict=True):
            lg = np.asarray(lg)
            drow = pol5.dist[[s]]
            arow = pol5.angle[[s]]
            j = drow.indices
            keep = (j != s) & ~np.isin(s * n + j, ring)
            j = j[keep]
            dl.append(np.hypot(lg[j, 0], lg[j, 1]))
            do.append(drow.data[keep])
            diff = circ(np.arctan2(lg[j, 1], lg[j, 0]) - arow.data[keep])
            if len(diff):
                rl.append(np.abs(circ(diff - np.angle(np.exp(1j * diff).mean()))))
        rl = np.concatenate(rl) if rl else np.zeros(0)
        acc_c["log_map_radius_vs_ours_within_5pct"] = rel_stats(
            np.concatenate(dl), np.concatenate(do)
        )
        acc_c["log_map_angle_resid_vs_ours_within_5pct"] = {
            "median": q(rl, 50),
            "p90": q(rl, 90),
            "max": q(rl, "max"),
        }
        res["pp3d_accuracy_on_sample"] = acc_c
        fm_t = statistics.median(x[0] for x in fm_runs)
        lm_t = statistics.median(x[0] for x in lm_runs)
        fm_setup = statistics.median(x[1] for x in fm_runs)
        fm_per = statistics.median(x[2] for x in fm_runs)
        lm_setup = statistics.median(x[1] for x in lm_runs)
        lm_per = statistics.median(x[2] for x in lm_runs)
        for frac in (0.01, 0.05):
            to, to_runs, to1, to1_runs, _ = ours_r[frac]
            add_row(
                f"c. FMM dist vs polar r={frac:.0%}",
                "pp3d fast marching",
                fm_t,
                to,
                to1,
                note=f"full field; {how}",
                extrapolated=extrap,
                sample=k,
                peer_setup_s=fm_setup,
                peer_per_source_s=fm_per,
                ours_runs=to_runs,
                ours_1t_runs=to1_runs,
            )
        for frac in (0.01, 0.05):
            to, to_runs, to1, to1_runs, _ = ours_r[frac]
            add_row(
                f"c. log map vs polar r={frac:.0%}",
                "pp3d vector heat",
                lm_t,
                to,
                to1,
                note=f"full field; {how}",
                extrapolated=extrap,
                sample=k,
                peer_setup_s=lm_setup,
                peer_per_source_s=lm_per,
                ours_runs=to_runs,
                ours_1t_runs=to1_runs,
            )
        del ours_r, pol5

    # d. patch operator and SHOT ------------------------------------------------------------
    log("d. soft patch operator at 1 % and SHOT at 5 % ...")
    tpo, tpo_runs, tpo1, tpo1_runs, op = ours_both(
        lambda th: m.patch_operator(0.01, "diameter", interpolation="soft", threads=th)
    )
    res["patch_operator"] = {
        "radius": op.radius,
        "shape": list(op.matrix.shape),
        "nnz": int(op.matrix.nnz),
        "mb": op.nbytes / 1e6,
        "s": tpo,
        "runs": tpo_runs,
        "s_1t": tpo1,
        "runs_1t": tpo1_runs,
    }
    pnote = f"nnz {op.matrix.nnz}, {op.nbytes / 1e6:.1f} MB"
    if 0.01 in lag:
        add_row("d. soft patch op r=1%", "lagrange DGPC x V", lag[0.01], tpo, tpo1, note=pnote)
    else:
        add_row("d. soft patch op r=1%", "-", float("nan"), tpo, tpo1, note=pnote)
    del op
    tsh, tsh_runs, tsh1, tsh1_runs, desc = ours_both(
        lambda th: m.shot(0.05, "diameter", n_bins=16, threads=th)
    )
    sparse_support = desc.sparse_support
    desc = desc.descriptors
    res["shot"] = {
        "shape": list(desc.shape),
        "sparse_support": int(len(sparse_support)),
        "s": tsh,
        "runs": tsh_runs,
        "s_1t": tsh1,
        "runs_1t": tsh1_runs,
    }
    add_row(
        "d. SHOT-544 r=5%",
        "-",
        float("nan"),
        tsh,
        tsh1,
        note=f"{desc.shape[0]}x{desc.shape[1]}",
    )
    try:
        res["machine"]["load_avg_at_end"] = os.getloadavg()
    except OSError:
        pass

    report(res)
    if args.json:
        write_json(res, args.json)
    return 0


def report(res: dict) -> None:
    mi = res["machine"]
    print(f"machine: nproc={mi['nproc']}  cpu={mi['cpu_model']}  python {mi['python']}")
    print(f"load average at start / end: {mi['load_avg_at_start']} / {mi.get('load_avg_at_end')}")
    print("versions: " + ", ".join(f"{k} {v}" for k, v in res["versions"].items()))
    me = res["mesh"]
    print(f"mesh: {me['source']}  ({me['n_vertices']} vertices, {me['n_faces']} faces)")
    print(f"geodesic diameter {res['geodesic_diameter']:.4f} ({res['geodesic_diameter_s']:.3f}s)")
    print(
        f"medians: ours over {res['repeat_ours']} runs, peers over {res['repeat_peers']}; "
        "ratio = peer s / ours s; ours on all cores, and with threads=1 (1t); "
        "nan: no vertex pair within the radius"
    )
    print()
    hdr = (
        f"{'task':<30} {'peer':<26} {'peer s':>8} {'ours s':>8} {'ratio':>7} "
        f"{'ours 1t s':>9} {'ratio 1t':>8}  note"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in res["rows"]:
        ratio = "-" if r["ratio"] is None or np.isnan(r["ratio"]) else f"{r['ratio']:.1f}x"
        ratio1 = (
            "-" if r["ratio_1t"] is None or np.isnan(r["ratio_1t"]) else f"{r['ratio_1t']:.1f}x"
        )
        peer_s = "-" if np.isnan(r["peer_s"]) else f"{r['peer_s']:.3f}"
        print(
            f"{r['task']:<30} {r['peer']:<26} {peer_s:>8} {r['ours_s']:>8.3f} {ratio:>7} "
            f"{r['ours_1t_s']:>9.3f} {ratio1:>8}  {r['note']}"
        )
    if res.get("accuracy_vs_gdist"):
        print()
        print("a. ours vs gdist (exact MMP), pairs both report, diagonal excluded:")
        print(
            f"   {'radius':<6} {'mean rel':>10} {'p99 rel':>10} {'max rel':>10} "
            f"{'signed':>10} {'exact':>9} {'both':>9} {'missed':>7} {'(>=.99r)':>8} {'extra':>6}"
        )
        for k, s in res["accuracy_vs_gdist"].items():
            print(
                f"   {k:<6} {s['mean']:>10.2e} {s['p99']:>10.2e} {s['max']:>10.2e} "
                f"{s['mean_signed']:>+10.2e} {s['pairs_exact']:>9} {s['pairs_both']:>9} "
                f"{s['missed_exact_pairs']:>7} {s['missed_within_1pct_of_radius']:>8} "
                f"{s['extra_pairs_ours_only']:>6}   worst pair {tuple(s['worst_pair'])} at "
                f"{s['worst_exact_over_radius']:.2f} r"
            )
    if res.get("polar_agreement_vs_lagrange"):
        print()
        print("b. ours vs lagrange DGPC (same orientation; angles aligned per disk by the")
        print("   circular mean of the difference; residuals beyond the one-ring):")
        for k, a in res["polar_agreement_vs_lagrange"].items():
            d, g = a["dist_rel"], a["angle_resid_beyond_one_ring"]
            print(
                f"   {k}: pairs both {a['pairs_both']}, only lagrange {a['only_lagrange']}, "
                f"only ours {a['only_ours']}; dist rel mean {d['mean']:.2e} p99 {d['p99']:.2e} "
                f"max {d['max']:.2e}; angle resid median {g['median']:.2e} p90 {g['p90']:.2e} "
                f"p99 {g['p99']:.2e} max {g['max']:.2e} rad "
                f"(mirrored: median {a['angle_resid_if_mirrored_median']:.2f})"
            )
    if res.get("pp3d_accuracy_on_sample"):
        print()
        print("c. potpourri3d on the timed sample, pairs within 5 % (beyond one-ring for log map):")
        for k, s in res["pp3d_accuracy_on_sample"].items():
            print("   " + k + ": " + ", ".join(f"{a} {b:.2e}" for a, b in s.items()))
    po = res["patch_operator"]
    sh = res["shot"]
    print()
    print(
        f"d. soft patch operator r=1 %: {po['s']:.3f}s (1t {po['s_1t']:.3f}s), shape "
        f"{tuple(po['shape'])}, nnz {po['nnz']}, {po['mb']:.2f} MB"
    )
    print(
        f"   SHOT-544 r=5 %: {sh['s']:.3f}s (1t {sh['s_1t']:.3f}s), shape {tuple(sh['shape'])}, "
        f"sparse support {sh['sparse_support']}"
    )


if __name__ == "__main__":
    sys.exit(main())
