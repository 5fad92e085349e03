"""What the Python benches share: the FAUST mesh they time (read from the shared data,
never copied) and a record of the machine they ran on."""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import shapecorr_rs as sc
from shapecorr.data.datasets import data_root
from shapecorr.runtime import provenance

FAUST_REL = Path("MPI-FAUST") / "training" / "registrations" / "tr_reg_000.ply"

__all__ = ["FAUST_REL", "data_root", "load", "machine_info", "write_json"]


def load(mesh_arg: str | None) -> tuple[sc.Mesh, str]:
    """The mesh at ``mesh_arg``, else FAUST ``tr_reg_000``, else a synthetic sphere; and a
    description that says which."""
    if mesh_arg is not None:
        return sc.load_mesh(mesh_arg), str(mesh_arg)
    path = data_root() / FAUST_REL
    if path.is_file():
        return sc.load_mesh(path), str(path)
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=5, radius=0.7)
    return sc.Mesh(s.vertices, s.faces), (
        f"SYNTHETIC icosphere(subdivisions=5, radius=0.7): no FAUST mesh at {path}"
    )


def machine_info() -> dict:
    """CPU model, usable cores, load average at the start, Python and platform (and the GPU
    when torch sees one), from :func:`shapecorr.runtime.provenance.machine` plus what a timing
    needs."""
    base = provenance.machine()
    try:
        nproc = len(os.sched_getaffinity(0))
    except AttributeError:
        nproc = os.cpu_count()
    try:
        load_avg = os.getloadavg()
    except OSError:
        load_avg = None
    info = {
        "nproc": nproc,
        "cpu_model": base["cpu"],
        "load_avg_at_start": load_avg,
        "python": base["python"],
        "platform": platform.platform(),
    }
    return info | ({"gpu": base["gpu"]} if "gpu" in base else {})


def write_json(doc: dict, dest: str) -> None:
    """A bench's results as JSON to the file ``dest``, or to stdout for ``-``."""
    text = json.dumps(doc, indent=2, default=float)
    if dest == "-":
        print(text)
    else:
        Path(dest).write_text(text + "\n")


def timed(fn, repeat: int) -> float:
    """Median seconds of ``repeat`` calls of ``fn`` after one warm-up call."""
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def child_json(cmd: list[str], env: dict[str, str] | None = None) -> dict:
    """Run ``cmd`` (a bench re-invoking itself for one side, in its own process so that each
    side reports its own peak memory and threads) and return the JSON object its last line
    of standard output holds; a failing child raises CalledProcessError."""
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])
