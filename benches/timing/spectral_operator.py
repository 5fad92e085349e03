"""The spectral patch operator that the default GC layers multiply by: ours (Nθ sparse matrices
on one shared index pattern, :class:`shapecorr.nn.layers.SpectralPatchOperator`) against the flat
form it replaced (one sparse matrix of 30 entries per linked (v, ρ, u), the same numbers
expanded; commit 4b7b32f and before), on the same patch operator in the same run.

    python benches/timing/spectral_operator.py [--mesh PATH] [--radius 0.01 0.03]
        [--channels 32 64 128] [--repeat 3] [--threads N] [--json OUT|-]

For each patch radius (a fraction of the geodesic diameter; the thesis uses 1 %) the patch
operator of the mesh (default FAUST ``tr_reg_000`` from ``$SHAPECORR_DATA``) is built by the
Rust core, then both forms are built from it and timed: the build, the memory they hold, and
the product's forward + backward for a GC layer of C output channels, starting from the
channel-contracted input in the layout ``x @ W`` gives (ours includes the copy into its
component-major layout). The outputs of the two are compared. Times are medians over the
repeats after one warm-up call.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "python"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benches/common.py
from common import load, machine_info, timed, write_json

from shapecorr.nn.layers import (  # noqa: E402
    SpectralPatchOperator,
    _components,
    _transpose_csr,
    real_dft_matrix,
    sparse_matmul,
    spectral_matmul,
)
from shapecorr_rs.patch import csr_to_torch  # noqa: E402


def flat_spectral_operator(m: sp.csr_array, n_rho: int, n_theta: int):
    """The replaced form: (Nθ·V, V·Nρ·Nθ) CSR and its transpose, row ``q*V + v`` holding for
    each linked (v, ρ, u) the 1 or 2 entries per output component q that pair components of
    one frequency (Re C = Ar·Yr + Ai·Yi, Im C = Ai·Yr − Ar·Yi); column ``(u*Nρ + ρ)*Nθ + q'``."""
    n_vertices = m.shape[1]
    R, T = n_rho, n_theta
    rows = np.repeat(np.arange(m.shape[0], dtype=np.int64), np.diff(m.indptr))
    v, ring, theta = rows // (R * T), (rows // T) % R, rows % T
    key = (v * n_vertices + m.indices) * R + ring
    groups, inverse = np.unique(key, return_inverse=True)
    weights = np.zeros((groups.size, T), dtype=m.dtype)
    weights[inverse, theta] = m.data
    dft = real_dft_matrix(T).astype(m.dtype)
    spectrum = weights @ np.concatenate([dft, -dft]).T
    g_v = groups // (n_vertices * R)
    g_col = ((groups % (n_vertices * R)) * T).astype(np.int32)
    counts = np.bincount(g_v, minlength=n_vertices)
    comps = _components(T)
    index = {c: i for i, c in enumerate(comps)}
    data, indices, row_len = [], [], []
    for q, (k, part) in enumerate(comps):
        if part == "re" and (k == 0 or 2 * k == T):
            pairs = [(q, q)]
        elif part == "re":
            pairs = [(index[(k, "re")], q), (index[(k, "im")], index[(k, "im")])]
        else:
            pairs = [(index[(k, "re")], q), (index[(k, "im")], T + index[(k, "re")])]
        in_c, src_c = (np.array(x) for x in zip(*pairs, strict=True))
        data.append(spectrum[:, src_c].ravel())
        indices.append((g_col[:, None] + in_c.astype(np.int32)[None, :]).ravel())
        row_len.append(counts * len(pairs))
    indptr = np.zeros(T * n_vertices + 1, dtype=np.int64)
    np.cumsum(np.concatenate(row_len), out=indptr[1:])
    g = sp.csr_array(
        (np.concatenate(data), np.concatenate(indices), indptr.astype(np.int32)),
        shape=(T * n_vertices, n_vertices * R * T),
    )
    return csr_to_torch(g), csr_to_torch(_transpose_csr(g))


def nbytes(*tensors: torch.Tensor) -> int:
    total = 0
    for t in tensors:
        for a in (t.crow_indices(), t.col_indices(), t.values()):
            total += a.numel() * a.element_size()
    return total


