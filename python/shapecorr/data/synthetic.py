"""Built-in synthetic dataset: one articulated figure in many poses, no download needed.

The template is a cartoon person about 1.7 units tall (z up, facing +y, feet at z = 0): a
torso, a head with a nose, two arms and two legs, built as a smooth union of capsules and
ellipsoids, meshed by marching tetrahedra and isotropically remeshed into one watertight,
consistently outward-oriented triangle mesh of near-equilateral triangles. It is deliberately
asymmetric (the left forearm is longer, the right shoulder carries a bump, nose and feet point
forward), so that every vertex is identifiable. Poses bend the neck, shoulders, elbows, hips and
knees by linear blend skinning and add a small rigid motion; connectivity never changes, so
vertex k of every pose corresponds to vertex k of the template. This gives the whole pipeline
(descriptors, patch operators, training a GCNN to label each vertex by its template index) a
near-isometric benchmark that runs on a laptop in minutes.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse import csgraph

import shapecorr_rs as sc

__all__ = [
    "SyntheticShape",
    "edge_length_distortion",
    "synthetic_dataset",
    "template",
    "train_test_split",
    "write_dataset",
]

# ---------------------------------------------------------------------------------------------
# The figure: primitives (mesh units ~ metres), grouped into rigid parts for skinning.
# ---------------------------------------------------------------------------------------------

_PARTS = (
    "torso",
    "head",
    "upper_arm_l",
    "forearm_l",
    "upper_arm_r",
    "forearm_r",
    "thigh_l",
    "shin_l",
    "thigh_r",
    "shin_r",
)
_PARENT = (-1, 0, 0, 2, 0, 4, 0, 6, 0, 8)
_BLEND = 0.015  # smooth-union radius of the implicit figure
_SKIN_SIGMA = 0.05  # width of the skinning weight transitions (distance units)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _figure():
    """(primitives, joint centres (10, 3), bone directions (10, 3)).

    A primitive is ("ell", centre, radii, part) or ("cone", a, b, ra, rb, part). The figure's
    left is -x (it faces +y with z up)."""
    prims: list[tuple] = []

    def ell(c, r, part):
        prims.append(("ell", np.array(c, float), np.array(r, float), part))

    def cone(a, b, ra, rb, part):
        prims.append(("cone", np.array(a, float), np.array(b, float), ra, rb, part))

    joints = np.zeros((len(_PARTS), 3))
    dirs = np.zeros((len(_PARTS), 3))
    # Torso (part 0), with a bump on the right shoulder.
    ell((0, 0, 0.95), (0.16, 0.105, 0.13), 0)
    ell((0, 0, 1.12), (0.145, 0.095, 0.15), 0)
    ell((0, 0.005, 1.30), (0.185, 0.115, 0.16), 0)
    ell((0.165, 0.0, 1.425), (0.045, 0.045, 0.045), 0)
    dirs[0] = (0, 0, 1)
    # Head (part 1): neck, skull, nose.
    joints[1], dirs[1] = (0, 0, 1.45), (0, 0, 1)
    cone((0, 0, 1.40), (0, 0.005, 1.54), 0.052, 0.048, 1)
    ell((0, 0.01, 1.61), (0.085, 0.10, 0.11), 1)
    ell((0, 0.105, 1.60), (0.018, 0.03, 0.025), 1)
    # Arms in an A-pose, 45 degrees from vertical; the left forearm is longer.
    for side, upper, forearm_len in ((-1.0, 2, 0.275), (1.0, 4, 0.245)):
        u = _unit((side, 0, -1))
        s = np.array((side * 0.19, 0, 1.385))
        e = s + 0.28 * u
        w = e + forearm_len * u
        cone(s, e, 0.052, 0.043, upper)
        cone(e, w, 0.043, 0.037, upper + 1)
        cone(w, w + 0.085 * u, 0.040, 0.036, upper + 1)
        joints[upper], dirs[upper] = s, u
        joints[upper + 1], dirs[upper + 1] = e, u
    # Legs, feet pointing forward.
    for side, thigh in ((-1.0, 6), (1.0, 8)):
        h = np.array((side * 0.09, 0, 0.91))
        k = np.array((side * 0.105, 0.01, 0.50))
        a = np.array((side * 0.115, -0.01, 0.10))
        cone(h, k, 0.085, 0.058, thigh)
        cone(k, a, 0.058, 0.042, thigh + 1)
        cone((side * 0.115, -0.03, 0.05), (side * 0.125, 0.15, 0.04), 0.045, 0.038, thigh + 1)
        joints[thigh], dirs[thigh] = h, _unit(k - h)
        joints[thigh + 1], dirs[thigh + 1] = k, _unit(a - k)
    return prims, joints, dirs


_PRIMS, _JOINTS, _DIRS = _figure()


def _primitive_distances(p: np.ndarray) -> np.ndarray:
    """(N, P) approximate signed distances of points (N, 3) to every primitive."""
    out = np.empty((len(p), len(_PRIMS)))
    for i, prim in enumerate(_PRIMS):
        if prim[0] == "ell":
            _, c, r, _ = prim
            q = p - c
            k0 = np.linalg.norm(q / r, axis=1)
            k1 = np.maximum(np.linalg.norm(q / (r * r), axis=1), 1e-12)
            out[:, i] = k0 * (k0 - 1.0) / k1
        else:
            _, a, b, ra, rb, _ = prim
            ab = b - a
            t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
            out[:, i] = np.linalg.norm(p - a - t[:, None] * ab, axis=1) - (ra + t * (rb - ra))
    return out


def _sdf(p: np.ndarray, chunk: int = 200_000) -> np.ndarray:
    """(N,) implicit function of the figure (negative inside): a log-sum-exp smooth union."""
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(p))
    for s in range(0, len(p), chunk):
        d = _primitive_distances(p[s : s + chunk])
        m = d.min(axis=1)
        out[s : s + chunk] = m - _BLEND * np.log(np.exp(-(d - m[:, None]) / _BLEND).sum(axis=1))
    return out


def _sdf_and_grad(p: np.ndarray, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """(N,) values and (N, 3) forward-difference gradients of :func:`_sdf`."""
    n = len(p)
    vals = _sdf(np.concatenate([p, p + (eps, 0, 0), p + (0, eps, 0), p + (0, 0, eps)]))
    f0 = vals[:n]
    return f0, (vals[n:].reshape(3, n) - f0).T / eps


def _project(p: np.ndarray, steps: int = 2) -> np.ndarray:
    """Newton steps onto the zero level set of the figure."""
    p = p.copy()
    for _ in range(steps):
        f, g = _sdf_and_grad(p)
        p -= (f / np.maximum(np.einsum("ij,ij->i", g, g), 1e-12))[:, None] * g
    return p


# ---------------------------------------------------------------------------------------------
# Marching tetrahedra: a watertight, manifold, outward-oriented (but irregular) triangulation.
# ---------------------------------------------------------------------------------------------


def _tet_tables():
    """The 6 Kuhn tetrahedra of a cube (corner c = dx + 2 dy + 4 dz, all sharing the 0-7
    diagonal, so neighbouring cubes agree on every face) and, for each tet and each mask of
    inside corners (bit i: tet vertex i inside), its triangles as triples of tet edges (i, j)
    ordered counter-clockwise seen from outside."""
    corner = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], float)
    tets = []
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        tets.append((0, 1 << perm[0], (1 << perm[0]) | (1 << perm[1]), 7))
    tables = []
    for tet in tets:
        x = corner[list(tet)]
        table = {}
        for mask in range(1, 15):
            inside = [i for i in range(4) if mask >> i & 1]
            outside = [i for i in range(4) if not mask >> i & 1]
            if len(inside) == 1 or len(outside) == 1:
                lone = inside[0] if len(inside) == 1 else outside[0]
                others = [i for i in range(4) if i != lone]
                polys = [[(lone, o) for o in others]]
            else:
                (a, b), (c, d) = inside, outside
                quad = [(a, c), (a, d), (b, d), (b, c)]
                polys = [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
            towards_outside = x[outside].mean(0) - x[inside].mean(0)
            tris = []
            for poly in polys:
                mid = np.array([(x[i] + x[j]) / 2 for i, j in poly])
                n = np.cross(mid[1] - mid[0], mid[2] - mid[0])
                tris.append(poly if n @ towards_outside > 0 else [poly[0], poly[2], poly[1]])
            table[mask] = tris
        tables.append((tet, table))
    return tables


_TET_TABLES = _tet_tables()


def _marching_tetrahedra(lo: np.ndarray, hi: np.ndarray, h: float) -> tuple[np.ndarray, ...]:
    """Triangulate the zero set of :func:`_sdf` on a grid of pitch h over the box [lo, hi]."""
    shape = np.ceil((hi - lo) / h).astype(int) + 1
    axes = [lo[k] + h * np.arange(shape[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    f = _sdf(grid)
    f[f == 0] = 1e-12  # treat exact zeros as outside; every crossing is then strict
    inside = f < 0
    ny_nz = shape[1] * shape[2]
    offs = np.array(
        [(c & 1) * ny_nz + ((c >> 1) & 1) * shape[2] + ((c >> 2) & 1) for c in range(8)]
    )
    cx, cy, cz = np.meshgrid(*[np.arange(s - 1) for s in shape], indexing="ij")
    base = (cx * ny_nz + cy * shape[2] + cz).ravel()
    count = sum(inside[base + o].astype(np.int8) for o in offs)
    base = base[(count > 0) & (count < 8)]
    tri_edges = []  # (T, 3, 2) global node pairs, (inside node, outside node)
    for tet, table in _TET_TABLES:
        nodes = base[:, None] + offs[list(tet)][None, :]
        mask = sum(inside[nodes[:, i]].astype(np.int64) << i for i in range(4))
        for m, tris in table.items():
            sel = nodes[mask == m]
            if len(sel) == 0:
                continue
            for tri in tris:
                tri_edges.append(np.stack([sel[:, [i, j]] for i, j in tri], axis=1))
    te = np.concatenate(tri_edges)
    n_nodes = len(grid)
    key = np.minimum(te[..., 0], te[..., 1]) * n_nodes + np.maximum(te[..., 0], te[..., 1])
    uniq, faces = np.unique(key.ravel(), return_inverse=True)
    u, w = uniq // n_nodes, uniq % n_nodes
    t = f[u] / (f[u] - f[w])
    verts = grid[u] + t[:, None] * (grid[w] - grid[u])
    return verts, faces.reshape(-1, 3).astype(np.int64)


# ---------------------------------------------------------------------------------------------
# Isotropic remeshing (split long, collapse short, flip to valence 6, tangential relaxation
# with projection back onto the implicit surface), then Delaunay flips.
# ---------------------------------------------------------------------------------------------


def _edge_topology(faces: np.ndarray, n: int):
    """Undirected edges of a closed, consistently oriented manifold mesh: a, b, f1, c, f2, d
    where face f1 holds a -> b with opposite vertex c and face f2 holds b -> a with opposite d."""
    he_a = faces.ravel()
    he_b = faces[:, [1, 2, 0]].ravel()
    he_c = faces[:, [2, 0, 1]].ravel()
    he_f = np.repeat(np.arange(len(faces)), 3)
    key = np.minimum(he_a, he_b) * n + np.maximum(he_a, he_b)
    order = np.argsort(key, kind="stable")
    k = key[order]
    h1, h2 = order[0::2], order[1::2]
    ok = len(k) % 2 == 0 and np.array_equal(k[0::2], k[1::2])
    ok = ok and np.all(k[1:-1:2] != k[2::2]) and np.array_equal(he_a[h2], he_b[h1])
    if not ok:
        raise RuntimeError("remeshing produced a non-manifold or inconsistently oriented mesh")
    return he_a[h1], he_b[h1], he_f[h1], he_c[h1], he_f[h2], he_c[h2]


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F, 3) face normals, length twice the area."""
    return _cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def _compact(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    remap = np.cumsum(used) - 1
    return v[used], remap[f]


def _cross(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.stack(
        [
            x[..., 1] * y[..., 2] - x[..., 2] * y[..., 1],
            x[..., 2] * y[..., 0] - x[..., 0] * y[..., 2],
            x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0],
        ],
        axis=-1,
    )


def _rowdot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, y)


