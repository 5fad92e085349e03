"""Datasets on disk as lists of samples: a mesh, its split, and per-vertex labels.

A label is the index of the corresponding vertex on the dataset's *reference* shape, or −1
where the correspondence is unknown, so correspondence is classification over the
reference's vertices. Readers:

- :func:`faust` — MPI-FAUST registrations (``training/registrations/tr_reg_XXX.ply``), one
  triangulation, identity ground truth, the standard split 80 train / 20 test.
- :func:`faust_5k` — the remeshed FAUST of Ren et al. 2018 (``vtx_5k/*.off`` with
  ``corres/*.vts``); labels are FAUST-template vertices through ``sampleID.vts``, so a model
  trained on the registrations is evaluated on them directly.
- :func:`tosca` — TOSCA cats, dogs, horses (``meshes/*.off``): identity within a class; across
  classes through the template maps of ``cross_class`` onto the reference ``dog0``.
- :func:`folder` — any folder of meshes with optional ``NAME.labels.txt`` files.

Meshes are read only when a sample is loaded; nothing is copied.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import shapecorr_rs as sc

MESH_SUFFIXES = (".ply", ".off", ".obj", ".stl")


@dataclass(frozen=True)
class Sample:
    """One shape of a dataset.

    name: unique within the dataset. path: the mesh file (None for generated shapes).
    split: "train" or "test". Labels come from ``labels()``: (V,) int64, −1 where unknown.
    """

    name: str
    path: Path | None
    split: str
    _labels: Callable[[], np.ndarray] = field(repr=False, compare=False)
    _arrays: Callable[[], tuple[np.ndarray, np.ndarray]] | None = field(
        default=None, repr=False, compare=False
    )

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (V, 3) float64, faces (F, 3) int64), unvalidated."""
        if self._arrays is not None:
            return self._arrays()
        return sc.read_mesh_arrays(self.path)

    def labels(self) -> np.ndarray:
        return np.asarray(self._labels(), dtype=np.int64)


@dataclass(frozen=True)
class Dataset:
    """Samples and the reference shape their labels index (``n_classes`` vertices)."""

    name: str
    reference: str
    n_classes: int
    samples: list[Sample]

    def split(self, which: str) -> list[Sample]:
        return [s for s in self.samples if s.split == which]


def data_root() -> Path:
    """``$SHAPECORR_DATA``; else ``../shared/data`` beside the source checkout this package
    runs from, or beside the working directory."""
    env = os.environ.get("SHAPECORR_DATA")
    if env:
        return Path(env)
    beside_checkout = Path(__file__).resolve().parents[3] / "shared" / "data"
    if beside_checkout.is_dir():
        return beside_checkout
    return Path.cwd().parent / "shared" / "data"


def _require(path: Path, what: str) -> Path:
    if not path.exists():
        raise FileNotFoundError(f"{what} not found at {path}")
    return path


def _read_indices(path: Path) -> np.ndarray:
    """Whitespace-separated integers of a .vts / labels file, (N,) int64."""
    return np.loadtxt(path, dtype=np.int64, ndmin=1)


def faust(root: str | os.PathLike | None = None, n_train: int = 80) -> Dataset:
    """MPI-FAUST registrations: 100 shapes × 6890 vertices, vertex k ↔ vertex k."""
    base = _require(
        Path(root or data_root() / "MPI-FAUST") / "training" / "registrations",
        "MPI-FAUST registrations",
    )
    paths = sorted(base.glob("tr_reg_[0-9][0-9][0-9].ply"))
    if not paths:
        raise FileNotFoundError(f"no tr_reg_XXX.ply files in {base}")
    n = 6890
    samples = [
        Sample(
            name=p.stem,
            path=p,
            split="train" if int(p.stem[-3:]) < n_train else "test",
            _labels=lambda: np.arange(n),
        )
        for p in paths
    ]
    return Dataset("faust", reference="tr_reg_000", n_classes=n, samples=samples)


def faust_5k(root: str | os.PathLike | None = None, n_train: int = 80) -> Dataset:
    """Remeshed FAUST (~5000 vertices each), labelled by FAUST-template vertex."""
    base = _require(Path(root or data_root() / "FAUST_5k") / "vtx_5k", "FAUST_5k")
    corres = _require(base / "corres", "FAUST_5k correspondences")
    sample_id = _read_indices(_require(corres / "sampleID.vts", "sampleID.vts")) - 1

    def labels_of(path: Path) -> Callable[[], np.ndarray]:
        def load() -> np.ndarray:
            n_vertices = len(sc.read_mesh_arrays(path)[0])
            vts = _read_indices(corres / f"{path.stem}.vts") - 1
            if len(vts) != len(sample_id):
                raise ValueError(
                    f"{path.stem}.vts has {len(vts)} rows, sampleID.vts {len(sample_id)}"
                )
            out = np.full(n_vertices, -1, dtype=np.int64)
            out[vts] = sample_id
            return out

        return load

    paths = sorted(p for p in base.glob("tr_reg_[0-9][0-9][0-9].off"))
    samples = [
        Sample(p.stem, p, "train" if int(p.stem[-3:]) < n_train else "test", labels_of(p))
        for p in paths
    ]
    return Dataset("faust_5k", reference="tr_reg_000", n_classes=6890, samples=samples)


