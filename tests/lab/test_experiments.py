"""The experiments and the report end to end on a small synthetic cache (CPU)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("sklearn")

from shapecorr.baselines import runner as baselines  # noqa: E402
from shapecorr.features import fmaps  # noqa: E402
from shapecorr.lab import experiments, report  # noqa: E402
from shapecorr.runtime import atomic  # noqa: E402

N_VERTICES = 1000
#: The meta fields every cache file's reader verifies, for the stand-in files a test writes.
FAKE = {"name": "a", "key": "0", "n_classes": 10, "format": 4}
FMAP = fmaps.FmapConfig(k=20, zoomout_to=50, n_eigen=50)


@pytest.fixture()
def dataset(six_shapes):
    return six_shapes


@pytest.fixture()
def cache_dir(six_shapes_cache):
    return six_shapes_cache


def test_experiment_rows_and_report(cache_dir, dataset, tmp_path, monkeypatch):
    # every table but 4.4 lists its rows; rows that show another's record run it once
    ids = [e.id for e in experiments.select("4.2")]
    assert ids[0] == "t4.1-full" and "t4.2-full" not in ids
    with pytest.raises(KeyError):
        experiments.select("4.9")
    cmds = experiments.commands(experiments.select("remesh-forest")[0])
    assert cmds[-1][-2:] == ["--train-cache", "cache/faust"]

    # record a functional-map run made by hand (on this cache, linked where the experiment
    # expects FAUST's) and report it
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cache").mkdir()
    (tmp_path / "cache" / "faust").symlink_to(cache_dir)
    by_hand = "shapecorr baseline fmap --cache cache/faust --out runs/t4.1-fmap"
    baselines.run_baseline(
        "fmap", "cache/faust", "runs/t4.1-fmap", dataset=dataset, fmap_config=FMAP, command=by_hand
    )
    exp = experiments.select("t4.1-fmap")[0]
    shutil.copytree("runs/t4.1-fmap", "runs/t4.1-forest")
    with pytest.raises(ValueError, match="not forest"):  # another method's record is refused
        experiments.run(experiments.select("t4.1-forest")[0], "docs/results", execute=False)
    dest = experiments.run(exp, "docs/results", execute=False)
    run = json.loads((dest / "run.json").read_text())
    assert run["recorded_after_the_run"] and run["commands"] == [by_hand]
    assert run["machine"]["cores"] >= 1 and run["seconds"] > 0
    text = report.write("docs/results")
    row = next(line for line in text.splitlines() if line.startswith("| Functional map"))
    ours = json.loads((dest / "evaluation.json").read_text())["sqrt_area"]["pooled"]["accuracy"]
    assert f"| 31.23 | {100 * ours:.2f} |" in row
    assert "not run yet" in next(
        line for line in text.splitlines() if line.startswith("| Random forest")
    )
    assert (tmp_path / "docs" / "results.md").read_text() == text
    shutil.rmtree(tmp_path / "runs")
    with pytest.raises(FileNotFoundError):
        experiments.run(exp, "docs/results", execute=False)


def test_the_thesis_protocol_plans_every_test_set_and_seed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no caches here: each test set is precomputed once
    forest_rows = experiments.select("t4.5-forest-x5")[0]
    cmds = experiments.commands(forest_rows)
    pre = [c for c in cmds if c[0] == "precompute"]
    assert [c[1] for c in pre] == ["tosca_mixed_7k"] + [f"tosca_mixed_7k_t{k}" for k in range(2, 6)]
    runs = [c for c in cmds if c[0] == "baseline"]
    assert len(runs) == 15
    assert runs[0][runs[0].index("--out") + 1] == "runs/t4.5-forest-x5/t1-r1"
    assert "--seed" not in runs[0] and runs[2][-2:] == ["--seed", "2"]
    assert runs[14][runs[14].index("--cache") + 1] == "cache/tosca_mixed_7k_t5"
    network_rows = experiments.select("t4.5-full-x5")[0]
    trains = [c for c in experiments.commands(network_rows, epochs=20) if c[0] == "train"]
    assert len(trains) == 15
    assert trains[0][trains[0].index("--out") + 1] == "runs/tosca_mixed_7k-tosca"  # t4.5-full's
    second = trains[1]
    assert second[second.index("--out") + 1] == "runs/tosca_mixed_7k-tosca-seed1"
    assert second[second.index("--seed") + 1] == "1" and second[-2:] == ["--epochs", "20"]
    assert len(experiments.commands(experiments.select("t4.5-fmap-x5")[0])) == 10
    with pytest.raises(ValueError, match="no seed"):
        experiments.Experiment("x", "4.5", "r", "fmap", None, dataset="tosca_mixed_7k", repeats=3)
    with pytest.raises(ValueError, match="one test set"):
        experiments.commands(experiments.Experiment("x", "4.1", "r", "forest", None, test_sets=2))


def test_a_repeated_row_records_the_mean_of_its_runs(cache_dir, tmp_path, monkeypatch):
    # 2 test sets × 2 seeds of a small forest, every test set's cache the synthetic one
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cache").mkdir()
    for name in ("tosca_mixed_7k", "tosca_mixed_7k_t2"):
        (tmp_path / "cache" / name).symlink_to(cache_dir)
    exp = experiments.Experiment(
        "t4.5-forest-x2",
        "4.5",
        "Random forest, repeated",
        "forest",
        17.29,
        dataset="tosca_mixed_7k",
        options={"trees": 2, "jobs": 1},
        test_sets=2,
        repeats=2,
    )
    monkeypatch.setattr(experiments, "EXPERIMENTS", (exp,))
    dest = experiments.run(exp, "docs/results")
    scored = json.loads((dest / "evaluation.json").read_text())
    runs = scored["protocol"]["runs"]
    assert [(r["test_set"], r["repeat"]) for r in runs] == [(1, 1), (1, 2), (2, 1), (2, 2)]
    for r in runs:  # each run's own scores, as its own evaluation has them
        own = json.loads(
            (
                tmp_path / "runs" / exp.id / f"t{r['test_set']}-r{r['repeat']}" / "evaluation.json"
            ).read_text()
        )
        assert r["accuracy"] == own["sqrt_area"]["pooled"]["accuracy"]
        assert r["command"] == own["command"]
    accuracies = [r["accuracy"] for r in runs]
    assert len(set(accuracies)) > 1  # the seeds draw different forests
    assert scored["protocol"]["mean_accuracy"] == pytest.approx(np.mean(accuracies))
    assert len(scored["sqrt_area"]["shapes"]) == 4 * 2
    assert scored["sqrt_area"]["shapes"][2]["name"].startswith("t1-r2/")
    record = json.loads((dest / "run.json").read_text())
    assert len(record["commands"]) == 4 and "--seed 1 " in record["commands"][1]
    assert (dest / "runs.csv").read_text().count("\n") == 1 + 4
    result = report.load_result(dest)
    assert result.accuracy == pytest.approx(100 * np.mean(accuracies))
    text = report.write("docs/results")
    row = next(line for line in text.splitlines() if line.startswith("| Random forest, repeated"))
    assert f"| {result.accuracy:.2f} |" in row and "mean of 4 runs (2 test sets × 2 seeds)" in row


def test_an_experiment_with_another_patch_radius_has_its_own_cache_and_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no cache here: the commands start with the precompute
    exp = experiments.Experiment("x", "4.1", "r", "train", None, config="full", radius=0.03)
    pre, train, evaluate = experiments.commands(exp, epochs=2)
    assert (
        pre
        == "precompute faust --out cache/faust_r3 --jobs 2 --preset thesis --radius 0.03".split()
    )
    assert train[train.index("--cache") + 1] == "cache/faust_r3"
    assert train[train.index("--out") + 1] == "runs/faust_r3-full"
    assert evaluate[evaluate.index("--model") + 1] == "runs/faust_r3-full/model.pt"
    remeshed = experiments.Experiment(
        "y", "remesh", "r", "train", None, config="full", test_dataset="faust_5k", radius=0.03
    )
    pre_test = experiments.commands(remeshed)[1]
    assert (
        pre_test
        == (
            "precompute faust_5k --out cache/faust_5k_r3 --jobs 2 --preset thesis --radius 0.03 "
            "--gv-range-from cache/faust_r3"
        ).split()
    )
    # A filled training cache passes its spectral scale on to the test set's precompute.
    train_cache = tmp_path / "cache" / "faust_r3"
    train_cache.mkdir(parents=True)
    meta = {**FAKE, "config": {"descriptors": ["gv", "hks"]}}  # from before spectral_scale
    atomic.write_atomic_arrays(train_cache / "a-0.npz", {"meta": np.array(json.dumps(meta))})
    pre_test = experiments.commands(remeshed)[0]
    assert pre_test[-4:] == ["--gv-range-from", "cache/faust_r3", "--spectral-scale", "diameter"]
    default = experiments.commands(experiments.select("t4.1-full")[0])
    assert default[0][:4] == ["precompute", "faust", "--out", "cache/faust"]
    assert "--radius" not in default[0]
    # Likewise a geometry vector of other width: a cache of its own, the flag passed on.
    wide = experiments.Experiment("z", "4.5", "r", "forest", None, dataset="tosca", gv_basis=50)
    assert experiments.commands(wide)[0] == (
        "precompute tosca --out cache/tosca_gv50 --jobs 2 --preset thesis --gv-basis 50".split()
    )


def test_a_shortened_ablation_is_set_beside_the_complete_model_after_as_many_epochs(tmp_path):
    def record(exp_id, accuracies):
        (tmp_path / exp_id).mkdir()
        log = [{"epoch": e, "test_accuracy": a} for e, a in enumerate(accuracies, 1)]
        atomic.write_atomic_csv(tmp_path / exp_id / "metrics.csv", log)

    record("t4.1-full", [0.30, 0.40, 0.45])
    record("t4.1-full-toolbox-r2", [0.50, 0.60, 0.65])
    no_md = experiments.select("t4.2-no-md")[0]

    def result(epochs):
        return report.Result(35.0, 80.0, 0.1, None, {"epochs_run": epochs}, "area")

    note = report._complete_model_at_same_epochs(no_md, result(2), tmp_path)
    assert "after the same 2 epochs the complete model on the same operator (t4.1-full)" in note
    assert "had 40.00 %" in note and "-5.00 points" in note
    # An ablation on another operator is set beside the complete model on that operator.
    no_md_r2 = experiments.select("t4.2-no-md-toolbox-r2")[0]
    assert experiments.complete_model(no_md_r2).id == "t4.1-full-toolbox-r2"
    note = report._complete_model_at_same_epochs(no_md_r2, result(2), tmp_path)
    assert "(t4.1-full-toolbox-r2) had 60.00 %" in note and "-25.00 points" in note
    # Not for a row trained as long as the complete model's log, nor for the complete model.
    assert report._complete_model_at_same_epochs(no_md, result(3), tmp_path) == ""
    complete = experiments.select("t4.1-full")[0]
    assert report._complete_model_at_same_epochs(complete, result(2), tmp_path) == ""
    # Nor before the complete model on that operator is recorded, nor where none is listed.
    assert report._complete_model_log(tmp_path / "none") is None
    assert report._complete_model_at_same_epochs(no_md, result(2), tmp_path / "none") == ""
    gv50 = experiments.Experiment("z", "4.3", "r", "train", None, "gc1", gv_basis=50)
    assert experiments.complete_model(gv50) is None
    assert report._complete_model_at_same_epochs(gv50, result(2), tmp_path) == ""


def test_a_thesis_row_refuses_a_cache_filled_with_the_default_operator(tmp_path, monkeypatch):
    # `shapecorr precompute faust --out cache/faust` (the best preset) where t4.1-full, a
    # thesis row, keeps its soft operator: planning the row stops rather than train on it
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cache" / "faust").mkdir(parents=True)
    meta = {**FAKE, "config": {"descriptors": ["gv", "hks", "shot"], "interpolation": "toolbox"}}
    atomic.write_atomic_arrays(
        tmp_path / "cache" / "faust" / "a-0.npz", {"meta": np.array(json.dumps(meta))}
    )
    with pytest.raises(ValueError, match="toolbox patch operator, t4.1-full needs the soft"):
        experiments.commands(experiments.select("t4.1-full")[0])
    best = experiments.select("default-synthetic")[0]
    assert experiments.commands(best)[0][:4] == [
        "precompute",
        "synthetic",
        "--out",
        "cache/synthetic_best",
    ]
