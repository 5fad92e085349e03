"""A predicted point-to-point map refined on the surface: ZoomOut (Melzi et al. 2019) from
a small to a large functional map between each shape and the reference, which needs each
shape's mesh (read from the dataset the cache was precomputed from)."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from shapecorr import cache
from shapecorr.cache.reader import CacheDir
from shapecorr.features import fmaps


def zoomout_predictions(
    predictions: dict[str, tuple[np.ndarray, np.ndarray]],
    cache_dir,
    dataset=None,
    k_start: int = 20,
    k_final: int = 100,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The same predictions, each refined by ZoomOut from k_start to k_final."""
    meshes = CacheDir(cache_dir).meshes(
        {n: len(lab) for n, (_, lab) in predictions.items()}, dataset
    )
    target = fmaps.Basis.from_arrays(*cache.read_reference(cache_dir), k_final)
    out = {}
    for name, (p2p, labels) in tqdm(predictions.items(), desc="ZoomOut", unit="shape"):
        source = fmaps.Basis.from_arrays(*meshes[name], k_final)
        out[name] = (fmaps.refine_p2p(p2p, source, target, k_start, k_final), labels)
    return out