def _local_minima(rank: np.ndarray, members: list[np.ndarray], n: int) -> np.ndarray:
    """Operations (rank (K,), distinct) that may all be applied at once: those whose rank is
    the smallest among every operation touching one of its members (ids below n)."""
    m1 = np.full(n, np.iinfo(np.int64).max)
    for x in members:
        np.minimum.at(m1, x, rank)
    return rank == np.min([m1[x] for x in members], axis=0)


def _split_pass(v, f, hi, limit=None):
    """Split edges longer than hi at their midpoints (the longest first, at most one per face
    and at most limit of them)."""
    a, b, f1, c, f2, d = _edge_topology(f, len(v))
    length = np.linalg.norm(v[a] - v[b], axis=1)
    e = np.flatnonzero(length > hi)
    if len(e) == 0:
        return v, f, 0
    rank = np.empty(len(e), np.int64)
    rank[np.argsort(-length[e], kind="stable")] = np.arange(len(e))
    # at most one split per face: local minima over the faces' own "vertices" (face ids)
    sel = _local_minima(rank, [f1[e], f2[e]], len(f))
    e = e[sel][np.argsort(rank[sel], kind="stable")][:limit]
    m = len(v) + np.arange(len(e))
    v = np.concatenate([v, (v[a[e]] + v[b[e]]) / 2])
    f = f.copy()
    f[f1[e]] = np.stack([a[e], m, c[e]], 1)
    f[f2[e]] = np.stack([b[e], m, d[e]], 1)
    extra = np.concatenate([np.stack([m, b[e], c[e]], 1), np.stack([m, a[e], d[e]], 1)])
    return v, np.concatenate([f, extra]), len(e)


