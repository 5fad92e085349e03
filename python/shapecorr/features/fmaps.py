"""Functional maps (Ovsjanikov et al. 2012) with ICP and ZoomOut (Melzi et al. 2019)
refinement: the axiomatic baseline of the thesis's Table 4.1, and a refinement step for any
point map, the network's included.

Conventions. A point map ``p2p`` sends every vertex s of a *source* shape S (the shape to be
labelled) to a vertex ``p2p[s]`` of the *target* T (the reference). Its functional map
``C`` (k_S, k_T) pulls functions on T back to S in the spectral bases: with Φ_S (V_S, k_S)
M_S-orthonormal and Φ_T (V_T, k_T),

    C = Φ_Sᵀ M_S Φ_T[p2p],   and back (C near orthogonal):
    p2p[s] = argmin_t ‖Φ_T[t] Cᵀ − Φ_S[s]‖.

This is pyFM's ``FM_12`` with shape 1 = T and shape 2 = S (``benches/timing/fmaps_peer.py`` runs
both on the same pair). The point map from C is by default the papers' nearest-neighbour
search of Φ_S against Φ_T Cᵀ (:func:`fmap_to_p2p`).

The initial map minimises descriptor preservation plus Laplacian commutativity,

    ‖C A_T − A_S‖² + μ ‖C Λ_T − Λ_S C‖²,

where A = Φᵀ M F are the spectral coefficients of the descriptor columns F (each column
M-normalised) and Λ the eigenvalues of each shape at unit area, divided by the target's
k-th. With descriptor commutativity (and optionally orientation) terms added, the energy
stays quadratic in C and is solved exactly through its k² × k² normal equations
(:func:`descriptor_fmap`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

import shapecorr_rs as sc
from shapecorr.features import spectral


@dataclass(frozen=True)
class Basis:
    """A shape's spectral basis at unit surface area.

    evals (k,), evecs (V, k) M-orthonormal, mass (V,) lumped vertex areas (summing to 1),
    vertices (V, 3) scaled to unit area, faces (F, 3).
    """

    evals: np.ndarray
    evecs: np.ndarray
    mass: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray

    @classmethod
    def from_arrays(cls, vertices: np.ndarray, faces: np.ndarray, k: int = 100) -> Basis:
        """The first ``k`` Laplace–Beltrami eigenpairs of a mesh given as arrays."""
        mesh = sc.Mesh(vertices, faces)
        s = spectral.laplace_beltrami(mesh, k)
        length = float(np.sqrt(s.mass.sum()))
        s = s.rescaled(length)
        v = np.asarray(vertices, dtype=np.float64) / length
        return cls(s.evals, s.evecs, s.mass, v, np.asarray(faces, dtype=np.int64))

    @property
    def spectrum(self) -> spectral.Spectrum:
        return spectral.Spectrum(evals=self.evals, evecs=self.evecs, mass=self.mass)

    @property
    def k(self) -> int:
        return self.evals.shape[0]

    def project(self, f: np.ndarray, k: int | None = None) -> np.ndarray:
        """Spectral coefficients (k, D) of per-vertex functions ``f`` (V, D)."""
        phi = self.evecs[:, : k or self.k]
        return phi.T @ (self.mass[:, None] * f)


def default_descriptors(basis: Basis, n_hks: int = 100, n_wks: int = 100) -> np.ndarray:
    """HKS and WKS of a basis (V, n_hks + n_wks), the classical functional-map descriptors."""
    s = basis.spectrum
    return np.hstack([spectral.hks(s, n_hks), spectral.wks(s, n_wks)])


def _face_gradients(basis: Basis) -> tuple[sp.csr_array, np.ndarray]:
    """The gradient of piecewise-linear vertex functions, (3F, V) with rows (x, y, z) of
    face 0, then of face 1, …, and the unit face normals (F, 3)."""
    v, f = basis.vertices, basis.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    double_area = np.linalg.norm(n, axis=1)
    n = n / np.maximum(double_area, 1e-300)[:, None]
    rows, cols, vals = [], [], []
    for corner in range(3):  # ∇φ_i = n × e_i / (2A), e_i the edge opposite corner i
        e = v[f[:, (corner + 2) % 3]] - v[f[:, (corner + 1) % 3]]
        g = np.cross(n, e) / np.maximum(double_area, 1e-300)[:, None]
        for axis in range(3):
            rows.append(3 * np.arange(len(f)) + axis)
            cols.append(f[:, corner])
            vals.append(g[:, axis])
    shape = (3 * len(f), len(v))
    grad = sp.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape)
    return grad, n


def orientation_operators(basis: Basis, f: np.ndarray, k: int) -> np.ndarray:
    """Ren et al.'s (2018) orientation operators in the spectral basis, (D, k, k): for
    each descriptor column d, g ↦ ⟨n × ∇f_d, ∇g⟩, taken per face, averaged to the vertices
    by area, projected on the first k eigenfunctions."""
    grad, normals = _face_gradients(basis)
    v, faces = basis.vertices, basis.faces
    area = 0.5 * np.linalg.norm(
        np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]), axis=1
    )
    nf = len(faces)
    # face → vertex: each vertex averages its faces' values weighted by area / 3 / mass
    rows = faces.ravel()
    cols = np.repeat(np.arange(nf), 3)
    w = np.repeat(area / 3.0, 3) / basis.mass[rows]
    to_vertex = sp.csr_array((w, (rows, cols)), shape=(len(v), nf))
    phi = basis.evecs[:, :k]
    grad_phi = (grad @ phi).reshape(nf, 3, k)
    grad_f = (grad @ f).reshape(nf, 3, -1)
    rot = np.cross(normals[:, :, None], grad_f, axis=1)  # (F, 3, D)
    out = np.empty((f.shape[1], k, k))
    for d in range(f.shape[1]):
        per_face = np.einsum("fx,fxk->fk", rot[:, :, d], grad_phi)
        out[d] = phi.T @ (basis.mass[:, None] * (to_vertex @ per_face))
    return out


def multiplication_operators(basis: Basis, f: np.ndarray, k: int) -> np.ndarray:
    """Descriptor multiplication operators (Nogneng & Ovsjanikov 2017), (D, k, k):
    Φᵀ M diag(f_d) Φ for each column d."""
    phi = basis.evecs[:, :k]
    return np.einsum("vk,v,vd,vl->dkl", phi, basis.mass, f, phi, optimize=True)


def _norms(basis: Basis, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M-norms of the descriptor columns and which of them are not (numerically) zero."""
    norms = np.sqrt(basis.mass @ (f * f))
    return norms, norms > 1e-12 * max(norms.max(initial=0.0), 1e-300)


