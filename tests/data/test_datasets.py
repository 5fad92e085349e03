"""Dataset readers on the shared benchmark data and on folders the tests write."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from conftest import bumpy_ellipsoid, data_root, sphere
from shapecorr.data import datasets

ROOT = data_root()
needs = pytest.mark.skipif(not (ROOT / "MPI-FAUST").is_dir(), reason=f"no benchmark data in {ROOT}")
needs_5k = pytest.mark.skipif(
    not ((ROOT / "MPI-FAUST").is_dir() and (ROOT / "FAUST_5k").is_dir()),
    reason=f"no FAUST and FAUST_5k in {ROOT}",
)


@needs
def test_faust_has_the_standard_split_and_identity_labels():
    ds = datasets.faust(ROOT / "MPI-FAUST")
    assert len(ds.samples) == 100 and ds.n_classes == 6890
    assert len(ds.split("train")) == 80 and ds.split("test")[0].name == "tr_reg_080"
    s = ds.samples[17]
    v, f = s.arrays()
    assert v.shape == (6890, 3) and f.shape == (13776, 3)
    np.testing.assert_array_equal(s.labels(), np.arange(6890))


@needs
def test_faust_random_is_the_seeded_draw_with_every_test_subject_seen_in_training():
    drawn = sorted(int(i) for i in np.random.default_rng(0).choice(100, 20, replace=False))
    assert list(datasets.FAUST_RANDOM_TEST) == drawn
    ds = datasets.by_name("faust_random")
    assert ds.name == "faust_random" and ds.reference == "tr_reg_000" and ds.n_classes == 6890
    test = [s.name for s in ds.split("test")]
    assert test == [f"tr_reg_{i:03d}" for i in drawn] and len(ds.split("train")) == 80
    train_subjects = {int(s.name[-3:]) // 10 for s in ds.split("train")}
    assert {int(n[-3:]) // 10 for n in test} <= train_subjects  # poses of seen subjects
    assert "tr_reg_000" not in test  # the reference is a training shape, as in `faust`
    standard = datasets.by_name("faust")
    assert [s.name for s in standard.split("test")] == [f"tr_reg_{i:03d}" for i in range(80, 100)]


@needs_5k
def test_faust_5k_reference_is_the_faust_registration_its_labels_index():
    ds = datasets.faust_5k(ROOT / "FAUST_5k")
    v, f = ds.reference_arrays()
    vr, fr = datasets.faust(ROOT / "MPI-FAUST").samples[0].arrays()
    assert v.shape == (ds.n_classes, 3)
    np.testing.assert_array_equal(v, vr)
    np.testing.assert_array_equal(f, fr)


@needs_5k
def test_faust_5k_labels_land_on_the_same_body_points_as_the_registration():
    reg = datasets.faust(ROOT / "MPI-FAUST").samples[5]
    ds = datasets.faust_5k(ROOT / "FAUST_5k")
    s = next(x for x in ds.samples if x.name == reg.name)
    labels = s.labels()
    known = labels >= 0
    # The 5000 .vts rows name about 3500 distinct vertices of each remeshed shape (measured
    # 69 % of tr_reg_005); the rest stay unknown (−1).
    assert 0.6 < known.mean() < 0.8 and labels.max() < 6890
    v5, _ = s.arrays()
    vr, _ = reg.arrays()
    # Each remeshed shape is rescaled by its own factor: fit scale + shift, then compare.
    a, b = v5[known], vr[labels[known]]
    ac, bc = a - a.mean(0), b - b.mean(0)
    scale = np.sum(ac * bc) / np.sum(ac * ac)
    err = np.linalg.norm(scale * ac - bc, axis=1)
    diag = np.linalg.norm(vr.max(0) - vr.min(0))
    assert np.median(err) < 0.01 * diag, np.median(err) / diag


@needs
def test_tosca_labels_index_dog0_and_are_identity_within_dogs():
    ds = datasets.tosca(ROOT / "TOSCA", test=("horse",))
    names = [s.name for s in ds.samples]
    assert names[:3] == ["cat0", "cat1", "cat2"] and "horse17" in names
    assert ds.reference == "dog0" and ds.n_classes == 25290
    assert {s.split for s in ds.samples if s.name.startswith("horse")} == {"test"}
    by_name = {s.name: s for s in ds.samples}
    np.testing.assert_array_equal(by_name["dog5"].labels(), np.arange(25290))
    for cls, n in [("cat3", 27894), ("horse6", 19248)]:
        lab = by_name[cls].labels()
        assert lab.shape == (n,) and lab.min() >= 0 and lab.max() < 25290
        assert len(np.unique(lab)) > 0.3 * n  # a spread-out map, not a collapse


@needs
def test_the_five_tosca_test_sets_hold_out_two_cats_a_dog_and_a_horse():
    assert datasets.test_set_name("tosca_mixed_7k", 1) == "tosca_mixed_7k"
    assert len(set(datasets.TOSCA_TEST_SETS)) == 5
    for k, held_out in enumerate(datasets.TOSCA_TEST_SETS, start=1):
        ds = datasets.by_name(datasets.test_set_name("tosca_mixed", k))
        test = [s.name for s in ds.split("test")]
        assert sorted(test) == sorted(held_out) and ds.reference not in test
        assert [n.rstrip("0123456789") for n in held_out] == ["cat", "cat", "dog", "horse"]
        assert len(ds.split("train")) == len(ds.samples) - 4
    assert datasets.by_name("tosca_mixed_7k_t3").name == "tosca_mixed_7k_t3"
    for bad in [("faust", 2), ("tosca_mixed", 6)]:
        with pytest.raises(ValueError):
            datasets.test_set_name(*bad)
    with pytest.raises(KeyError):
        datasets.by_name("tosca_mixed_t6")


@needs
def test_tosca_splits_by_name_and_rewound_horses_validate():
    import shapecorr_rs as sc

    mixed = datasets.by_name("tosca_mixed")
    assert mixed.name == "tosca_mixed"
    assert [s.name for s in mixed.split("test")] == list(datasets.TOSCA_MIXED_TEST)
    horses = datasets.by_name("tosca_horses")
    assert {s.name[:5] for s in horses.split("test")} == {"horse"}
    by_name = {s.name: s for s in mixed.samples}
    raw_v, raw_f = sc.read_mesh_arrays(by_name["horse5"].path)
    with pytest.raises(sc.MeshError, match="inconsistent_orientation"):
        sc.Mesh(raw_v, raw_f)
    v, f = by_name["horse5"].arrays()
    sc.Mesh(v, f)  # re-wound: valid, same vertices, same faces up to order within a face
    np.testing.assert_array_equal(v, raw_v)
    np.testing.assert_array_equal(np.sort(f, axis=1), np.sort(raw_f, axis=1))
    rotations = [np.roll(raw_f, r, axis=1) for r in range(3)]
    same_winding = np.any([np.all(f == r, axis=1) for r in rotations], axis=0)
    assert 36 <= np.sum(~same_winding) < 0.01 * len(f)  # a small patch flipped, no more
    v0, f0 = by_name["horse0"].arrays()  # a consistent mesh comes back untouched
    np.testing.assert_array_equal(f0, sc.read_mesh_arrays(by_name["horse0"].path)[1])


def test_folder_reads_meshes_and_optional_labels(tmp_path):
    v, f = sphere(1)
    for name in ["b", "a"]:
        trimesh.Trimesh(v, f, process=False).export(tmp_path / f"{name}.off")
    np.savetxt(tmp_path / "b.labels.txt", np.arange(len(v))[::-1], fmt="%d")
    (tmp_path / "notes.txt").write_text("not a mesh")
    ds = datasets.folder(tmp_path, test=("b",))
    assert [s.name for s in ds.samples] == ["a", "b"] and ds.reference == "a"
    assert ds.n_classes == len(v)
    np.testing.assert_array_equal(ds.samples[0].labels(), -1)
    np.testing.assert_array_equal(ds.samples[1].labels(), np.arange(len(v))[::-1])
    assert ds.split("test")[0].name == "b"


def test_missing_folders_are_named():
    with pytest.raises(FileNotFoundError, match="nowhere"):
        datasets.faust("/nowhere/MPI-FAUST")
    with pytest.raises(FileNotFoundError, match="dataset folder"):
        datasets.folder("/nowhere")


@pytest.mark.parametrize(
    ("name", "layout"),
    [
        ("faust", "MPI-FAUST/training/registrations/tr_reg_000.ply … tr_reg_099.ply"),
        ("faust_random", "MPI-FAUST/training/registrations/tr_reg_000.ply"),
        ("faust_5k", "FAUST_5k/vtx_5k/tr_reg_000.off … tr_reg_099.off"),
        ("tosca", "TOSCA/meshes/"),
        ("tosca_mixed_7k", "TOSCA/cross_class/"),
        ("scape", "SCAPE/mesh000.off … mesh071.off"),
    ],
)
def test_a_missing_benchmark_names_shapecorr_data_the_folder_and_the_layout(
    name, layout, tmp_path, monkeypatch
):
    monkeypatch.setenv("SHAPECORR_DATA", str(tmp_path))
    with pytest.raises(datasets.DataNotFoundError) as e:
        datasets.by_name(name)
    text = str(e.value)
    assert "\n" not in text and f"$SHAPECORR_DATA (set to {tmp_path})" in text
    assert f"not found at {tmp_path}/" in text  # the folder it looked in
    assert layout in text and 'docs/data.md ("Getting the data")' in text
    assert isinstance(e.value, FileNotFoundError)  # what callers catch


def test_an_unknown_dataset_points_to_the_data_doc(monkeypatch):
    monkeypatch.delenv("SHAPECORR_DATA", raising=False)
    with pytest.raises(KeyError) as e:
        datasets.by_name("faust_10k")
    assert "$SHAPECORR_DATA (unset" in e.value.args[0] and "docs/data.md" in e.value.args[0]


def test_a_faust_folder_without_registrations_says_what_it_expects(tmp_path):
    (tmp_path / "MPI-FAUST" / "training" / "registrations").mkdir(parents=True)
    with pytest.raises(datasets.DataNotFoundError, match="no tr_reg_XXX.ply files in .*tr_reg_099"):
        datasets.faust(tmp_path / "MPI-FAUST")


def test_the_data_root_is_beside_the_checkout_from_any_working_directory(tmp_path, monkeypatch):
    from conftest import REPO

    monkeypatch.delenv("SHAPECORR_DATA", raising=False)
    monkeypatch.chdir(tmp_path)
    beside = REPO.parent / "shared" / "data"
    expected = beside if beside.is_dir() else tmp_path.parent / "shared" / "data"
    assert datasets.data_root() == expected
    monkeypatch.setenv("SHAPECORR_DATA", str(tmp_path))
    assert datasets.data_root() == tmp_path


def _mean_edge(v: np.ndarray, f: np.ndarray) -> float:
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).mean())


def test_decimation_is_valid_near_the_target_repeatable_and_replays_on_a_pose():
    import shapecorr_rs as sc

    v, f = bumpy_ellipsoid(5)  # 10242 vertices
    d = datasets.decimation(v, f, 2000)
    v2, f2 = d.apply(v, f)
    sc.Mesh(v2, f2)
    assert 2000 <= len(v2) <= 2000 * 1.05
    np.testing.assert_array_equal(d.mapping[d.representative], np.arange(len(v2)))
    np.testing.assert_array_equal(d.collapses, datasets.decimation(v, f, 2000).collapses)
    posed = v * np.array([1.0, 1.0, 1.5]) + 0.1 * np.sin(3 * v[:, [1, 2, 0]])
    pv, pf = d.apply(posed, f)  # another pose of the same triangulation
    np.testing.assert_array_equal(pf, f2)
    assert not np.allclose(pv, v2)
    with pytest.raises(ValueError, match="cannot decimate a mesh of 10242 vertices to 20000"):
        datasets.decimation(v, f, 20000)
    with pytest.raises(ValueError, match="does not share the triangulation"):
        d.apply(*bumpy_ellipsoid(4))


def _bumpy_dataset() -> datasets.Dataset:
    """Reference ``fine`` (10242 vertices), ``posed`` (the same triangulation, deformed) and
    ``coarse``: the same surface with 2562 vertices, which are fine's first 2562."""
    fine, fine_f = bumpy_ellipsoid(5)
    coarse, coarse_f = bumpy_ellipsoid(4)
    posed = fine * np.array([1.0, 1.0, 1.5])

    def sample(name, v, f, split):
        return datasets.Sample(name, None, split, lambda: np.arange(len(v)), lambda: (v, f))

    return datasets.Dataset(
        "bumpy",
        reference="fine",
        n_classes=len(fine),
        samples=[
            sample("fine", fine, fine_f, "train"),
            sample("posed", posed, fine_f, "train"),
            sample("coarse", coarse, coarse_f, "test"),
        ],
    )


