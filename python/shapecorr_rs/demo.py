"""End-to-end run of the geometry core on a shape the project makes itself.

``python -m shapecorr_rs.demo`` builds a synthetic bumpy capsule (no download needed),
validates it, and computes its geodesic diameter, polar disks, both patch operators and
SHOT-544, printing what each produced and how long it took.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh

import shapecorr_rs as sc


def synthetic_shape(subdivisions: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A closed capsule, 2 units tall, with smooth random bumps: (V, 3) float64, (F, 3) int64."""
    capsule = trimesh.creation.capsule(height=1.0, radius=0.5, count=[24, 24])
    capsule = capsule.subdivide_loop(iterations=max(subdivisions - 2, 0))
    v = np.asarray(capsule.vertices, dtype=np.float64)
    rng = np.random.default_rng(seed)
    centres = v[rng.choice(len(v), 6, replace=False)]
    bump = sum(0.08 * np.exp(-20 * np.sum((v - c) ** 2, axis=1)) for c in centres)
    normals = np.asarray(capsule.vertex_normals)
    return v + bump[:, None] * normals, np.asarray(capsule.faces, dtype=np.int64)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", help="a mesh file to use instead of the synthetic shape")
    parser.add_argument(
        "--radius", type=float, default=0.03, help="disk radius as a fraction of the diameter"
    )
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args(argv)

    if args.mesh:
        mesh = sc.load_mesh(args.mesh)
        name = args.mesh
    else:
        mesh = sc.Mesh(*synthetic_shape())
        name = "synthetic bumpy capsule"
    print(f"{name}: {mesh.n_vertices} vertices, {mesh.n_faces} faces, area {mesh.area:.4f}")

    def timed(label, fn):
        t = time.perf_counter()
        out = fn()
        print(f"  {label:<34} {time.perf_counter() - t:7.3f} s")
        return out

    diameter = timed("geodesic diameter", mesh.geodesic_diameter)
    print(f"    diameter {diameter:.4f}")
    polar = timed(
        "geodesic polar disks", lambda: mesh.geodesic_polar(args.radius, threads=args.threads)
    )
    print(f"    {polar.dist.nnz / mesh.n_vertices:.1f} vertices per disk")
    for interpolation in ["soft", "barycentric"]:
        op = timed(
            f"{interpolation} patch operator",
            lambda i=interpolation: mesh.patch_operator(
                args.radius, interpolation=i, threads=args.threads
            ),
        )
        sums = op.matrix.sum(axis=1)
        print(
            f"    shape {op.matrix.shape}, nnz {op.matrix.nnz}, {op.nbytes / 1e6:.2f} MB, "
            f"row sums in [{sums.min():.6f}, {sums.max():.6f}], {op.empty.size} empty and "
            f"{op.truncated.size} truncated disks"
        )
    shot = timed("SHOT-544 (radius 5 %)", lambda: mesh.shot(0.05, threads=args.threads))
    zero = shot.sparse_support.size
    print(
        f"    shape {shot.descriptors.shape}, {zero} vertices with too few support points "
        "(zero rows)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
