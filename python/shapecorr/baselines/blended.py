"""Blended intrinsic maps (Kim, Lipman & Funkhouser, SIGGRAPH 2011): the conformal baseline
of the thesis's Table 4.1.

A genus-0 surface can be mapped conformally onto the extended complex plane, and any two
such flattenings of near-isometric shapes differ, near the right correspondence, by a
Möbius transformation, fixed by three point pairs. The method, for a source S (the shape
to be labelled) and a target T (the reference):

1. **Flattening** (:func:`conformal_flattening`): each shape is mapped to the plane by
   the Haker et al. (2000) / Angenent et al. (1999) construction: one face is punctured and
   a single sparse cotangent-Laplacian system, Δz = (∂_u − i ∂_v) δ_p, gives a discrete
   harmonic map of the punctured surface onto the plane, with a simple pole at the puncture.
   The paper uses mid-edge uniformization instead (a non-conforming discretisation whose
   real and imaginary parts are exact conjugates). We use vertex-based linear elements
   because they need nothing beyond the cotangent Laplacian the Rust core already builds,
   give one coordinate per vertex (the mid-edge map lives on edge midpoints and has to be
   interpolated back), and are conformal to within a few degrees on smooth meshes away
   from the puncture (``tests/baselines/test_blended.py``).
2. **Samples** (:func:`shape_samples`): local maxima of the average geodesic distance
   (AGD, the extremities: hands, feet, head), then farthest-point samples by geodesic
   distance from them, as in the paper.
3. **Candidate conformal maps** (:func:`candidate_families`, :func:`candidate_maps`): for
   triplets of source samples and ordered triplets of target samples, the Möbius
   transformation taking the three flattened source points to the three flattened target
   points; each source point then goes to the nearest flattened target vertex. Möbius maps
   preserve orientation, so a left–right mirrored correspondence is never one of them. Each
   candidate is scored first on the samples by Möbius voting's criterion (Lipman &
   Funkhouser 2009): the fraction of mapped source samples that are mutually nearest (by
   target geodesic distance) to a target sample; the best are then mapped densely and scored
   by the paper's area distortion, ∫ c(p) dA with c the per-vertex confidence below. These
   are grouped into families of mutually consistent maps, and one family's best ``n_blend``
   maps are kept.
4. **Blending** (:func:`blend`): each kept map m_i gets a per-vertex confidence c_i(p)
   from its local area distortion, and p goes to the point minimising the confidence-
   weighted sum of squared geodesic distances to all maps' images of p, searched among
   those images.

Where this departs from the paper: the flattening (above); triplets are not drawn blindly
but only among those whose three pairwise geodesic distances agree on both shapes to
within ``distance_tolerance`` (so the scoring budget goes to plausible ones); the
confidence is c = exp(−(log r)² / 2σ²) of the area ratio r of the map at p, smoothed over
a few rings, a form of our choosing (the paper's is also a function of the area
distortion); the maps to blend are chosen by our own rule, not the paper's: candidates are
grouped greedily into families that agree on the samples, and of the families covering the
most area with confidence the one whose blend is most confident wins (this is what keeps
most maps from mixing the right correspondence with its front-to-back turned twin, and it
still fails on 8 of FAUST's 20 test shapes, docs/baselines.md); the weighted geodesic
centroid is searched only among the candidates' images of p, with exact geodesics on the
target; images are snapped to the nearest target vertex (evaluation is per vertex).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.spatial import cKDTree

import shapecorr_rs as sc


def _mesh_arrays(vertices, faces) -> tuple[sc.Mesh, np.ndarray, np.ndarray]:
    """The core's mesh (which checks the arrays' shapes and indices), and the arrays as
    float64 (V, 3) and int64 (F, 3)."""
    mesh = sc.Mesh(vertices, faces)
    return mesh, np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def _check_sphere(mesh: sc.Mesh, faces: np.ndarray) -> None:
    """A closed, connected genus-0 mesh, or a ValueError saying which it is not."""
    if len(mesh.boundary_vertices):
        raise ValueError(
            f"conformal flattening needs a closed surface; this mesh has "
            f"{len(mesh.boundary_vertices)} boundary vertices (fill the holes first)"
        )
    euler = mesh.n_vertices - len(faces) * 3 // 2 + len(faces)
    if euler != 2:
        raise ValueError(
            f"conformal flattening needs a genus-0 surface (Euler characteristic 2), "
            f"this mesh has {euler} (genus {(2 - euler) // 2})"
        )


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) triangle areas; for (V, 2) or complex (V,) vertices, signed areas in the plane
    (positive for counter-clockwise faces)."""
    v = np.asarray(vertices)
    if np.iscomplexobj(v):
        a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
        return 0.5 * np.imag(np.conj(b - a) * (c - a))
    e1, e2 = v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def conformal_flattening(vertices, faces, puncture: int = 0) -> np.ndarray:
    """A discrete conformal map (V,) complex of a closed genus-0 mesh minus the face
    ``puncture`` onto the plane (Haker et al. 2000; Angenent et al. 1999).

    The map z solves Δz = (∂_u − i ∂_v) δ_p for p in the punctured face, with (u, v)
    orthonormal coordinates of that face (u along its first edge, v = n × u), in linear
    finite elements: S z = b, S the cotangent stiffness and b_j = ∂_u φ_j − i ∂_v φ_j on the
    punctured face for its three corners j (zero elsewhere); z has a simple pole at p, so the
    punctured face covers the outside of the image and the rest of the surface fills the
    triangle spanned by the images of its three corners. S is singular (constants), so one
    vertex is pinned at 0. The result is conjugated if needed so that the other faces are
    counter-clockwise in the plane: flattenings of consistently oriented meshes then share
    an orientation, and the Möbius maps between them preserve it.
    """
    mesh, v, f = _mesh_arrays(vertices, faces)
    _check_sphere(mesh, f)
    if not 0 <= puncture < len(f):
        raise ValueError(f"puncture must be a face index in [0, {len(f)}), got {puncture}")
    stiffness, _ = mesh.laplacian()
    corners = f[puncture]
    p = v[corners]
    normal = np.cross(p[1] - p[0], p[2] - p[0])
    double_area = np.linalg.norm(normal)
    normal /= double_area
    e_u = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    e_v = np.cross(normal, e_u)
    b = np.zeros(len(v), dtype=np.complex128)
    for j in range(3):  # ∇φ_j = n × e_j / (2A), e_j the edge opposite corner j
        grad = np.cross(normal, p[(j + 2) % 3] - p[(j + 1) % 3]) / double_area
        b[corners[j]] += grad @ e_u - 1j * (grad @ e_v)
    pin = int(np.setdiff1d(np.arange(len(v)), corners)[0])
    keep = np.ones(len(v), dtype=bool)
    keep[pin] = False
    solve = sla.factorized(sp.csc_matrix(stiffness[keep][:, keep]))
    z = np.zeros(len(v), dtype=np.complex128)
    z[keep] = solve(b[keep].real) + 1j * solve(b[keep].imag)
    others = np.ones(len(f), dtype=bool)
    others[puncture] = False
    if np.median(np.sign(face_areas(z, f[others]))) < 0:
        z = np.conj(z)
    return z