def _collapse_pass(v, f, lo, hi, limit=None):
    """Collapse edges shorter than lo into their midpoints where the link condition holds, no
    edge longer than hi appears and no face flips; an independent set of them at once, the
    shortest first, at most limit of them."""
    n = len(v)
    a, b, f1, c, f2, d = _edge_topology(f, n)
    length = np.linalg.norm(v[a] - v[b], axis=1)
    e = np.flatnonzero(length < lo)
    if len(e) == 0:
        return v, f, 0
    adj = sp.csr_array((np.ones(2 * len(a)), (np.r_[a, b], np.r_[b, a])), shape=(n, n))
    common = np.asarray((adj @ adj)[a[e], b[e]]).ravel()
    e = e[common == 2]  # link condition: the only common neighbours are c and d
    ea, eb = a[e], b[e]
    p = (v[ea] + v[eb]) / 2
    corner_face = np.argsort(f.ravel(), kind="stable") // 3
    ptr = np.concatenate([[0], np.cumsum(np.bincount(f.ravel(), minlength=n))])

    def faces_of(x, other):
        deg = ptr[x + 1] - ptr[x]
        idx = np.repeat(np.arange(len(x)), deg)
        pos = np.arange(deg.sum()) - np.repeat(np.cumsum(deg) - deg, deg) + np.repeat(ptr[x], deg)
        fc = corner_face[pos]
        keep = ~np.any(f[fc] == other[idx][:, None], axis=1)
        return idx[keep], fc[keep]

    ia, fa = faces_of(ea, eb)
    ib, fb = faces_of(eb, ea)
    idx, fc = np.concatenate([ia, ib]), np.concatenate([fa, fb])
    tri = f[fc]
    old_pos = v[tri]
    moved = (tri == ea[idx][:, None]) | (tri == eb[idx][:, None])
    new_pos = old_pos.copy()
    new_pos[moved] = p[idx]
    old = _cross(old_pos[:, 1] - old_pos[:, 0], old_pos[:, 2] - old_pos[:, 0])
    new = _cross(new_pos[:, 1] - new_pos[:, 0], new_pos[:, 2] - new_pos[:, 0])
    old_len = np.linalg.norm(old, axis=1)
    new_len = np.maximum(np.linalg.norm(new, axis=1), 1e-300)
    ref = np.stack([np.bincount(idx, old[:, k], minlength=len(e)) for k in range(3)], 1)
    ref /= np.maximum(np.linalg.norm(ref, axis=1, keepdims=True), 1e-300)
    far = np.linalg.norm(old_pos - p[idx][:, None], axis=2).max(axis=1)
    bad = (new_len < 1e-3 * lo * lo) | (far > hi) | (_rowdot(new, ref[idx]) < 0.1 * new_len)
    bad |= (old_len > 1e-6 * lo * lo) & (_rowdot(new, old) < 0.1 * new_len * old_len)
    ok = np.bincount(idx, bad, minlength=len(e)) == 0
    e, ea, eb, p = e[ok], ea[ok], eb[ok], p[ok]
    if len(e) == 0:
        return v, f, 0
    # Greedy, shortest first: a collapse locks both 1-rings, so that the checks above stay
    # valid for every collapse taken.
    nptr = np.concatenate([[0], np.cumsum(np.bincount(np.r_[a, b], minlength=n))])
    nidx = np.r_[b, a][np.argsort(np.r_[a, b], kind="stable")].tolist()
    nptr = nptr.tolist()
    locked = bytearray(n)
    sel = []
    for q in np.argsort(length[e], kind="stable").tolist():
        x, y = int(ea[q]), int(eb[q])
        if locked[x] or locked[y]:
            continue
        if limit is not None and len(sel) >= limit:
            break
        sel.append(q)
        for w in nidx[nptr[x] : nptr[x + 1]]:
            locked[w] = 1
        for w in nidx[nptr[y] : nptr[y + 1]]:
            locked[w] = 1
    e, ea, eb, p = e[sel], ea[sel], eb[sel], p[sel]
    v = v.copy()
    v[ea] = p
    rep = np.arange(n)
    rep[eb] = ea
    alive = np.ones(len(f), bool)
    alive[f1[e]] = alive[f2[e]] = False
    v, f = _compact(v, rep[f[alive]])
    return v, f, len(e)


