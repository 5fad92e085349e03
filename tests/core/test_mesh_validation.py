"""Each malformed mesh raises the documented error, names where, and nothing crashes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import shapecorr_rs as sc
from conftest import fuzz_examples, sphere
from shapecorr_rs import MeshError


def octahedron():
    v = np.array(
        [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64
    )
    f = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    )
    return v, f


def raises_kind(v, f, kind, index=None, **options):
    with pytest.raises(MeshError) as info:
        sc.Mesh(v, f, **options)
    kinds = [i.kind for i in info.value.issues]
    assert kind in kinds, kinds
    if index is not None:
        issue = next(i for i in info.value.issues if i.kind == kind)
        assert issue.index == index, issue
    assert kind in str(info.value)
    return info.value


def test_clean_meshes_validate():
    for v, f in [octahedron(), sphere(3)]:
        assert sc.validate_mesh(v, f) == []
        m = sc.Mesh(v, f)
        assert m.n_vertices == len(v)


def test_nan_and_inf_coordinates_name_the_vertex():
    v, f = octahedron()
    v[4, 2] = np.nan
    raises_kind(v, f, "non_finite", index=4)
    v[4, 2] = np.inf
    raises_kind(v, f, "non_finite", index=4)


def test_out_of_range_and_negative_indices_name_the_face():
    v, f = octahedron()
    f[6] = [3, 1, 17]
    raises_kind(v, f, "index_out_of_range", index=6)
    f[6] = [3, -1, 5]
    raises_kind(v, f, "index_out_of_range", index=6)


def test_degenerate_faces():
    v, f = octahedron()
    f[2] = [1, 1, 4]
    raises_kind(v, f, "degenerate_face", index=2)
    v2 = np.vstack([v, [0.5, 0.5, 0.0]])  # collinear with vertices 0 and 2
    f2 = np.vstack([f, [0, 6, 2]])
    assert "degenerate_face" in [i.kind for i in sc.validate_mesh(v2, f2)]


def test_duplicate_face():
    v, f = octahedron()
    raises_kind(v, np.vstack([f, f[3][::-1]]), "duplicate_face", index=8)


def test_non_manifold_edge():
    v, f = octahedron()
    v = np.vstack([v, [1, 1, 1]])
    raises_kind(v, np.vstack([f, [0, 2, 6]]), "non_manifold_edge")


def test_non_manifold_vertex():
    v, f = octahedron()
    v2 = v[1:] + [2.0, 0, 0]
    f2 = np.where(f == 1, -1, f - 1 + len(v))  # the second octahedron's vertex 1 is vertex 0
    f2[f2 < 0] = 0
    raises_kind(np.vstack([v, v2]), np.vstack([f, f2]), "non_manifold_vertex", index=0)


def test_inconsistent_orientation():
    v, f = octahedron()
    f[5] = f[5][::-1]
    raises_kind(v, f, "inconsistent_orientation")


def test_unreferenced_vertex():
    v, f = octahedron()
    raises_kind(np.vstack([v, [3, 3, 3]]), f, "unreferenced_vertex", index=6)


def test_components_rejected_unless_allowed():
    v, f = octahedron()
    v2, f2 = np.vstack([v, v + 5]), np.vstack([f, f + 6])
    raises_kind(v2, f2, "multiple_components", index=6)
    assert sc.Mesh(v2, f2, allow_multiple_components=True).n_vertices == 12


def test_boundary_accepted_unless_refused():
    v, f = sphere(2)
    open_f = f[1:]
    m = sc.Mesh(v, open_f)
    assert set(m.boundary_vertices.tolist()) == set(f[0].tolist())
    raises_kind(v, open_f, "boundary", allow_boundary=False)


def test_empty_and_misshapen_arrays():
    raises_kind(np.zeros((0, 3)), np.zeros((0, 3), dtype=int), "empty")
    with pytest.raises(ValueError, match="vertices must have shape"):
        sc.Mesh(np.zeros((4, 2)), np.zeros((1, 3), dtype=int))
    with pytest.raises(ValueError, match="faces must have shape"):
        sc.Mesh(np.zeros((4, 3)), np.zeros((1, 4), dtype=int))
    with pytest.raises(ValueError, match="integer"):
        sc.Mesh(*octahedron()[:1], octahedron()[1] + 0.5)


def test_repair_is_explicit_and_reports_what_it_did():
    v, f = octahedron()
    v_in = np.vstack([v, v[0], [9, 9, 9]])
    f_in = np.vstack([f, [0, 2, 4], [0, 0, 3]])
    f_in[0] = [6, 2, 4]
    before = (v_in.copy(), f_in.copy())
    with pytest.raises(MeshError):
        sc.Mesh(v_in, f_in)
    rv, rf, report = sc.repair_mesh(v_in, f_in)
    np.testing.assert_array_equal(v_in, before[0])  # the user's arrays are untouched
    np.testing.assert_array_equal(f_in, before[1])
    assert report.merged_vertices == 1
    assert report.dropped_duplicate_faces == 1
    assert report.dropped_degenerate_faces == 1
    assert report.dropped_unreferenced_vertices == 1
    assert report.vertex_map.tolist() == [0, 1, 2, 3, 4, 5, 0, -1]
    assert sc.Mesh(rv, rf).n_vertices == 6


def test_repair_refuses_what_it_cannot_fix():
    v, f = octahedron()
    v[0, 0] = np.nan
    with pytest.raises(MeshError, match="non_finite"):
        sc.repair_mesh(v, f)


def test_mesh_keeps_a_read_only_copy():
    v, f = octahedron()
    m = sc.Mesh(v, f)
    v[0] = 100
    assert m.vertices[0, 0] == 1.0
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 5


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="no mesh file"):
        sc.load_mesh(tmp_path / "nope.ply")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n")
    with pytest.raises(sc.MeshReadError):
        sc.load_mesh(bad)
    bad_obj = tmp_path / "bad.obj"
    bad_obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    with pytest.raises((sc.MeshReadError, MeshError)):
        sc.load_mesh(bad_obj)


def test_obj_and_ply_and_off_round_trip(tmp_path):
    import trimesh

    v, f = sphere(2)
    t = trimesh.Trimesh(v, f, process=False)
    for suffix in [".obj", ".ply", ".off"]:
        path = tmp_path / f"s{suffix}"
        t.export(path)
        m = sc.load_mesh(path)
        np.testing.assert_allclose(m.vertices, v, atol=1e-5)
        np.testing.assert_array_equal(m.faces, f)


def test_invalid_file_error_names_the_path(tmp_path):
    v, f = octahedron()
    f[0] = f[0][::-1]
    path = tmp_path / "flipped.off"
    lines = ["OFF", f"{len(v)} {len(f)} 0"]
    lines += [" ".join(map(str, p)) for p in v] + ["3 " + " ".join(map(str, t)) for t in f]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MeshError, match="flipped.off"):
        sc.load_mesh(path)


def test_rust_panic_becomes_a_python_exception():
    with pytest.raises(RuntimeError, match="deliberate test panic"):
        sc._native._panic_for_tests()
    # The interpreter and the extension still work afterwards.
    assert sc.validate_mesh(*octahedron()) == []


@settings(max_examples=fuzz_examples(60), deadline=None)
@given(
    n_vertices=st.integers(0, 12),
    faces=st.lists(st.tuples(*[st.integers(-2, 14)] * 3), max_size=20),
    poison=st.sampled_from([None, np.nan, np.inf, -np.inf]),
    seed=st.integers(0, 1000),
)
def test_arbitrary_arrays_are_either_accepted_or_rejected_with_issues(
    n_vertices, faces, poison, seed
):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n_vertices, 3))
    if poison is not None and n_vertices:
        v[rng.integers(n_vertices), rng.integers(3)] = poison
    f = np.array(faces, dtype=np.int64).reshape(-1, 3)
    issues = sc.validate_mesh(v, f)
    try:
        m = sc.Mesh(v, f, allow_multiple_components=True)
    except MeshError as e:
        assert e.issues and all(i.kind in {j.kind for j in issues} for i in e.issues)
    else:
        assert all(i.kind in {"boundary", "multiple_components"} for i in issues)
        assert m.n_vertices == n_vertices
        m.patch_operator(0.5, "absolute")  # and the geometry runs on it


def test_a_stray_far_vertex_does_not_make_faces_degenerate():
    v, f = sphere(3)
    far = np.vstack([v, [1e6, 0, 0]])
    assert [i.kind for i in sc.validate_mesh(far, f)] == ["unreferenced_vertex"]
    rv, rf, report = sc.repair_mesh(far, f)
    assert report.dropped_degenerate_faces == 0 and len(rf) == len(f)
    tiny = sc.Mesh(v * 1e-15, f)  # scale-free: a tiny mesh is not degenerate
    assert tiny.n_vertices == len(v)


@pytest.mark.parametrize("scale", [1e-100, 1e-30, 1e30, 1e80])
def test_coordinates_beyond_the_range_the_geometry_computes_in_are_refused(scale):
    v, f = sphere(2)
    with pytest.raises(MeshError, match="rescale the vertices") as e:
        sc.Mesh(v * scale, f)
    assert e.value.kind == "scale"


@pytest.mark.parametrize("scale", [1e-19, 1e-6, 1e6, 1e19])  # the sphere spans 2
def test_every_operator_is_the_same_across_the_accepted_scales(scale):
    v, f = sphere(3)
    for interpolation in ("soft", "barycentric", "toolbox"):
        ref = sc.Mesh(v, f).patch_operator(0.1, interpolation=interpolation).matrix
        op = sc.Mesh(v * scale, f).patch_operator(0.1, interpolation=interpolation).matrix
        assert np.isfinite(op.data).all()
        assert abs(op.nnz - ref.nnz) <= 0.01 * ref.nnz  # rounding moves a few bin edges
        np.testing.assert_allclose(op.sum(axis=1), ref.sum(axis=1), atol=1e-4)


def test_a_fin_is_non_manifold_not_a_second_component():
    v, f = octahedron()
    v = np.vstack([v, [1, 1, 1]])
    kinds = [i.kind for i in sc.validate_mesh(v, np.vstack([f, [0, 2, 6]]))]
    assert "non_manifold_edge" in kinds and "multiple_components" not in kinds


def test_merge_is_transitive_and_order_independent():
    v, f = octahedron()
    chain = np.array([[3.0, 0, 0], [3.9, 0, 0], [4.8, 0, 0]])
    for order in ([0, 1, 2], [1, 0, 2], [2, 1, 0]):
        _, _, report = sc.repair_mesh(np.vstack([v, chain[order]]), f, merge_tolerance=1.0)
        merged = report.vertex_map[6:]
        assert len(set(merged.tolist())) == 1  # all three, whatever the order
    for bad in [np.inf, np.nan, -1.0]:
        with pytest.raises(ValueError, match="merge_tolerance"):
            sc.repair_mesh(v, f, merge_tolerance=bad)


def write_obj(path, v, f, sep=" "):
    lines = [f"v{sep}{a} {b} {c}" for a, b, c in v] + [
        f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f
    ]
    path.write_bytes(("# caf\xe9\n" + "\n".join(lines) + "\n").encode("latin-1"))


def test_obj_with_coincident_vertices_keeps_file_order(tmp_path):
    v, f = octahedron()
    v2, f2 = np.vstack([v, v]), np.vstack([f, f + 6])  # two coincident copies
    write_obj(tmp_path / "two.obj", v2, f2)
    rv, rf = sc.read_mesh_arrays(tmp_path / "two.obj")
    np.testing.assert_array_equal(rf, f2)
    np.testing.assert_allclose(rv, v2)
    assert [i.kind for i in sc.validate_mesh(rv, rf)] == ["multiple_components"]


def test_obj_with_tabs_and_a_latin1_comment_reads(tmp_path):
    v, f = sphere(1)
    write_obj(tmp_path / "tabs.obj", v, f, sep="\t")
    rv, rf = sc.read_mesh_arrays(tmp_path / "tabs.obj")
    np.testing.assert_array_equal(rf, f)
    np.testing.assert_array_equal(rv, v)  # parsed in f64, exactly


@pytest.mark.parametrize(
    "call",
    [
        lambda m: m.patch_operator(n_theta=-1),
        lambda m: m.patch_operator(n_rho=0),
        lambda m: m.shot(n_bins=-3),
        lambda m: m.local_geodesics(0.1, threads=-1),
        lambda m: m.local_geodesics(0.1, threads=100_000),
        lambda m: m.geodesic_diameter(samples=0),
        lambda m: m.shot(n_bins=2.5),
    ],
    ids=["n_theta", "n_rho", "n_bins", "threads", "many-threads", "samples", "float"],
)
def test_a_bad_count_is_a_value_error_naming_it(call):
    m = sc.Mesh(*octahedron())
    with pytest.raises(ValueError, match="must be"):
        call(m)
