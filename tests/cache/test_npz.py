"""The cache's .npz writer (:mod:`shapecorr.cache.npz`): archives that numpy and zipfile read
back exactly, and sample files of either writer (numpy's ``savez_compressed`` wrote every
cache before 2026-12-22) read by the same verified reader."""

from __future__ import annotations

import dataclasses
import io
import zipfile

import numpy as np

from shapecorr import cache
from shapecorr.cache import format as cache_format
from shapecorr.cache import npz

ARRAYS = {
    "descriptors": np.random.default_rng(0).normal(size=(50, 7)).astype(np.float32),
    "indices": np.arange(1000, dtype=np.uint16) % 37,
    "labels": np.arange(-1, 49, dtype=np.int64),
    "names": np.array(["gv"] * 3 + ["shot"] * 4),
    "meta": np.array('{"a": 1}'),
    "empty": np.zeros((0, 3)),
}


def test_archive_reads_back_exactly_and_passes_zip_checks():
    buf = io.BytesIO()
    npz.savez_deflated(buf, **ARRAYS)
    buf.seek(0)
    with zipfile.ZipFile(buf) as z:
        assert z.testzip() is None  # every member's CRC-32
        assert sorted(z.namelist()) == sorted(f"{k}.npy" for k in ARRAYS)
        assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in z.infolist())
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as back:
        for name, a in ARRAYS.items():
            assert back[name].dtype == a.dtype and back[name].shape == a.shape
            np.testing.assert_array_equal(back[name], a)


def test_same_arrays_give_the_same_bytes():
    a, b = io.BytesIO(), io.BytesIO()
    npz.savez_deflated(a, **ARRAYS)
    npz.savez_deflated(b, **ARRAYS)
    assert a.getvalue() == b.getvalue()


def test_a_sample_file_of_either_writer_reads_verified(tmp_path, monkeypatch):
    import shapecorr_rs as sc
    from conftest import bumpy_ellipsoid

    mesh = sc.Mesh(*bumpy_ellipsoid(2))
    config = cache.PrecomputeConfig(n_eigen=30, radius=0.05)
    arrays = cache.precompute_shape(mesh, np.arange(mesh.n_vertices), config, gv_range=50.0)
    meta = {
        "key": "k",
        "name": "s",
        "n_classes": mesh.n_vertices,
        "config": dataclasses.asdict(config),
        "format": cache.FORMAT_VERSION,
    }
    cache.write_atomic(tmp_path / "new.npz", arrays, meta)
    monkeypatch.setattr(
        cache_format, "savez_deflated", lambda f, **kw: np.savez_compressed(f, **kw)
    )
    cache.write_atomic(tmp_path / "old.npz", arrays, meta)
    new, old = (cache.read_sample(tmp_path / f"{n}.npz") for n in ("new", "old"))
    np.testing.assert_array_equal(new.descriptors, old.descriptors)
    np.testing.assert_array_equal(new.labels, old.labels)
    assert (new.patch != old.patch).nnz == 0 and new.meta == old.meta
