"""Files written atomically: to a temporary name beside the target, fsynced, then renamed
into place, so a reader (or a rerun after kill -9) sees the old file or the complete new one,
never a partial one. Every file this package writes goes through here.
"""

from __future__ import annotations

import csv
import io
import os
import tempfile
from pathlib import Path

import numpy as np


def atomic_write(path: Path, write) -> None:
    """Call ``write(file)`` on a temporary file beside ``path``, fsync, then rename it into
    place: readers see the old file or the complete new one, never a partial one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; caches are shared between users
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_atomic_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` (.npz, no meta), atomically."""
    atomic_write(path, lambda f: np.savez(f, **arrays))


def write_atomic_npy(path: Path, array: np.ndarray) -> None:
    """Write one array to ``path`` (.npy), atomically, without an in-memory copy."""
    atomic_write(path, lambda f: np.save(f, array, allow_pickle=False))


def write_atomic_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, lambda f: f.write(data))


def write_atomic_csv(path: Path, rows: list[dict]) -> None:
    """``rows`` as CSV with a header of every key, in order of first appearance (a row
    written before a column existed leaves it empty), atomically."""
    out = io.StringIO()
    if rows:
        writer = csv.DictWriter(out, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        writer.writeheader()
        writer.writerows(rows)
    write_atomic_bytes(path, out.getvalue().encode())
