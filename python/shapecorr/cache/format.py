"""Per-shape training inputs and their on-disk cache.

One shape → one ``.npz`` file holding its descriptors, its patch operator (CSR arrays) and
its labels, keyed by a hash of the mesh arrays and of every parameter that shaped them, so a
changed mesh or setting never reuses a stale file. Files are written to a temporary name in
the same folder and renamed into place, so an interrupted run leaves no partial file.

File format (``numpy.savez_compressed``, no pickles):
``descriptors`` (V, D) float32; ``descriptor_names`` (D,) str — block name per column;
``patch_row_nnz`` (V·Nρ·Nθ,) uint16 entries per row (the CSR row pointer is its cumulative
sum), ``patch_indices`` uint16 (int32 above 65536 vertices), ``patch_data`` float32,
``patch_shape`` (2,) int64; ``labels`` (V,) int64 (−1 unknown); ``evals`` (k,) float64 of
the shape scaled to unit surface area (1 / area units; unit geodesic diameter with
``spectral_scale="diameter"``); ``meta`` () str — the JSON of :class:`PrecomputeConfig`
and the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

import shapecorr_rs as sc
from shapecorr.features import DESCRIPTOR_BLOCKS, spectral
from shapecorr.runtime.atomic import atomic_write

# 2: spectra at unit geodesic diameter; 3: compact CSR pointers/indices; 4: spectra at unit
# area by default (PrecomputeConfig.spectral_scale)
FORMAT_VERSION = 4
# The kept eigenpairs (precompute's CACHE/spectra/) are in mesh units and unchanged since 3.
SPECTRUM_FORMAT_VERSION = 3
SPECTRAL_SCALES = ("area", "diameter")


@dataclass(frozen=True)
class PrecomputeConfig:
    """Everything that determines a cached sample. Radii are fractions of the geodesic
    diameter. ``descriptors`` picks and orders the blocks: ``gv`` (the geometry vector,
    ``gv_basis``-d, 150 in the thesis), ``hks`` (101-d), ``wks`` (100-d), ``shot`` (544-d);
    the thesis uses gv+hks+shot (795-d).

    ``spectral_scale``: the spectral descriptors (gv, HKS, WKS) are computed on the shape
    scaled to unit surface area (``"area"``) or to unit geodesic diameter (``"diameter"``,
    what every cache before format 4 did). Area is the default because it hardly changes
    with pose while the diameter does, which moves the eigenvalues and scales every HKS value
    with it (measured by ``benches/analysis/descriptor_pose.py``; docs/precompute.md,
    "Spectral descriptors across poses").

    The field defaults are the best settings measured on FAUST, the patch operator of Masci
    et al.'s toolbox at 2 % of the geodesic diameter (:data:`PRESETS` ``"best"``); the
    thesis's, the soft operator at 1 %, are ``PrecomputeConfig.preset("thesis")``.
    """

    descriptors: tuple[str, ...] = ("gv", "hks", "shot")
    n_eigen: int = 300
    mass: str = "voronoi"
    gv_basis: int = 150
    hks_times: int = 101
    wks_energies: int = 100
    shot_radius: float = 0.05
    shot_bins: int = 16
    radius: float = 0.02
    n_rho: int = 5
    n_theta: int = 16
    interpolation: str = "toolbox"
    spectral_scale: str = "area"

    def __post_init__(self):
        unknown = [d for d in self.descriptors if d not in DESCRIPTOR_BLOCKS]
        if unknown or not self.descriptors:
            raise ValueError(
                f"descriptors must be a non-empty selection of {DESCRIPTOR_BLOCKS}, got "
                f"{self.descriptors}"
            )
        if self.spectral_scale not in SPECTRAL_SCALES:
            raise ValueError(
                f"spectral_scale must be one of {SPECTRAL_SCALES}, got {self.spectral_scale!r}"
            )
        if self.gv_basis < 4:  # cubic B-splines: at least degree + 1 of them
            raise ValueError(f"gv_basis must be at least 4 (cubic B-splines), got {self.gv_basis}")

    @classmethod
    def preset(cls, name: str = "best", **overrides) -> PrecomputeConfig:
        """The settings of a named preset (:data:`PRESETS`: ``"best"``, ``"thesis"``), with
        any field given in ``overrides`` (``None`` values ignored) taking its place:
        ``PrecomputeConfig.preset("thesis", radius=0.03)``."""
        if name not in PRESETS:
            raise ValueError(f"unknown precompute preset {name!r}: use one of {sorted(PRESETS)}")
        given = {k: v for k, v in overrides.items() if v is not None}
        return cls(**{**PRESETS[name], **given})


#: Named precompute settings, the fields where they differ from each other. ``best``: the
#: settings behind the best FAUST accuracy measured (the toolbox's operator at 2 %, the
#: ``t4.1-full-toolbox-r2`` record), which are also the field defaults; ``thesis``: the
#: thesis's soft weights at 1 % with 150 geometry-vector splines.
PRESETS: dict[str, dict] = {
    "best": {"radius": 0.02, "interpolation": "toolbox", "gv_basis": 150},
    "thesis": {"radius": 0.01, "interpolation": "soft", "gv_basis": 150},
}


def config_from_meta(fields: dict) -> PrecomputeConfig:
    """The :class:`PrecomputeConfig` recorded in a cache file's or a model's meta (JSON lists
    become tuples). A config recorded before ``spectral_scale`` existed was ``"diameter"``;
    a field missing from a record reads as what it meant when records were written without
    it, not as today's default (``interpolation``: ``"soft"``, the default until the
    toolbox's operator became the best measured)."""
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    return PrecomputeConfig(**{"spectral_scale": "diameter", "interpolation": "soft", **fields})