def _normalised_pair(
    source: Basis, target: Basis, f_s: np.ndarray, f_t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The descriptor columns nonzero on both shapes, each scaled to unit M-norm so none
    dominates the energy; a column that vanishes on either shape is dropped on both."""
    n_s, keep_s = _norms(source, f_s)
    n_t, keep_t = _norms(target, f_t)
    keep = keep_s & keep_t
    if not keep.any():
        raise ValueError("every descriptor column is zero on one of the shapes")
    return f_s[:, keep] / n_s[keep], f_t[:, keep] / n_t[keep]


def _commutator_normal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """KᵀK for ‖C A − B C‖² = ‖K vec(C)‖² (row-major vec), A and B (k, k)."""
    k = a.shape[0]
    eye = np.eye(k)
    return np.kron(eye, a @ a.T) - np.kron(b, a) - np.kron(b.T, a.T) + np.kron(b.T @ b, eye)


def descriptor_fmap(
    source: Basis,
    target: Basis,
    desc_source: np.ndarray,
    desc_target: np.ndarray,
    k: int = 30,
    *,
    w_lap: float = 1e-2,
    w_dcomm: float = 1e-1,
    w_orient: float = 0.0,
    operator_step: int = 5,
) -> np.ndarray:
    """The (k, k) functional map minimising

        ‖C A_T − A_S‖² + w_lap Σ_ij (λ_T,j − λ_S,i)² C_ij²
          + w_dcomm Σ_d ‖C D_T,d − D_S,d C‖² + w_orient Σ_d ‖C O_T,d − O_S,d C‖²,

    with A the spectral coefficients of the M-normalised descriptor columns, D their
    multiplication operators and O their orientation operators (every ``operator_step``-th
    column), eigenvalues divided by the target's k-th. The energy is quadratic in C, so it
    is solved exactly through its k² × k² normal equations.

    ``desc_source`` (V_S, D) and ``desc_target`` (V_T, D) are the same descriptors on both
    shapes, oriented consistently (the orientation term prefers orientation-preserving
    maps, which tells left from right).
    """
    if desc_source.shape[1] != desc_target.shape[1]:
        raise ValueError(
            f"descriptor widths differ: {desc_source.shape[1]} vs {desc_target.shape[1]}"
        )
    if not (np.isfinite(desc_source).all() and np.isfinite(desc_target).all()):
        raise ValueError("descriptors contain NaN or infinite values")
    if not 2 <= k <= min(source.k, target.k):
        raise ValueError(f"k = {k} must be in [2, {min(source.k, target.k)}] (the bases' sizes)")
    ds, dt = _normalised_pair(source, target, desc_source, desc_target)
    a_s, a_t = source.project(ds, k), target.project(dt, k)  # (k, D)
    scale = target.evals[k - 1]
    lam_s, lam_t = source.evals[:k] / scale, target.evals[:k] / scale
    h = np.kron(np.eye(k), a_t @ a_t.T)
    h += np.diag(w_lap * ((lam_t[None, :] - lam_s[:, None]) ** 2).ravel())
    rhs = (a_s @ a_t.T).ravel()
    some = slice(None, None, operator_step)
    terms = ((w_dcomm, multiplication_operators), (w_orient, orientation_operators))
    for weight, operators in terms:
        if weight:
            ops_t, ops_s = operators(target, dt[:, some], k), operators(source, ds[:, some], k)
            for o_t, o_s in zip(ops_t, ops_s, strict=True):
                h += weight * _commutator_normal(o_t, o_s)
    return np.linalg.solve(h, rhs).reshape(k, k)


def nearest_rows(query: np.ndarray, data: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Index into ``data`` (N, d) of the nearest row to each row of ``query`` (Q, d)."""
    d2 = np.einsum("ij,ij->i", data, data)
    out = np.empty(query.shape[0], dtype=np.int64)
    for a in range(0, query.shape[0], chunk):
        q = query[a : a + chunk]
        out[a : a + chunk] = np.argmin(d2[None, :] - 2.0 * (q @ data.T), axis=1)
    return out


def fmap_to_p2p(c: np.ndarray, source: Basis, target: Basis, adjoint: bool = False) -> np.ndarray:
    """Point map (V_S,) into the target from a (k_S, k_T) functional map.

    By default as in the functional-map and ZoomOut papers (and pyFM's default): the
    target's spectral embedding mapped by Cᵀ, nearest to the source's, p2p[s] =
    argmin_t ‖Φ_T[t] Cᵀ − Φ_S[s]‖, which assumes C near orthogonal. With ``adjoint``,
    p2p[s] = argmin_t ‖Φ_T[t] − (Φ_S C)[s]‖ instead.
    """
    ks, kt = c.shape
    if adjoint:
        return nearest_rows(source.evecs[:, :ks] @ c, target.evecs[:, :kt])
    return nearest_rows(source.evecs[:, :ks], target.evecs[:, :kt] @ c.T)


def p2p_to_fmap(p2p: np.ndarray, source: Basis, target: Basis, k_s: int, k_t: int) -> np.ndarray:
    """The (k_S, k_T) functional map of a point map (V_S,) into the target."""
    return source.project(target.evecs[p2p, :k_t], k_s)


def icp_refine(c: np.ndarray, source: Basis, target: Basis, n_iter: int = 10) -> np.ndarray:
    """Orthogonal ICP in the spectral domain: alternate the point map and the nearest
    orthogonal functional map (square maps only)."""
    k = c.shape[0]
    if c.shape != (k, k):
        raise ValueError(f"ICP refines a square map, got {c.shape}")
    for _ in range(n_iter):
        u, _, vt = np.linalg.svd(p2p_to_fmap(fmap_to_p2p(c, source, target), source, target, k, k))
        new = u @ vt
        if np.allclose(new, c, atol=1e-10):
            break
        c = new
    return c


def zoomout(
    c: np.ndarray,
    source: Basis,
    target: Basis,
    k_final: int,
    step: int = 1,
    samples: np.ndarray | None = None,
) -> np.ndarray:
    """ZoomOut: grow a square map from its size to ``k_final`` by ``step``, each time
    through the point map; returns the (k_final, k_final) map.

    With ``samples`` (indices of source vertices) each step maps only those vertices and
    fits the next map to them by least squares, as pyFM's subsampled ZoomOut does: about
    V_S / len(samples) times less work on large meshes."""
    k = c.shape[0]
    if c.shape != (k, k):
        raise ValueError(f"ZoomOut grows a square map, got {c.shape}")
    if step < 1:
        raise ValueError(f"step must be at least 1, got {step}")
    if k_final > min(source.k, target.k):
        raise ValueError(f"k_final = {k_final} exceeds the bases' sizes {source.k}, {target.k}")
    while k < k_final:
        ks = c.shape[0]
        k = min(k + step, k_final)
        if samples is None:
            c = p2p_to_fmap(fmap_to_p2p(c, source, target), source, target, k, k)
        else:
            phi_s = source.evecs[samples]
            p2p = nearest_rows(phi_s[:, :ks], target.evecs[:, :ks] @ c.T)
            c = np.linalg.lstsq(phi_s[:, :k], target.evecs[p2p, :k], rcond=None)[0]
    return c


def area_samples(basis: Basis, n: int, seed: int = 0) -> np.ndarray | None:
    """``n`` distinct vertices drawn with probability ∝ their area (None if n ≤ 0 or the
    mesh has no more than n vertices), sorted."""
    v = basis.mass.shape[0]
    if n <= 0 or v <= n:
        return None
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(v, size=n, replace=False, p=basis.mass / basis.mass.sum()))


