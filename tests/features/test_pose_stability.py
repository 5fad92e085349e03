"""Spectral descriptors under a change of pose: two FAUST registrations of one subject
(tr_reg_000 and tr_reg_001, one triangulation, so vertex i matches vertex i), each scaled as
``PrecomputeConfig.spectral_scale`` says before its HKS and geometry vector are computed.

A pose changes the geodesic diameter far more than the area (here 2.5 % against 0.4 %), and
every HKS value scales with the length the shape is divided by, squared. At unit diameter the
two poses' HKS then differ by a near-constant factor that no per-dimension standardisation of
one training set removes; at unit area they agree. Run with ``-s`` to see the numbers."""

from __future__ import annotations

import numpy as np
import pytest

import shapecorr_rs as sc
from conftest import data_root, one_blas_thread
from shapecorr import cache
from shapecorr.features import spectral

FAUST = data_root() / "MPI-FAUST" / "training" / "registrations"
POSES = ("tr_reg_000", "tr_reg_001")
K = 100  # eigenpairs (the pipeline uses 300; HKS is dominated by the first ones)

pytestmark = pytest.mark.skipif(
    not (FAUST / "tr_reg_001.ply").is_file(), reason=f"FAUST not found under {data_root()}"
)


@pytest.fixture(scope="module")
def poses():
    """Per pose: (mesh, vertices, spectrum in mesh units)."""
    import trimesh

    out = []
    for name in POSES:
        m = trimesh.load(FAUST / f"{name}.ply", process=False)
        v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
        mesh = sc.Mesh(v, f)
        with one_blas_thread():
            out.append((mesh, v, spectral.laplace_beltrami(mesh, K)))
    return out


def _hks(pose, scale: str) -> np.ndarray:
    mesh, _, s = pose
    return spectral.hks(s.rescaled(cache.spectral_length(mesh, scale)))


def _nearest(train: np.ndarray, query: np.ndarray) -> np.ndarray:
    """For each query row, the train row nearest after standardising by the train columns."""
    mu, sd = train.mean(axis=0), train.std(axis=0) + 1e-12
    a, b = (train - mu) / sd, (query - mu) / sd
    d2 = (b * b).sum(1)[:, None] - 2 * b @ a.T + (a * a).sum(1)[None, :]
    return d2.argmin(axis=1)


def test_spectral_length_is_sqrt_area_or_diameter(poses):
    mesh = poses[0][0]
    assert cache.spectral_length(mesh, "area") == pytest.approx(np.sqrt(mesh.area))
    assert cache.spectral_length(mesh, "diameter") == mesh.geodesic_diameter()
    with pytest.raises(ValueError, match="spectral_scale"):
        cache.spectral_length(mesh, "volume")
    with pytest.raises(ValueError, match="spectral_scale"):
        cache.PrecomputeConfig(spectral_scale="volume")


def test_unit_area_hks_matches_across_poses_and_unit_diameter_does_not(poses):
    (m0, v0, _), (m1, _, _) = poses
    area = m0.area
    lengths = {s: [cache.spectral_length(m, s) for m in (m0, m1)] for s in ("area", "diameter")}
    within = {}
    for scale in ("area", "diameter"):
        h0, h1 = _hks(poses[0], scale), _hks(poses[1], scale)
        rel = float(np.linalg.norm(h1 - h0) / np.linalg.norm(h0))
        pred = _nearest(h0, h1)  # pose 1 → pose 0; the truth is the identity
        err = np.linalg.norm(v0[pred] - v0, axis=1) / np.sqrt(area)  # Euclidean, ≤ geodesic
        within[scale] = float((err <= 0.05).mean())
        ratio = lengths[scale][1] / lengths[scale][0]
        print(
            f"{scale}: length ratio {ratio:.4f}, HKS relative L2 {rel:.3f}, nearest HKS within "
            f"0.05 √area {100 * within[scale]:.1f} %"
        )
    assert within["area"] >= 0.5
    assert within["diameter"] <= 0.1