def mobius_from_triplets(z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Möbius transformations (..., 2, 2) complex, determinant 1, taking the three points
    z[..., k] to w[..., k] (k = 0, 1, 2); z and w are (..., 3) complex, each triple distinct.

    The map is w ↦ (a w + b) / (c w + d) with [[a, b], [c, d]] the matrix: the composition
    of the map sending z to (0, 1, ∞) with the inverse of the one sending w there.
    """
    z, w = np.asarray(z, dtype=np.complex128), np.asarray(w, dtype=np.complex128)
    if z.shape != w.shape or z.shape[-1:] != (3,):
        raise ValueError(f"z and w must both be (..., 3), got {z.shape} and {w.shape}")

    def to_standard(t):  # t ↦ (t − t0)(t1 − t2) / ((t − t2)(t1 − t0))
        m = np.empty((*t.shape[:-1], 2, 2), dtype=np.complex128)
        m[..., 0, 0] = t[..., 1] - t[..., 2]
        m[..., 0, 1] = -t[..., 0] * (t[..., 1] - t[..., 2])
        m[..., 1, 0] = t[..., 1] - t[..., 0]
        m[..., 1, 1] = -t[..., 2] * (t[..., 1] - t[..., 0])
        return m

    mz, mw = to_standard(z), to_standard(w)
    inv_w = np.empty_like(mw)  # the adjugate, the inverse up to scale
    inv_w[..., 0, 0], inv_w[..., 1, 1] = mw[..., 1, 1], mw[..., 0, 0]
    inv_w[..., 0, 1], inv_w[..., 1, 0] = -mw[..., 0, 1], -mw[..., 1, 0]
    m = inv_w @ mz
    det = m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]
    if not np.all(np.abs(det) > 0):
        raise ValueError("a triple of points is not distinct")
    return m / np.sqrt(det)[..., None, None]


def apply_mobius(m: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(a z + b) / (c z + d) for each transformation m (..., 2, 2) and points z (..., N)."""
    a, b = m[..., 0, 0, None], m[..., 0, 1, None]
    c, d = m[..., 1, 0, None], m[..., 1, 1, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        return (a * z + b) / (c * z + d)


def mobius_log_scale(m: np.ndarray, z: np.ndarray) -> np.ndarray:
    """log |m'(z)|² (..., N), the log of the area scale of m at z (determinant 1)."""
    c, d = m[..., 1, 0, None], m[..., 1, 1, None]
    with np.errstate(divide="ignore"):
        return -4.0 * np.log(np.abs(c * z + d))


def _vertex_faces(faces: np.ndarray, n_vertices: int, weights=None) -> sp.csr_array:
    """(V, F) incidence, entry weights[f] (default 1) where vertex v is a corner of face f."""
    w = np.ones(len(faces)) if weights is None else np.asarray(weights, dtype=np.float64)
    rows = faces.ravel()
    cols = np.repeat(np.arange(len(faces)), 3)
    return sp.csr_array((np.repeat(w, 3), (rows, cols)), shape=(n_vertices, len(faces)))


def _smoothing(faces: np.ndarray, n_vertices: int) -> sp.csr_array:
    """(V, V) row-stochastic average over each vertex and its one ring."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    rows = np.concatenate([e[:, 0], e[:, 1], np.arange(n_vertices)])
    cols = np.concatenate([e[:, 1], e[:, 0], np.arange(n_vertices)])
    a = sp.csr_array((np.ones(len(rows)), (rows, cols)), shape=(n_vertices, n_vertices))
    a.data[:] = 1.0  # an edge seen from both of its faces counts once
    return sp.csr_array(a / a.sum(axis=1)[:, None])


def _extremities(
    mesh: sc.Mesh, agd: np.ndarray, radius: float, max_count: int, threads: int | None
) -> tuple[list[int], list[np.ndarray]]:
    """Local maxima of ``agd`` over geodesic disks of ``radius``, highest first (at most
    ``max_count``), and their distance rows: non-maximum suppression in order of AGD, each
    candidate kept only if no vertex within the radius has a higher AGD."""
    order = np.argsort(-agd, kind="stable")
    suppressed = np.zeros(len(agd), dtype=bool)
    chosen, rows = [], []
    for v in order:
        if len(chosen) >= max_count or agd[v] < np.median(agd):
            break
        if suppressed[v]:
            continue
        d = mesh.geodesic_distances(np.array([v]), threads=threads)[0]
        near = d < radius
        if agd[near].max() <= agd[v]:
            chosen.append(int(v))
            rows.append(d)
            suppressed |= near
        else:
            suppressed |= d < 0.5 * radius  # on the slope of a higher point
    return chosen, rows


@dataclass(frozen=True)
class FlatShape:
    """A shape prepared for blended intrinsic maps, at unit surface area.

    vertices (V, 3) float64 scaled to unit area; faces (F, 3) int64; z (V,) complex128 the
    conformal flattening (:func:`conformal_flattening`), punctured at face ``puncture``;
    log_scale (V,) log of each vertex's area on the surface over its area in the plane;
    vertex_area (V,) barycentric vertex areas (sum 1); samples (N,) int64 vertices, the
    ``n_extremities`` local maxima of the average geodesic distance first, then farthest
    points; sample_distances (N, V) float32 geodesic distances (unit area) from them;
    scale: the square root of the mesh's area in its own units (one unit here).
    """

    vertices: np.ndarray
    faces: np.ndarray
    z: np.ndarray
    puncture: int
    log_scale: np.ndarray
    vertex_area: np.ndarray
    samples: np.ndarray
    n_extremities: int
    sample_distances: np.ndarray
    scale: float

    @classmethod
    def from_arrays(
        cls,
        vertices,
        faces,
        n_samples: int = 128,
        extremity_radius: float = 0.25,
        max_extremities: int = 12,
        threads: int | None = 1,
    ) -> FlatShape:
        """Flatten and sample a closed genus-0 mesh: ``n_samples`` samples in all, the
        extremities those of the AGD (estimated from 32 farthest points) that are maximal
        within ``extremity_radius`` (unit-area units), and farthest points after them. The
        puncture is a face at the vertex of least AGD (the middle of the body), which keeps
        the flattening's range of scales smallest of the places we tried."""
        unscaled, v, f = _mesh_arrays(vertices, faces)
        if n_samples < 4:
            raise ValueError(f"n_samples must be at least 4, got {n_samples}")
        scale = float(np.sqrt(unscaled.area))
        v = v / scale
        mesh = sc.Mesh(v, f)
        _check_sphere(mesh, f)
        coarse = _farthest_points(mesh, [], min(32, mesh.n_vertices), threads)[1]
        agd = np.mean(coarse, axis=0)
        ext, ext_rows = _extremities(mesh, agd, extremity_radius, max_extremities, threads)
        samples, rows = _farthest_points(
            mesh, ext, min(n_samples, mesh.n_vertices), threads, ext_rows
        )
        puncture = int(np.nonzero((f == np.argmin(agd)).any(axis=1))[0][0])
        z = conformal_flattening(v, f, puncture)
        area3 = face_areas(v, f)
        area2 = np.abs(face_areas(z, f))
        area2[puncture] = 0.0  # it covers the outside of the plane
        area3_p = area3.copy()
        area3_p[puncture] = 0.0
        inc = _vertex_faces(f, len(v))
        with np.errstate(divide="ignore"):
            log_scale = np.log(inc @ area3_p) - np.log(inc @ area2)
        bad = ~np.isfinite(log_scale)
        if bad.any():  # faces flattened to nothing in float64: borrow the neighbours'
            smooth = _smoothing(f, len(v))
            for _ in range(50):
                filled = smooth @ np.where(bad, 0.0, log_scale)
                weight = smooth @ (~bad).astype(np.float64)
                log_scale = np.where(
                    bad & (weight > 0), filled / np.maximum(weight, 1e-300), log_scale
                )
                bad = ~np.isfinite(log_scale) | (bad & (weight == 0))
                if not bad.any():
                    break
        return cls(
            vertices=v,
            faces=f,
            z=z,
            puncture=puncture,
            log_scale=log_scale,
            vertex_area=inc @ area3 / 3.0,
            samples=np.asarray(samples, dtype=np.int64),
            n_extremities=len(ext),
            sample_distances=np.asarray(rows, dtype=np.float32),
            scale=scale,
        )

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)


def _farthest_points(
    mesh: sc.Mesh, start: list[int], n: int, threads: int | None, start_rows=None
) -> tuple[list[int], list[np.ndarray]]:
    """Farthest-point samples by geodesic distance, continuing from ``start`` (with its
    distance rows ``start_rows``; from the vertex farthest from vertex 0 if empty)."""
    chosen, rows = list(start), list(start_rows or [])
    if not chosen:
        first = int(np.argmax(mesh.geodesic_distances(np.array([0]), threads=threads)[0]))
        chosen = [first]
        rows = [mesh.geodesic_distances(np.array([first]), threads=threads)[0]]
    nearest = np.min(rows, axis=0)
    while len(chosen) < n:
        v = int(np.argmax(nearest))
        d = mesh.geodesic_distances(np.array([v]), threads=threads)[0]
        chosen.append(v)
        rows.append(d)
        nearest = np.minimum(nearest, d)
    return chosen, rows


@dataclass(frozen=True)
class BlendedConfig:
    """Settings of blended intrinsic maps (distances in units of √area).

    n_samples: samples per shape (extremities first, then farthest points), all of which
    score candidates; n_triplet: how many of the first samples form triplets;
    distance_tolerance: a source and a target triplet pair up only if their three pairwise
    geodesic distances differ by less than this; min_separation: least distance between
    the points of a triplet; max_candidates: triplet pairs scored (a seeded random subset
    if more pass); vote_radius: a mutually nearest sample pair counts only within this
    target distance; n_dense: candidates mapped densely and scored by area distortion;
    n_blend: maps blended, at most; agree_radius, agree_fraction: two maps are consistent
    when they send this fraction of the samples within this distance of each other;
    n_families: families whose blends are compared; sigma: width of the confidence in log
    area ratio; n_smooth: one-ring averagings of the log area ratio before the confidence;
    seed: of the subset of triplet pairs.
    """

    n_samples: int = 128
    n_triplet: int = 25
    distance_tolerance: float = 0.12
    min_separation: float = 0.25
    max_candidates: int = 20000
    vote_radius: float = 0.1
    n_dense: int = 300
    n_blend: int = 25
    agree_radius: float = 0.25
    agree_fraction: float = 0.3
    n_families: int = 4
    sigma: float = 0.5
    n_smooth: int = 3
    seed: int = 0


def _triplet_pairs(source: FlatShape, target: FlatShape, config: BlendedConfig) -> np.ndarray:
    """(C, 6) int64 sample indices (a, b, c) of the source, a < b < c, and (a', b', c')
    of the target, ordered, whose pairwise geodesic distances agree within tolerance."""
    ns = min(config.n_triplet, len(source.samples))
    nt = min(config.n_triplet, len(target.samples))
    ds = source.sample_distances[:ns][:, source.samples[:ns]].astype(np.float64)
    dt = target.sample_distances[:nt][:, target.samples[:nt]].astype(np.float64)
    ds, dt = 0.5 * (ds + ds.T), 0.5 * (dt + dt.T)
    s = np.array([t for t in _combinations(ns, ordered=False)], dtype=np.int64).reshape(-1, 3)
    t = np.array([t for t in _combinations(nt, ordered=True)], dtype=np.int64).reshape(-1, 3)
    sep = config.min_separation
    s = s[
        (ds[s[:, 0], s[:, 1]] > sep) & (ds[s[:, 1], s[:, 2]] > sep) & (ds[s[:, 0], s[:, 2]] > sep)
    ]
    t = t[
        (dt[t[:, 0], t[:, 1]] > sep) & (dt[t[:, 1], t[:, 2]] > sep) & (dt[t[:, 0], t[:, 2]] > sep)
    ]
    sd = np.stack([ds[s[:, 0], s[:, 1]], ds[s[:, 1], s[:, 2]], ds[s[:, 0], s[:, 2]]], axis=1)
    td = np.stack([dt[t[:, 0], t[:, 1]], dt[t[:, 1], t[:, 2]], dt[t[:, 0], t[:, 2]]], axis=1)
    out = []
    for a in range(0, len(s), 256):
        gap = np.abs(sd[a : a + 256, None, :] - td[None, :, :]).max(axis=2)
        i, j = np.nonzero(gap < config.distance_tolerance)
        out.append(np.concatenate([s[a + i], t[j]], axis=1))
    pairs = np.concatenate(out) if out else np.empty((0, 6), dtype=np.int64)
    if len(pairs) > config.max_candidates:
        rng = np.random.default_rng(config.seed)
        pairs = pairs[np.sort(rng.choice(len(pairs), config.max_candidates, replace=False))]
    return pairs


def _combinations(n: int, ordered: bool):
    for a in range(n):
        for b in range(n):
            for c in range(n):
                if ordered and len({a, b, c}) == 3 or not ordered and a < b < c:
                    yield (a, b, c)


def _plane_points(z: np.ndarray) -> np.ndarray:
    return np.stack([z.real, z.imag], axis=-1)


def sample_votes(
    moebius: np.ndarray, source: FlatShape, target: FlatShape, tree: cKDTree, radius: float
) -> np.ndarray:
    """Möbius voting's score of each candidate (C, 2, 2): the fraction of source samples
    whose image (nearest flattened target vertex) and some target sample are each other's
    nearest by target geodesic distance, within ``radius``."""
    zs = source.z[source.samples]
    out = np.empty(len(moebius))
    n_s, n_t = len(source.samples), len(target.samples)
    for a in range(0, len(moebius), 256):
        w = apply_mobius(moebius[a : a + 256], zs)  # (B, n_s)
        q = tree.query(_plane_points(_finite(w)).reshape(-1, 2))[1].reshape(w.shape)
        g = target.sample_distances[:, q].transpose(1, 2, 0)  # (B, n_s, n_t)
        best_t = np.argmin(g, axis=2)  # (B, n_s)
        best_s = np.argmin(g, axis=1)  # (B, n_t)
        mutual = np.take_along_axis(best_s, best_t, axis=1) == np.arange(n_s)[None, :]
        close = np.take_along_axis(g, best_t[:, :, None], axis=2)[:, :, 0] < radius
        out[a : a + 256] = (mutual & close).sum(axis=1) / min(n_s, n_t)
    return out


def _finite(w: np.ndarray) -> np.ndarray:
    """Images at the pole (infinity or NaN) moved to a very large finite point."""
    bad = ~np.isfinite(w)
    if bad.any():
        w = w.copy()
        w[bad] = 1e300
    return w


@dataclass(frozen=True)
class CandidateMaps:
    """Dense conformal maps from a source to a target.

    moebius (K, 2, 2) complex; images (K, V_S) int64 target vertex of each source vertex;
    confidence (K, V_S) float64 in (0, 1]; score (K,) their area-weighted total (the
    fraction of the source's area mapped without area distortion); votes (K,) the sample
    score they were first ranked by; triplets (K, 6) the sample indices they came from.
    """

    moebius: np.ndarray
    images: np.ndarray
    confidence: np.ndarray
    score: np.ndarray
    votes: np.ndarray
    triplets: np.ndarray


def dense_maps(
    moebius: np.ndarray,
    source: FlatShape,
    target: FlatShape,
    tree: cKDTree,
    sigma: float,
    n_smooth: int,
) -> tuple[np.ndarray, np.ndarray]:
    """For each Möbius candidate (K, 2, 2): every source vertex's nearest flattened target
    vertex (K, V_S) and its confidence (K, V_S), exp(−(log r)² / 2σ²) with r the area ratio
    (target over source, both at unit area) of the composed map at the vertex, log r
    averaged over ``n_smooth`` one-ring neighbourhoods first."""
    smooth = _smoothing(source.faces, source.n_vertices)
    images = np.empty((len(moebius), source.n_vertices), dtype=np.int64)
    confidence = np.empty((len(moebius), source.n_vertices))
    for k, m in enumerate(moebius):
        w = _finite(apply_mobius(m, source.z))
        images[k] = tree.query(_plane_points(w))[1]
        log_r = -source.log_scale + mobius_log_scale(m, source.z) + target.log_scale[images[k]]
        log_r = np.nan_to_num(log_r, nan=50.0, posinf=50.0, neginf=-50.0)
        for _ in range(n_smooth):
            log_r = smooth @ log_r
        confidence[k] = np.exp(-(log_r**2) / (2.0 * sigma**2))
    return images, confidence


def _families(images: np.ndarray, score: np.ndarray, distances, radius: float, agree: float):
    """Candidates grouped into families of mutually consistent maps: in order of score,
    each joins the first family whose leader sends at least ``agree`` of the source
    samples (columns of ``images``, (K, N) target vertices) within ``radius`` of where it
    sends them, or founds a new one. Returns the family index (K,) of each candidate."""
    order = np.argsort(-score, kind="stable")
    family = np.full(len(score), -1, dtype=np.int64)
    leaders: list[int] = []
    for k in order:
        if leaders:
            lead = images[leaders]  # (L, N)
            d = np.asarray(distances[lead, images[k][None, :]], dtype=np.float64)
            fraction = (d < radius).mean(axis=1)
            best = int(np.argmax(fraction))
            if fraction[best] >= agree:
                family[k] = best
                continue
        family[k] = len(leaders)
        leaders.append(int(k))
    return family


def candidate_families(
    source: FlatShape,
    target: FlatShape,
    target_distances: np.ndarray,
    config: BlendedConfig = BlendedConfig(),
) -> list[tuple[float, CandidateMaps]]:
    """Every family of consistent maps from source to target, most coverage first, as
    (coverage, its best ``n_blend`` maps): triplet pairs (:func:`_triplet_pairs`) scored on
    the samples (:func:`sample_votes`); the best ``n_dense`` mapped densely and scored by
    area-weighted confidence; those grouped into families (:func:`_families`, by
    ``target_distances`` (V_T, V_T) in the target mesh's units). A family's coverage is
    the source area its maps together map with confidence (the area-weighted maximum of
    their confidences), in [0, 1]."""
    pairs = _triplet_pairs(source, target, config)
    if not len(pairs):
        raise ValueError(
            "no triplet of source samples matches one of the target's in geodesic distances; "
            "raise distance_tolerance or n_triplet"
        )
    z = source.z[source.samples[pairs[:, :3]]]
    w = target.z[target.samples[pairs[:, 3:]]]
    moebius = mobius_from_triplets(z, w)
    tree = cKDTree(_plane_points(target.z))
    votes = sample_votes(moebius, source, target, tree, config.vote_radius)
    best = np.argsort(-votes, kind="stable")[: config.n_dense]
    moebius, votes, pairs = moebius[best], votes[best], pairs[best]
    images, confidence = dense_maps(moebius, source, target, tree, config.sigma, config.n_smooth)
    score = confidence @ source.vertex_area
    family = _families(
        images[:, source.samples],
        score,
        target_distances,
        config.agree_radius * target.scale,
        config.agree_fraction,
    )
    families = []
    for f in range(family.max() + 1):
        members = np.nonzero(family == f)[0]
        members = members[np.argsort(-score[members], kind="stable")][: config.n_blend]
        maps = CandidateMaps(
            moebius[members],
            images[members],
            confidence[members],
            score[members],
            votes[members],
            pairs[members],
        )
        families.append((float(confidence[members].max(axis=0) @ source.vertex_area), maps))
    families.sort(key=lambda t: -t[0])
    return families


def candidate_maps(
    source: FlatShape,
    target: FlatShape,
    target_distances: np.ndarray,
    config: BlendedConfig = BlendedConfig(),
) -> CandidateMaps:
    """The maps to blend from source to target: of the ``n_families`` families of
    :func:`candidate_families` with the most coverage, the one whose blend has the highest
    area-weighted confidence, its maps."""
    families = candidate_families(source, target, target_distances, config)
    chosen, best = None, -1.0
    for _, maps in families[: config.n_families]:
        covered = _blended_confidence(maps, blend(maps, target_distances)) @ source.vertex_area
        if covered > best:
            chosen, best = maps, covered
    return chosen


def _blended_confidence(maps: CandidateMaps, blended: np.ndarray) -> np.ndarray:
    """(V_S,) the confidence, at each source vertex, of the map whose image the blend took."""
    pick = np.argmax(maps.images == blended[None, :], axis=0)
    return maps.confidence[pick, np.arange(len(blended))]


def blend(maps: CandidateMaps, target_distances: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """The blended map (V_S,) int64: for each source vertex p, the image m_j(p) minimising
    Σ_i c_i(p) d_T(m_j(p), m_i(p))², with ``target_distances`` (V_T, V_T) geodesic distances
    on the target (any units; a memory map is fine)."""
    k, n = maps.images.shape
    if target_distances.ndim != 2 or target_distances.shape[0] != target_distances.shape[1]:
        raise ValueError(f"target_distances must be (V_T, V_T), got {target_distances.shape}")
    if maps.images.max() >= target_distances.shape[0]:
        raise ValueError("target_distances has fewer rows than the target has vertices")
    out = np.empty(n, dtype=np.int64)
    for a in range(0, n, chunk):
        q = maps.images[:, a : a + chunk].T  # (B, K)
        c = maps.confidence[:, a : a + chunk].T
        d = np.asarray(target_distances[q[:, :, None], q[:, None, :]], dtype=np.float64)
        cost = np.einsum("bjk,bk->bj", d * d, c)  # (B, K): candidate j against all i
        out[a : a + chunk] = q[np.arange(len(q)), np.argmin(cost, axis=1)]
    return out


def blended_map(
    source: FlatShape,
    target: FlatShape,
    target_distances: np.ndarray,
    config: BlendedConfig = BlendedConfig(),
) -> np.ndarray:
    """Blended intrinsic map (V_S,) int64 from every source vertex to a target vertex."""
    return blend(candidate_maps(source, target, target_distances, config), target_distances)
