"""Mesh files in: OBJ through tobj (Rust), PLY, OFF, STL and the rest through trimesh.

An OBJ file with coincident vertex records goes to trimesh too (``maintain_order``), since
tobj's renumbering cannot be undone by position there.

Files are read as they are: no merging, reordering or cleaning (``process=False``), so vertex
indices keep matching the dataset's ground truth. They are also read strictly: trimesh skips a
face line with an index missing and ignores the counts an OFF or PLY header declares, so
before trimesh reads one, :func:`check_structure` holds the file to its format (every
declared vertex and face present, each face line complete, nothing left over) and a
:class:`MeshReadError` names the line at fault.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from . import _native
from .errors import MeshReadError


def _content_lines(text: str):
    """(line number from 1, fields) of the lines that hold data: comments and blank lines
    left out."""
    for n, line in enumerate(text.splitlines(), 1):
        fields = line.split("#", 1)[0].split()
        if fields:
            yield n, fields


def _check_face(path: Path, n: int, fields: list[str], n_vertices: int) -> None:
    try:
        k = int(fields[0])
        indices = [int(x) for x in fields[1 : 1 + k]]
    except ValueError:
        raise MeshReadError(
            f"{path}, line {n}: a face must be a count and integer indices"
        ) from None
    if k < 3 or len(indices) < k:
        raise MeshReadError(
            f"{path}, line {n}: a face of {k} vertices lists {len(indices)} indices"
        )
    bad = [i for i in indices if not 0 <= i < n_vertices]
    if bad:
        raise MeshReadError(
            f"{path}, line {n}: vertex index {bad[0]} outside the {n_vertices} vertices declared"
        )


def _check_off(path: Path, text: str) -> None:
    lines = _content_lines(text)
    n, fields = next(lines, (1, []))
    if not fields or not fields[0].upper().endswith("OFF"):
        raise MeshReadError(f"{path}, line {n}: an OFF file starts with OFF")
    counts = fields[1:] or next(lines, (n, []))[1]
    try:
        n_vertices, n_faces = int(counts[0]), int(counts[1])
    except (IndexError, ValueError):
        raise MeshReadError(f"{path}, line {n}: OFF needs the vertex and face counts") from None
    if n_vertices < 0 or n_faces < 0:
        raise MeshReadError(f"{path}, line {n}: negative counts {n_vertices} {n_faces}")
    seen = 0
    for n, fields in lines:
        if seen < n_vertices:
            if len(fields) < 3:
                raise MeshReadError(f"{path}, line {n}: a vertex needs 3 coordinates")
        elif seen < n_vertices + n_faces:
            _check_face(path, n, fields, n_vertices)
        else:
            raise MeshReadError(
                f"{path}, line {n}: more lines than the {n_vertices} vertices and {n_faces} "
                "faces its header declares"
            )
        seen += 1
    if seen < n_vertices + n_faces:
        what = "vertices" if seen < n_vertices else "faces"
        got = seen if seen < n_vertices else seen - n_vertices
        want = n_vertices if seen < n_vertices else n_faces
        raise MeshReadError(f"{path}: its header declares {want} {what}, the file holds {got}")


def _ply_header(path: Path, data: bytes) -> tuple[str, list[tuple[str, int]], int]:
    """(format, [(element, count)], offset of the body) of a PLY file."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MeshReadError(f"{path}: not a PLY file (no ply ... end_header header)")
    body = data.index(b"\n", end) + 1 if b"\n" in data[end:] else len(data)
    fmt, elements = "", []
    for line in data[:end].decode("ascii", errors="replace").splitlines():
        fields = line.split()
        if fields[:1] == ["format"] and len(fields) > 1:
            fmt = fields[1]
        elif fields[:1] == ["element"]:
            try:
                elements.append((fields[1], int(fields[2])))
            except (IndexError, ValueError):
                raise MeshReadError(f"{path}: bad PLY element line {line!r}") from None
    return fmt, elements, body


def _check_ply(path: Path, data: bytes) -> dict[str, int]:
    """The PLY file's declared element counts; an ASCII body is checked line by line."""
    fmt, elements, body = _ply_header(path, data)
    counts = dict(elements)
    if fmt != "ascii":
        return counts
    lines = _content_lines(data[body:].decode("utf-8", errors="replace"))
    header_lines = data[:body].count(b"\n")
    n_vertices = counts.get("vertex", 0)
    for name, count in elements:
        for _ in range(count):
            n, fields = next(lines, (None, None))
            if fields is None:
                raise MeshReadError(
                    f"{path}: its header declares {count} {name} records, fewer follow"
                )
            if name == "face":
                _check_face(path, n + header_lines, fields, n_vertices)
    extra = next(lines, None)
    if extra is not None:
        raise MeshReadError(
            f"{path}, line {extra[0] + header_lines}: more records than its header declares"
        )
    return counts


def _check_stl(path: Path, data: bytes) -> None:
    if data[:5].lower() == b"solid" and b"facet" in data[:4096]:
        return  # ASCII STL
    if len(data) < 84:
        raise MeshReadError(f"{path}: not an STL file ({len(data)} bytes)")
    n = int.from_bytes(data[80:84], "little")
    if len(data) != 84 + 50 * n:
        raise MeshReadError(
            f"{path}: not a binary STL file of {n} triangles ({len(data)} bytes, "
            f"{84 + 50 * n} expected)"
        )


def check_structure(path: str | os.PathLike) -> dict[str, int] | None:
    """Hold an OFF, PLY or STL file to its format before it is parsed; MeshReadError names
    what and where. Returns a PLY's declared element counts (checked after parsing a binary
    body), else None."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".off", ".ply", ".stl"):
        return None
    data = p.read_bytes()
    if suffix == ".off":
        _check_off(p, data.decode("utf-8", errors="replace"))
    elif suffix == ".ply":
        return _check_ply(p, data)
    else:
        _check_stl(p, data)
    return None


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

    declared = check_structure(p)
    try:
        loaded = trimesh.load(source, process=False, force="mesh", **options)
    except Exception as e:  # trimesh raises many kinds for a bad file
        raise MeshReadError(f"cannot read {p} as a mesh: {e}") from e
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if faces.size == 0:
        raise MeshReadError(f"{p} holds no triangles")
    if declared and declared.get("vertex", len(vertices)) != len(vertices):
        raise MeshReadError(
            f"{p}: its header declares {declared['vertex']} vertices, {len(vertices)} were read"
        )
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