def same_precompute(a: dict | None, b: dict | None) -> bool:
    """Whether two recorded precompute configs (meta ``config`` dicts) are the same
    settings, a config from before ``spectral_scale`` counting as ``"diameter"``."""
    if a is None or b is None:
        return a is b
    return config_from_meta(a) == config_from_meta(b)


SETUP_KEYS = ("gv_range", "n_classes", "reference", "dataset")


def setup_difference(
    a: dict, b: dict, config_key: str = "config", keys: tuple[str, ...] = SETUP_KEYS
) -> str | None:
    """The first meta field on which ``a`` and ``b`` were precomputed differently:
    ``config_key`` (the precompute settings, compared by :func:`same_precompute`), then each
    of ``keys``; None when they agree on all of them."""
    if not same_precompute(a.get(config_key), b.get(config_key)):
        return config_key
    return next((k for k in keys if a.get(k) != b.get(k)), None)


def same_setup(a: dict, b: dict, config_key: str = "config") -> bool:
    """Whether two metas were precomputed alike: the same precompute settings (under
    ``config_key``; :func:`same_precompute`), geometry-vector range, classes, reference and
    dataset. Cache files hold the settings under ``config``, a model's cache meta under
    ``precompute``."""
    return setup_difference(a, b, config_key) is None


def cache_key(
    vertices: np.ndarray,
    faces: np.ndarray,
    config: PrecomputeConfig,
    gv_range,
    labels: np.ndarray | None = None,
    context: dict | None = None,
) -> str:
    """SHA-256 over the mesh arrays, the config, the geometry-vector range, the format, and
    the labels and ``context`` (split, reference, number of classes) when given, so that
    changed ground truth or a changed split is never served from an old file."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    h.update(json.dumps(dataclasses.asdict(config), sort_keys=True).encode())
    h.update(repr((None if gv_range is None else float(gv_range), FORMAT_VERSION)).encode())
    if labels is not None:
        h.update(np.ascontiguousarray(labels, dtype=np.int64).tobytes())
    if context is not None:
        h.update(json.dumps(context, sort_keys=True).encode())
    return h.hexdigest()


def spectral_key(vertices: np.ndarray, faces: np.ndarray, config: PrecomputeConfig) -> str:
    """SHA-256 over the mesh arrays and the eigenproblem's settings only."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    h.update(repr((config.n_eigen, config.mass, SPECTRUM_FORMAT_VERSION)).encode())
    return h.hexdigest()


def spectral_length(mesh: sc.Mesh, scale: str) -> float:
    """The length (mesh units) a mesh is divided by before its spectral descriptors are
    computed: √(surface area) for ``scale="area"``, the geodesic diameter for
    ``"diameter"``."""
    if scale == "area":
        return float(np.sqrt(mesh.area))
    if scale == "diameter":
        return mesh.geodesic_diameter()
    raise ValueError(f"spectral_scale must be one of {SPECTRAL_SCALES}, got {scale!r}")