def _flip_pass(v, f, mode):
    """Flip edges, at most one per vertex per pass: 'valence' (towards valence 6) or
    'delaunay' (opposite angles summing to more than pi), never folding a face."""
    n = len(v)
    a, b, f1, c, f2, d = _edge_topology(f, n)
    val = np.bincount(np.concatenate([a, b]), minlength=n)
    if mode == "valence":
        before = sum(np.abs(val[x] - 6) for x in (a, b, c, d))
        after = np.abs(val[a] - 7) + np.abs(val[b] - 7) + np.abs(val[c] - 5) + np.abs(val[d] - 5)
        gain = (before - after).astype(np.float64)
    else:

        def angle(at, x, y):
            p, q = v[x] - v[at], v[y] - v[at]
            cos = _rowdot(p, q) / (np.linalg.norm(p, axis=1) * np.linalg.norm(q, axis=1))
            return np.arccos(np.clip(cos, -1, 1))

        gain = angle(c, a, b) + angle(d, a, b) - np.pi - 1e-6
    keys = np.minimum(a, b) * n + np.maximum(a, b)
    new_keys = np.minimum(c, d) * n + np.maximum(c, d)
    e = np.flatnonzero(
        (gain > 0) & (c != d) & (val[a] > 3) & (val[b] > 3) & ~np.isin(new_keys, keys)
    )
    if len(e) == 0:
        return f, 0
    i, j, k, m = a[e], b[e], c[e], d[e]
    n_old = [_cross(v[j] - v[i], v[k] - v[i]), _cross(v[i] - v[j], v[m] - v[j])]
    n_new = [_cross(v[i] - v[k], v[m] - v[k]), _cross(v[j] - v[m], v[k] - v[m])]
    l_old = [np.linalg.norm(x, axis=1) for x in n_old]
    l_new = [np.linalg.norm(x, axis=1) for x in n_new]
    ok = (l_new[0] > 1e-14) & (l_new[1] > 1e-14) & (l_old[0] > 0) & (l_old[1] > 0)
    for x, lx in zip(n_new, l_new, strict=True):
        for y, ly in zip(n_old, l_old, strict=True):
            ok &= _rowdot(x, y) > 0.2 * lx * ly
    ok &= _rowdot(n_new[0], n_new[1]) > 0.2 * l_new[0] * l_new[1]
    e, i, j, k, m = e[ok], i[ok], j[ok], k[ok], m[ok]
    if len(e) == 0:
        return f, 0
    rank = np.empty(len(e), np.int64)
    rank[np.argsort(-gain[e], kind="stable")] = np.arange(len(e))
    sel = _local_minima(rank, [i, j, k, m], n)
    e, i, j, k, m = e[sel], i[sel], j[sel], k[sel], m[sel]
    f = f.copy()
    f[f1[e]] = np.stack([k, i, m], 1)
    f[f2[e]] = np.stack([m, j, k], 1)
    return f, len(e)


