"""`shapecorr precompute` on folders the tests write: resume, shards, bad files, summary."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

from conftest import bumpy_ellipsoid
from shapecorr import cache, cli
from shapecorr.runtime import parallel


@pytest.fixture()
def folder(tmp_path):
    d = tmp_path / "meshes"
    d.mkdir()
    v0, f = bumpy_ellipsoid(3, seed=0)
    for i in range(4):
        v = v0 * (1 + 0.05 * i) + 0.01 * np.sin(3 * v0 + i)  # same connectivity, other shapes
        trimesh.Trimesh(v, f, process=False).export(d / f"shape{i}.ply")
        np.savetxt(d / f"shape{i}.labels.txt", np.arange(len(v)), fmt="%d")
    return d


def run(folder, out, *extra):
    argv = ["precompute", str(folder), "--out", str(out), "--eigen", "20", "--preset", "thesis"]
    return cli.main([*argv, *extra])


def test_precompute_writes_one_file_per_shape_and_resumes(folder, tmp_path, capsys):
    out = tmp_path / "cache"
    assert run(folder, out, "--radius", "0.05") == 0
    files = sorted(out.glob("*.npz"))
    assert [f.name.split("-")[0] for f in files] == [f"shape{i}" for i in range(4)]
    sample = cache.read_sample(files[0])
    assert sample.descriptors.shape[1] == 795 and sample.meta["n_classes"] == sample.patch.shape[1]
    assert (out / "gv_range.json").is_file()
    # A run killed after two shapes: the next run writes only the missing ones.
    files[2].unlink()
    mtime, range_mtime = files[0].stat().st_mtime_ns, (out / "gv_range.json").stat().st_mtime_ns
    assert run(folder, out, "--radius", "0.05") == 0
    assert "1 written, 3 already cached, 0 failed" in capsys.readouterr().out
    assert files[0].stat().st_mtime_ns == mtime
    assert (out / "gv_range.json").stat().st_mtime_ns == range_mtime  # fitted once, reused


def test_a_cache_of_another_reference_shape_is_refused(folder, tmp_path):
    out = tmp_path / "cache"
    assert run(folder, out, "--radius", "0.05", "--descriptors", "hks") == 0
    kept = (out / "reference" / "mesh.npz").read_bytes()
    mesh = trimesh.load(folder / "shape0.ply", process=False)  # the folder's reference
    trimesh.Trimesh(mesh.vertices * 1.1, mesh.faces, process=False).export(folder / "shape0.ply")
    with pytest.raises(SystemExit, match="holds another reference shape"):
        run(folder, out, "--radius", "0.05", "--descriptors", "hks")
    assert (out / "reference" / "mesh.npz").read_bytes() == kept


def test_an_empty_folder_stops_with_a_message(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match="no mesh files"):
        run(tmp_path / "empty", tmp_path / "cache")
    assert not (tmp_path / "cache").exists()


def test_shards_split_the_dataset_without_overlap(folder, tmp_path):
    out = tmp_path / "cache"
    assert run(folder, out, "--shard", "0/2", "--radius", "0.05") == 0
    first = {f.name for f in out.glob("*.npz")}
    assert run(folder, out, "--shard", "1/2", "--radius", "0.05") == 0
    both = {f.name for f in out.glob("*.npz")}
    assert len(first) == 2 and len(both) == 4


def test_a_bad_mesh_is_reported_and_the_others_are_written(folder, tmp_path, capsys):
    (folder / "shape9.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\nnan 1 0\n3 0 1 2\n")
    out = tmp_path / "cache"
    assert run(folder, out, "--radius", "0.05", "--descriptors", "hks,shot") == 1
    text = capsys.readouterr().out
    assert "FAILED shape9" in text and "non_finite" in text and "4 written" in text
    assert len(list(out.glob("*.npz"))) == 4
    assert not list(out.glob(".*.tmp"))


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_a_bad_training_mesh_is_left_out_of_the_gv_range(folder, tmp_path, capsys, jobs):
    v, f = bumpy_ellipsoid(3, seed=0)
    f = f.copy()
    f[5] = f[5, ::-1]  # one face wound against its neighbours
    trimesh.Trimesh(v, f, process=False).export(folder / "shape8.ply")
    np.savetxt(folder / "shape8.labels.txt", np.arange(len(v)), fmt="%d")
    out = tmp_path / "cache"
    assert run(folder, out, "--radius", "0.05", "--jobs", jobs) == 1
    captured = capsys.readouterr()
    assert "leaving out" in captured.err and "shape8" in captured.err
    assert "FAILED shape8" in captured.out and "inconsistent_orientation" in captured.out
    assert len(list(out.glob("*.npz"))) == 4 and (out / "gv_range.json").is_file()


def test_bad_arguments_stop_with_a_message(folder, tmp_path):
    with pytest.raises(SystemExit):
        run(folder, tmp_path / "c", "--shard", "2/2")
    with pytest.raises(SystemExit, match="descriptors"):
        run(folder, tmp_path / "c", "--descriptors", "sift")
    with pytest.raises(SystemExit, match="unknown dataset"):
        cli.main(["precompute", "nowhere-dataset", "--out", str(tmp_path / "c")])


def test_worker_processes_give_the_same_files_as_one_process(folder, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    assert run(folder, one, "--radius", "0.05") == 0
    assert run(folder, two, "--radius", "0.05", "--jobs", "2") == 0
    names = sorted(f.name for f in one.glob("*.npz"))
    assert names == sorted(f.name for f in two.glob("*.npz")) and len(names) == 4
    a, b = cache.read_sample(one / names[1]), cache.read_sample(two / names[1])
    np.testing.assert_allclose(a.descriptors, b.descriptors, rtol=1e-5, atol=1e-7)


def test_spectral_scale_is_recorded_and_a_foreign_gv_range_is_refused(folder, tmp_path):
    area, diam = tmp_path / "area", tmp_path / "diameter"
    assert run(folder, area, "--radius", "0.05", "--descriptors", "gv,hks") == 0
    assert run(folder, diam, "--radius", "0.05", "--descriptors", "gv,hks",
               "--spectral-scale", "diameter") == 0  # fmt: skip
    a = cache.read_sample(sorted(area.glob("*.npz"))[0])
    d = cache.read_sample(sorted(diam.glob("*.npz"))[0])
    assert a.meta["config"]["spectral_scale"] == "area"
    assert d.meta["config"]["spectral_scale"] == "diameter"
    assert not np.allclose(a.evals, d.evals)  # the same shape in other units
    # A test set must take the training cache's units along with its range.
    with pytest.raises(SystemExit, match="--spectral-scale area"):
        run(folder, tmp_path / "test", "--gv-range-from", str(area), "--spectral-scale",
            "diameter")  # fmt: skip
    assert run(folder, tmp_path / "test", "--gv-range-from", str(area)) == 0


def test_the_geometry_vector_has_as_many_dimensions_as_gv_basis(folder, tmp_path):
    out = tmp_path / "gv20"
    assert run(folder, out, "--radius", "0.05", "--descriptors", "gv,hks", "--gv-basis", "20") == 0
    sample = cache.read_sample(sorted(out.glob("*.npz"))[0])
    assert sample.descriptors.shape[1] == 20 + 101
    assert np.count_nonzero(sample.descriptor_names == "gv") == 20
    assert sample.meta["config"]["gv_basis"] == 20
    gv = sample.descriptors[:, sample.descriptor_names == "gv"]
    np.testing.assert_allclose(np.linalg.norm(gv, axis=1), 1.0, rtol=1e-5)  # unit rows
    with pytest.raises(SystemExit, match="gv_basis must be at least 4"):
        run(folder, tmp_path / "c", "--gv-basis", "3")


def test_a_config_recorded_before_spectral_scale_reads_back_as_diameter():
    old = {"descriptors": ["gv", "hks"], "radius": 0.03}
    assert cache.config_from_meta(old).spectral_scale == "diameter"
    assert cache.config_from_meta(old).descriptors == ("gv", "hks")
    assert cache.config_from_meta({**old, "spectral_scale": "area"}).spectral_scale == "area"


def test_workers_get_one_blas_thread_and_the_caller_keeps_its_environment(monkeypatch):
    # `shapecorr experiment` precomputes and then trains in one process: the workers'
    # setting must not stay behind and pin torch to one thread there.
    names = parallel.BLAS_THREAD_VARIABLES
    for name in names:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "2")  # the user's choice, kept for the workers too
    seen = parallel.map_in_processes(2, os.getenv, list(names), "environment")
    assert dict(zip(names, seen, strict=True)) == {
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "2",
    }
    assert "OPENBLAS_NUM_THREADS" not in os.environ and "OMP_NUM_THREADS" not in os.environ
    assert os.environ["MKL_NUM_THREADS"] == "2"


def test_a_cache_of_other_settings_is_refused_and_left_as_it_was(folder, tmp_path):
    out = tmp_path / "cache"
    assert run(folder, out, "--radius", "0.05", "--descriptors", "hks") == 0
    before = sorted(p.name for p in out.glob("*.npz"))
    with pytest.raises(SystemExit, match=r"other settings \(radius 0\.05 there, 0\.04 asked\)"):
        run(folder, out, "--radius", "0.04", "--descriptors", "hks")
    assert sorted(p.name for p in out.glob("*.npz")) == before
    assert cache.CacheDir(out).config().interpolation == "soft"  # --preset thesis


def test_a_shape_whose_operator_is_over_the_budget_fails_naming_a_radius(folder, tmp_path):
    from shapecorr import cache
    from shapecorr.cache.driver import precompute

    config = cache.PrecomputeConfig.preset("thesis", n_eigen=20)
    report = precompute(str(folder), tmp_path / "c", config, max_bytes=1e4)
    assert not report.ok and report.failed
    why = next(iter(report.failed.values()))
    assert "OperatorTooLarge" in why and "radius" in why
    assert precompute(str(folder), tmp_path / "d", config, max_bytes=None).ok
