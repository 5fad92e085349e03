"""One FAUST shape's precompute stages, the old pipeline beside the new in the same run.

    python benches/timing/precompute_stages.py [--shapes tr_reg_000 tr_reg_017] [--repeats 3]
        [--old-native DIR] [--json OUT]

Every stage on one thread (BLAS through threadpoolctl, the Rust core's ``threads=1``), timed
as CPU seconds (``time.process_time``: on a shared machine steadier than wall time), old and
new interleaved in each repeat with the order swapped every repeat; minima and medians over
``--repeats``, ratio = old / new of the minima.

- eigen: ``spectral.laplace_beltrami(mesh, 300, slice_pairs=None)`` (one shift-invert
  solve of all pairs, precompute's before 2026-12-22) against the default (slices of
  ``spectral.SLICE_PAIRS``).
- patch: the toolbox operator at 2 % (the default config) with this checkout's
  ``shapecorr_rs``; with ``--old-native DIR`` (a folder holding an older ``shapecorr_rs``
  package, its ``_native.abi3.so`` built from an older commit) the same call is timed in a
  child process importing that one, and the operators are compared.
- write: the sample's arrays as a cache file writes them (``cache.format._stored`` plus the
  meta), to memory, by ``numpy.savez_compressed`` (zlib level 6) against
  ``shapecorr.cache.npz.savez_deflated`` (ISA-L level 1); bytes of each.
- read, shot, hks + gv: the same code in both; timed once per repeat.

It also says how far the new descriptors (gv + hks + shot, float32, as cached) are from
the old: relative L2 and largest absolute difference. The FAUST meshes are read from
``$SHAPECORR_DATA`` (default ``<repo>/../shared/data``); nothing is written to disk.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

REPO = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("SHAPECORR_DATA", REPO.parent / "shared" / "data"))

_OLD_PATCH = """
import json, sys, time
import numpy as np, trimesh
import shapecorr_rs as sc
m = trimesh.load(sys.argv[1], process=False)
mesh = sc.Mesh(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces))
times = []
for _ in range(int(sys.argv[2])):
    t = time.process_time()
    op = mesh.patch_operator(float(sys.argv[3]), n_rho=5, n_theta=16, interpolation="toolbox",
                             threads=1, max_bytes=None)
    times.append(time.process_time() - t)