def _relax(v, f, lam: float = 0.5):
    """Tangential area-weighted Laplacian smoothing, then projection onto the surface."""
    n = len(v)
    area = np.linalg.norm(_face_normals(v, f), axis=1) / 6.0
    va = np.bincount(f.ravel(), np.repeat(area, 3), minlength=n)
    rows = f[:, [0, 1, 2, 1, 2, 0]].ravel()
    cols = f[:, [1, 2, 0, 0, 1, 2]].ravel()
    adj = sp.csr_array((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    adj.data[:] = 1.0  # both half-edges of an edge were summed: back to 0/1
    centroid = (adj @ (va[:, None] * v)) / (adj @ va)[:, None]
    nrm = _sdf_and_grad(v)[1]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    step = centroid - v
    step -= np.einsum("ij,ij->i", step, nrm)[:, None] * nrm
    return _project(v + lam * step)


def _triangle_angles(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F, 3) interior angles in degrees."""
    out = np.empty(f.shape)
    for k in range(3):
        p, q, r = v[f[:, k]], v[f[:, (k + 1) % 3]], v[f[:, (k + 2) % 3]]
        x, y = q - p, r - p
        cos = np.einsum("ij,ij->i", x, y) / (np.linalg.norm(x, axis=1) * np.linalg.norm(y, axis=1))
        out[:, k] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def _flips(v, f, mode: str, max_passes: int = 12):
    for _ in range(max_passes):
        f, done = _flip_pass(v, f, mode)
        if done == 0:
            break
    return f


def _remesh(v, f, n_target: int, iterations: int = 8):
    """Isotropic remeshing onto the implicit surface, ending with exactly n_target vertices."""
    area = np.linalg.norm(_face_normals(v, f), axis=1).sum() / 2
    target = np.sqrt(2 * area / (np.sqrt(3) * n_target))  # equilateral edge for n_target
    for it in range(iterations):
        if it in (2, 5):  # calibrate the edge length on the vertex count reached so far
            target *= np.sqrt(len(v) / n_target)
        lo, hi = 0.8 * target, 4.0 / 3.0 * target
        for _ in range(6):
            v, f, done = _split_pass(v, f, hi)
            if done == 0:
                break
        for _ in range(40):
            v, f, done = _collapse_pass(v, f, lo, hi)
            if done < 0.002 * len(v):
                break
        f = _flips(v, f, "valence")
        v = _relax(v, f)
    # Hit n_target exactly: split the longest or collapse the shortest edges, then tidy up.
    for _ in range(10):
        if len(v) < n_target:
            v, f, _ = _split_pass(v, f, 0.0, limit=n_target - len(v))
        elif len(v) > n_target:
            v, f, _ = _collapse_pass(v, f, np.inf, 4.0 / 3.0 * target, limit=len(v) - n_target)
        else:
            break
        f = _flips(v, f, "valence")
        v = _relax(v, f)
    for _ in range(4):
        f = _flips(v, f, "delaunay")
        v = _relax(v, f, lam=0.3)
    return v, _flips(v, f, "delaunay")


def _check_closed_genus0(v: np.ndarray, f: np.ndarray) -> None:
    a, b, *_ = _edge_topology(f, len(v))
    adj = sp.coo_array((np.ones(len(a)), (a, b)), shape=(len(v), len(v)))
    n_comp = csgraph.connected_components(adj, directed=False)[0]
    euler = len(v) - len(a) + len(f)
    if n_comp != 1 or euler != 2:
        raise RuntimeError(f"template is not a sphere: {n_comp} components, Euler char. {euler}")


@functools.lru_cache(maxsize=8)
def _template_cached(n_vertices: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    area = 1.9  # about the figure's area, units^2; only sets the marching grid pitch
    target = np.sqrt(2 * area / (np.sqrt(3) * n_vertices))
    h = min(0.027, target)  # fine enough for the thinnest part (wrist radius 0.037)
    rng = np.random.default_rng(seed)
    lo = np.array([-0.72, -0.20, -0.06]) - rng.uniform(0, h, 3)
    hi = np.array([0.72, 0.24, 1.78])
    v, f = _marching_tetrahedra(lo, hi, h)
    v, f = _compact(v, f)
    v, f = _remesh(_project(v, steps=4), f, n_vertices)
    _check_closed_genus0(v, f)
    sc.Mesh(v, f)  # raises sc.MeshError if anything is off
    v = np.ascontiguousarray(v, dtype=np.float64)
    f = np.ascontiguousarray(f, dtype=np.int64)
    v.flags.writeable = False
    f.flags.writeable = False
    return v, f


def template(n_vertices: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The rest-pose figure: (vertices (V, 3) float64, faces (F, 3) int64), V = n_vertices.

    About 1.72 units tall (z up from the soles at z = 0, facing +y, arms in an A-pose; the
    figure's left is -x), a closed genus-0 surface with counter-clockwise faces seen from
    outside and near-equilateral triangles (smallest angle about 30 degrees from 1500 vertices
    up; mean edge about 0.026 units at 3000). ``n_vertices`` must be at least 1000; below
    ~1500 the wrists get only a handful of edges around. ``seed`` shifts the sampling grid by
    a random sub-cell offset, giving another triangulation of the same figure;
    :func:`synthetic_dataset` always uses ``seed=0``. Deterministic and cached (generated
    once per process); each call returns fresh copies.
    """
    if n_vertices < 1000:
        raise ValueError(f"n_vertices must be at least 1000, got {n_vertices}")
    v, f = _template_cached(int(n_vertices), int(seed))
    return v.copy(), f.copy()


# ---------------------------------------------------------------------------------------------
# Poses: linear blend skinning of the template.
# ---------------------------------------------------------------------------------------------


def _cotan_laplacian(v: np.ndarray, f: np.ndarray) -> tuple[sp.csc_array, np.ndarray]:
    """(stiffness (V, V), lumped barycentric mass (V,)) of the cotangent Laplacian."""
    n = len(v)
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, o = f[:, k], f[:, (k + 1) % 3], f[:, (k + 2) % 3]
        x, y = v[i] - v[o], v[j] - v[o]
        half_cot = 0.5 * _rowdot(x, y) / np.linalg.norm(_cross(x, y), axis=1)
        rows += [i, j]
        cols += [j, i]
        vals += [half_cot, half_cot]
    w = sp.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), (n, n))
    stiffness = sp.diags_array(w.sum(axis=1)) - w
    area = np.linalg.norm(_face_normals(v, f), axis=1) / 2
    mass = np.bincount(f.ravel(), np.repeat(area / 3, 3), minlength=n)
    return sp.csc_array(stiffness), mass


