"""Per-shape precompute and the atomic, keyed cache."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import threading
import time

import numpy as np
import pytest

import shapecorr_rs as sc
from conftest import bumpy_ellipsoid
from shapecorr import cache
from shapecorr.cache import format as cache_format

CONFIG = cache.PrecomputeConfig.preset("thesis", n_eigen=30, radius=0.05)


@pytest.fixture(scope="module")
def shape():
    v, f = bumpy_ellipsoid(3)
    return v, f, sc.Mesh(v, f)


@pytest.fixture(scope="module")
def meta(shape):
    """The meta fields a reader verifies (precompute writes more)."""
    config = dataclasses.asdict(CONFIG)
    return {
        "key": "abc",
        "name": "s",
        "n_classes": shape[2].n_vertices,
        "format": 4,
        "config": config,
    }


@pytest.fixture(scope="module")
def arrays(shape):
    _, _, mesh = shape
    return cache.precompute_shape(mesh, np.arange(mesh.n_vertices), CONFIG, gv_range=50.0)


def test_thesis_input_is_795_dimensional(arrays, shape):
    n = shape[2].n_vertices
    assert arrays["descriptors"].shape == (n, 150 + 101 + 544)
    assert arrays["descriptors"].dtype == np.float32 and np.isfinite(arrays["descriptors"]).all()
    names = arrays["descriptor_names"]
    assert [(k, int(np.sum(names == k))) for k in ["gv", "hks", "shot"]] == [
        ("gv", 150),
        ("hks", 101),
        ("shot", 544),
    ]
    assert tuple(arrays["patch_shape"]) == (n * 80, n)


def test_cache_round_trip(tmp_path, arrays, meta):
    path = tmp_path / "s.npz"
    cache.write_atomic(path, arrays, meta)
    back = cache.read_sample(path)
    np.testing.assert_array_equal(back.descriptors, arrays["descriptors"])
    np.testing.assert_array_equal(back.labels, arrays["labels"])
    np.testing.assert_array_equal(back.patch.indptr, arrays["patch_indptr"])
    np.testing.assert_allclose(back.patch.sum(axis=1), 1.0, atol=1e-5)
    assert back.meta == json.loads(json.dumps(meta))
    torch = pytest.importorskip("torch")
    x, patch, y = back.to_torch()
    assert x.shape[0] == y.shape[0] and patch.layout == torch.sparse_csr


def test_no_two_threads_read_cache_files_at_once(tmp_path, arrays, meta, monkeypatch):
    """The trainer reads patch operators in a thread beside the main thread. np.load parses
    the header of each member with ast.literal_eval, which CPython before 3.11.8 cannot run in
    two threads at once (gh-106905: a SystemError in one of them), so the cache's readers take
    turns: here each holds the file open for 50 ms, and no two files are open together."""
    path = tmp_path / "s.npz"
    cache.write_atomic(path, arrays, meta)
    load, counting = np.load, threading.Lock()
    open_now, most = [0], [0]

    @contextlib.contextmanager
    def slow_load(*args, **kwargs):
        with counting:
            open_now[0] += 1
            most[0] = max(most[0], open_now[0])
        try:
            time.sleep(0.05)  # time for the other threads to arrive
            with load(*args, **kwargs) as z:
                yield z
        finally:
            with counting:
                open_now[0] -= 1

    monkeypatch.setattr(np, "load", slow_load)
    readers = [cache.read_patch, cache.read_meta, cache.read_descriptors, cache.read_sample]
    results = [None] * len(readers)

    def read(i):
        results[i] = readers[i](path)

    threads = [threading.Thread(target=read, args=(i,)) for i in range(len(readers))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert most[0] == 1
    patch, patch_meta = results[0]
    assert patch_meta == results[1] == json.loads(json.dumps(meta))
    np.testing.assert_array_equal(patch.indptr, arrays["patch_indptr"])
    np.testing.assert_array_equal(results[2][0], arrays["descriptors"])
    np.testing.assert_array_equal(results[3].labels, arrays["labels"])


def test_an_interrupted_write_leaves_no_file(tmp_path, arrays, monkeypatch):
    path = tmp_path / "s.npz"

    def boom(f, **kw):
        f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(cache_format, "savez_deflated", boom)
    with pytest.raises(KeyboardInterrupt):
        cache.write_atomic(path, arrays, {})
    assert list(tmp_path.iterdir()) == []


def test_key_changes_with_mesh_config_and_range(shape):
    v, f, _ = shape
    k = cache.cache_key(v, f, CONFIG, 50.0)
    assert k == cache.cache_key(v.copy(), f.copy(), CONFIG, 50.0)
    moved = v.copy()
    moved[0, 0] += 1e-9
    assert k != cache.cache_key(moved, f, CONFIG, 50.0)
    assert k != cache.cache_key(v, f, dataclasses.replace(CONFIG, n_eigen=31), 50.0)
    assert k != cache.cache_key(v, f, CONFIG, 51.0)


def test_bad_requests_are_refused(shape):
    _, _, mesh = shape
    with pytest.raises(ValueError, match="descriptors"):
        cache.PrecomputeConfig(descriptors=("gv", "sift"))
    with pytest.raises(ValueError, match="gv_range"):
        cache.precompute_shape(mesh, np.arange(mesh.n_vertices), CONFIG)
    with pytest.raises(ValueError, match="labels"):
        cache.precompute_shape(mesh, np.arange(3), CONFIG, gv_range=1.0)


@pytest.mark.parametrize("scale", ["area", "diameter"])
def test_samples_are_scale_invariant(shape, arrays, scale):
    """A copy scaled by 3 (and moved) gives the same cached descriptors and patch operator:
    spectra are taken at unit area (or unit geodesic diameter) and every radius is relative
    to the diameter."""
    v, f, mesh = shape
    config = dataclasses.replace(CONFIG, spectral_scale=scale)
    if scale != CONFIG.spectral_scale:
        arrays = cache.precompute_shape(mesh, np.arange(mesh.n_vertices), config, gv_range=50.0)
    big = sc.Mesh(3.0 * v + np.array([1.0, -2.0, 0.5]), f)
    other = cache.precompute_shape(big, np.arange(mesh.n_vertices), config, gv_range=50.0)
    np.testing.assert_allclose(other["evals"], arrays["evals"], rtol=1e-6, atol=1e-9)
    for block in ["gv", "hks", "shot"]:
        cols = arrays["descriptor_names"] == block
        a, b = arrays["descriptors"][:, cols], other["descriptors"][:, cols]
        np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-4 * np.abs(a).max(), err_msg=block)
    np.testing.assert_array_equal(other["patch_indices"], arrays["patch_indices"])
    np.testing.assert_allclose(other["patch_data"], arrays["patch_data"], atol=1e-5)


def test_the_defaults_are_the_best_preset_and_the_thesis_is_one_preset_away():
    assert cache.PrecomputeConfig() == cache.PrecomputeConfig.preset("best")
    best = cache.PrecomputeConfig()
    assert (best.interpolation, best.radius) == ("toolbox", 0.02)
    thesis = cache.PrecomputeConfig.preset("thesis")
    assert (thesis.interpolation, thesis.radius, thesis.gv_basis) == ("soft", 0.01, 150)
    # Given settings override the preset's; None leaves the preset's (an unset CLI flag).
    assert cache.PrecomputeConfig.preset("thesis", radius=0.03).radius == 0.03
    assert cache.PrecomputeConfig.preset("thesis", radius=None).radius == 0.01
    assert cache.PrecomputeConfig.preset("best", interpolation="soft").radius == 0.02
    with pytest.raises(ValueError, match="unknown precompute preset 'fast'"):
        cache.PrecomputeConfig.preset("fast")


def test_a_record_without_interpolation_reads_back_as_the_soft_operator_of_its_time():
    assert cache.config_from_meta({"radius": 0.01}).interpolation == "soft"
    assert cache.config_from_meta({"interpolation": "toolbox"}).interpolation == "toolbox"


def test_shot_alone_solves_no_eigenproblem(shape, monkeypatch):
    from shapecorr.features import spectral

    def refuse(*args, **kwargs):
        raise AssertionError("an eigenproblem was solved for SHOT alone")

    monkeypatch.setattr(spectral, "laplace_beltrami", refuse)
    v, f, mesh = shape
    config = dataclasses.replace(CONFIG, descriptors=("shot",))
    arrays = cache.precompute_shape(mesh, np.arange(len(v)), config)
    assert arrays["descriptors"].shape == (len(v), 544) and arrays["evals"].shape == (0,)
