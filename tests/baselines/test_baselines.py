"""The baselines end to end on a small synthetic cache (CPU), without torch."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import precomputed_cache

pytest.importorskip("sklearn")

from shapecorr import cache  # noqa: E402
from shapecorr.baselines import forest  # noqa: E402
from shapecorr.baselines import runner as baselines  # noqa: E402
from shapecorr.data import datasets  # noqa: E402
from shapecorr.evaluation import metrics, refine, scoring  # noqa: E402
from shapecorr.features import fmaps  # noqa: E402

N_VERTICES = 1000
FMAP = fmaps.FmapConfig(k=20, zoomout_to=50, n_eigen=50)


@pytest.fixture()
def dataset(six_shapes):
    return six_shapes


@pytest.fixture()
def cache_dir(six_shapes_cache):
    return six_shapes_cache


def test_functional_maps_baseline_scores_well(cache_dir, dataset, tmp_path):
    results = baselines.run_baseline(
        "fmap", cache_dir, tmp_path / "fmap", dataset=dataset, fmap_config=FMAP
    )
    ev = results["sqrt_area"]
    assert len(ev.names) == 2
    assert ev.pooled_accuracy > 50 / N_VERTICES  # chance is 1 / N
    assert ev.pooled_mean_error < 0.1
    record = json.loads((tmp_path / "fmap" / "evaluation.json").read_text())
    assert record["baseline"] == "fmap" and record["settings"]["k"] == 20
    assert (tmp_path / "fmap" / "curve_sqrt_area.png").is_file()


def test_forest_baseline_scores_above_chance(cache_dir, tmp_path):
    config = forest.ForestConfig(n_trees=4, min_samples_leaf=2)
    results = baselines.run_baseline(
        "forest", cache_dir, tmp_path / "forest", forest_config=config, n_jobs=1
    )
    assert results["sqrt_area"].pooled_accuracy > 20 / N_VERTICES


def test_forest_trains_on_the_chosen_descriptor_blocks_only(cache_dir, tmp_path, monkeypatch):
    names = cache.read_descriptors(next(cache_dir.glob("*.npz")))[1]
    widths = []
    fit = forest.DescriptorForest.fit

    def recording_fit(self, x, y, ref_vertices):
        widths.append(x.shape[1])
        return fit(self, x, y, ref_vertices)

    monkeypatch.setattr(forest.DescriptorForest, "fit", recording_fit)
    config = forest.ForestConfig(n_trees=2, min_samples_leaf=2)
    out = tmp_path / "forest"
    baselines.run_baseline(
        "forest", cache_dir, out, forest_config=config, n_jobs=1, forest_descriptors=("gv", "hks")
    )
    assert widths == [int(np.isin(names, ["gv", "hks"]).sum())] and widths[0] < len(names)
    record = json.loads((out / "evaluation.json").read_text())
    assert record["settings"]["descriptors"] == ["gv", "hks"]
    with pytest.raises(ValueError, match="no wks descriptors"):
        baselines.run_baseline(
            "forest", cache_dir, out, forest_config=config, forest_descriptors=("gv", "wks")
        )


def test_a_forest_is_not_scored_on_a_cache_precomputed_otherwise(
    cache_dir, dataset, tmp_path, tmp_path_factory
):
    other = precomputed_cache(tmp_path_factory, dataset, spectral_scale="diameter")
    config = forest.ForestConfig(n_trees=2, min_samples_leaf=2)
    with pytest.raises(ValueError, match="another config"):
        baselines.run_baseline(
            "forest", other, tmp_path / "forest", forest_config=config, train_cache=cache_dir
        )


def test_zoomout_refines_noisy_predictions(cache_dir, dataset):
    rng = np.random.default_rng(0)
    noisy = {}
    for path in sorted(cache_dir.glob("*.npz")):
        _, _, labels, meta = cache.read_descriptors(path)
        if meta["split"] == "test":
            p = labels.copy()
            hit = rng.random(len(p)) < 0.3  # 30 % of the vertices sent anywhere
            p[hit] = rng.integers(0, N_VERTICES, hit.sum())
            noisy[meta["name"]] = (p, labels)
    refined = refine.zoomout_predictions(noisy, cache_dir, dataset, k_start=10, k_final=50)
    geo = metrics.ReferenceGeodesics.from_mesh(scoring.reference_mesh(cache_dir))
    before = metrics.evaluate(noisy, geo).pooled_mean_error
    after = metrics.evaluate(refined, geo).pooled_mean_error
    assert after < 0.5 * before, (before, after)


def test_a_dataset_other_than_the_caches_is_refused(cache_dir):
    other = datasets.synthetic(n_shapes=6, n_test=2, n_vertices=1200, seed=5)
    with pytest.raises(ValueError, match="vertices"):
        baselines.fmap_predictions(cache_dir, FMAP, dataset=other)


def test_shapecorr_baseline_forest_runs_without_torch(cache_dir, tmp_path):
    # torch is an optional extra: the baselines and their command must not need it
    code = (
        "import sys\n"
        "class NoTorch:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'torch':\n"
        "            raise ImportError('torch is not installed here')\n"
        "sys.meta_path.insert(0, NoTorch())\n"
        "from shapecorr.cli import main\n"
        f"code = main(['baseline', 'forest', '--cache', {str(cache_dir)!r}, '--out', "
        f"{str(tmp_path / 'forest')!r}, '--trees', '2', '--jobs', '1'])\n"
        "assert 'torch' not in sys.modules\n"
        "sys.exit(code)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "forest" / "evaluation.json").is_file()
