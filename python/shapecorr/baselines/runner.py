"""The thesis's non-learned and classical baselines run on a precompute cache, scored the
same way as the network (:func:`shapecorr.evaluation.scoring.write_evaluation`):

- ``fmap``: functional maps + ICP + ZoomOut from each shape into the reference
  (:mod:`shapecorr.features.fmaps`), on the cached HKS + SHOT of each shape;
- ``forest``: a random forest on the cached per-vertex descriptors of the training shapes
  (:mod:`shapecorr.baselines.forest`);
- ``blended``: blended intrinsic maps from each shape into the reference
  (:mod:`shapecorr.baselines.blended`), from the meshes alone.

All read labels and the reference from the cache; the functional and blended maps also need
each shape's mesh, which comes from the dataset the cache was precomputed from.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from shapecorr import cache
from shapecorr.baselines import blended, forest
from shapecorr.cache.reader import CacheDir
from shapecorr.evaluation import metrics
from shapecorr.evaluation.scoring import write_evaluation
from shapecorr.features import fmaps


def _reference_descriptors(cache_dir, shapes, blocks: tuple[str, ...]) -> np.ndarray:
    """The reference shape's cached descriptor columns of ``blocks`` (in the cache's column
    order, as every shape's); computed with the cache's settings when the reference is not
    one of the cached shapes (FAUST_5k)."""
    meta = shapes[0][4]
    for path, m in CacheDir(cache_dir).metas():
        if m.get("name") == meta.get("reference"):
            d, names, _, _ = cache.read_descriptors(path)
            return d[:, np.isin(names, blocks)]
    import shapecorr_rs as sc

    ordered = [b for b in meta["config"]["descriptors"] if b in blocks]
    config = replace(cache.config_from_meta(meta["config"]), descriptors=ordered)
    d, _, _ = cache.shape_descriptors(sc.Mesh(*cache.read_reference(cache_dir)), config)
    return d


def fmap_predictions(
    cache_dir,
    config: fmaps.FmapConfig,
    split: str | None = "test",
    dataset=None,
    descriptors: tuple[str, ...] = ("hks", "shot"),
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name → (point map into the reference, labels) by functional maps on the cached
    ``descriptors`` of each shape and of the reference.

    The default HKS + SHOT: HKS (like WKS) is blind to the left–right symmetry of a body,
    so on FAUST half the maps came out mirrored; SHOT's local frames tell the sides apart
    (``docs/baselines.md``). The geometry vector is left out: it is unstable between
    shapes and made the maps worse.
    """
    shapes = [s for s in CacheDir(cache_dir).descriptors(split) if (s[3] >= 0).any()]
    blocks = tuple(descriptors)
    for _, _, names, _, meta in shapes:
        if not np.isin(blocks, names).all():
            raise ValueError(f"{meta['name']} lacks some of the descriptors {blocks}")
    meshes = CacheDir(cache_dir).meshes({s[4]["name"]: len(s[3]) for s in shapes}, dataset)
    target = fmaps.Basis.from_arrays(*cache.read_reference(cache_dir), config.n_eigen)
    desc_t = _reference_descriptors(cache_dir, shapes, blocks).astype(np.float64)
    out = {}
    for _, d, names, labels, meta in tqdm(shapes, desc="functional maps", unit="shape"):
        source = fmaps.Basis.from_arrays(*meshes[meta["name"]], config.n_eigen)
        desc_s = d[:, np.isin(names, blocks)].astype(np.float64)
        out[meta["name"]] = (fmaps.match(source, target, desc_s, desc_t, config), labels)
    return out


