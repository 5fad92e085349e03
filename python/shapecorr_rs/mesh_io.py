"""Mesh files in: OBJ through tobj (Rust), PLY, OFF, STL and the rest through trimesh.

An OBJ file with coincident vertex records goes to trimesh too (``maintain_order``), since
tobj's renumbering cannot be undone by position there.

Files are read as they are: no merging, reordering or cleaning (``process=False``), so vertex
indices keep matching the dataset's ground truth.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from . import _native
from .errors import MeshReadError


def read_mesh_arrays(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) of a mesh file, unvalidated."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no mesh file at {p}")
    source, options = str(p), {}
    if p.suffix.lower() == ".obj":
        try:
            return _native.load_obj(str(p))
        except LookupError:
            # Coincident `v` records: tobj's renumbering cannot be undone by position, so
            # read this file with trimesh, keeping the file's vertex order (decoded here, as
            # the Rust reader does, so that a stray non-UTF-8 comment does not matter).
            text = p.read_bytes().decode("utf-8", errors="replace")
            source = io.BytesIO(text.encode("utf-8"))
            options = {"maintain_order": True, "file_type": "obj"}
        except ValueError as e:
            raise MeshReadError(str(e)) from e
    import trimesh

    try:
        loaded = trimesh.load(source, process=False, force="mesh", **options)
    except Exception as e:  # trimesh raises many kinds for a bad file
        raise MeshReadError(f"cannot read {p} as a mesh: {e}") from e
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if faces.size == 0:
        raise MeshReadError(f"{p} holds no triangles")
    return vertices, faces


def load_mesh(path: str | os.PathLike, **mesh_options):
    """Read and validate a mesh file: a :class:`shapecorr_rs.Mesh`.

    ``mesh_options`` go to :class:`~shapecorr_rs.Mesh` (``allow_boundary``,
    ``allow_multiple_components``). A :class:`~shapecorr_rs.MeshError` names the file.
    """
    from .errors import MeshError
    from .mesh import Mesh

    v, f = read_mesh_arrays(path)
    try:
        return Mesh(v, f, **mesh_options)
    except MeshError as e:
        raise MeshError(f"{path}: {e}", e.issues) from None