def shape_descriptors(
    mesh: sc.Mesh,
    config: PrecomputeConfig,
    gv_range: float | None = None,
    threads: int | None = None,
    spectrum: spectral.Spectrum | None = None,
) -> tuple[np.ndarray, np.ndarray, spectral.Spectrum]:
    """The descriptor blocks of ``config`` for one mesh: (V, D) float32, the block name of
    each column (D,), and the spectrum they came from, of the shape scaled to unit area (or
    unit diameter, by ``config.spectral_scale``)."""
    if spectrum is None:
        spectrum = spectral.laplace_beltrami(mesh, config.n_eigen, mass=config.mass)
    spectrum = spectrum.rescaled(spectral_length(mesh, config.spectral_scale))
    blocks, names = [], []
    for block in config.descriptors:
        if block == "gv":
            if gv_range is None:
                raise ValueError("the geometry vector needs gv_range, fitted on training shapes")
            d = spectral.geometry_vector(spectrum, gv_range, config.gv_basis)
        elif block == "hks":
            d = spectral.hks(spectrum, config.hks_times)
        elif block == "wks":
            d = spectral.wks(spectrum, config.wks_energies)
        else:
            d = mesh.shot(config.shot_radius, n_bins=config.shot_bins, threads=threads).descriptors
        blocks.append(np.asarray(d, dtype=np.float32))
        names += [block] * d.shape[1]
    return np.concatenate(blocks, axis=1), np.array(names), spectrum


def precompute_shape(
    mesh: sc.Mesh,
    labels: np.ndarray,
    config: PrecomputeConfig,
    gv_range: float | None = None,
    threads: int | None = None,
    spectrum: spectral.Spectrum | None = None,
) -> dict[str, np.ndarray]:
    """The arrays of one cached sample (see the module docstring) for a validated mesh.

    Spectral descriptors are computed on the shape scaled to unit surface area (or unit
    geodesic diameter, by ``config.spectral_scale``), and ``evals`` are in those units.
    ``gv_range`` is λ_max of the
    geometry vector in those units, fitted on the training shapes
    (:func:`shapecorr.features.spectral.fit_geometry_vector_range`); it is required when ``gv`` is
    selected. A ``spectrum`` computed earlier (with ``config.n_eigen`` pairs, in the mesh's
    own units) is reused.
    """
    labels = np.asarray(labels, dtype=np.int64)
    if labels.shape != (mesh.n_vertices,):
        raise ValueError(f"labels must have shape ({mesh.n_vertices},), got {labels.shape}")
    descriptors, names, spectrum = shape_descriptors(mesh, config, gv_range, threads, spectrum)
    op = mesh.patch_operator(
        config.radius,
        n_rho=config.n_rho,
        n_theta=config.n_theta,
        interpolation=config.interpolation,
        threads=threads,
    )
    m = op.matrix
    return {
        "descriptors": descriptors,
        "descriptor_names": names,
        "patch_indptr": m.indptr.astype(np.int32, copy=False),
        "patch_indices": m.indices.astype(np.int32, copy=False),
        "patch_data": m.data.astype(np.float32, copy=False),
        "patch_shape": np.array(m.shape, dtype=np.int64),
        "labels": labels,
        "evals": spectrum.evals,
    }


