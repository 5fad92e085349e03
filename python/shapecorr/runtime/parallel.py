"""Worker processes for per-shape work (precompute's spectra and samples)."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed

from tqdm import tqdm

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def one_blas_thread_for_children():
    """Set the BLAS thread variables to 1 where the user has not set them, for the worker
    processes spawned inside the block (they copy the environment and read it when they
    import numpy), and put the environment back afterwards: left set, it would also pin
    torch to one thread when this process trains next (``shapecorr experiment`` runs
    precompute and train in one process)."""
    saved = {name: os.environ.get(name) for name in BLAS_THREAD_VARIABLES}
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def map_in_processes(jobs: int, fn, tasks: list, desc: str) -> list:
    """``[fn(t) for t in tasks]`` in ``jobs`` worker processes, one task each, with one
    progress bar. The workers are spawned (a fork of a process whose Rust thread pool is
    running deadlocks) with one BLAS thread each unless the user chose otherwise: several
    processes with spinning multi-threaded BLAS on the same cores run the eigensolver
    several times slower (docs/precompute.md, docs/spectral.md). ``fn`` must be importable
    (a module-level function)."""
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        with one_blas_thread_for_children():
            # a spawning pool starts its workers as tasks are submitted, so all start here
            futures = [pool.submit(fn, t) for t in tasks]
        for _ in tqdm(as_completed(futures), total=len(futures), desc=desc, unit="shape"):
            pass
        return [f.result() for f in futures]
