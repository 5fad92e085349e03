"""Files written atomically: to a temporary name beside the target, fsynced, then renamed
into place, so a reader (or a rerun after kill -9) sees the old file or the complete new one,
never a partial one. Every file this package writes goes through here.

A temporary is named ``.NAME.HOST.PID.XXXXXXXX.tmp`` after the writer's host and process, so
the ones a killed writer left can be told from those a live one is writing
(:func:`remove_stale_temporaries`).
"""

from __future__ import annotations

import csv
import io
import os
import re
import socket
import tempfile
import time
from pathlib import Path

import numpy as np


def _host_name() -> str:
    """This machine's name as it goes into temporaries' names: letters, digits and dashes."""
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname().split(".")[0]) or "host"


_HOST = _host_name()
# .NAME.HOST.PID.XXXXXXXX.tmp (mkstemp's 8 random characters), or .NAME.XXXXXXXX.tmp as
# temporaries were named before they carried their writer
_TEMPORARY = re.compile(
    r"^\.(?P<name>.+?)(?:\.(?P<host>[A-Za-z0-9-]+)\.(?P<pid>\d+))?\.[a-z0-9_]{8}\.tmp$"
)

#: A temporary of another machine, or one named before temporaries carried their writer, is
#: removed once it has not been written to for this long: no write takes near a day, and a
#: shared cache folder may have live writers elsewhere whose processes this one cannot see.
FOREIGN_TEMPORARY_AGE_S = 24 * 3600


def _process_gone(pid: int) -> bool:
    """Whether no process ``pid`` runs on this machine (one of another user's runs)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def remove_stale_temporaries(
    folder: str | os.PathLike, max_age_s: float = FOREIGN_TEMPORARY_AGE_S
) -> list[Path]:
    """Remove the temporaries of :func:`atomic_write` in ``folder`` whose writer is gone
    (a kill -9 or a power cut between writing and renaming), and return them: those of this
    machine whose process no longer runs, and those of other machines (or unnamed writers)
    untouched for ``max_age_s``. A live writer's temporary (a sibling worker of
    ``precompute --jobs``) is kept. A pid reused by another process keeps its temporary until
    that process ends: the safe direction."""
    removed = []
    now = time.time()
    for p in Path(folder).glob(".*.tmp"):
        m = _TEMPORARY.match(p.name)
        if m is None or not p.is_file():
            continue
        try:
            if m["host"] == _HOST:
                stale = _process_gone(int(m["pid"])) and int(m["pid"]) != os.getpid()
            else:
                stale = now - p.stat().st_mtime > max_age_s
            if stale:
                p.unlink()
                removed.append(p)
        except FileNotFoundError:  # renamed into place or removed meanwhile
            pass
    return removed


def atomic_write(path: Path, write) -> None:
    """Call ``write(file)`` on a temporary file beside ``path``, fsync, then rename it into
    place: readers see the old file or the complete new one, never a partial one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    prefix = f".{path.name}.{_HOST}.{os.getpid()}."
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=path.parent)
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
