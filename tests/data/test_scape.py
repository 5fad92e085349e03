"""The SCAPE reader on both layouts, written into tmp_path from the built-in synthetic poses:
the original one-triangulation folder and a SCAPE_r-like remeshed one (vertices permuted per
shape, a subset of them named by .vts files)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import trimesh

from conftest import sphere
from shapecorr.data import datasets, synthetic


@pytest.fixture(scope="module")
def poses():
    # 1000 is the template's smallest size
    return synthetic.synthetic_dataset(n_shapes=4, n_vertices=1000)


def _write(path, v, f):
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(v, f, process=False).export(path)


def _write_vts(path, rows_0based):
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.asarray(rows_0based) + 1, fmt="%d")


def _remeshed(root, poses, seed=0, n_rows=600):
    """SCAPE_r layout: shape i has its vertices in order perm[i] (new vertex j is pose vertex
    perm[i][j]); line k of every .vts names pose vertex rows[k] (with repeats, as in the real
    files). Returns (perm, inverse perm, rows)."""
    rng = np.random.default_rng(seed)
    n = len(poses[0].vertices)
    rows = rng.integers(0, n, size=n_rows)
    perms, invs = [], []
    for s in poses:
        perm = rng.permutation(n)
        inv = np.argsort(perm)
        name = s.name.replace("pose_", "mesh")
        _write(root / "shapes" / f"{name}.off", s.vertices[perm], inv[s.faces])
        _write_vts(root / "corres" / f"{name}.vts", inv[rows])
        perms.append(perm)
        invs.append(inv)
    return perms, invs, rows


# -- original SCAPE: one triangulation ---------------------------------------------------------


def test_original_layout_has_identity_labels_and_the_first_shape_as_reference(tmp_path, poses):
    for i, s in enumerate(poses):  # mixed formats, as either download may come
        _write(tmp_path / f"mesh{i:03d}.{'ply' if i % 2 else 'off'}", s.vertices, s.faces)
    (tmp_path / "readme.txt").write_text("not a mesh")
    ds = datasets.scape(tmp_path)
    n = len(poses[0].vertices)
    assert ds.name == "scape" and ds.reference == "mesh000" and ds.n_classes == n
    assert [s.name for s in ds.samples] == ["mesh000", "mesh001", "mesh002", "mesh003"]
    for sample, pose in zip(ds.samples, poses, strict=True):
        v, f = sample.arrays()
        np.testing.assert_allclose(v, pose.vertices, atol=1e-6)
        np.testing.assert_array_equal(f, pose.faces)
        np.testing.assert_array_equal(sample.labels(), np.arange(n))
    # 4 shapes are fewer than the standard 71: all but the last fifth, rounded up
    assert [s.split for s in ds.samples] == ["train"] * 3 + ["test"]
    assert [s.split for s in datasets.scape(tmp_path, n_train=2).samples] == ["train"] * 2 + [
        "test"
    ] * 2


def test_original_layout_in_a_meshes_subfolder_prefers_ply(tmp_path, poses):
    s = poses[0]
    _write(tmp_path / "meshes" / "mesh000.ply", s.vertices, s.faces)
    v, f = sphere(1)
    _write(tmp_path / "meshes" / "mesh000.off", v, f)  # a stray copy in the other format
    ds = datasets.scape(tmp_path)
    assert len(ds.samples) == 1 and ds.samples[0].path.suffix == ".ply"
    assert ds.n_classes == len(s.vertices)


def test_original_layout_standard_split_is_first_51_train_last_20_test(tmp_path):
    v, f = sphere(1)  # 71 tiny copies: only the split is under test
    for i in range(71):
        _write(tmp_path / f"mesh{i:03d}.off", v, f)
    ds = datasets.scape(tmp_path)
    assert len(ds.split("train")) == 51 and len(ds.split("test")) == 20
    assert ds.split("train")[-1].name == "mesh050" and ds.split("test")[0].name == "mesh051"
    assert len(datasets.scape(tmp_path, n_train=60).split("test")) == 11


def test_original_layout_rejects_a_shape_with_another_vertex_count(tmp_path, poses):
    _write(tmp_path / "mesh000.off", poses[0].vertices, poses[0].faces)
    v, f = sphere(1)
    _write(tmp_path / "mesh001.off", v, f)
    ds = datasets.scape(tmp_path)
    with pytest.raises(ValueError, match="mesh001.off has 42 vertices"):
        ds.samples[1].labels()


# -- SCAPE_r: remeshed shapes with .vts correspondences ----------------------------------------


def test_remeshed_layout_labels_name_the_corresponding_reference_vertex(tmp_path, poses):
    perms, invs, rows = _remeshed(tmp_path, poses)
    ds = datasets.scape(tmp_path)
    n = len(poses[0].vertices)
    assert ds.name == "scape_r" and ds.reference == "mesh000" and ds.n_classes == n
    named = np.unique(rows)
    for sample, perm in zip(ds.samples, perms, strict=True):
        labels = sample.labels()
        known = np.flatnonzero(labels >= 0)
        assert labels.shape == (n,) and labels.max() < n
        # exactly the vertices some .vts line names are known
        np.testing.assert_array_equal(np.sort(perm[known]), named)
        # and each lands on the reference vertex that is the same pose vertex
        np.testing.assert_array_equal(perms[0][labels[known]], perm[known])
    # the reference labels itself by the identity, where known
    ref = ds.samples[0].labels()
    np.testing.assert_array_equal(ref[ref >= 0], np.flatnonzero(ref >= 0))
    assert [s.split for s in ds.samples] == ["train"] * 3 + ["test"]
    assert len(datasets.scape(tmp_path, n_train=1).split("train")) == 1


def test_remeshed_layout_keeps_the_last_line_for_a_vertex_named_twice(tmp_path, poses):
    _remeshed(tmp_path, poses[:2])
    n = len(poses[0].vertices)
    # shape 1 names its vertex 7 on lines 0 and 1, which point at different reference vertices
    _write_vts(tmp_path / "corres" / "mesh000.vts", [3, 4])
    _write_vts(tmp_path / "corres" / "mesh001.vts", [7, 7])
    labels = datasets.scape(tmp_path).samples[1].labels()
    expected = np.full(n, -1)
    expected[7] = 4
    np.testing.assert_array_equal(labels, expected)


def test_remeshed_layout_errors_name_the_file(tmp_path, poses):
    _remeshed(tmp_path, poses[:3])
    _write_vts(tmp_path / "corres" / "mesh002.vts", np.arange(10))
    with pytest.raises(ValueError, match="mesh002.vts has 10 lines"):
        datasets.scape(tmp_path).samples[2].labels()
    _write_vts(tmp_path / "corres" / "mesh002.vts", np.full(600, 5000))
    bad = r"mesh002.vts: line 1 names vertex 5001, outside 1\.\.1000"
    with pytest.raises(ValueError, match=bad):
        datasets.scape(tmp_path).samples[2].labels()
    (tmp_path / "corres" / "mesh001.vts").unlink()
    with pytest.raises(FileNotFoundError, match="mesh001.vts"):
        datasets.scape(tmp_path)


# -- neither layout ----------------------------------------------------------------------------


def test_the_original_layout_as_distributed_has_its_meshes_in_Meshes(tmp_path):
    v, f = sphere(1)
    for i in (0, 1, 2):
        _write(tmp_path / "Meshes" / f"mesh{i:03d}.off", v, f)
    ds = datasets.scape(tmp_path)
    assert [s.name for s in ds.samples] == ["mesh000", "mesh001", "mesh002"]
    assert ds.samples[0].path.parent.name == "Meshes"


def test_missing_or_unrecognised_folders_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="SCAPE not found at /nowhere/SCAPE"):
        datasets.scape("/nowhere/SCAPE")
    other = tmp_path / "other"
    other.mkdir()
    v, f = sphere(1)
    _write(other / "shape_a.off", v, f)  # meshes, but not named meshNNN
    with pytest.raises(ValueError, match=re.escape(f"{other} is not a SCAPE folder")):
        datasets.scape(other)
    half = tmp_path / "half"
    _write(half / "shapes" / "mesh000.off", v, f)
    with pytest.raises(FileNotFoundError, match=re.escape(str(half / "corres"))):
        datasets.scape(half)
    empty = tmp_path / "empty"
    (empty / "shapes").mkdir(parents=True)
    (empty / "corres").mkdir()
    with pytest.raises(FileNotFoundError, match="no .off files in"):
        datasets.scape(empty)


def test_n_train_outside_the_number_of_shapes_is_rejected(tmp_path):
    v, f = sphere(1)
    _write(tmp_path / "mesh000.off", v, f)
    with pytest.raises(ValueError, match=r"n_train must be in \[0, 1\]"):
        datasets.scape(tmp_path, n_train=2)
