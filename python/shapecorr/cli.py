"""The ``shapecorr`` command: a thin shell over the library.

    shapecorr precompute [DATASET] --out CACHE [--descriptors gv,hks,shot] [--radius 0.01]
                         [--jobs N] [--shard K/N] [--threads T]

DATASET is ``synthetic`` (the default, generated, no download), ``faust``, ``faust_5k``,
``tosca`` (read from ``$SHAPECORR_DATA`` or ``../shared/data``), or a folder of meshes.
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from tqdm import tqdm

from shapecorr import cache, datasets
from shapecorr.precompute import (
    Report,
    fit_gv_range,
    keep_training_spectra,
    precompute_dataset,
    read_gv_range,
    write_reference,
)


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


@functools.lru_cache(maxsize=4)
def _worker_dataset(name: str) -> datasets.Dataset:
    """The dataset, loaded once per worker process (the synthetic one is generated)."""
    return load_dataset(name)


def _keep_spectrum(args: tuple) -> None:
    name, out, config, index, n_train = args
    keep_training_spectra(_worker_dataset(name), out, config, (index, n_train))


def _precompute_one(args: tuple) -> Report:
    name, out, config, index, n_samples, threads, gv_range = args
    dataset = _worker_dataset(name)
    return precompute_dataset(
        dataset, out, config, (index, n_samples), threads, progress=False, gv_range=gv_range
    )


def _parallel(jobs: int, fn, tasks: list, desc: str) -> list:
    """``fn`` over ``tasks`` in ``jobs`` worker processes, one task per shape, with one
    progress bar."""
    with _pool(jobs) as pool:
        futures = [pool.submit(fn, t) for t in tasks]
        for _ in tqdm(as_completed(futures), total=len(futures), desc=desc, unit="shape"):
            pass
        return [f.result() for f in futures]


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
    out = Path(ns.out or Path("cache") / Path(ns.dataset).name)
    gv_range = read_gv_range(ns.gv_range_from) if ns.gv_range_from else None
    out.mkdir(parents=True, exist_ok=True)
    k, n = ns.shard
    if ns.jobs > 1 and ns.threads is None:  # share the cores between the workers
        ns.threads = max(1, (os.cpu_count() or 1) // ns.jobs)
    start = time.perf_counter()
    write_reference(dataset, out)
    if "gv" in config.descriptors and gv_range is None:  # once, before the workers
        if ns.jobs > 1:
            n_train = len(dataset.split("train"))
            tasks = [(ns.dataset, out, config, j, n_train) for j in range(n_train)]
            _parallel(ns.jobs, _keep_spectrum, tasks, "spectra (gv range)")
        fit_gv_range(dataset, out, config)
    if ns.jobs <= 1:
        reports = [precompute_dataset(dataset, out, config, (k, n), ns.threads, gv_range=gv_range)]
    else:
        n_samples = len(dataset.samples)
        tasks = [
            (ns.dataset, out, config, i, n_samples, ns.threads, gv_range)
            for i in range(k, n_samples, n)
        ]
        reports = _parallel(ns.jobs, _precompute_one, tasks, "precompute")
    total = Report()
    for r in reports:
        total.written += r.written
        total.skipped += r.skipped
        total.failed.update(r.failed)
    total.seconds = time.perf_counter() - start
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
    p.add_argument("--out", default=None, help="cache folder (default: cache/DATASET)")
    p.add_argument(
        "--gv-range-from",
        default=None,
        metavar="CACHE",
        help="reuse the geometry-vector range fitted for the training cache CACHE",
    )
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
