"""Per-shape training inputs and their on-disk cache.

One shape → one ``.npz`` file holding its descriptors, its patch operator (CSR arrays) and
its labels, keyed by a hash of the mesh arrays and of every parameter that shaped them, so a
changed mesh or setting never reuses a stale file. Files are written to a temporary name in
the same folder and renamed into place, so an interrupted run leaves no partial file.

File format (an .npz archive of deflated members, as ``numpy.savez_compressed`` writes it
and ``numpy.load`` reads it; no pickles; written by :mod:`shapecorr.cache.npz` since
2026-12-22, by ``savez_compressed`` before):
``descriptors`` (V, D) float32; ``descriptor_names`` (D,) str — block name per column;
``patch_row_nnz`` (V·Nρ·Nθ,) uint16 entries per row (the CSR row pointer is its cumulative
sum), ``patch_indices`` uint16 (int32 above 65536 vertices), ``patch_data`` float32,
``patch_shape`` (2,) int64; ``labels`` (V,) int64 (−1 unknown); ``evals`` (k,) float64 of
the shape scaled to unit surface area (1 / area units; unit geodesic diameter with
``spectral_scale="diameter"``); ``meta`` () str — the JSON of :class:`PrecomputeConfig`
and the key.

Every reader verifies what it reads (zip's CRC-32 of each member, then the sizes, dtypes,
index bounds and label range above, :func:`_check_sample`), so a truncated, corrupt or
crafted file is a :class:`CacheFileError` naming it and the command that rebuilds it, never
a crash in torch's unchecked sparse kernels. No checksum of our own is stored: zip's CRC
already covers every byte of every member, and a crafted file could carry a matching one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

import shapecorr_rs as sc
from shapecorr.cache.npz import savez_deflated
from shapecorr.features import DESCRIPTOR_BLOCKS, spectral
from shapecorr.runtime.atomic import atomic_write

# 2: spectra at unit geodesic diameter; 3: compact CSR pointers/indices; 4: spectra at unit
# area by default (PrecomputeConfig.spectral_scale)
FORMAT_VERSION = 4
# The kept eigenpairs (precompute's CACHE/spectra/) are in mesh units and unchanged since 3.
SPECTRUM_FORMAT_VERSION = 3
SPECTRAL_SCALES = ("area", "diameter")
#: The descriptor blocks computed from the Laplace–Beltrami spectrum (SHOT is not).
SPECTRAL_BLOCKS = ("gv", "hks", "wks")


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
    unit diameter, by ``config.spectral_scale``). Without a spectral block (SHOT alone) no
    eigenproblem is solved and the spectrum is empty (k = 0)."""
    if not set(config.descriptors) & set(SPECTRAL_BLOCKS):
        spectrum = spectral.Spectrum.from_squares(np.zeros(0), np.zeros((mesh.n_vertices, 0)))
    else:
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
    max_bytes: float | str | None = "auto",
) -> dict[str, np.ndarray]:
    """The arrays of one cached sample (see the module docstring) for a validated mesh.
    ``max_bytes`` bounds the patch operator (:meth:`shapecorr_rs.Mesh.patch_operator`: a
    larger one raises ``OperatorTooLarge`` naming a radius that fits; None builds it).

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
    op = mesh.patch_operator(  # first: an operator over max_bytes is refused in seconds
        config.radius,
        n_rho=config.n_rho,
        n_theta=config.n_theta,
        interpolation=config.interpolation,
        threads=threads,
        max_bytes=max_bytes,
    )
    descriptors, names, spectrum = shape_descriptors(mesh, config, gv_range, threads, spectrum)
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


class CacheFileError(ValueError):
    """A cache file that cannot be read or fails verification: truncated, corrupt (a bad
    CRC), a member missing, a wrong dtype or shape, an index out of range. The message is one
    line naming the file, what is wrong and the command that rebuilds it (a rerun of
    ``shapecorr precompute`` replaces a file that fails verification). ``path``: the file;
    ``problem``: what is wrong with it, without the path and the command."""

    def __init__(self, message: str, path: Path | None = None, problem: str | None = None):
        super().__init__(message)
        self.path = path
        self.problem = problem or message


#: CLI flags of the precompute settings a rebuild command repeats (those that differ from
#: the defaults).
_FLAGS = {
    "descriptors": "--descriptors",
    "n_eigen": "--eigen",
    "gv_basis": "--gv-basis",
    "radius": "--radius",
    "interpolation": "--interpolation",
    "spectral_scale": "--spectral-scale",
}


def rebuild_command(cache_dir: str | os.PathLike, meta: dict | None = None) -> str:
    """The ``shapecorr precompute`` command that rebuilds the cache folder ``cache_dir``:
    its dataset and settings from a sample's ``meta`` where one could be read, else
    ``DATASET …`` for the user to fill in."""
    dataset, flags = "DATASET", " …"
    if isinstance(meta, dict) and isinstance(meta.get("dataset"), str):
        dataset = meta["dataset"]
        try:
            config = config_from_meta(meta["config"])
        except Exception:  # noqa: BLE001 (a crafted meta: keep the placeholder)
            pass
        else:
            default = PrecomputeConfig()
            flags = ""
            for field, flag in _FLAGS.items():
                value = getattr(config, field)
                if value != getattr(default, field):
                    shown = ",".join(value) if isinstance(value, tuple) else value
                    flags += f" {flag} {shown}"
    return f"shapecorr precompute {dataset}{flags} --out {cache_dir}"


def cache_file_error(
    path: str | os.PathLike,
    problem: str,
    meta: dict | None = None,
    cache_dir: str | os.PathLike | None = None,
) -> CacheFileError:
    """A :class:`CacheFileError` for the file ``path`` of the cache folder ``cache_dir``
    (default: the file's folder): ``problem`` on one line, then the command that rebuilds
    it."""
    path = Path(path)
    problem = " ".join(str(problem).split())
    where = path.parent if cache_dir is None else Path(cache_dir)
    return CacheFileError(
        f"{path}: {problem}; rerun `{rebuild_command(where, meta)}` (with the options it was "
        f"made with) to rebuild it",
        path,
        problem,
    )


# np.load parses the header of every member it reads with ast.literal_eval, which CPython
# before 3.11.8 and 3.12.2 cannot run in two threads at once: one of them raises "SystemError:
# AST constructor recursion depth mismatch" (gh-106905). The trainer reads patch operators in a
# thread beside the main thread (train.Shape.prefetch), so the cache's readers take turns.
_READING = threading.Lock()

#: Errors that say where the file is, not what it holds: passed on as they are.
_NOT_THE_CONTENTS = (FileNotFoundError, PermissionError, IsADirectoryError, CacheFileError)


def read_members(
    path: str | os.PathLike,
    names: tuple[str, ...],
    optional: tuple[str, ...] = (),
    cache_dir: str | os.PathLike | None = None,
) -> dict[str, np.ndarray]:
    """The members ``names`` (each required) and ``optional`` (where present) of the .npz
    file ``path``, read whole (no pickles), while this thread holds the cache's read lock.
    A file that is not a zip archive, is truncated or corrupt (zip's CRC-32 of each member is
    checked as it is read) or lacks a member raises :class:`CacheFileError`."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
        if magic != b"PK\x03\x04":  # what np.load would take for a pickle or a .npy
            size = path.stat().st_size
            raise cache_file_error(path, f"not an .npz archive ({size} bytes)", None, cache_dir)
        with _READING, np.load(path, allow_pickle=False) as z:
            missing = [n for n in names if n not in z.files]
            if missing:
                raise cache_file_error(
                    path,
                    f"member {', '.join(missing)} missing (has {', '.join(z.files[:12])})",
                    None,
                    cache_dir,
                )
            return {n: z[n] for n in (*names, *optional) if n in z.files}
    except _NOT_THE_CONTENTS:
        raise
    except Exception as e:  # noqa: BLE001 (zipfile, zlib and numpy raise a dozen types)
        raise cache_file_error(
            path, f"unreadable ({type(e).__name__}: {e})", None, cache_dir
        ) from None


def write_atomic(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write ``arrays`` (as :func:`precompute_shape` returns them) and ``meta`` to ``path``
    (compressed .npz, see :func:`_stored`), atomically. The members are deflated by ISA-L
    (:func:`shapecorr.cache.npz.savez_deflated`): a FAUST sample (toolbox operator at 2 %)
    goes from 41.9 to 21.3 MB in about 0.15 s of CPU, where ``numpy.savez_compressed``
    took 1.0 s for 20.9 MB; the files read as before."""
    meta_array = np.array(json.dumps(meta, sort_keys=True))
    stored = _stored(arrays)
    atomic_write(path, lambda f: savez_deflated(f, meta=meta_array, **stored))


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


_KINDS = {"U": "text", "i": "signed integer", "f": "float"}


def _expect(path, meta, name: str, a: np.ndarray, dtype, ndim: int, cache_dir=None) -> None:
    """``a`` (member ``name``) has ``ndim`` dimensions and a dtype of ``dtype`` (a numpy
    dtype or a kind letter of :data:`_KINDS`), or a CacheFileError says so."""
    if isinstance(dtype, str):
        ok, wanted = a.dtype.kind == dtype, _KINDS[dtype]
    else:
        ok, wanted = a.dtype == dtype, np.dtype(dtype).name
    if a.ndim != ndim or not ok:
        raise cache_file_error(
            path, f"{name} is {a.dtype} of shape {a.shape}, not {ndim}-d {wanted}", meta, cache_dir
        )


def _finite(path, meta, name: str, a: np.ndarray, cache_dir=None) -> None:
    if not np.isfinite(a).all():
        i = int(np.flatnonzero(~np.isfinite(a.ravel()))[0])
        raise cache_file_error(
            path, f"{name} holds {a.ravel()[i]} at flat index {i}", meta, cache_dir
        )


def check_labels(labels: np.ndarray, n_classes: int, where: str) -> None:
    """Labels (V,) must be −1 (unknown) or a vertex of the ``n_classes``-vertex reference:
    a ValueError names ``where``, the first bad value, its vertex and the valid range."""
    labels = np.asarray(labels)
    bad = np.flatnonzero((labels < -1) | (labels >= n_classes))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{where}: label {int(labels[i])} at vertex {i} is outside [-1, {n_classes}) "
            f"(-1 unknown, else a vertex of the {n_classes}-vertex reference; "
            f"{bad.size} bad labels in all)"
        )


def _meta(path: Path, a: dict, cache_dir=None) -> dict:
    """The verified meta of a cache file's members ``a``: a JSON object naming the shape and
    holding the settings (``config``), ``n_classes`` and the format it was written in."""
    raw = a["meta"]
    if raw.shape != () or raw.dtype.kind != "U":
        raise cache_file_error(
            path, f"meta is {raw.dtype} of shape {raw.shape}, not a string", None, cache_dir
        )
    try:
        meta = json.loads(str(raw))
    except ValueError as e:
        raise cache_file_error(path, f"meta is not JSON ({e})", None, cache_dir) from None
    if not isinstance(meta, dict):
        raise cache_file_error(path, "meta is not a JSON object", None, cache_dir)
    problem = None
    name, n_classes, version = meta.get("name"), meta.get("n_classes"), meta.get("format")
    if (
        not isinstance(name, str)
        or not name
        or name in (".", "..")
        or any(c in name for c in "/\\\0")
    ):
        problem = f"meta name {name!r} is not a file name"  # names become output files
    elif not isinstance(n_classes, int) or isinstance(n_classes, bool) or n_classes < 1:
        problem = f"meta n_classes {n_classes!r} is not a positive integer"
    elif not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
        problem = f"meta format {version!r} is not one this version reads (1 to {FORMAT_VERSION})"
    else:
        try:
            config = config_from_meta(meta["config"])
            if not all(isinstance(x, int) and x >= 1 for x in (config.n_rho, config.n_theta)):
                raise ValueError(f"n_rho {config.n_rho!r}, n_theta {config.n_theta!r}")
        except Exception as e:  # noqa: BLE001 (KeyError, TypeError, ValueError of a crafted one)
            problem = f"meta config is not a precompute config ({type(e).__name__}: {e})"
    if problem:
        raise cache_file_error(path, problem, meta, cache_dir)
    return meta


def _check_sample(path: Path, a: dict, meta: dict) -> None:
    """Verify the members ``a`` read from a sample file against each other and its meta: the
    sizes the format states (module docstring), dtypes, labels in [−1, n_classes), CSR
    row counts summing to the entries, column indices below V, finite values. Raises
    :class:`CacheFileError` at the first problem."""

    def bad(problem):
        return cache_file_error(path, problem, meta)

    shape = a["patch_shape"]
    _expect(path, meta, "patch_shape", shape, np.int64, 1)
    if shape.shape != (2,):
        raise bad(f"patch_shape has {shape.size} entries, not 2")
    config = meta["config"]
    rows, n = (int(x) for x in shape)
    per_vertex = config["n_rho"] * config["n_theta"]
    if n < 1 or rows != n * per_vertex:
        raise bad(
            f"patch_shape {rows} x {n} is not V·n_rho·n_theta x V for n_rho·n_theta = {per_vertex}"
        )
    if "descriptors" in a:
        d, names = a["descriptors"], a["descriptor_names"]
        _expect(path, meta, "descriptors", d, np.float32, 2)
        _expect(path, meta, "descriptor_names", names, "U", 1)
        if d.shape[0] != n or names.shape != (d.shape[1],):
            raise bad(
                f"descriptors {d.shape} and descriptor_names {names.shape} do not fit the "
                f"{n}-vertex patch operator"
            )
        unknown = set(np.unique(names).tolist()) - set(DESCRIPTOR_BLOCKS)
        if unknown:
            raise bad(f"descriptor_names holds unknown blocks {sorted(unknown)[:3]}")
        _finite(path, meta, "descriptors", d)
    if "labels" in a:
        labels = a["labels"]
        _expect(path, meta, "labels", labels, np.int64, 1)
        if labels.shape != (n,):
            raise bad(f"labels have shape {labels.shape}, not ({n},)")
        try:
            check_labels(labels, meta["n_classes"], "labels")
        except ValueError as e:
            raise bad(str(e)) from None
    if "evals" in a:
        _expect(path, meta, "evals", a["evals"], np.float64, 1)
        _finite(path, meta, "evals", a["evals"])
    if "patch_data" in a:
        indices, data = a["patch_indices"], a["patch_data"]
        _expect(path, meta, "patch_data", data, np.float32, 1)
        if "patch_row_nnz" in a:  # format 3 on: uint16 indices up to 65536 vertices
            counts = a["patch_row_nnz"]
            _expect(path, meta, "patch_row_nnz", counts, np.uint16, 1)
            _expect(path, meta, "patch_indices", indices, np.uint16 if n <= 2**16 else np.int32, 1)
            if counts.shape != (rows,):
                raise bad(f"patch_row_nnz has {counts.size} rows, not {rows}")
            total = int(counts.sum(dtype=np.int64))
        else:  # before format 3: the row pointer itself
            indptr = a["patch_indptr"]
            _expect(path, meta, "patch_indptr", indptr, "i", 1)
            _expect(path, meta, "patch_indices", indices, "i", 1)
            if indptr.shape != (rows + 1,) or indptr[0] != 0 or (np.diff(indptr) < 0).any():
                raise bad(f"patch_indptr is not a row pointer of {rows} rows")
            total = int(indptr[-1])
        if not (total == indices.size == data.size):
            raise bad(
                f"patch rows hold {total} entries in all, but there are {indices.size} "
                f"indices and {data.size} values"
            )
        if indices.size and (int(indices.max()) >= n or int(indices.min()) < 0):
            value = int(indices.max()) if int(indices.max()) >= n else int(indices.min())
            raise bad(f"patch_indices holds {value}, outside [0, {n}) (V = {n} vertices)")
        _finite(path, meta, "patch_data", data)


def _patch(path: Path, a: dict, meta: dict) -> sp.csr_array:
    """The (V·Nρ·Nθ, V) patch matrix of a verified file's members, with int32 indices sorted
    within each row (as torch's CSR kernels assume; a CacheFileError otherwise)."""
    shape = tuple(int(x) for x in a["patch_shape"])
    if "patch_row_nnz" in a:  # format 3
        indptr = np.zeros(shape[0] + 1, dtype=np.int32)
        np.cumsum(a["patch_row_nnz"], out=indptr[1:])
    else:
        indptr = a["patch_indptr"]
    indices = a["patch_indices"].astype(np.int32, copy=False)
    m = sp.csr_array((a["patch_data"], indices, indptr), shape=shape)
    if not m.has_sorted_indices:
        raise cache_file_error(path, "patch_indices are not sorted within each row", meta)
    return m


_PATCH = ("patch_shape", "patch_indices", "patch_data")
_ROWS = ("patch_row_nnz", "patch_indptr")  # one of them, by format


def _read_sample_members(path: Path, names: tuple[str, ...]) -> tuple[dict, dict]:
    """(members, meta) of a sample file, verified (:func:`_check_sample`)."""
    path = Path(path)
    a = read_members(path, ("meta", *names), _ROWS if "patch_data" in names else ())
    meta = _meta(path, a)
    if "patch_data" in names and not any(r in a for r in _ROWS):
        raise cache_file_error(path, "member patch_row_nnz missing", meta)
    _check_sample(path, a, meta)
    return a, meta


def read_meta(path: Path) -> dict:
    """The meta of a cache file (split, name, settings) without reading its arrays;
    verified as a meta (a :class:`CacheFileError` names the file)."""
    path = Path(path)
    return _meta(path, read_members(path, ("meta",)))


def read_descriptors(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """(descriptors (V, D) float32, descriptor_names (D,), labels (V,) int64, meta) of a
    cache file, without reading its patch operator; verified (:class:`CacheFileError`)."""
    a, meta = _read_sample_members(
        path, ("descriptors", "descriptor_names", "labels", "patch_shape")
    )
    return a["descriptors"], a["descriptor_names"], a["labels"], meta


def read_patch(path: Path) -> tuple[sp.csr_array, dict]:
    """(patch matrix, meta) of a cache file, without reading its descriptors: what a
    trainer that keeps the operators on disk reads at each step (FAUST at 3 %: 74 MB in
    memory, read in 1.6–2.1 s on a busy 2-core machine); verified (:class:`CacheFileError`),
    so its column indices are below V and torch may take it without checks."""
    a, meta = _read_sample_members(path, _PATCH)
    return _patch(Path(path), a, meta), meta


def read_sample(path: Path) -> CachedSample:
    """Read a cache file written by :func:`write_atomic` (no pickles are loaded), verified:
    a truncated or corrupt file, a missing member, a wrong dtype or shape, an index out of
    range or a label outside [−1, n_classes) raise :class:`CacheFileError`."""
    a, meta = _read_sample_members(
        path, ("descriptors", "descriptor_names", "labels", "evals", *_PATCH)
    )
    return CachedSample(
        descriptors=a["descriptors"],
        descriptor_names=a["descriptor_names"],
        patch=_patch(Path(path), a, meta),
        labels=a["labels"],
        evals=a["evals"],
        meta=meta,
    )


def read_reference(cache_dir: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float, faces (F, 3) int) of the reference shape a cache's labels
    index, from ``CACHE/reference/mesh.npz`` (written by ``precompute.write_reference``);
    verified (:class:`CacheFileError`)."""
    path = Path(cache_dir) / "reference" / "mesh.npz"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: re-run `shapecorr precompute` into {cache_dir} to write it"
        )
    a = read_members(path, ("vertices", "faces"), cache_dir=cache_dir)
    v, f = a["vertices"], a["faces"]
    problem = None
    if v.ndim != 2 or v.shape[1:] != (3,) or v.dtype.kind != "f" or not len(v):
        problem = f"vertices are {v.dtype} of shape {v.shape}, not (V, 3) float"
    elif f.ndim != 2 or f.shape[1:] != (3,) or f.dtype.kind not in "iu":
        problem = f"faces are {f.dtype} of shape {f.shape}, not (F, 3) integer"
    elif not np.isfinite(v).all():
        problem = "vertices are not all finite"
    elif f.size and (int(f.min()) < 0 or int(f.max()) >= len(v)):
        problem = f"faces index vertices outside [0, {len(v)})"
    if problem:
        raise cache_file_error(path, problem, cache_dir=cache_dir)
    return v, f