np.savez(sys.argv[4], indptr=op.matrix.indptr, indices=op.matrix.indices, data=op.matrix.data)
print(json.dumps({"times": times, "module": sc.__file__}))
"""


def _summary(times: list[float]) -> dict:
    return {"min": min(times), "median": statistics.median(times), "all": times}


def bench_shape(path: Path, repeats: int, old_native: Path | None) -> dict:
    import trimesh

    import shapecorr_rs as sc
    from shapecorr.cache import format as cache
    from shapecorr.cache.npz import savez_deflated
    from shapecorr.features import spectral

    config = cache.PrecomputeConfig()
    stages: dict[str, list[float]] = {}

    @contextlib.contextmanager
    def timed(name):
        t = time.process_time()
        yield
        stages.setdefault(name, []).append(time.process_time() - t)

    for rep in range(repeats):
        order = ("old", "new") if rep % 2 == 0 else ("new", "old")
        with timed("read"):
            v, f = _read(trimesh, path)
            mesh = sc.Mesh(v, f)
        eig = {}
        for which in order:
            with timed(f"eigen {which}"):
                eig[which] = spectral.laplace_beltrami(
                    mesh,
                    config.n_eigen,
                    slice_pairs=None if which == "old" else spectral.SLICE_PAIRS,
                )
        with timed("patch new"):
            op = mesh.patch_operator(
                config.radius, n_rho=config.n_rho, n_theta=config.n_theta,
                interpolation=config.interpolation, threads=1, max_bytes=None,
            )  # fmt: skip
        length = cache.spectral_length(mesh, config.spectral_scale)
        lambda_max = float(np.percentile(eig["old"].rescaled(length).evals, 99))
        arrays = {}
        for which in order:
            s = eig[which].rescaled(length)
            with timed(f"hks + gv {which}"):
                spectral.hks(s, config.hks_times)
                spectral.geometry_vector(s, lambda_max, config.gv_basis)
            arrays[which] = cache.precompute_shape(
                mesh, np.arange(mesh.n_vertices), config, lambda_max, 1, eig[which], None
            )
        with timed("shot"):
            mesh.shot(config.shot_radius, n_bins=config.shot_bins, threads=1)
        meta = np.array(json.dumps({"name": path.stem, "config": "bench"}))
        stored = cache._stored(arrays["new"])
        sizes = {}
        for which in order:
            buf = io.BytesIO()
            write = np.savez_compressed if which == "old" else savez_deflated
            with timed(f"write {which}"):
                write(buf, meta=meta, **stored)
            sizes[which] = buf.tell()
    old_d, new_d = arrays["old"]["descriptors"], arrays["new"]["descriptors"]
    out = {
        "shape": path.stem,
        "vertices": mesh.n_vertices,
        "stages": {k: _summary(t) for k, t in stages.items()},
        "file_bytes": sizes,
        "descriptors_rel_l2": float(np.linalg.norm(new_d - old_d) / np.linalg.norm(old_d)),
        "descriptors_max_abs": float(np.abs(new_d - old_d).max()),
        "evals_max_rel": float(
            np.max(np.abs(eig["new"].evals[1:] - eig["old"].evals[1:]) / eig["old"].evals[1:])
        ),
    }
    if old_native is not None:
        npz_out = Path(os.environ.get("TMPDIR", "/tmp")) / f"old_patch_{os.getpid()}.npz"
        env = dict(os.environ, PYTHONPATH=f"{old_native}{os.pathsep}{REPO / 'python'}")
        child_args = [str(path), str(repeats), str(config.radius), str(npz_out)]
        run = subprocess.run(
            [sys.executable, "-c", _OLD_PATCH, *child_args],
            env=env, capture_output=True, text=True, check=True,
        )  # fmt: skip
        child = json.loads(run.stdout.strip().splitlines()[-1])
        out["stages"]["patch old"] = _summary(child["times"])
        with np.load(npz_out) as z:
            m = op.matrix
            out["patch_identical"] = bool(
                np.array_equal(z["indptr"], m.indptr)
                and np.array_equal(z["indices"], m.indices)
                and np.array_equal(z["data"], m.data)
            )
        npz_out.unlink()
        out["old_native"] = child["module"]
    return out


def _read(trimesh, path):
    m = trimesh.load(path, process=False)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces)


def report(r: dict) -> None:
    s = r["stages"]
    print(f"\n{r['shape']} ({r['vertices']} vertices), CPU s, min (median) over repeats")
    print(f"{'stage':<10} {'old':>14} {'new':>14} {'old/new':>8}")
    total_old = total_new = 0.0
    for stage in ("read", "eigen", "patch", "shot", "hks + gv", "write"):
        o = s.get(f"{stage} old", s.get(stage))
        n = s.get(f"{stage} new", s.get(stage))
        if o is None or n is None:
            print(f"{stage:<10} {'—':>14} {n['min']:>8.3f} ({n['median']:.3f})")
            total_new += n["min"]
            continue
        total_old += o["min"]
        total_new += n["min"]
        print(
            f"{stage:<10} {o['min']:>6.3f} ({o['median']:.3f}) {n['min']:>6.3f} "
            f"({n['median']:.3f}) {o['min'] / n['min']:>7.2f}x"
        )
    if "patch old" in s:
        print(f"{'total':<10} {total_old:>14.3f} {total_new:>14.3f} {total_old / total_new:>7.2f}x")
    b = r["file_bytes"]
    print(f"file: {b['old'] / 1e6:.2f} MB old, {b['new'] / 1e6:.2f} MB new")
    print(
        f"descriptors new vs old: relative L2 {r['descriptors_rel_l2']:.1e}, max abs "
        f"{r['descriptors_max_abs']:.1e}; eigenvalues max rel {r['evals_max_rel']:.1e}"
        + (f"; patch operator identical: {r['patch_identical']}" if "patch_identical" in r else "")
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shapes", nargs="+", default=["tr_reg_000", "tr_reg_017"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--old-native", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    folder = DATA / "MPI-FAUST" / "training" / "registrations"
    if not folder.is_dir():
        sys.exit(f"FAUST not found under {DATA}: this bench needs the registrations")
    load = os.getloadavg()
    results = []
    with threadpool_limits(1):
        for name in args.shapes:
            results.append(bench_shape(folder / f"{name}.ply", args.repeats, args.old_native))
            report(results[-1])
    record = {
        "command": "python benches/timing/precompute_stages.py " + " ".join(argv or sys.argv[1:]),
        "load_before": load,
        "load_after": os.getloadavg(),
        "cpu": _cpu_name(),
        "results": results,
    }
    print(f"\nload average {load[0]:.2f} before, {record['load_after'][0]:.2f} after")
    if args.json:
        args.json.write_text(json.dumps(record, indent=1) + "\n")


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


if __name__ == "__main__":
    main()
