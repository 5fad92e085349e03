"""The ``shapecorr`` command: a thin shell over the library.

    shapecorr precompute [DATASET] --out CACHE [--descriptors gv,hks,shot] [--radius 0.01]
                         [--jobs N] [--shard K/N] [--threads T]

DATASET is ``synthetic`` (the default, generated, no download), ``faust``, ``faust_5k``,
``tosca`` (read from ``$SHAPECORR_DATA`` or ``../shared/data``), or a folder of meshes.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from shapecorr import cache, datasets
from shapecorr.precompute import Report, fit_gv_range, keep_training_spectra, precompute_dataset


def load_dataset(name: str) -> datasets.Dataset:
    """A dataset by name, or a folder of meshes by path."""
    if name == "synthetic":
        return datasets.synthetic()
    readers = {"faust": datasets.faust, "faust_5k": datasets.faust_5k, "tosca": datasets.tosca}
    if name in readers:
        return readers[name]()
    if Path(name).is_dir():
        return datasets.folder(name)
    raise SystemExit(
        f"unknown dataset {name!r}: use synthetic, faust, faust_5k, tosca or a folder of meshes"
    )


def _shard(text: str) -> tuple[int, int]:
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard takes K/N, got {text!r}") from None
    if not (n >= 1 and 0 <= k < n):
        raise argparse.ArgumentTypeError(f"--shard K/N needs 0 <= K < N, got {text!r}")
    return k, n


BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _pool(jobs: int) -> ProcessPoolExecutor:
    """Worker processes, spawned (a fork of a process whose Rust thread pool is running
    deadlocks) with one BLAS thread each unless the user chose otherwise: several processes
    with spinning multi-threaded BLAS on the same cores run the eigensolver 5× slower."""
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")  # read by the children when they import numpy
    return ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))


def _keep_spectra(args: tuple) -> None:
    name, out, config, shard = args
    keep_training_spectra(load_dataset(name), out, config, shard)


def _run_shard(args: tuple) -> Report:
    name, out, config, shard, threads = args
    return precompute_dataset(load_dataset(name), out, config, shard, threads)


def precompute_command(ns: argparse.Namespace) -> int:
    descriptors = tuple(d for d in ns.descriptors.split(",") if d)
    try:
        config = cache.PrecomputeConfig(
            descriptors=descriptors,
            n_eigen=ns.eigen,
            radius=ns.radius,
            interpolation=ns.interpolation,
        )
    except ValueError as e:
        raise SystemExit(str(e)) from None
    dataset = load_dataset(ns.dataset)
    out = Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    k, n = ns.shard
    if ns.jobs > 1 and ns.threads is None:  # share the cores between the workers
        ns.threads = max(1, (os.cpu_count() or 1) // ns.jobs)
    if "gv" in config.descriptors:  # once, before the workers, which then read it
        if ns.jobs > 1:
            work = [(ns.dataset, out, config, (j, ns.jobs)) for j in range(ns.jobs)]
            with _pool(ns.jobs) as pool:
                list(pool.map(_keep_spectra, work))
        fit_gv_range(dataset, out, config, lambda m: print(m, file=sys.stderr))
    if ns.jobs <= 1:
        reports = [precompute_dataset(dataset, out, config, (k, n), ns.threads)]
    else:
        # Worker j takes every jobs-th sample of this shard: shard (k + n·j) / (n·jobs).
        work = [
            (ns.dataset, out, config, (k + n * j, n * ns.jobs), ns.threads) for j in range(ns.jobs)
        ]
        with _pool(ns.jobs) as pool:
            reports = list(pool.map(_run_shard, work))
    total = Report()
    for r in reports:
        total.written += r.written
        total.skipped += r.skipped
        total.failed.update(r.failed)
        total.seconds = max(total.seconds, r.seconds)
    print(total.summary())
    return 0 if total.ok else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="shapecorr", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    p = commands.add_parser("precompute", help="descriptors, patch operators and labels per shape")
    p.add_argument(
        "dataset",
        nargs="?",
        default="synthetic",
        help="synthetic (default), faust, faust_5k, tosca or a folder",
    )
    p.add_argument("--out", required=True, help="cache folder")
    p.add_argument("--descriptors", default="gv,hks,shot", help="comma-separated: gv,hks,wks,shot")
    p.add_argument("--radius", type=float, default=0.01, help="patch radius / geodesic diameter")
    p.add_argument("--eigen", type=int, default=300, help="Laplace–Beltrami eigenpairs")
    p.add_argument("--interpolation", default="soft", choices=["soft", "barycentric"])
    p.add_argument("--jobs", type=int, default=1, help="worker processes")
    p.add_argument("--shard", type=_shard, default=(0, 1), help="K/N: this machine's share")
    p.add_argument("--threads", type=int, default=None, help="threads per worker (Rust)")
    ns = parser.parse_args(argv)
    return precompute_command(ns)


if __name__ == "__main__":
    raise SystemExit(main())