def _stored(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The on-disk form of a sample's arrays: the CSR row pointer as per-row entry counts
    (``patch_row_nnz``, uint16) and the column indices as uint16 when the mesh has at most
    65536 vertices; both compress far better (FAUST: 1.8 → 0.9 MB)."""
    out = dict(arrays)
    indptr = np.asarray(out.pop("patch_indptr"), dtype=np.int64)
    counts = np.diff(indptr)
    if counts.size and counts.max() >= 2**16:
        raise ValueError(f"a patch row holds {counts.max()} entries, more than 65535")
    out["patch_row_nnz"] = counts.astype(np.uint16)
    if int(out["patch_shape"][1]) <= 2**16:
        out["patch_indices"] = np.asarray(out["patch_indices"]).astype(np.uint16)
    return out


# np.load parses the header of every member it reads with ast.literal_eval, which CPython
# before 3.11.8 and 3.12.2 cannot run in two threads at once: one of them raises "SystemError:
# AST constructor recursion depth mismatch" (gh-106905). The trainer reads patch operators in a
# thread beside the main thread (train.Shape.prefetch), so the cache's readers take turns.
_READING = threading.Lock()


@contextmanager
def _open_npz(path: Path):
    """``np.load(path)`` (no pickles), open while this thread holds the cache's read lock."""
    with _READING, np.load(path, allow_pickle=False) as z:
        yield z


def write_atomic(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write ``arrays`` (as :func:`precompute_shape` returns them) and ``meta`` to ``path``
    (compressed .npz, see :func:`_stored`), atomically. Compression takes a FAUST sample
    from 41.9 to about 23 MB for about 1.2 s."""
    meta_array = np.array(json.dumps(meta, sort_keys=True))
    stored = _stored(arrays)
    atomic_write(path, lambda f: np.savez_compressed(f, meta=meta_array, **stored))


def read_reference(cache_dir: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), faces (F, 3)) of the reference shape a cache's labels index, from
    ``CACHE/reference/mesh.npz`` (written by ``precompute.write_reference``)."""
    path = Path(cache_dir) / "reference" / "mesh.npz"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: re-run `shapecorr precompute` into {cache_dir} to write it"
        )
    with _open_npz(path) as z:
        return z["vertices"], z["faces"]


@dataclass(frozen=True)
class CachedSample:
    """A cached sample read back: descriptors (V, D) float32, patch (V·Nρ·Nθ, V) csr_array,
    labels (V,) int64, evals (k,), meta (dict)."""

    descriptors: np.ndarray
    descriptor_names: np.ndarray
    patch: sp.csr_array
    labels: np.ndarray
    evals: np.ndarray
    meta: dict

    def to_torch(self, device=None):
        """(descriptors, patch operator, labels) as torch tensors (CSR for the operator)."""
        import torch

        from shapecorr_rs.patch import csr_to_torch

        patch = csr_to_torch(self.patch)
        out = (torch.from_numpy(self.descriptors), patch, torch.from_numpy(self.labels))
        return out if device is None else tuple(t.to(device) for t in out)


def read_meta(path: Path) -> dict:
    """The meta of a cache file (split, name, settings) without reading its arrays."""
    with _open_npz(path) as z:
        return json.loads(str(z["meta"]))


def read_descriptors(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """(descriptors (V, D) float32, descriptor_names (D,), labels (V,) int64, meta) of a
    cache file, without reading its patch operator."""
    with _open_npz(path) as z:
        return z["descriptors"], z["descriptor_names"], z["labels"], json.loads(str(z["meta"]))


def _patch(z) -> sp.csr_array:
    """The (V·Nρ·Nθ, V) patch matrix of an open cache file, with int32 indices."""
    shape = tuple(int(x) for x in z["patch_shape"])
    if "patch_row_nnz" in z.files:  # format 3
        indptr = np.zeros(shape[0] + 1, dtype=np.int32)
        np.cumsum(z["patch_row_nnz"], out=indptr[1:])
    else:
        indptr = z["patch_indptr"]
    indices = z["patch_indices"].astype(np.int32, copy=False)
    return sp.csr_array((z["patch_data"], indices, indptr), shape=shape)


def read_patch(path: Path) -> tuple[sp.csr_array, dict]:
    """(patch matrix, meta) of a cache file, without reading its descriptors: what a
    trainer that keeps the operators on disk reads at each step (FAUST at 3 %: 74 MB in
    memory, read in 1.6–2.1 s on a busy 2-core machine)."""
    with _open_npz(path) as z:
        return _patch(z), json.loads(str(z["meta"]))


def read_sample(path: Path) -> CachedSample:
    """Read a cache file written by :func:`write_atomic` (no pickles are loaded)."""
    with _open_npz(path) as z:
        return CachedSample(
            descriptors=z["descriptors"],
            descriptor_names=z["descriptor_names"],
            patch=_patch(z),
            labels=z["labels"],
            evals=z["evals"],
            meta=json.loads(str(z["meta"])),
        )