def refine_p2p(
    p2p: np.ndarray, source: Basis, target: Basis, k_start: int = 20, k_final: int = 100
) -> np.ndarray:
    """ZoomOut applied to any point map (e.g. the network's): its (k_start, k_start)
    functional map grown to k_final, and back to a point map."""
    p2p = np.asarray(p2p)
    n_s, n_t = source.evecs.shape[0], target.evecs.shape[0]
    if p2p.shape != (n_s,) or not np.issubdtype(p2p.dtype, np.integer):
        raise ValueError(f"p2p must be ({n_s},) integers, one per source vertex; got {p2p.shape}")
    if p2p.min() < 0 or p2p.max() >= n_t:
        raise ValueError(
            f"p2p must index target vertices in [0, {n_t}); got {p2p.min()}…{p2p.max()}"
        )
    if not 1 <= k_start <= k_final <= min(source.k, target.k):
        raise ValueError(
            f"need 1 <= k_start ({k_start}) <= k_final ({k_final}) <= the bases' sizes "
            f"({source.k}, {target.k})"
        )
    c = p2p_to_fmap(p2p.astype(np.int64), source, target, k_start, k_start)
    return fmap_to_p2p(zoomout(c, source, target, k_final), source, target)


@dataclass(frozen=True)
class FmapConfig:
    """Settings of the functional-map baseline.

    k: size of the initial map; w_*: weights of :func:`descriptor_fmap`; icp: ICP iterations on the
    initial map (0: none); zoomout_to: final size after ZoomOut (0 or ≤ k: none); n_eigen:
    eigenpairs computed per shape (≥ both sizes); zoomout_samples: source vertices each
    ZoomOut step maps (0: all; :func:`zoomout`'s subsampling, for large meshes).
    """

    k: int = 30
    w_lap: float = 1e-2
    w_dcomm: float = 1e-1
    w_orient: float = 0.0
    icp: int = 10
    zoomout_to: int = 100
    n_eigen: int = 100
    zoomout_samples: int = 0


def match(
    source: Basis,
    target: Basis,
    desc_source: np.ndarray,
    desc_target: np.ndarray,
    config: FmapConfig = FmapConfig(),
) -> np.ndarray:
    """Point map (V_S,) from the source into the target by the whole pipeline:
    descriptor map → ICP → ZoomOut."""
    c = descriptor_fmap(
        source,
        target,
        desc_source,
        desc_target,
        config.k,
        w_lap=config.w_lap,
        w_dcomm=config.w_dcomm,
        w_orient=config.w_orient,
    )
    if config.icp:
        c = icp_refine(c, source, target, config.icp)
    if config.zoomout_to > config.k:
        samples = area_samples(source, config.zoomout_samples)
        c = zoomout(c, source, target, config.zoomout_to, samples=samples)
    return fmap_to_p2p(c, source, target)
