"""Where and from what a result was made: the machine and the git commit, for the records
that ``evaluate``, ``baseline`` and ``experiment`` write beside their numbers."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path


def machine() -> dict:
    """CPU model, cores, GPU (when torch sees one), Python, and torch's huge-page switch for
    CPU tensors (``THP_MEM_ALLOC_ENABLE``, which makes a CPU training step faster, as
    ``benches/timing/train_step.py --thp`` measures; None when unset) and whether torch's CPU
    threads flush subnormal floats to zero (:mod:`shapecorr.runtime.denormals`). Both are the
    calling process's, which may have trained only the last epochs of a record, or none."""
    info = {
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "cpu": "unknown",
        "thp_mem_alloc": os.environ.get("THP_MEM_ALLOC_ENABLE"),
    }
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import torch

        from shapecorr.runtime.denormals import flushed

        info["flush_denormal"] = flushed()
        if torch.cuda.is_available():
            info["gpu"] = torch.cuda.get_device_name(0)
    except ImportError:
        pass
    return info


def git_commit() -> str | None:
    """The checkout's commit, with ``-dirty`` when tracked files have changed since; None
    outside a git checkout (an installed package)."""
    here = Path(__file__).resolve().parent

    def git(*args: str) -> str:
        out = subprocess.run(["git", *args], capture_output=True, text=True, check=True, cwd=here)
        return out.stdout.strip()

    try:
        changed = git("status", "--porcelain", "--untracked-files=no")
        return git("rev-parse", "--short", "HEAD") + ("-dirty" if changed else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def stamp(command: str | None = None) -> dict:
    """The provenance fields of a result record."""
    return {
        "command": command,
        "machine": machine(),
        "commit": git_commit(),
        "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
