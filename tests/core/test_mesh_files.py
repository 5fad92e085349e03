"""Mesh files are read strictly: a file that does not hold what its header declares is
refused with the line at fault, never read leniently into another mesh; garbage gets a
MeshReadError, never another exception or a crash."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import shapecorr_rs as sc
from conftest import fuzz_examples, sphere
from shapecorr_rs import MeshError
from shapecorr_rs.errors import MeshReadError


def off_text(v, f, header=None) -> str:
    header = header or f"{len(v)} {len(f)} 0"
    rows = [f"{a} {b} {c}" for a, b, c in v] + [f"3 {a} {b} {c}" for a, b, c in f]
    return "OFF\n" + header + "\n" + "\n".join(rows) + "\n"


def test_a_well_formed_off_file_reads_exactly(tmp_path):
    v, f = sphere(2)
    (tmp_path / "s.off").write_text(off_text(v, f))
    rv, rf = sc.read_mesh_arrays(tmp_path / "s.off")
    np.testing.assert_array_equal(rf, f)
    np.testing.assert_allclose(rv, v)


def test_an_off_face_line_missing_an_index_is_refused_with_its_line(tmp_path):
    v, f = sphere(2)
    lines = off_text(v, f).splitlines()
    broken = 2 + len(v) + 5  # the sixth face line (lines counted from 1: OFF, counts, ...)
    lines[broken] = " ".join(lines[broken].split()[:-1])
    (tmp_path / "s.off").write_text("\n".join(lines) + "\n")
    with pytest.raises(MeshReadError, match=f"line {broken + 1}: a face of 3 vertices lists 2"):
        sc.read_mesh_arrays(tmp_path / "s.off")


@pytest.mark.parametrize("declared", ["999999999999 80 0", "42 80 0", "42 81 0", "42 79 0"])
def test_off_counts_that_disagree_with_the_file_are_refused(tmp_path, declared):
    v, f = sphere(1)  # 42 vertices, 80 faces
    (tmp_path / "s.off").write_text(off_text(v, f, declared))
    if declared == "42 80 0":
        sc.read_mesh_arrays(tmp_path / "s.off")
        return
    with pytest.raises(MeshReadError, match="declares|more lines|outside"):
        sc.read_mesh_arrays(tmp_path / "s.off")


def test_an_off_face_index_beyond_the_declared_vertices_names_the_line(tmp_path):
    v, f = sphere(1)
    text = off_text(v, f).replace("\n3 0 ", "\n3 4000 ", 1)
    (tmp_path / "s.off").write_text(text)
    with pytest.raises(MeshReadError, match="vertex index 4000 outside the 42 vertices"):
        sc.read_mesh_arrays(tmp_path / "s.off")


def test_an_ascii_ply_with_fewer_faces_than_declared_is_refused(tmp_path):
    v, f = sphere(1)
    path = tmp_path / "s.ply"
    trimesh.Trimesh(v, f, process=False).export(path, encoding="ascii")
    text = path.read_text().rstrip("\n").rsplit("\n", 1)[0] + "\n"  # drop the last face
    path.write_text(text)
    with pytest.raises(MeshReadError, match="declares 80 face records, fewer follow"):
        sc.read_mesh_arrays(path)


def test_a_binary_ply_reads_as_before(tmp_path):
    v, f = sphere(2)
    path = tmp_path / "s.ply"
    trimesh.Trimesh(v, f, process=False).export(path)
    rv, rf = sc.read_mesh_arrays(path)
    np.testing.assert_array_equal(rf, f)


@pytest.mark.parametrize("suffix", [".off", ".stl", ".ply"])
def test_garbage_is_a_read_error_naming_the_file(tmp_path, suffix):
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(bytes(range(256)) * 7)
    with pytest.raises(MeshReadError) as e:
        sc.read_mesh_arrays(path)
    assert str(path) in str(e.value) and "charset_normalizer" not in str(e.value)


def test_the_repair_hint_is_given_once(tmp_path):
    v, f = sphere(1)
    v = np.vstack([v, [5.0, 5.0, 5.0]])  # a vertex no face uses: repairable
    (tmp_path / "s.off").write_text(off_text(v, f))
    with pytest.raises(MeshError) as e:
        sc.load_mesh(tmp_path / "s.off")
    assert str(e.value).count("repair_mesh") == 1 and str(tmp_path / "s.off") in str(e.value)


@settings(
    max_examples=fuzz_examples(150), deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    cut=st.integers(0, 2000),
    flips=st.lists(st.tuples(st.integers(0, 2000), st.integers(0, 255)), max_size=4),
    suffix=st.sampled_from([".off", ".ply", ".obj", ".stl"]),
)
def test_a_damaged_mesh_file_is_read_or_refused_never_crashes(tmp_path_factory, cut, flips, suffix):
    v, f = sphere(1)
    d = tmp_path_factory.mktemp("fuzz")
    path = d / f"s{suffix}"
    if suffix == ".off":
        path.write_text(off_text(v, f))
    else:
        trimesh.Trimesh(v, f, process=False).export(path)
    data = bytearray(path.read_bytes())
    for at, byte in flips:
        data[at % len(data)] = byte
    path.write_bytes(bytes(data[: max(1, len(data) - cut)]))
    try:
        rv, rf = sc.read_mesh_arrays(path)
    except (MeshReadError, FileNotFoundError):
        return
    assert rv.ndim == 2 and rv.shape[1] == 3 and rf.ndim == 2 and rf.shape[1] == 3
    try:
        sc.Mesh(rv, rf, allow_multiple_components=True)
    except MeshError as e:
        assert e.issues