def test_resampled_poses_share_a_triangulation_and_other_meshes_land_near_the_truth():
    small = datasets.resampled(_bumpy_dataset(), 1500)
    assert small.name == "bumpy_1500" and small.reference == "fine"
    ref_v, ref_f = small.reference_arrays()
    assert small.n_classes == len(ref_v) and 1500 <= len(ref_v) <= 1575
    fine, posed, coarse = small.samples
    np.testing.assert_array_equal(fine.arrays()[1], posed.arrays()[1])
    for s in (fine, posed):  # the reference's triangulation: labelled by identity
        np.testing.assert_array_equal(s.labels(), np.arange(small.n_classes))
    v, f = coarse.arrays()  # another triangulation of the reference's surface
    assert f.shape != ref_f.shape or not np.array_equal(f, ref_f)
    labels = coarse.labels()
    assert labels.shape == (len(v),) and labels.min() >= 0 and labels.max() < small.n_classes
    miss = np.linalg.norm(ref_v[labels] - v, axis=1) / _mean_edge(ref_v, ref_f)
    assert np.mean(miss) < 0.5 and np.max(miss) < 1.5


@needs
def test_tosca_7k_has_the_thesis_point_count_and_the_same_splits():
    import shapecorr_rs as sc

    mixed = datasets.by_name("tosca_mixed_7k")
    assert mixed.name == "tosca_mixed_7k" and mixed.reference == "dog0"
    assert 6890 <= mixed.n_classes <= 6890 * 1.01
    assert [s.name for s in mixed.split("test")] == list(datasets.TOSCA_MIXED_TEST)
    by_name = {s.name: s for s in mixed.samples}
    for name in ("cat2", "horse5"):  # horse5 is re-wound before it is decimated
        v, f = by_name[name].arrays()
        sc.Mesh(v, f)
        labels = by_name[name].labels()
        assert 6890 <= len(v) <= 6890 * 1.01 and labels.max() < mixed.n_classes
        assert len(np.unique(labels)) > 0.4 * len(v)  # a spread-out map, not a collapse
    # one class, one triangulation and one labelling; dogs are the reference's class
    np.testing.assert_array_equal(by_name["cat2"].arrays()[1], by_name["cat0"].arrays()[1])
    np.testing.assert_array_equal(by_name["cat2"].labels(), by_name["cat0"].labels())
    np.testing.assert_array_equal(by_name["dog6"].labels(), np.arange(mixed.n_classes))
