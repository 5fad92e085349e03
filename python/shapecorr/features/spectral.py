"""Spectral shape descriptors from the Laplace–Beltrami eigenpairs: HKS, WKS and the
geometry vector.

The eigenproblem S φ = λ M φ (cotangent stiffness S and lumped mass M from the Rust core) is
solved with scipy's ``eigsh`` in shift-invert mode around a small negative shift, which keeps
the factorised matrix S − σM positive definite. Eigenvectors are M-orthonormal.

- HKS (Sun, Ovsjanikov & Guibas 2009): h(x, t) = Σ_i exp(−λ_i t) φ_i(x)², at times
  log-spaced over [4 ln 10 / λ_max, 4 ln 10 / λ_1], each time scaled by the heat trace
  Σ_i exp(−λ_i t) so that scales compare across shapes.
- WKS (Aubry, Schlickewei & Cremers 2011): log-normal energy filters over log λ.
- Geometry vector (Litman & Bronstein 2014, as in the GCNN toolbox): g_j(x) = Σ_i β_j(λ_i)
  φ_i(x)² with cubic B-splines β_j spanning [0, λ_max], λ_max the 99th percentile of the
  training set's eigenvalues (fitted once, saved and reused for test shapes), then each
  vertex's vector L2-normalised.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.interpolate import BSpline
from threadpoolctl import threadpool_limits


class SpectrumError(RuntimeError):
    """The eigensolver failed on a mesh (after every retry)."""


@dataclass(frozen=True)
class Spectrum:
    """k Laplace–Beltrami eigenpairs.

    evals: (k,) float64, ascending, ≥ 0 (the first ≈ 0), in 1 / area units.
    evecs: (V, k) float64, M-orthonormal: evecs.T @ (mass[:, None] * evecs) = I; None for a
        spectrum restored from its squares (:meth:`from_squares`).
    mass: (V,) float64 lumped vertex areas.
    phi2: (V, k) the squared eigenvectors, which is all that HKS, WKS and the geometry vector
        use (and what a cache keeps).
    """

    evals: np.ndarray
    evecs: np.ndarray | None
    mass: np.ndarray
    phi2: np.ndarray | None = None

    def __post_init__(self):
        if self.phi2 is None:
            if self.evecs is None:
                raise ValueError("a Spectrum needs evecs or phi2")
            object.__setattr__(self, "phi2", self.evecs**2)

    @classmethod
    def from_squares(cls, evals: np.ndarray, phi2: np.ndarray) -> Spectrum:
        return cls(evals=np.asarray(evals), evecs=None, mass=np.empty(0), phi2=np.asarray(phi2))

    def rescaled(self, length: float) -> Spectrum:
        """The spectrum of the mesh scaled by 1 / ``length`` (e.g. its geodesic diameter, for
        unit diameter): λ → λ·length², φ → φ·length, mass → mass / length², so HKS, WKS and
        the geometry vector of differently scaled copies of a shape agree."""
        if not (np.isfinite(length) and length > 0):
            raise ValueError(f"length must be positive and finite, got {length}")
        l2 = float(length) ** 2
        return Spectrum(
            evals=self.evals * l2,
            evecs=None if self.evecs is None else self.evecs * length,
            mass=self.mass / l2,
            phi2=self.phi2 * l2,
        )


#: Eigenpairs per shift-invert solve when more are asked for (:func:`laplace_beltrami`).
SLICE_PAIRS = 75


def laplace_beltrami(
    mesh,
    k: int = 300,
    *,
    mass: str = "voronoi",
    shifts=(-1e-8, -1e-5, -1e-3),
    blas_threads: int | None = 1,
    slice_pairs: int | None = SLICE_PAIRS,
):
    """Smallest ``k`` eigenpairs of a :class:`shapecorr_rs.Mesh` (:class:`Spectrum`).

    Shift-invert around each of ``shifts`` (relative to the mean stiffness diagonal) in turn
    until ARPACK converges; raises :class:`SpectrumError` naming the mesh size otherwise.
    BLAS runs on ``blas_threads`` threads (None: the library's default) while ARPACK works:
    its small dense products gain little from threads, and spinning BLAS threads on busy
    cores make it several times slower (docs/spectral.md, "BLAS threads"; docs/precompute.md).

    ``slice_pairs``: when ``k`` is more than 1.5 times this, the spectrum is solved in slices
    of about this many eigenpairs, each a shift-invert solve around its own shift
    (:func:`_sliced`), which is about twice as fast for k = 300 on FAUST: ARPACK's
    orthogonalisation grows with the square of the pairs it holds at once. Slices that do
    not join up (checked) fall back to one solve; None always solves at once.
    """
    if blas_threads is None:
        return _laplace_beltrami(mesh, k, mass, shifts, slice_pairs)
    with threadpool_limits(blas_threads, user_api="blas"):
        return _laplace_beltrami(mesh, k, mass, shifts, slice_pairs)


def _ncv(n: int, k: int) -> int:
    # Fewer Lanczos vectors than ARPACK's 2k + 1 for large k: on FAUST (k = 300) faster for the
    # same eigenvalues (benches/timing/spectral.py; docs/spectral.md, "Is scipy's shift-invert
    # path slow?").
    return min(n - 1, k + max(k // 4, min(k + 1, 80)))


def _slice_ncv(n: int, k: int) -> int:
    # A slice's solve: 1.5 k Lanczos vectors (1.25 k and 2 k timed alike on FAUST;
    # docs/journal/2026-12-22-precompute-speed.md).
    return min(n - 1, max(k + 20, (3 * k) // 2))


def _eigsh(stiffness, massm, k: int, sigma: float, v0, ncv: int):
    """(evals ascending, evecs) of the ``k`` eigenpairs nearest ``sigma``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sp.SparseEfficiencyWarning)
        evals, evecs = sla.eigsh(stiffness, k=k, M=massm, sigma=sigma, which="LM", v0=v0, ncv=ncv)
    order = np.argsort(evals)
    return evals[order], evecs[:, order]


