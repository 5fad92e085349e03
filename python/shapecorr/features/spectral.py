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


def laplace_beltrami(
    mesh,
    k: int = 300,
    *,
    mass: str = "voronoi",
    shifts=(-1e-8, -1e-5, -1e-3),
    blas_threads: int | None = 1,
):
    """Smallest ``k`` eigenpairs of a :class:`shapecorr_rs.Mesh` (:class:`Spectrum`).

    Shift-invert around each of ``shifts`` (relative to the mean stiffness diagonal) in turn
    until ARPACK converges; raises :class:`SpectrumError` naming the mesh size otherwise.
    BLAS runs on ``blas_threads`` threads (None: the library's default) while ARPACK works:
    its small dense products gain little from threads, and spinning BLAS threads on busy
    cores make it several times slower (docs/spectral.md, "BLAS threads"; docs/precompute.md).
    """
    if blas_threads is None:
        return _laplace_beltrami(mesh, k, mass, shifts)
    with threadpool_limits(blas_threads, user_api="blas"):
        return _laplace_beltrami(mesh, k, mass, shifts)


def _laplace_beltrami(mesh, k: int, mass: str, shifts) -> Spectrum:
    stiffness, m = mesh.laplacian(mass)
    n = stiffness.shape[0]
    if not 1 <= k < n - 1:
        raise ValueError(f"k must be in [1, V - 2] = [1, {n - 2}], got {k}")
    if not np.all(m > 0):
        raise SpectrumError(f"{int(np.sum(m <= 0))} vertices have zero lumped area")
    massm = sp.diags_array(m)
    scale = float(stiffness.diagonal().mean() / m.mean())
    last = None
    v0 = np.random.default_rng(0).uniform(0.5, 1.5, size=n)
    # Fewer Lanczos vectors than ARPACK's 2k + 1 for large k: on FAUST (k = 300) faster for the
    # same eigenvalues (benches/timing/spectral.py; docs/spectral.md, "Is scipy's shift-invert
    # path slow?").
    ncv = min(n - 1, k + max(k // 4, min(k + 1, 80)))
    for shift in shifts:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", sp.SparseEfficiencyWarning)
                evals, evecs = sla.eigsh(
                    stiffness.tocsc(),
                    k=k,
                    M=massm.tocsc(),
                    sigma=shift * scale,
                    which="LM",
                    v0=v0,  # fixed, so the same mesh gives the same spectrum every run
                    ncv=ncv,
                )
            break
        except (sla.ArpackNoConvergence, RuntimeError) as e:  # factorisation or ARPACK failure
            last = e
    else:
        raise SpectrumError(
            f"eigsh failed for a {n}-vertex mesh with every shift {shifts} (scipy "
            f"{scipy.__version__}): {last}"
        )
    order = np.argsort(evals)
    evals, evecs = np.clip(evals[order], 0.0, None), evecs[:, order]
    return Spectrum(evals=evals, evecs=evecs, mass=np.asarray(m))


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
