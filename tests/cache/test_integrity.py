"""Cache files are verified when read and repaired by a rerun of precompute (issue 44, items
2, 4 and 7): each test is a reproduction from the issue on a small synthetic cache."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import REPO, bumpy_ellipsoid, precomputed_cache
from shapecorr import cache
from shapecorr.cache import precompute
from shapecorr.data import datasets
from shapecorr.runtime import atomic

SETTINGS = {"n_eigen": 30, "radius": 0.05}


@pytest.fixture(scope="module")
def dataset():
    return datasets.synthetic(n_shapes=3, n_test=1, n_vertices=1000, seed=0)


@pytest.fixture(scope="module")
def made(tmp_path_factory, dataset):
    return precomputed_cache(tmp_path_factory, dataset, **SETTINGS)


@pytest.fixture()
def cache_dir(made, tmp_path):
    """A fresh copy of the precomputed cache, for a test to damage."""
    return Path(shutil.copytree(made, tmp_path / "cache"))


def _config():
    return cache.PrecomputeConfig.preset("thesis", **SETTINGS)  # as precomputed_cache


def _rerun(dataset, cache_dir):
    return precompute.precompute_dataset(dataset, cache_dir, _config(), progress=False)


def _sample(cache_dir, split="test") -> Path:
    return next(p for p, m in cache.CacheDir(cache_dir).metas() if m["split"] == split)


def _members(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _rewrite(path, **changes):
    """The sample file ``path`` written again with members replaced (None: removed)."""
    a = _members(path)
    for k, v in changes.items():
        if v is None:
            a.pop(k)
        else:
            a[k] = v
    np.savez_compressed(path, **a)


def _refused(path, read=cache.read_sample):
    """``read(path)`` raises one CacheFileError on one line naming the file and the command
    that rebuilds the cache; its message."""
    with pytest.raises(cache.CacheFileError) as e:
        read(path)
    message = str(e.value)
    assert isinstance(e.value, ValueError) and "\n" not in message
    assert message.startswith(f"{path}: ") and e.value.path == path
    assert re.search(r"`shapecorr precompute \S+ .*--out \S+`", message), message
    return message


def test_a_truncated_sample_is_named_and_a_rerun_writes_it_again(cache_dir, dataset):
    path = _sample(cache_dir)
    with open(path, "r+b") as f:  # truncate -s 50%
        f.truncate(path.stat().st_size // 2)
    for read in (cache.read_sample, cache.read_meta, cache.read_descriptors, cache.read_patch):
        assert "unreadable" in _refused(path, read)
    with pytest.raises(cache.CacheFileError, match=re.escape(str(path))):
        cache.CacheDir(cache_dir).metas()  # what training, evaluation and the baselines call
    report = _rerun(dataset, cache_dir)
    assert report.ok and report.repaired == [path.name] and len(report.skipped) == 2
    assert "(1 replacing bad files)" in report.summary()
    cache.read_sample(path)


def test_a_flipped_bit_is_named(cache_dir, dataset):
    path = _sample(cache_dir)
    with zipfile.ZipFile(path) as z:  # the middle of the descriptors' compressed bytes
        info = z.getinfo("descriptors.npy")
    data = bytearray(path.read_bytes())
    data[info.header_offset + 100 + info.compress_size // 2] ^= 0x10
    path.write_bytes(bytes(data))
    assert "unreadable" in _refused(path)
    assert _rerun(dataset, cache_dir).repaired == [path.name]


def test_zip_crc_and_the_checks_leave_no_flipped_byte_unnoticed(cache_dir):
    """Why no checksum of our own is stored: a byte flipped anywhere in a sample file (here
    at 200 places spread over it) is either refused as a CacheFileError or changes nothing
    that is read back (a timestamp, a header's padding), never a value."""
    path = _sample(cache_dir)
    good, original = cache.read_sample(path), path.read_bytes()
    noticed = harmless = 0
    for at in np.linspace(0, len(original) - 1, 200).astype(int):
        data = bytearray(original)
        data[at] ^= 0x04
        path.write_bytes(bytes(data))
        try:
            back = cache.read_sample(path)
        except cache.CacheFileError:
            noticed += 1
            continue
        assert back.meta == good.meta, at
        for name in ("descriptors", "descriptor_names", "labels", "evals"):
            np.testing.assert_array_equal(getattr(back, name), getattr(good, name), str(at))
        assert (back.patch != good.patch).nnz == 0, at
        harmless += 1
    assert noticed > 150, (noticed, harmless)


def _crafts(a: dict) -> dict:
    """name → (members to replace or remove, words of the message): damage from the issue
    and from an attacker, each of which verification must name."""
    n = len(a["labels"])
    unsorted = a["patch_indices"].copy()
    starts = np.concatenate([[0], np.cumsum(a["patch_row_nnz"], dtype=np.int64)])
    row = next(r for r in range(len(starts) - 1) if starts[r + 1] - starts[r] >= 2)
    at = slice(starts[row], starts[row] + 2)
    unsorted[at] = unsorted[at][::-1]  # two entries of one row swapped
    row_nnz = a["patch_row_nnz"].copy()
    row_nnz[0] += 1
    nan_data = a["patch_data"].copy()
    nan_data[3] = np.nan
    labels = a["labels"].copy()
    labels[5] = 99_999
    meta = json.loads(str(a["meta"]))
    return {
        "indices 65535": ({"patch_indices": np.full_like(a["patch_indices"], 65535)}, "65535"),
        "member missing": ({"labels": None}, "member labels missing"),
        "labels int32": ({"labels": a["labels"].astype(np.int32)}, "labels is int32"),
        "indices int32": ({"patch_indices": a["patch_indices"].astype(np.int32)}, "int32"),
        "a vertex short": ({"descriptors": a["descriptors"][:-1]}, "descriptors"),
        "row counts": ({"patch_row_nnz": row_nnz}, "entries in all"),
        "NaN weight": ({"patch_data": nan_data}, "patch_data holds nan"),
        "label 99999": ({"labels": labels}, f"label 99999 at vertex 5 is outside [-1, {n})"),
        "patch shape": ({"patch_shape": np.array([n * 80, n + 1])}, "patch_shape"),
        "unsorted": ({"patch_indices": unsorted}, "not sorted"),
        "meta not JSON": ({"meta": np.array("{")}, "meta is not JSON"),
        "name a path": ({"meta": np.array(json.dumps({**meta, "name": "../x"}))}, "file name"),
        "no config": ({"meta": np.array(json.dumps({**meta, "config": 3}))}, "meta config"),
        "meta array": ({"meta": np.zeros(3)}, "meta is float64"),
    }


def test_damaged_and_crafted_samples_are_refused_naming_what_is_wrong(cache_dir):
    path = _sample(cache_dir)
    original = _members(path)
    for name, (changes, words) in _crafts(original).items():
        _rewrite(path, **original)
        _rewrite(path, **changes)
        assert words in _refused(path), name
    path.write_bytes(b"\x93NUMPY")  # a .npy, a pickle or text under a .npz name
    assert "not an .npz archive" in _refused(path)


def test_a_file_that_fails_verification_is_written_again_by_a_rerun(cache_dir, dataset):
    path = _sample(cache_dir, "train")
    good = cache.read_sample(path)
    _rewrite(path, patch_indices=np.full_like(_members(path)["patch_indices"], 65535))
    report = _rerun(dataset, cache_dir)
    assert report.repaired == [path.name] and len(report.skipped) == 2
    np.testing.assert_array_equal(cache.read_sample(path).patch.indices, good.patch.indices)
    meta = json.loads(json.dumps({**good.meta, "key": "0" * 64}))  # valid, another key
    _rewrite(path, meta=np.array(json.dumps(meta)))
    assert _rerun(dataset, cache_dir).repaired == [path.name]


def test_training_refuses_a_damaged_cache_in_one_line(cache_dir):
    torch = pytest.importorskip("torch")  # noqa: F841
    from shapecorr.training import loop

    path = _sample(cache_dir, "train")
    _rewrite(path, labels=None)
    with pytest.raises(cache.CacheFileError, match="member labels missing"):
        loop.load_shapes(cache_dir, ("gv", "hks", "shot"), "cpu", operators_on_disk=True)


CRASH = """
import sys
from shapecorr.nn import network
from shapecorr.training import loop
from shapecorr.evaluation import predict
cache_dir, run, out = sys.argv[1:]
if run == "train":
    net = network.NetworkConfig(descriptors=("gv", "hks", "shot"), gc_widths=(8,))
    loop.train(cache_dir, out, net, network.TrainConfig(epochs=1), progress=False)
else:
    predict.evaluate_model(run, cache_dir, out)
"""


def test_crafted_indices_stop_train_and_evaluate_with_an_error_not_a_crash(cache_dir, tmp_path):
    """Issue 44's segfault: ``patch_indices[:] = 65535`` in one file took the interpreter
    down (exit -11) in train and evaluate, torch's CSR being built unchecked. Run in a
    subprocess so that a regression cannot take pytest down."""
    torch = pytest.importorskip("torch")  # noqa: F841
    from shapecorr.nn import network
    from shapecorr.training import loop

    net = network.NetworkConfig(descriptors=("gv", "hks", "shot"), gc_widths=(8,))
    loop.train(cache_dir, tmp_path / "run", net, network.TrainConfig(epochs=1), progress=False)
    path = _sample(cache_dir)
    _rewrite(path, patch_indices=np.full_like(_members(path)["patch_indices"], 65535))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "python"), *sys.path])}
    for run in ("train", str(tmp_path / "run" / "model.pt")):
        done = subprocess.run(
            [sys.executable, "-c", CRASH, str(cache_dir), run, str(tmp_path / "out")],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        last = done.stderr.strip().splitlines()[-1] if done.stderr.strip() else ""
        assert done.returncode == 1, (run, done.returncode, done.stderr[-2000:])
        assert last.startswith(f"shapecorr.cache.format.CacheFileError: {path}: "), last
        assert "patch_indices holds 65535, outside [0, 1000)" in last


def test_a_corrupt_spectrum_and_gv_range_are_repaired_by_a_rerun(cache_dir, dataset, capsys):
    record = cache_dir / "gv_range.json"
    lam = json.loads(record.read_text())["lambda_max"]
    spectrum = sorted((cache_dir / "spectra").glob("*.npz"))[0]
    kept = _members(spectrum)
    with open(spectrum, "r+b") as f:
        f.truncate(spectrum.stat().st_size // 2)
    record.write_text('{"ident": {"dataset"')
    with pytest.raises(cache.CacheFileError, match=re.escape(str(record))):
        precompute.read_gv_range(cache_dir)  # another cache's range: named, not repaired
    report = _rerun(dataset, cache_dir)
    err = capsys.readouterr().err
    assert f"{record}: unreadable" in err and "fitting the range again" in err
    assert f"{spectrum}: unreadable" in err and "solving it again" in err
    assert report.ok and len(report.skipped) == 3  # the same range, so the same files
    assert precompute.read_gv_range(cache_dir) == lam
    again = precompute.read_kept_spectrum(spectrum, len(kept["phi2"]))
    np.testing.assert_allclose(again.evals, kept["evals"], rtol=1e-6, atol=1e-9)
    # a spectrum of the wrong size for its mesh (crafted) is solved again too
    np.savez(spectrum, evals=kept["evals"], phi2=kept["phi2"][:-1])
    record.write_text(json.dumps({"lambda_max": -1.0}))
    assert _rerun(dataset, cache_dir).ok
    assert "phi2 is float32 of shape" in capsys.readouterr().err
    assert precompute.read_gv_range(cache_dir) == lam


def test_a_corrupt_reference_is_named_and_written_again(cache_dir, dataset, capsys):
    path = cache_dir / "reference" / "mesh.npz"
    v, f = cache.read_reference(cache_dir)
    np.savez(path, vertices=v, faces=np.full_like(f, len(v)))
    with pytest.raises(cache.CacheFileError, match="faces index vertices outside"):
        cache.read_reference(cache_dir)
    assert _rerun(dataset, cache_dir).ok
    assert "writing it again" in capsys.readouterr().err
    np.testing.assert_array_equal(cache.read_reference(cache_dir)[1], f)


def test_temporaries_name_their_writer(tmp_path):
    seen = []
    atomic.atomic_write(tmp_path / "a.npz", lambda f: seen.extend(os.listdir(tmp_path)))
    host, pid = atomic._HOST, os.getpid()
    assert re.fullmatch(rf"\.a\.npz\.{host}\.{pid}\.[a-z0-9_]{{8}}\.tmp", seen[0]), seen


def test_stale_temporaries_are_removed_and_a_live_writers_kept(cache_dir, dataset, capsys):
    """What a kill -9 between writing and renaming leaves is removed by the next precompute;
    a temporary of a live process (a sibling worker of ``--jobs 2``) is kept, and so is a
    recent one of another machine sharing the folder."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        host = atomic._HOST
        day = 2 * atomic.FOREIGN_TEMPORARY_AGE_S
        made = {
            f".x-1.npz.{host}.{dead.pid}.abcd1234.tmp": ("gone", 0),
            f".x-2.npz.{host}.{live.pid}.abcd1234.tmp": ("kept", 0),
            f".x-3.npz.{host}.{os.getpid()}.abcd1234.tmp": ("kept", 0),
            ".x-4.npz.other-host.1.abcd1234.tmp": ("kept", 0),
            ".x-5.npz.other-host.1.abcd1234.tmp": ("gone", day),
            ".x-6.npz.abcd1234.tmp": ("kept", 0),  # named before they carried the writer
            ".x-7.npz.abcd1234.tmp": ("gone", day),
            "spectra/.s.npz.abcd1234.tmp": ("gone", day),
            f"spectra/.s.npz.{host}.{dead.pid}.abcd1234.tmp": ("gone", 0),
            ".not-ours.tmp": ("kept", day),
        }
        for name, (_, age) in made.items():
            p = cache_dir / name
            p.write_bytes(b"partial")
            os.utime(p, (time.time() - age, time.time() - age))
        assert _rerun(dataset, cache_dir).ok
        err = capsys.readouterr().err
        for name, (fate, _) in made.items():
            assert (cache_dir / name).exists() == (fate == "kept"), name
            assert (f"removed {cache_dir / name}" in err) == (fate == "gone"), name
    finally:
        live.kill()
        live.wait()


def test_out_of_range_labels_are_refused_at_precompute(tmp_path):
    """A folder label of 99 999 for a reference of a few hundred vertices: today precompute
    exits 0 and training fails with an IndexError; now the shape fails, named, with the bad
    value and the valid range, and the others are written."""
    d = tmp_path / "meshes"
    d.mkdir()
    v, f = bumpy_ellipsoid(3)
    for i in range(2):
        trimesh.Trimesh(v, f, process=False).export(d / f"shape{i}.ply")
        labels = np.arange(len(v))
        labels[7] = 99_999 if i == 1 else labels[7]
        np.savetxt(d / f"shape{i}.labels.txt", labels, fmt="%d")
    report = precompute.precompute_dataset(
        datasets.folder(d), tmp_path / "cache", _config(), progress=False
    )
    assert list(report.failed) == ["shape1"] and len(report.written) == 1
    assert (
        f"{d / 'shape1.ply'}: label 99999 at vertex 7 is outside [-1, {len(v)})"
        in (report.failed["shape1"])
    )


def test_the_precompute_command_repairs_a_truncated_sample_too(cache_dir, dataset, tmp_path):
    # through the driver that `shapecorr precompute` runs, which first reads the folder's
    # settings: an unreadable file there must not stop the repair
    from shapecorr.cache.driver import precompute
    from shapecorr.data.export import export_dataset

    meshes = tmp_path / "meshes"
    export_dataset(dataset, meshes)
    made = precompute(str(meshes), tmp_path / "c", _config())
    assert made.ok
    path = sorted((tmp_path / "c").glob("*.npz"))[0]
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 2)
    report = precompute(str(meshes), tmp_path / "c", _config())
    assert report.ok and report.repaired == [path.name]
    cache.read_sample(path)  # whole again