TOSCA_CLASSES = ("cat", "dog", "horse")
_TOSCA_HUB = "dog0"


def _cross_class_map(corres: Path, source: str, target: str) -> np.ndarray:
    """Vertex map source → target from a ``face b0 b1 b2`` file: the target face's corner
    with the largest barycentric weight, (V_source,) int64."""
    table = np.loadtxt(corres / f"tosca_{source}_tosca_{target}_corres.txt")
    faces = sc.read_mesh_arrays(corres.parent / "meshes" / f"{target}.off")[1]
    face = table[:, 0].astype(np.int64)
    corner = np.argmax(table[:, 1:4], axis=1)
    return faces[face, corner]


def tosca(
    root: str | os.PathLike | None = None,
    classes: tuple[str, ...] = TOSCA_CLASSES,
    test: tuple[str, ...] = (),
) -> Dataset:
    """TOSCA high-resolution cats, dogs and horses, labelled by vertex of ``dog0``.

    Within a class vertex k ↔ vertex k; cats and horses reach ``dog0`` through
    ``cat0 → dog0`` and ``horse0 → dog0``. ``test`` names the shapes (e.g. ``("horse5",)``)
    or whole classes (``("horse",)``) held out for testing.
    """
    base = Path(root or data_root() / "TOSCA")
    meshes = _require(base / "meshes", "TOSCA meshes")
    corres = _require(base / "cross_class", "TOSCA cross-class maps")
    unknown = set(classes) - set(TOSCA_CLASSES)
    if unknown:
        raise ValueError(f"unknown TOSCA classes {sorted(unknown)}; known: {TOSCA_CLASSES}")
    cache: dict[str, np.ndarray] = {}

    def class_labels(cls: str) -> Callable[[], np.ndarray]:
        def load() -> np.ndarray:
            if cls not in cache:
                if cls == "dog":
                    n = len(sc.read_mesh_arrays(meshes / f"{_TOSCA_HUB}.off")[0])
                    cache[cls] = np.arange(n)
                else:
                    cache[cls] = _cross_class_map(corres, f"{cls}0", _TOSCA_HUB)
            return cache[cls]

        return load

    def order(p: Path) -> tuple[str, int]:
        m = re.fullmatch(r"([a-z]+)(\d+)", p.stem)
        return (m.group(1), int(m.group(2))) if m else (p.stem, -1)

    samples = []
    for p in sorted(meshes.glob("*.off"), key=order):
        cls, _ = order(p)
        if cls in classes:
            split = "test" if (p.stem in test or cls in test) else "train"
            samples.append(Sample(p.stem, p, split, class_labels(cls)))
    n_classes = len(sc.read_mesh_arrays(meshes / f"{_TOSCA_HUB}.off")[0])
    return Dataset("tosca", reference=_TOSCA_HUB, n_classes=n_classes, samples=samples)


def folder(
    path: str | os.PathLike, reference: str | None = None, test: tuple[str, ...] = ()
) -> Dataset:
    """Every mesh file of a folder, sorted by name. ``NAME.labels.txt`` (one integer per
    vertex, −1 unknown) gives labels; without it every label is −1. The reference defaults to
    the first shape, and ``n_classes`` to its vertex count."""
    base = _require(Path(path), "dataset folder")
    paths = sorted(p for p in base.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if not paths:
        raise FileNotFoundError(f"no mesh files ({', '.join(MESH_SUFFIXES)}) in {base}")

    def labels_of(p: Path) -> Callable[[], np.ndarray]:
        def load() -> np.ndarray:
            file = p.with_suffix(".labels.txt")
            if file.is_file():
                return _read_indices(file)
            return np.full(len(sc.read_mesh_arrays(p)[0]), -1)

        return load

    samples = [
        Sample(p.stem, p, "test" if p.stem in test else "train", labels_of(p)) for p in paths
    ]
    ref = reference or paths[0].stem
    ref_path = next((p for p in paths if p.stem == ref), None)
    if ref_path is None:
        raise ValueError(f"reference shape {ref!r} is not in {base}")
    n_classes = len(sc.read_mesh_arrays(ref_path)[0])
    return Dataset(base.name, reference=ref, n_classes=n_classes, samples=samples)


def synthetic(
    n_shapes: int = 12, n_test: int = 2, n_vertices: int = 3000, seed: int = 0
) -> Dataset:
    """The built-in synthetic dataset (:mod:`shapecorr.synthetic`): articulated figures in
    near-isometric poses of one template, identity ground truth, the last ``n_test`` held out."""
    from shapecorr import synthetic as syn

    shapes = syn.synthetic_dataset(n_shapes=n_shapes, n_vertices=n_vertices, seed=seed)
    samples = [
        Sample(
            name=s.name,
            path=None,
            split="test" if i >= len(shapes) - n_test else "train",
            _labels=lambda s=s: s.labels,
            _arrays=lambda s=s: (s.vertices, s.faces),
        )
        for i, s in enumerate(shapes)
    ]
    return Dataset(
        "synthetic", reference=shapes[0].name, n_classes=len(shapes[0].vertices), samples=samples
    )
