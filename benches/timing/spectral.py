"""Side-by-side timings of our Laplace–Beltrami spectrum and HKS against pyFM and a
DiffusionNet-style computation, on one mesh, with a check that all compute the same thing.

    python benches/timing/spectral.py [--mesh PATH] [--k 300] [--n-times 101] [--repeats 3]
                               [--json OUT] [--skip-blas] [--skip-opinv]

Three pipelines, each split into laplacian / eigen / hks and run interleaved (the order rotates
every repeat, so drift in the machine's load hits all of them alike), each repeat once with the
BLAS (and torch) threads the environment gives and once limited to one with threadpoolctl: on a
shared machine the one-thread numbers are the steadier ones.

1. ours: ``Mesh.laplacian("voronoi")`` (Rust cotangent stiffness + lumped Voronoi mass), then
   ``spectral.laplace_beltrami`` (scipy ``eigsh`` shift-invert, tuned ``ncv``), then
   ``spectral.hks``. ``laplace_beltrami`` assembles the operators again, so its eigen time is
   its wall time minus the assembly time of the same repeat.
2. pyFM (``pyfmaps``): ``TriMesh(v, f).compute_operators(intrinsic=False)`` (numpy cotangent
   weights + barycentric lumped mass) for the laplacian; ``TriMesh(v, f).process(k,
   intrinsic=False)`` minus that for the eigen stage (``eigsh`` with ``sigma=-0.01`` and scipy's
   default ``ncv = 2k + 1``); ``signatures.mesh_HKS`` (heat-trace scaled) for the HKS.
3. DiffusionNet-style, as its ``geometry.compute_operators`` did when it used robust-laplacian:
   the tufted intrinsic-Delaunay Laplacian ``robust_laplacian.mesh_laplacian(v, f)`` (default
   mollification 1e-5), then ``eigsh`` on the stiffness plus 1e-8 times the identity, with the
   diagonal of its mass matrix, ``sigma = 1e-8`` and scipy's defaults otherwise; HKS as
   DiffusionNet's torch ``compute_hks`` forms it: exp(-λ t) broadcast against φ² into a
   (V, T, k) float32 tensor summed over k, at T times log-spaced over [0.01, 1], unscaled.
   (Its current code builds the Laplacian with ``potpourri3d.cotan_laplacian`` and
   ``vertex_areas`` instead; that variant is in the agreement check only.)

Agreement: relative differences of the eigenvalues 1..k-1 (λ_0 ≈ 0 is listed apart), of the
operators, and of the HKS where the definitions match. pyFM's operators are ours with the
barycentric mass, so ours is also solved with ``mass="barycentric"`` to compare like with like.

Two scipy experiments on our eigen stage (same matrices, shift, v0 and ncv as
``laplace_beltrami``):

- shift-invert: scipy's default ``eigsh(A, M=M, sigma=s)`` factorises A - sM with ``splu``
  (COLAMD ordering) and wraps the solve; timed against an explicit ``OPinv`` from
  ``factorized`` (which is ``splu(A).solve`` without scikit-umfpack) and from ``splu`` with a
  symmetric ordering (``MMD_AT_PLUS_A``, no pivoting); also the default path with scipy's
  default ``ncv = 2k + 1`` (what both peers use) instead of ours; and one instrumented run says
  how much of eigsh is spent in the triangular solves. At least 4 repeats (a few s each),
  both thread settings, interleaved.
- BLAS threads from the environment: our eigen and hks stages re-run in child processes with
  ``OPENBLAS_NUM_THREADS=1`` and ``=2`` (alternating), since OpenBLAS reads it at load time.

Times are medians over ``--repeats``; ratio = peer s / ours s. On a shared machine the
minimum and the median of same-repeat ratios are printed beside them, being less sensitive to
other jobs. The FAUST mesh is read from ``$SHAPECORR_DATA`` (default ``<repo>/../shared/data``)
and never copied; without it a synthetic sphere is used and the output says so.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benches/common.py
from common import (
    load,
    machine_info,
    write_json,
)

import shapecorr_rs as sc
from shapecorr.features import spectral

PIPELINES = ("ours", "pyfm", "diffusionnet")
STAGES = ("laplacian", "eigen", "hks")
THREADS = ("all", "1")  # BLAS (and torch) threads: as the environment says, and one
DN_EPS = 1e-8  # DiffusionNet's identity shift and sigma


def versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for dist in (
        "shapecorr",
        "numpy",
        "scipy",
        "pyfmaps",
        "robust-laplacian",
        "potpourri3d",
        "torch",
    ):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = None
    return out


def blas_info() -> list[dict]:
    from threadpoolctl import threadpool_info

    return [
        {
            "api": i.get("internal_api"),
            "library": Path(i.get("filepath", "")).name,
            "version": i.get("version"),
            "num_threads": i.get("num_threads"),
        }
        for i in threadpool_info()
    ]


def median(xs: list[float]) -> float:
    return statistics.median(xs)


@contextlib.contextmanager
def thread_limit(setting: str):
    """``"all"``: as the environment leaves BLAS (and torch); ``"1"``: one thread for both."""
    if setting == "all":
        yield
        return
    from threadpoolctl import threadpool_limits

    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    with threadpool_limits(limits=int(setting)):
        if torch is not None:
            torch.set_num_threads(int(setting))
        try:
            yield
        finally:
            if torch is not None:
                torch.set_num_threads(before)


def summarize(runs: dict) -> dict:
    """Per pipeline and stage: median, min and the runs; plus lap+eigen and total medians."""
    stages: dict = {}
    for name in PIPELINES:
        st: dict = {}
        for s in STAGES:
            xs = [x for x in runs[name][s] if x is not None]
            st[s] = {
                "median": median(xs) if xs else None,
                "min": min(xs) if xs else None,
                "runs": runs[name][s],
            }
        st["lap+eigen"] = st["laplacian"]["median"] + st["eigen"]["median"]
        st["total"] = sum(st[s]["median"] for s in STAGES if st[s]["median"] is not None)
        stages[name] = st
    return stages


def peer_ratios(stages: dict, runs: dict) -> dict:
    ratios: dict = {}
    ours = stages["ours"]
    for name in PIPELINES[1:]:
        st = stages[name]
        r = {
            s: st[s]["median"] / ours[s]["median"] if st[s]["median"] is not None else None
            for s in STAGES
        }
        for s in ("lap+eigen", "total"):
            r[s] = st[s] / ours[s]
        # the same repeat's peer over ours, so load that drifts between repeats cancels
        r["paired_eigen_median"] = median(
            [a / b for a, b in zip(runs[name]["eigen"], runs["ours"]["eigen"], strict=True)]
        )
        r["eigen_min_over_min"] = st["eigen"]["min"] / ours["eigen"]["min"]
        ratios[name] = r
    return ratios


# ----------------------------------------------------------------------------- pipelines


def run_ours(m: sc.Mesh, k: int, n_times: int) -> tuple[dict, spectral.Spectrum, np.ndarray]:
    t0 = time.perf_counter()
    m.laplacian("voronoi")
    t1 = time.perf_counter()
    spec = spectral.laplace_beltrami(m, k)
    t2 = time.perf_counter()
    h = spectral.hks(spec, n_times)
    t3 = time.perf_counter()
    times = {"laplacian": t1 - t0, "eigen": (t2 - t1) - (t1 - t0), "hks": t3 - t2}
    return times, spec, h


def run_pyfm(v: np.ndarray, f: np.ndarray, k: int, n_times: int):
    from pyFM.mesh import TriMesh
    from pyFM.signatures.HKS_functions import mesh_HKS

    t0 = time.perf_counter()
    TriMesh(v, f).compute_operators(intrinsic=False)
    t1 = time.perf_counter()
    tm = TriMesh(v, f).process(k=k, intrinsic=False)
    t2 = time.perf_counter()
    h = mesh_HKS(tm, n_times)
    t3 = time.perf_counter()
    times = {"laplacian": t1 - t0, "eigen": (t2 - t1) - (t1 - t0), "hks": t3 - t2}
    order = np.argsort(tm.eigenvalues)
    return times, tm, tm.eigenvalues[order], h


def diffusionnet_hks(evals: np.ndarray, evecs: np.ndarray, n_times: int):
    """HKS as DiffusionNet forms it: a (V, T, k) broadcast summed over k, float32 torch."""
    import torch

    lam = torch.from_numpy(evals.astype(np.float32))
    phi = torch.from_numpy(evecs.astype(np.float32))
    t = torch.logspace(-2.0, 0.0, n_times)
    coefs = torch.exp(-lam[None, :] * t[:, None])  # (T, k)
    return (coefs[None, :, :] * (phi * phi)[:, None, :]).sum(dim=-1).numpy()


def run_diffusionnet(v: np.ndarray, f: np.ndarray, k: int, n_times: int):
    import robust_laplacian

    t0 = time.perf_counter()
    lap, mass = robust_laplacian.mesh_laplacian(v, f)
    t1 = time.perf_counter()
    n = lap.shape[0]
    shifted = (lap + sp.identity(n) * DN_EPS).tocsc()
    evals, evecs = sla.eigsh(shifted, k=k, M=sp.diags(mass.diagonal()), sigma=DN_EPS)
    evals = np.clip(evals, 0.0, None)
    t2 = time.perf_counter()
    try:
        h = diffusionnet_hks(evals, evecs, n_times)
    except ImportError:
        h = None
    t3 = time.perf_counter()
    times = {"laplacian": t1 - t0, "eigen": t2 - t1, "hks": t3 - t2 if h is not None else None}
    order = np.argsort(evals)
    return times, evals[order], (lap, mass)


# ----------------------------------------------------------------------------- agreement


def eig_rel(a: np.ndarray, b: np.ndarray) -> dict:
    """|a_i - b_i| / b_i over i = 1..k-1 (both sorted); λ_0 of each apart."""
    k = min(len(a), len(b))
    rel = np.abs(a[1:k] - b[1:k]) / np.abs(b[1:k])
    return {
        "median": float(np.median(rel)),
        "max": float(np.max(rel)),
        "first10_max": float(np.max(rel[:10])),
        "last": float(rel[-1]),
        "mean_signed": float(np.mean((a[1:k] - b[1:k]) / b[1:k])),
        "lambda0": [float(a[0]), float(b[0])],
    }


def hks_rel(a: np.ndarray, b: np.ndarray) -> dict:
    """Max |a - b| over the largest |b|, and the median entrywise relative difference."""
    d = np.abs(a - b)
    return {
        "max_over_max": float(d.max() / np.abs(b).max()),
        "median_rel": float(np.median(d / np.abs(b))),
    }


def sparse_max_rel(a, b) -> float:
    d = sp.csr_array(a) - sp.csr_array(b)
    return float(np.abs(d.data).max(initial=0.0) / np.abs(sp.csr_array(b).data).max())


def pattern_difference(a, b) -> int:
    """Stored nonzeros of ``a`` where ``b`` has none (the flipped intrinsic edges, twice)."""
    pa, pb = sp.csr_array(a, copy=True), sp.csr_array(b, copy=True)
    pa.eliminate_zeros()
    pb.eliminate_zeros()
    pa.data[:], pb.data[:] = 1.0, 1.0
    return int(((pa - pb) > 0).sum())


# ----------------------------------------------------------------------------- eigsh experiments


def our_eigsh_problem(m: sc.Mesh, k: int) -> dict:
    """The arguments ``laplace_beltrami`` gives eigsh on its first shift (checked by the caller
    against its eigenvalues, so a change there shows up here)."""
    stiffness, mass = m.laplacian("voronoi")
    n = stiffness.shape[0]
    scale = float(stiffness.diagonal().mean() / mass.mean())
    return {
        "A": stiffness.tocsc(),
        "M": sp.diags_array(mass).tocsc(),
        "sigma": -1e-8 * scale,
        "v0": np.random.default_rng(0).uniform(0.5, 1.5, size=n),
        "ncv": min(n - 1, k + max(k // 4, min(k + 1, 80))),
        "k": k,
    }


def solve_eigsh(p: dict, variant: str):
    """One eigsh with the factorisation ``variant``: (seconds including the factorisation,
    sorted evals, their evecs, info)."""
    n = p["A"].shape[0]
    info: dict = {}
    t0 = time.perf_counter()
    opinv = None
    ncv = None if variant == "scipy_ncv" else p["ncv"]
    if variant not in ("default", "scipy_ncv"):
        shifted = (p["A"] - p["sigma"] * p["M"]).tocsc()
        if variant == "factorized":
            solve = sla.factorized(shifted)
        elif variant == "splu_symmetric":
            lu = sla.splu(
                shifted,
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
            solve = lu.solve
            info["lu_nnz"] = int(lu.L.nnz + lu.U.nnz)
        else:
            raise ValueError(variant)
        opinv = sla.LinearOperator((n, n), matvec=solve, dtype=np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sp.SparseEfficiencyWarning)
        evals, evecs = sla.eigsh(
            p["A"],
            k=p["k"],
            M=p["M"],
            sigma=p["sigma"],
            which="LM",
            v0=p["v0"],
            ncv=ncv,
            OPinv=opinv,
        )
    t = time.perf_counter() - t0
    order = np.argsort(evals)
    return t, evals[order], evecs[:, order], info


def instrumented_eigsh(p: dict) -> dict:
    """The default factorisation, with the solves counted and timed (not a timing run)."""
    shifted = (p["A"] - p["sigma"] * p["M"]).tocsc()
    t0 = time.perf_counter()
    lu = sla.splu(shifted)
    t_factor = time.perf_counter() - t0
    calls = [0, 0.0]

    def solve(x):
        s = time.perf_counter()
        y = lu.solve(np.asarray(x, dtype=np.float64))
        calls[0] += 1
        calls[1] += time.perf_counter() - s
        return y

    n = shifted.shape[0]
    opinv = sla.LinearOperator((n, n), matvec=solve, dtype=np.float64)
    t0 = time.perf_counter()
    sla.eigsh(p["A"], k=p["k"], M=p["M"], sigma=p["sigma"], v0=p["v0"], ncv=p["ncv"], OPinv=opinv)
    total = time.perf_counter() - t0 + t_factor
    return {
        "factor_s": t_factor,
        "lu_nnz_colamd": int(lu.L.nnz + lu.U.nnz),
        "n_solves": calls[0],
        "solve_s": calls[1],
        "total_s": total,
        "solve_fraction": (calls[1] + t_factor) / total,
    }


def child_main(args) -> int:
    """``--child``: our eigen (eigsh) and hks stages once, as JSON on stdout."""
    m, _ = load(args.mesh)
    p = our_eigsh_problem(m, args.k)
    t_eig, evals, evecs, _ = solve_eigsh(p, "default")
    spec = spectral.Spectrum(np.clip(evals, 0.0, None), evecs, p["M"].diagonal())
    t0 = time.perf_counter()
    spectral.hks(spec, args.n_times)
    t_hks = time.perf_counter() - t0
    print(json.dumps({"eigen": t_eig, "hks": t_hks, "blas": blas_info()}))
    return 0


def blas_threads(args, mesh_path: str | None) -> dict:
    """Our eigen and hks stages in child processes, OPENBLAS_NUM_THREADS=1 and 2 alternating."""
    runs: dict = {"1": [], "2": []}
    blas: dict = {}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--k", str(args.k)]
    cmd += ["--n-times", str(args.n_times)]
    if mesh_path is not None:
        cmd += ["--mesh", mesh_path]
    for r in range(args.repeats):
        for nt in ("1", "2") if r % 2 == 0 else ("2", "1"):
            env = dict(os.environ, OPENBLAS_NUM_THREADS=nt)
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            rec = json.loads(out.stdout.strip().splitlines()[-1])
            runs[nt].append({"eigen": rec["eigen"], "hks": rec["hks"]})
            blas[nt] = rec["blas"]
    res = {"runs": runs, "blas": blas}
    for nt in ("1", "2"):
        res[f"eigen_{nt}t"] = median([x["eigen"] for x in runs[nt]])
        res[f"hks_{nt}t"] = median([x["hks"] for x in runs[nt]])
    res["eigen_ratio_1t_over_2t"] = res["eigen_1t"] / res["eigen_2t"]
    res["eigen_min_1t"] = min(x["eigen"] for x in runs["1"])
    res["eigen_min_2t"] = min(x["eigen"] for x in runs["2"])
    res["hks_ratio_1t_over_2t"] = res["hks_1t"] / res["hks_2t"]
    return res


# ----------------------------------------------------------------------------- main


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mesh", help="mesh file (default: FAUST tr_reg_000 from the data root)")
    ap.add_argument("--k", type=int, default=300, help="eigenpairs (default 300)")
    ap.add_argument("--n-times", type=int, default=101, help="HKS times (default 101)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of everything (median)")
    ap.add_argument("--json", help="also write the results as JSON to this path ('-': stdout)")
    ap.add_argument("--skip-blas", action="store_true", help="no OPENBLAS_NUM_THREADS runs")
    ap.add_argument("--skip-opinv", action="store_true", help="no shift-invert OPinv runs")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child_main(args)

    m, mesh_desc = load(args.mesh)
    v = np.asarray(m.vertices, dtype=np.float64)
    f = np.asarray(m.faces, dtype=np.int64)
    k, n_times = args.k, args.n_times
    res: dict = {
        "machine": machine_info(),
        "versions": versions(),
        "blas": blas_info(),
        "env": {x: os.environ.get(x) for x in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")},
        "mesh": {"source": mesh_desc, "n_vertices": m.n_vertices, "n_faces": m.n_faces},
        "k": k,
        "n_times": n_times,
        "repeats": args.repeats,
    }

    # --- 1. the three pipelines, interleaved, with every BLAS thread and with one
    try:
        import torch  # noqa: F401  (imported before timing, not inside the first HKS)
    except ImportError:
        pass
    runs: dict = {ts: {p: {s: [] for s in STAGES} for p in PIPELINES} for ts in THREADS}
    out: dict = {}
    for r in range(args.repeats):
        for ts in THREADS if r % 2 == 0 else THREADS[::-1]:
            for name in PIPELINES[r % 3 :] + PIPELINES[: r % 3]:
                log(f"repeat {r + 1}/{args.repeats}, BLAS threads {ts}: {name}")
                with thread_limit(ts):
                    if name == "ours":
                        times, spec, h = run_ours(m, k, n_times)
                        out["ours"] = (spec, h)
                    elif name == "pyfm":
                        times, tm, evals, h = run_pyfm(v, f, k, n_times)
                        out["pyfm"] = (tm, evals, h)
                    else:
                        times, evals, ops = run_diffusionnet(v, f, k, n_times)
                        out["diffusionnet"] = (evals, ops)
                for s in STAGES:
                    runs[ts][name][s].append(times[s])
    res["stages"] = {ts: summarize(runs[ts]) for ts in THREADS}
    res["ratios_peer_over_ours"] = {ts: peer_ratios(res["stages"][ts], runs[ts]) for ts in THREADS}

    # --- 2. agreement
    log("agreement: ours with barycentric mass, potpourri3d cotan (DiffusionNet today)")
    spec, h_ours = out["ours"]
    tm, ev_pyfm, h_pyfm = out["pyfm"]
    ev_dn, (dn_lap, dn_mass) = out["diffusionnet"]
    spec_bary = spectral.laplace_beltrami(m, k, mass="barycentric")
    h_bary = spectral.hks(spec_bary, n_times)
    stiff, mass_bary = m.laplacian("barycentric")
    _, mass_vor = m.laplacian("voronoi")
    import potpourri3d as pp3d

    pp_lap = pp3d.cotan_laplacian(v, f, denom_eps=1e-10)
    pp_mass = pp3d.vertex_areas(v, f)
    pp_mass = pp_mass + DN_EPS * pp_mass.mean()
    t0 = time.perf_counter()
    ev_pp = sla.eigsh(
        (pp_lap + sp.identity(len(v)) * DN_EPS).tocsc(),
        k=k,
        M=sp.diags(pp_mass),
        sigma=DN_EPS,
        return_eigenvectors=False,
    )
    t_pp = time.perf_counter() - t0
    ev_pp = np.sort(np.clip(ev_pp, 0.0, None))
    res["agreement"] = {
        "eigenvalues": {
            "pyfm_vs_ours_barycentric": eig_rel(ev_pyfm, spec_bary.evals),
            "pyfm_vs_ours_voronoi": eig_rel(ev_pyfm, spec.evals),
            "ours_barycentric_vs_ours_voronoi": eig_rel(spec_bary.evals, spec.evals),
            "robust_laplacian_vs_ours_voronoi": eig_rel(ev_dn, spec.evals),
            "robust_laplacian_vs_ours_barycentric": eig_rel(ev_dn, spec_bary.evals),
            "pp3d_cotan_vs_ours_barycentric": eig_rel(ev_pp, spec_bary.evals),
        },
        "operators": {
            "pyfm_stiffness_vs_ours_max_rel": sparse_max_rel(tm.stiffness, stiff),
            "pyfm_mass_vs_ours_barycentric_max_rel": float(
                np.max(np.abs(tm.mass.diagonal() - mass_bary) / mass_bary)
            ),
            "voronoi_vs_barycentric_mass_max_rel": float(
                np.max(np.abs(mass_vor - mass_bary) / mass_bary)
            ),
            "robust_laplacian_mass_vs_ours_barycentric_max_rel": float(
                np.max(np.abs(dn_mass.diagonal() - mass_bary) / mass_bary)
            ),
            "robust_laplacian_total_mass_over_ours": float(
                dn_mass.diagonal().sum() / mass_bary.sum()
            ),
            # intrinsic edge flips keep the edge count: count entries off our pattern
            "robust_laplacian_entries_off_ours": pattern_difference(dn_lap, stiff),
            "pp3d_stiffness_vs_ours_max_rel": sparse_max_rel(pp_lap, stiff),
        },
        "hks": {
            "pyfm_vs_ours_barycentric": hks_rel(h_pyfm, h_bary),
            "pyfm_vs_ours_voronoi": hks_rel(h_pyfm, h_ours),
        },
        "pp3d_cotan_eigsh_s_once": t_pp,
    }

    # --- 3. shift-invert: scipy's default factorisation vs an explicit OPinv
    if not args.skip_opinv:
        p = our_eigsh_problem(m, k)
        variants = ("default", "factorized", "splu_symmetric", "scipy_ncv")
        oruns: dict = {ts: {x: [] for x in variants} for ts in THREADS}
        oevals: dict = {}
        oinfo: dict = {}
        n_rep = max(args.repeats, 4)  # a few seconds each; the differences sought are small
        for r in range(n_rep):
            for ts in THREADS if r % 2 == 0 else THREADS[::-1]:
                for x in variants[r % 4 :] + variants[: r % 4]:
                    log(f"repeat {r + 1}/{n_rep}, BLAS threads {ts}: eigsh variant {x}")
                    with thread_limit(ts):
                        t, ev, _, info = solve_eigsh(p, x)
                    oruns[ts][x].append(t)
                    oevals[x] = ev
                    oinfo[x] = info
        si: dict = {
            "sigma": p["sigma"],
            "ncv": p["ncv"],
            "repeats": n_rep,
            "default_matches_laplace_beltrami_max_rel": float(
                np.max(np.abs(np.clip(oevals["default"], 0, None)[1:] - spec.evals[1:]))
                / spec.evals[-1]
            ),
        }
        for ts in THREADS:
            o = oruns[ts]
            si[ts] = {
                x: {
                    "median": median(o[x]),
                    "min": min(o[x]),
                    "runs": o[x],
                    "ratio_over_default": median(o[x]) / median(o["default"]),
                    "paired_ratio_median": median(
                        [a / b for a, b in zip(o[x], o["default"], strict=True)]
                    ),
                    "evals_max_abs_diff_over_lambda_max": float(
                        np.max(np.abs(oevals[x] - oevals["default"])) / oevals["default"][-1]
                    ),
                    **oinfo[x],
                }
                for x in variants
            }
            with thread_limit(ts):
                si[ts]["instrumented_default"] = instrumented_eigsh(p)
        res["shift_invert"] = si

    # --- 4. BLAS threads
    if not args.skip_blas:
        log("BLAS threads: child processes with OPENBLAS_NUM_THREADS=1 / 2")
        res["blas_threads"] = blas_threads(args, args.mesh)

    res["machine"]["load_avg_at_end"] = os.getloadavg()
    report(res)
    if args.json:
        write_json(res, args.json)
    return 0


def fmt(x, unit: str = "") -> str:
    return "-" if x is None else (f"{x:.2f}x" if unit == "x" else f"{x:.3f}")


def report_stages(st: dict, ra: dict, ts: str) -> None:
    print(f"BLAS threads: {ts}")
    hdr = f"{'stage':<10} {'ours':>8} {'pyFM':>8} {'DiffNet':>8} {'pyFM/ours':>10} {'DN/ours':>9}"
    print(hdr)
    print("-" * len(hdr))
    for s in (*STAGES, "lap+eigen", "total"):

        def med(name, s=s):
            return st[name][s] if s in ("lap+eigen", "total") else st[name][s]["median"]

        print(
            f"{s:<10} {fmt(med('ours')):>8} {fmt(med('pyfm')):>8} "
            f"{fmt(med('diffusionnet')):>8} {fmt(ra['pyfm'][s], 'x'):>10} "
            f"{fmt(ra['diffusionnet'][s], 'x'):>9}"
        )
    for name in PIPELINES[1:]:
        print(
            f"{name} eigen: min {fmt(st[name]['eigen']['min'])} s vs ours "
            f"{fmt(st['ours']['eigen']['min'])} s ({fmt(ra[name]['eigen_min_over_min'], 'x')}); "
            f"median of same-repeat ratios {fmt(ra[name]['paired_eigen_median'], 'x')}"
        )
    print()


def report(res: dict) -> None:
    mi = res["machine"]
    print(f"machine: nproc={mi['nproc']}  cpu={mi['cpu_model']}  python {mi['python']}")
    print(f"load average at start / end: {mi['load_avg_at_start']} / {mi['load_avg_at_end']}")
    print("versions: " + ", ".join(f"{a} {b}" for a, b in res["versions"].items()))
    print("BLAS: " + ", ".join(f"{b['library']} ({b['num_threads']} threads)" for b in res["blas"]))
    me = res["mesh"]
    print(f"mesh: {me['source']}  ({me['n_vertices']} vertices, {me['n_faces']} faces)")
    print(f"k={res['k']}, HKS times={res['n_times']}, medians over {res['repeats']} repeats (s)")
    print()
    for ts in THREADS:
        report_stages(res["stages"][ts], res["ratios_peer_over_ours"][ts], ts)
    print("eigenvalue agreement, |a_i - b_i| / b_i over i = 1..k-1: median / max / first 10 max")
    for name, e in res["agreement"]["eigenvalues"].items():
        print(
            f"  {name:<38} {e['median']:.2e} / {e['max']:.2e} / {e['first10_max']:.2e}  "
            f"(mean signed {e['mean_signed']:+.2e})"
        )
    print("operators:")
    for a, b in res["agreement"]["operators"].items():
        print(f"  {a:<50} {b:.3g}")
    for name, e in res["agreement"]["hks"].items():
        print(
            f"HKS {name}: max|diff|/max {e['max_over_max']:.2e}, median rel {e['median_rel']:.2e}"
        )
    if "shift_invert" in res:
        si = res["shift_invert"]
        print()
        print(
            f"shift-invert, our eigsh (sigma={si['sigma']:.3g}, ncv={si['ncv']}, "
            f"{si['repeats']} repeats); default matches laplace_beltrami to "
            f"{si['default_matches_laplace_beltrami_max_rel']:.1e}"
        )
        for ts in THREADS:
            print(f" BLAS threads {ts}:")
            for x, d in si[ts].items():
                if x == "instrumented_default":
                    continue
                extra = f", L+U nnz {d['lu_nnz']}" if "lu_nnz" in d else ""
                print(
                    f"  {x:<15} {d['median']:.3f} s, min {d['min']:.3f} "
                    f"({d['ratio_over_default']:.2f}x, paired {d['paired_ratio_median']:.2f}x; "
                    f"evals {d['evals_max_abs_diff_over_lambda_max']:.0e} of max{extra})"
                )
            ins = si[ts]["instrumented_default"]
            print(
                f"  instrumented: {ins['n_solves']} solves, {ins['solve_s']:.3f} s in solves + "
                f"{ins['factor_s']:.3f} s factorising (L+U nnz {ins['lu_nnz_colamd']}) of "
                f"{ins['total_s']:.3f} s = {100 * ins['solve_fraction']:.0f} %"
            )
    if "blas_threads" in res:
        b = res["blas_threads"]
        print()
        print(
            f"OPENBLAS_NUM_THREADS: eigen 1t {b['eigen_1t']:.3f} s, 2t {b['eigen_2t']:.3f} s "
            f"(1t/2t {b['eigen_ratio_1t_over_2t']:.2f}; min 1t {b['eigen_min_1t']:.3f} s, "
            f"2t {b['eigen_min_2t']:.3f} s); hks 1t {b['hks_1t']:.4f} s, "
            f"2t {b['hks_2t']:.4f} s (1t/2t {b['hks_ratio_1t_over_2t']:.2f})"
        )


if __name__ == "__main__":
    sys.exit(main())
