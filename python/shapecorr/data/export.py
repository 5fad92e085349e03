"""A dataset written out as mesh files, for ``shapecorr export``: meshes to try
``shapecorr match`` on without downloading anything (the built-in synthetic figures)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from shapecorr.data import datasets
from shapecorr.runtime.atomic import write_atomic_bytes


def export_dataset(dataset: datasets.Dataset | str, out: str | os.PathLike) -> list[Path]:
    """Write every shape of ``dataset`` (a :class:`~shapecorr.data.datasets.Dataset` or a
    name of :func:`~shapecorr.data.datasets.by_name`) to ``out`` as ``NAME.ply`` (binary,
    vertex order kept) with ``NAME.labels.txt`` (its reference vertex per vertex, −1
    unknown), each written atomically; return the PLY paths in the dataset's order.

    The folder is a dataset for :func:`~shapecorr.data.datasets.folder` (``shapecorr
    precompute OUT``), which takes the first shape by name as the reference: the synthetic
    set's and FAUST's reference, not TOSCA's (``dog0``); the train/test split is not kept."""
    import trimesh

    if isinstance(dataset, str):
        dataset = datasets.by_name(dataset)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for sample in dataset.samples:
        v, f = sample.arrays()
        mesh = trimesh.Trimesh(np.asarray(v), np.asarray(f), process=False, validate=False)
        path = out / f"{sample.name}.ply"
        write_atomic_bytes(path, mesh.export(file_type="ply"))
        labels = "".join(f"{i}\n" for i in sample.labels())
        write_atomic_bytes(path.with_suffix(".labels.txt"), labels.encode())
        written.append(path)
    return written
