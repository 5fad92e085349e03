"""A precompute cache folder read back: the one reader that training, evaluation, the
baselines, the experiments and the benches use.

A cache folder holds ``NAME-KEY.npz`` per shape (:mod:`shapecorr.cache.format`), the reference
mesh its labels index (``reference/mesh.npz``), the geometry-vector range fitted on its
training shapes (``gv_range.json``) and, after evaluation, the reference's geodesics.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from shapecorr.cache import format as fmt
from shapecorr.data import datasets


class CacheDir:
    """The cache folder at ``path``. Reading is lazy: nothing is read until asked for."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"CacheDir({str(self.path)!r})"

    def has_samples(self) -> bool:
        """Whether the folder holds any sample file (an empty or missing one does not)."""
        return any(p.is_file() for p in self.path.glob("*.npz"))

    def files(self) -> list[Path]:
        """The sample files, sorted by name; FileNotFoundError when there are none."""
        files = sorted(p for p in self.path.glob("*.npz") if p.is_file())
        if not files:
            raise FileNotFoundError(
                f"no cached samples (*.npz) in {self.path}: run `shapecorr precompute` first"
            )
        return files

    def metas(self) -> list[tuple[Path, dict]]:
        """(path, meta) of every sample file, without reading any arrays. The files must
        have been precomputed alike (:func:`shapecorr.cache.same_setup`) and hold each shape
        once, or a ValueError names the file at fault."""
        out, seen = [], {}
        for path in self.files():
            meta = fmt.read_meta(path)
            if out and not fmt.same_setup(meta, out[0][1]):
                raise ValueError(
                    f"{path.name} was precomputed differently from the rest of the cache"
                )
            name = meta.get("name", path.stem)
            if name in seen:
                raise ValueError(
                    f"{path.name} and {seen[name]} both hold shape {name!r}: the mesh or the "
                    f"settings changed since an earlier precompute; delete the stale file"
                )
            seen[name] = path.name
            out.append((path, meta))
        return out

    def config(self) -> fmt.PrecomputeConfig:
        """The settings the samples were precomputed with (the first file's)."""
        return fmt.config_from_meta(fmt.read_meta(self.files()[0])["config"])

    def spectral_scale(self) -> str | None:
        """The spectral scale the samples were precomputed at; None for an empty folder."""
        return self.config().spectral_scale if self.has_samples() else None

    def descriptors(
        self, split: str | None
    ) -> list[tuple[Path, np.ndarray, np.ndarray, np.ndarray, dict]]:
        """(path, descriptors (V, D) float32, column block names (D,), labels (V,) int64,
        meta) of each shape of ``split`` (all if None); only those shapes' descriptors are
        read, never a patch operator."""
        out = [
            (path, *fmt.read_descriptors(path))
            for path, meta in self.metas()
            if split is None or meta.get("split") == split
        ]
        if not out:
            raise ValueError(f"no {split or ''} shapes in {self.path}")
        return out

    def reference(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (V, 3), faces (F, 3)) of the reference shape the labels index."""
        return fmt.read_reference(self.path)

    def meshes(self, sizes: dict[str, int], dataset=None) -> dict[str, tuple]:
        """name → (vertices, faces) for the cached shapes ``sizes`` (name → vertex count),
        from ``dataset`` (a :class:`~shapecorr.data.datasets.Dataset`, a name or a folder;
        default: the one the cache was precomputed from). A shape whose vertex count
        differs from the cache's raises ValueError: the dataset is not the cache's."""
        if dataset is None:
            dataset = self.metas()[0][1].get("dataset")
        if not isinstance(dataset, datasets.Dataset):
            try:
                dataset = datasets.by_name(dataset)
            except KeyError:
                raise ValueError(
                    f"the cache was precomputed from {dataset!r}, which cannot be opened by "
                    f"name: pass the dataset (a name or the folder of meshes)"
                ) from None
        by_name = {s.name: s for s in dataset.samples}
        missing = [n for n in sizes if n not in by_name]
        if missing:
            raise ValueError(f"dataset {dataset.name} has no shapes {missing[:5]} of the cache")
        out = {}
        for name, n in sizes.items():
            v, f = by_name[name].arrays()
            if len(v) != n:
                raise ValueError(
                    f"{name} has {len(v)} vertices in dataset {dataset.name} but {n} in "
                    f"{self.path}: pass the dataset the cache was precomputed from"
                )
            out[name] = (v, f)
        return out