def _sliced(stiffness, massm, k: int, sigma: float, v0, size: int):
    """The ``k`` smallest eigenpairs in slices of about ``size``, or None when two slices
    do not join up (the caller then solves at once).

    The first slice is the ``size`` pairs nearest ``sigma`` (below the spectrum: the
    smallest). Each next one is the pairs nearest a shift placed so that it overlaps the
    pairs known so far by about a fifth of a slice, the eigenvalues taken to grow linearly
    with their index (Weyl's law on a surface). A shift-invert solve holds every eigenvalue
    within its farthest one's distance of the shift, so in the overlap both slices hold
    the same eigenvalues: they are cut at the widest gap there (never inside a cluster of
    near-equal eigenvalues, whose eigenvectors each solve may rotate differently), after
    checking that both count the same eigenvalues below the cut."""
    n = stiffness.shape[0]
    vals, vecs = _eigsh(stiffness, massm, size, sigma, v0, _slice_ncv(n, size))
    for _ in range(4 * (k // size + 1)):
        if len(vals) >= k:
            return vals[:k], vecs[:, :k]
        have, overlap = len(vals), max(8, size // 5)
        new = min(size, k - have)
        count = overlap + new + overlap // 2  # a margin above k for the last slice
        top = vals[-1] * (have + new + overlap // 2) / max(have - 1, 1)
        shift = 0.5 * (vals[have - overlap] + top)
        w, v = _eigsh(stiffness, massm, count, shift, v0, _slice_ncv(n, count))
        reach = float(np.abs(w - shift).max()) * (1 - 1e-9)
        floor, ceiling = shift - reach, shift + reach  # w holds every eigenvalue between
        shared = vals[vals > floor]
        if len(shared) < 2:
            return None
        gaps = np.diff(shared)
        i = int(np.argmax(gaps))
        if gaps[i] <= 1e-6 * vals[-1]:
            return None
        cut = 0.5 * (shared[i] + shared[i + 1])
        if np.sum((w > floor) & (w < cut)) != np.sum((vals > floor) & (vals < cut)):
            return None
        fresh = (w > cut) & (w < ceiling)
        if not fresh.any() or w[fresh][-1] <= vals[-1]:
            return None
        old = vals < cut
        vals = np.concatenate([vals[old], w[fresh]])
        vecs = np.concatenate([vecs[:, old], v[:, fresh]], axis=1)
    return None


def _laplace_beltrami(mesh, k: int, mass: str, shifts, slice_pairs: int | None) -> Spectrum:
    stiffness, m = mesh.laplacian(mass)
    n = stiffness.shape[0]
    if not 1 <= k < n - 1:
        raise ValueError(f"k must be in [1, V - 2] = [1, {n - 2}], got {k}")
    if not np.all(m > 0):
        raise SpectrumError(f"{int(np.sum(m <= 0))} vertices have zero lumped area")
    if slice_pairs is not None and slice_pairs < 1:
        raise ValueError(f"slice_pairs must be at least 1 or None, got {slice_pairs}")
    stiffness, massm = stiffness.tocsc(), sp.diags_array(m).tocsc()
    scale = float(stiffness.diagonal().mean() / m.mean())
    v0 = np.random.default_rng(0).uniform(0.5, 1.5, size=n)  # fixed: the same mesh gives
    # the same spectrum every run
    solved = None
    if slice_pairs is not None and k > 1.5 * slice_pairs and k + slice_pairs < n - 1:
        try:
            solved = _sliced(stiffness, massm, k, shifts[0] * scale, v0, slice_pairs)
        except (sla.ArpackNoConvergence, RuntimeError):
            solved = None  # solved at once below, with every shift
    last = None
    for shift in shifts if solved is None else ():
        try:
            solved = _eigsh(stiffness, massm, k, shift * scale, v0, _ncv(n, k))
            break
        except (sla.ArpackNoConvergence, RuntimeError) as e:  # factorisation or ARPACK failure
            last = e
    if solved is None:
        raise SpectrumError(
            f"eigsh failed for a {n}-vertex mesh with every shift {shifts} (scipy "
            f"{scipy.__version__}): {last}"
        )
    evals, evecs = solved
    return Spectrum(evals=np.clip(evals, 0.0, None), evecs=evecs, mass=np.asarray(m))


def hks(spectrum: Spectrum, n_times: int = 101) -> np.ndarray:
    """Heat kernel signature, (V, n_times) float64, scaled by the heat trace per time."""
    lam = spectrum.evals
    positive = lam[lam > 1e-12 * max(lam[-1], 1e-300)]
    t = np.geomspace(4 * np.log(10) / lam[-1], 4 * np.log(10) / positive[0], n_times)
    heat = np.exp(-np.outer(lam, t))  # (k, T)
    sig = spectrum.phi2 @ heat
    return sig / heat.sum(axis=0, keepdims=True)


def wks(spectrum: Spectrum, n_energies: int = 100, variance: float = 6.0) -> np.ndarray:
    """Wave kernel signature, (V, n_energies) float64, each energy normalised."""
    lam = spectrum.evals
    keep = lam > 1e-12 * max(lam[-1], 1e-300)
    log_l = np.log(lam[keep])
    e = np.linspace(log_l[0], log_l[-1], n_energies)
    sigma = variance * (e[1] - e[0]) if n_energies > 1 else 1.0
    filt = np.exp(-((e[None, :] - log_l[:, None]) ** 2) / (2 * sigma**2))  # (k', E)
    sig = spectrum.phi2[:, keep] @ filt
    return sig / filt.sum(axis=0, keepdims=True)


def bspline_basis(values: np.ndarray, n_basis: int, upper: float) -> np.ndarray:
    """``n_basis`` cubic B-splines with uniform knots spanning [0, upper], evaluated at
    ``values``: (len(values), n_basis). Values above ``upper`` get zero weight."""
    if not upper > 0:
        raise ValueError(f"the upper end of the eigenvalue range must be positive, got {upper}")
    degree = 3
    inner = np.linspace(0.0, upper, n_basis - degree + 1)
    knots = np.concatenate([np.zeros(degree), inner, np.full(degree, upper)])
    x = np.clip(values, 0.0, upper)
    basis = BSpline.design_matrix(x, knots, degree).toarray()
    basis[values > upper] = 0.0
    return basis


def fit_geometry_vector_range(train_spectra, percentile: float = 99.0) -> float:
    """λ_max for the geometry vector: the ``percentile`` of all training eigenvalues."""
    return float(np.percentile(np.concatenate([s.evals for s in train_spectra]), percentile))


def geometry_vector(spectrum: Spectrum, lambda_max: float, n_basis: int = 150) -> np.ndarray:
    """Geometry vector, (V, n_basis) float64, each row L2-normalised."""
    beta = bspline_basis(spectrum.evals, n_basis, lambda_max)  # (k, B)
    g = spectrum.phi2 @ beta
    norms = np.linalg.norm(g, axis=1, keepdims=True)
    return g / np.where(norms > 0, norms, 1.0)