def run_radius(mesh, radius: float, channels: list[int], repeat: int) -> dict:
    po = mesh.patch_operator(radius)
    m = sp.csr_array(po.matrix).astype(np.float32)
    m.sum_duplicates()
    V, R, T = m.shape[1], po.n_rho, po.n_theta
    ours = SpectralPatchOperator.from_patch_matrix(m, R, T)
    flat, flat_t = flat_spectral_operator(m, R, T)
    row = {
        "radius": radius,
        "patch_nnz": int(m.nnz),
        "linked_triples": ours.n_groups,
        "ours_mb": ours.nbytes / 1e6,
        "flat_mb": nbytes(flat, flat_t) / 1e6,
        "ours_build_s": timed(lambda: SpectralPatchOperator.from_patch_matrix(m, R, T), repeat),
        "flat_build_s": timed(lambda: flat_spectral_operator(m, R, T), repeat),
        "products": [],
    }
    rng = np.random.default_rng(0)
    for c in channels:
        # y as x @ W lays it out: (V, component, ρ, C) for ours, (V, ρ, component, C) for flat.
        y = torch.from_numpy(rng.normal(size=(V, T, R, c)).astype(np.float32))
        g = torch.from_numpy(rng.normal(size=(T, V, c)).astype(np.float32))
        y_ours = y.clone().requires_grad_()
        y_flat = y.permute(0, 2, 1, 3).contiguous().requires_grad_()

        def step_ours(y_ours=y_ours, g=g, c=c):
            z = y_ours.permute(1, 2, 0, 3).reshape(T, R * V, c)
            out = spectral_matmul(ours, z)
            (out * g).sum().backward()
            return out.detach()

        def step_flat(y_flat=y_flat, g=g, c=c):
            out = sparse_matmul(flat, flat_t, y_flat.view(V * R * T, c)).view(T, V, c)
            (out * g).sum().backward()
            return out.detach()

        a, b = step_ours(), step_flat()  # the first calls, with fresh gradients: compared
        diff = float((a - b).abs().max() / b.abs().max())
        grad_a, grad_b = y_ours.grad, y_flat.grad.permute(0, 2, 1, 3)
        grad_diff = float((grad_a - grad_b).abs().max() / grad_b.abs().max())
        t_ours, t_flat = timed(step_ours, repeat), timed(step_flat, repeat)
        row["products"].append(
            {
                "channels": c,
                "ours_s": t_ours,
                "flat_s": t_flat,
                "flat_over_ours": t_flat / t_ours,
                "max_rel_diff": diff,
                "grad_max_rel_diff": grad_diff,
            }
        )
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mesh", help="mesh file (default FAUST tr_reg_000)")
    p.add_argument("--radius", type=float, nargs="+", default=[0.01, 0.03])
    p.add_argument("--channels", type=int, nargs="+", default=[32, 64, 128])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--threads", type=int, help="torch threads (default torch's)")
    p.add_argument("--json", help="write the results as JSON to OUT, or - for stdout")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    mesh, source = load(args.mesh)
    doc = {"mesh": source, "threads": torch.get_num_threads(), "machine": machine_info()}
    doc["radii"] = [run_radius(mesh, r, args.channels, args.repeat) for r in args.radius]
    print(f"{source}; {doc['threads']} torch threads; load {doc['machine']['load_avg_at_start']}")
    for r in doc["radii"]:
        print(
            f"radius {r['radius']:.0%}: {r['patch_nnz']} patch entries, "
            f"{r['linked_triples']} linked (v, ρ, u)\n"
            f"  memory  ours {r['ours_mb']:7.0f} MB   flat {r['flat_mb']:7.0f} MB   "
            f"ratio {r['flat_mb'] / r['ours_mb']:.2f}\n"
            f"  build   ours {r['ours_build_s']:7.2f} s    flat {r['flat_build_s']:7.2f} s    "
            f"ratio {r['flat_build_s'] / r['ours_build_s']:.2f}"
        )
        for q in r["products"]:
            print(
                f"  C={q['channels']:<4d} forward + backward  ours {q['ours_s']:.3f} s  "
                f"flat {q['flat_s']:.3f} s  ratio {q['flat_over_ours']:.2f}  "
                f"(outputs agree to {q['max_rel_diff']:.1e}, "
                f"gradients {q['grad_max_rel_diff']:.1e})"
            )
    if args.json:
        write_json(doc, args.json)


if __name__ == "__main__":
    main()