def _skin_weights(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(V, 10) skinning weights, rows summing to 1.

    Each vertex first goes to the part of its nearest primitive, then up the chain while it
    lies before that part's joint plane, so that limbs are cut at their joints; the one-hot
    labels are then diffused over the surface (heat kernel of width _SKIN_SIGMA), which blends
    them across the cuts without leaking between parts that are close in space only."""
    d = _primitive_distances(v)
    part_of = np.array([p[-1] for p in _PRIMS])
    q = np.stack([d[:, part_of == j].min(axis=1) for j in range(len(_PARTS))], 1).argmin(1)
    parent = np.array(_PARENT)
    for _ in range(3):
        before = np.einsum("ij,ij->i", v - _JOINTS[q], _DIRS[q]) < 0
        up = (q != 0) & before
        q[up] = parent[q[up]]
    stiffness, mass = _cotan_laplacian(v, f)
    t = _SKIN_SIGMA**2 / 2
    lu = spla.splu(sp.csc_array(sp.diags_array(mass) + t * stiffness))
    w = lu.solve(mass[:, None] * np.eye(len(_PARTS))[q])
    w[w < 1e-4] = 0.0
    return w / w.sum(axis=1, keepdims=True)


def _rotation(axis, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix, angle in radians."""
    k = _unit(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * (kx @ kx)


def _towards(u: np.ndarray, t) -> np.ndarray:
    """Axis that turns direction u towards direction t by a positive angle."""
    t = np.asarray(t, float)
    return _unit(np.cross(u, t - (t @ u) * u))


def _rotvec(omega) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis times angle in radians)."""
    angle = float(np.linalg.norm(omega))
    return np.eye(3) if angle == 0 else _rotation(omega, angle)


def _swing(rng, u, fwd, out, max_angle, limits) -> np.ndarray:
    """A random swing of bone direction u by up to max_angle (uniform magnitude and azimuth),
    its forward / backward / outward / inward components scaled by limits."""
    theta, psi = rng.uniform(0, max_angle), rng.uniform(0, 2 * np.pi)
    f, o = theta * np.cos(psi), theta * np.sin(psi)
    f *= limits[0] if f >= 0 else limits[1]
    o *= limits[2] if o >= 0 else limits[3]
    return _rotvec(f * _towards(u, fwd) + o * _towards(u, out))


def _sample_local_rotations(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    """(10, 3, 3) joint rotations in the rest frame, in a plausible range (radians)."""
    m = max_angle
    rot = np.tile(np.eye(3), (len(_PARTS), 1, 1))
    fwd, back = np.array([0.0, 1, 0]), np.array([0.0, -1, 0])
    # Neck: nod, tilt, turn.
    nod, tilt, turn = rng.uniform(-1, 1, 3) * m * np.array([0.4, 0.3, 0.5])
    rot[1] = _rotvec(
        nod * np.array([-1.0, 0, 0]) + tilt * np.array([0, 1.0, 0]) + turn * np.array([0, 0, 1.0])
    )
    for upper in (2, 4):
        out = np.array([np.sign(_DIRS[upper][0]), 0.0, 0.0])
        # shoulder: forward/back freely, raise sideways freely, towards the body half as far
        rot[upper] = _swing(rng, _DIRS[upper], fwd, out, m, (1.0, 1.0, 1.0, 0.5))
        rot[upper + 1] = _rotation(_towards(_DIRS[upper + 1], fwd), rng.uniform(0, m))  # elbow
    for thigh in (6, 8):
        out = np.array([np.sign(_JOINTS[thigh][0]), 0.0, 0.0])
        # hip: forward freely, backward half, outward half, inward a little
        rot[thigh] = _swing(rng, _DIRS[thigh], fwd, out, m, (1.0, 0.5, 0.5, 0.15))
        rot[thigh + 1] = _rotation(_towards(_DIRS[thigh + 1], back), rng.uniform(0, m))  # knee
    return rot


def _pose(v: np.ndarray, weights: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Forward kinematics of the local rotations, then linear blend skinning of v."""
    lin = np.zeros((len(_PARTS), 3, 3))
    trans = np.zeros((len(_PARTS), 3))
    for j, parent in enumerate(_PARENT):
        # x -> R_j (x - c_j) + c_j in the rest frame, then the parent's transform.
        r, t = rot[j], _JOINTS[j] - rot[j] @ _JOINTS[j]
        if parent < 0:
            lin[j], trans[j] = r, t
        else:
            lin[j], trans[j] = lin[parent] @ r, lin[parent] @ t + trans[parent]
    per_part = np.einsum("jab,vb->vja", lin, v) + trans[None]
    return np.einsum("vj,vja->va", weights, per_part)


def _random_rigid(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    axis = rng.normal(size=3)
    r = _rotation(axis, np.radians(rng.uniform(0, 20)))
    return r, rng.uniform(-0.1, 0.1, 3)


@dataclass(frozen=True, eq=False)
class SyntheticShape:
    """One posed figure.

    name: ``pose_XXX``; vertices: (V, 3) float64, mesh units (about metres); faces: (F, 3)
    int64, the template's; labels: (V,) int64, the template vertex each vertex corresponds to
    (the identity, since every pose shares the template's connectivity).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    labels: np.ndarray


def synthetic_dataset(
    n_shapes: int = 12, n_vertices: int = 3000, seed: int = 0, max_angle_deg: float = 50.0
) -> list[SyntheticShape]:
    """``n_shapes`` random poses of :func:`template` ``(n_vertices, seed=0)``.

    Each pose swings the shoulders and hips by up to ``max_angle_deg`` in a random direction
    (less far backwards, outwards or towards the body where a person cannot), bends elbows
    and knees by a flexion in [0, ``max_angle_deg``] and the neck by up to half of it, by
    linear blend skinning; then it applies a random rotation of up to 20 degrees and a
    translation of up to 0.1 units per axis. Pose i depends only on (seed, i), so datasets of
    different sizes share their first shapes, and datasets of different seeds share one
    template and label space. Near-isometric: at 3000 vertices and 50 degrees the mean
    relative change of edge lengths is 1.2-2.5 % per pose (see
    :func:`edge_length_distortion`), the geodesic diameter within 4 % of the template's.
    """
    if n_shapes < 0:
        raise ValueError(f"n_shapes must be non-negative, got {n_shapes}")
    if not 0 <= max_angle_deg <= 90:
        raise ValueError(f"max_angle_deg must be in [0, 90], got {max_angle_deg}")
    v0, f0 = template(n_vertices, 0)
    weights = _skin_weights(v0, f0)
    labels = np.arange(len(v0), dtype=np.int64)
    shapes = []
    for i in range(n_shapes):
        rng = np.random.default_rng([int(seed), i])
        rot = _sample_local_rotations(rng, np.radians(max_angle_deg))
        r, t = _random_rigid(rng)
        v = _pose(v0, weights, rot) @ r.T + t
        shapes.append(SyntheticShape(f"pose_{i:03d}", v, f0.copy(), labels.copy()))
    return shapes


def edge_length_distortion(
    reference: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> tuple[float, float]:
    """(mean, max) of |l / l_ref - 1| over the edges of faces: 0 for an isometry."""
    e = np.unique(
        np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1), axis=0
    )
    lr = np.linalg.norm(reference[e[:, 0]] - reference[e[:, 1]], axis=1)
    lv = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    rel = np.abs(lv / lr - 1.0)
    return float(rel.mean()), float(rel.max())


def train_test_split(shapes, n_test: int) -> tuple[list, list]:
    """(train, test): the last ``n_test`` shapes are the test set (deterministic)."""
    shapes = list(shapes)
    if not 0 <= n_test <= len(shapes):
        raise ValueError(f"n_test must be in [0, {len(shapes)}], got {n_test}")
    cut = len(shapes) - n_test
    return shapes[:cut], shapes[cut:]


def write_dataset(folder: str | os.PathLike, shapes) -> None:
    """Write ``<name>.off`` (vertex order kept, coordinates to 10 decimals) and
    ``<name>.labels.txt`` (one template index per line) for every shape into ``folder``
    (created if needed), so that the dataset can also be read back as a generic folder of
    meshes."""
    import trimesh

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    for s in shapes:
        mesh = trimesh.Trimesh(s.vertices, s.faces, process=False)
        mesh.export(out / f"{s.name}.off")
        np.savetxt(out / f"{s.name}.labels.txt", s.labels, fmt="%d")


def _report(n_shapes: int = 12, n_vertices: int = 3000) -> None:
    import time

    t0 = time.perf_counter()
    v, f = template(n_vertices)
    t1 = time.perf_counter()
    shapes = synthetic_dataset(n_shapes, n_vertices)
    t2 = time.perf_counter()
    ang = _triangle_angles(v, f)
    print(
        f"template: {len(v)} vertices, {len(f)} faces, min angle {ang.min():.1f} deg, "
        f"height {np.ptp(v[:, 2]):.3f}, {t1 - t0:.2f} s; {n_shapes} poses in {t2 - t1:.2f} s"
    )
    for s in shapes:
        mean, worst = edge_length_distortion(v, s.vertices, s.faces)
        print(f"{s.name}: edge length change mean {100 * mean:.2f} %, max {100 * worst:.1f} %")


if __name__ == "__main__":
    _report()