def blended_predictions(
    cache_dir,
    config: blended.BlendedConfig,
    split: str | None = "test",
    dataset=None,
    threads: int | None = 1,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name → (point map into the reference, labels) by blended intrinsic maps from each
    shape's mesh into the reference mesh; the blending uses the reference's all-pairs
    geodesics, cached under ``CACHE/geodesics`` (the same file the evaluation reads)."""
    labels = {
        s[4]["name"]: s[3] for s in CacheDir(cache_dir).descriptors(split) if (s[3] >= 0).any()
    }
    meshes = CacheDir(cache_dir).meshes({n: len(lab) for n, lab in labels.items()}, dataset)
    import shapecorr_rs as sc

    ref_v, ref_f = cache.read_reference(cache_dir)
    geodesics = metrics.ReferenceGeodesics.from_mesh(
        sc.Mesh(ref_v, ref_f), Path(cache_dir) / "geodesics"
    )
    if not geodesics.all_pairs:
        raise ValueError(f"{geodesics.path} does not hold all pairs of reference geodesics")
    target = blended.FlatShape.from_arrays(ref_v, ref_f, config.n_samples, threads=threads)
    out = {}
    for name, lab in tqdm(labels.items(), desc="blended maps", unit="shape"):
        source = blended.FlatShape.from_arrays(*meshes[name], config.n_samples, threads=threads)
        out[name] = (blended.blended_map(source, target, geodesics.distances, config), lab)
    return out


def forest_predictions(
    cache_dir,
    config: forest.ForestConfig,
    split: str | None = "test",
    descriptors: tuple[str, ...] | None = None,
    n_jobs: int | None = None,
    train_cache=None,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name → (predicted reference vertex, labels) by a forest trained on the ``train``
    shapes of ``train_cache`` (default: ``cache_dir``) on the cached ``descriptors``
    (default: all of them), scored on the ``split`` shapes of ``cache_dir``."""
    train = CacheDir(train_cache or cache_dir).descriptors("train")
    if train_cache is not None:
        _check_same_setup(train_cache, cache_dir, train[0][4], CacheDir(cache_dir).metas()[0][1])
    names = train[0][2]
    missing = sorted(set(descriptors or ()) - set(names.tolist()))
    if missing:
        raise ValueError(
            f"the cache has no {', '.join(missing)} descriptors (it has "
            f"{', '.join(dict.fromkeys(names.tolist()))})"
        )
    cols = np.ones(len(names), bool) if descriptors is None else np.isin(names, descriptors)
    x = np.concatenate([s[1][:, cols] for s in train])
    y = np.concatenate([s[3] for s in train])
    ref_vertices, _ = cache.read_reference(cache_dir)
    model = forest.DescriptorForest(config, n_jobs=n_jobs).fit(x, y, ref_vertices)
    del x, y
    out = {}
    for _, d, shape_names, labels, meta in CacheDir(cache_dir).descriptors(split):
        if not np.array_equal(shape_names, names):
            raise ValueError(f"{meta['name']} has other descriptors than the training shapes")
        if (labels >= 0).any():
            out[meta["name"]] = (model.predict(d[:, cols]), labels)
    return out


def _check_same_setup(train_cache, cache_dir, train_meta: dict, test_meta: dict) -> None:
    """A forest trained on one cache and scored on another needs the same reference shape,
    descriptor settings and geometry-vector range in both."""
    a, b = cache.read_reference(train_cache), cache.read_reference(cache_dir)
    same_ref = (
        a[0].shape == b[0].shape and np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    )
    if not same_ref:
        raise ValueError(f"{train_cache} and {cache_dir} have different reference shapes")
    key = cache.setup_difference(train_meta, test_meta, keys=("gv_range", "n_classes"))
    if key is not None:
        raise ValueError(
            f"{train_cache} and {cache_dir} were precomputed with another {key} "
            f"({train_meta.get(key)} vs {test_meta.get(key)}); use --gv-range-from and the "
            f"same descriptors, radius and --spectral-scale"
        )


def run_baseline(
    method: str,
    cache_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    split: str | None = "test",
    dataset=None,
    n_jobs: int | None = None,
    fmap_config: fmaps.FmapConfig | None = None,
    forest_config: forest.ForestConfig | None = None,
    blended_config: blended.BlendedConfig | None = None,
    train_cache=None,
    forest_descriptors: tuple[str, ...] | None = None,
    command: str | None = None,
):
    """Run ``method`` (``fmap``, ``forest`` or ``blended``) on ``cache_dir`` and write its
    evaluation to ``out_dir``; returns normaliser →
    :class:`shapecorr.evaluation.metrics.Evaluation`.
    The forest trains on the training shapes of ``train_cache`` (default ``cache_dir``) on
    the cached descriptor blocks ``forest_descriptors`` (default: all of them)."""
    fmap_config = fmap_config or fmaps.FmapConfig()
    forest_config = forest_config or forest.ForestConfig()
    blended_config = blended_config or blended.BlendedConfig()
    t0 = time.perf_counter()
    if method == "fmap":
        predictions = fmap_predictions(cache_dir, fmap_config, split, dataset)
        settings = {**asdict(fmap_config), "descriptors": ["hks", "shot"]}
    elif method == "forest":
        predictions = forest_predictions(
            cache_dir,
            forest_config,
            split,
            descriptors=forest_descriptors,
            n_jobs=n_jobs,
            train_cache=train_cache,
        )
        settings = {
            **asdict(forest_config),
            "train_cache": str(train_cache or cache_dir),
            "descriptors": list(forest_descriptors) if forest_descriptors else "all",
        }
    elif method == "blended":
        predictions = blended_predictions(cache_dir, blended_config, split, dataset)
        settings = asdict(blended_config)
    else:
        raise ValueError(f"unknown baseline {method!r}: use fmap, forest or blended")
    summary = {
        "baseline": method,
        "settings": settings,
        "split": split,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    return write_evaluation(predictions, cache_dir, out_dir, method, summary, command=command)
