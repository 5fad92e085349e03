"""Spectral descriptors under remeshing: FAUST registrations against their independently
remeshed, rescaled FAUST_5k versions, compared at the vertices that the .vts files match
(5k vertex vts[k] ↔ FAUST vertex sampleID[k]), after normalising each shape to unit geodesic
diameter (λ' = λ·D², φ'² = φ²·D²). λ_max of the geometry vector is fitted on the FAUST shape
and reused for its 5k version, as for a training and a test shape. Also: a rigid motion of a
shape leaves its descriptors unchanged. Run with ``-s`` to see the measured numbers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import shapecorr_rs as sc
from conftest import data_root, one_blas_thread
from shapecorr.features import spectral

FAUST = data_root() / "MPI-FAUST" / "training" / "registrations"
FAUST_5K = data_root() / "FAUST_5k" / "vtx_5k"
PAIRS = ("tr_reg_000", "tr_reg_017")  # subject 0 pose 0; subject 1 pose 7
K = 100  # eigenpairs; docs/precompute.md has the numbers for the pipeline's 300 too
N_TIMES, N_BASIS = 101, 150

pytestmark = pytest.mark.skipif(
    not (FAUST / "tr_reg_000.ply").is_file() or not (FAUST_5K / "corres").is_dir(),
    reason=f"FAUST and FAUST_5k not found under {data_root()}",
)


def _spectrum(v: np.ndarray, f: np.ndarray, k: int = K) -> tuple[spectral.Spectrum, sc.Mesh]:
    mesh = sc.Mesh(v, f)
    with one_blas_thread():
        return spectral.laplace_beltrami(mesh, k), mesh


def _unit(s: spectral.Spectrum, length: float) -> spectral.Spectrum:
    """The spectrum of the mesh scaled by 1 / length (eigenvalues and φ² scale as length²)."""
    return spectral.Spectrum.from_squares(s.evals * length**2, s.phi2 * length**2)


def _descriptors(spectrum: spectral.Spectrum, lambda_max: float) -> dict[str, np.ndarray]:
    return {
        "hks": spectral.hks(spectrum, N_TIMES),
        "gv": spectral.geometry_vector(spectrum, lambda_max, N_BASIS),
    }


def _pearson(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(D,) correlation of each column of a with that of b, across the rows (vertices): NaN
    where both are constant (left out of means), 0 where just one is (a geometry-vector
    spline near λ_max that only one shape's eigenvalues reach)."""
    a, b = a - a.mean(axis=0), b - b.mean(axis=0)
    va, vb = (a * a).sum(axis=0), (b * b).sum(axis=0)
    both = (va == 0) & (vb == 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = (a * b).sum(axis=0) / np.sqrt(va * vb)
    return np.where(both, np.nan, np.nan_to_num(corr, nan=0.0))


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(a))


@pytest.fixture(scope="module")
def pairs():
    """Per pair: descriptors at matched vertices, {name: (FAUST (5000, D), 5k (5000, D))}."""
    sample_id = np.loadtxt(FAUST_5K / "corres" / "sampleID.vts", dtype=np.int64) - 1
    out = {}
    for name in PAIRS:
        reg, reg_mesh = _spectrum(*sc.read_mesh_arrays(FAUST / f"{name}.ply"))
        rem, rem_mesh = _spectrum(*sc.read_mesh_arrays(FAUST_5K / f"{name}.off"))
        vts = np.loadtxt(FAUST_5K / "corres" / f"{name}.vts", dtype=np.int64) - 1
        d_reg, d_rem = reg_mesh.geodesic_diameter(), rem_mesh.geodesic_diameter()
        for norm, l_reg, l_rem in [
            ("diameter", d_reg, d_rem),
            ("sqrt(area)", np.sqrt(reg_mesh.area), np.sqrt(rem_mesh.area)),
        ]:
            a_s, b_s = _unit(reg, l_reg), _unit(rem, l_rem)
            lambda_max = spectral.fit_geometry_vector_range([a_s])
            a, b = _descriptors(a_s, lambda_max), _descriptors(b_s, lambda_max)
            matched = {key: (a[key][sample_id], b[key][vts]) for key in a}
            ratio = np.median(b_s.evals[1:] / a_s.evals[1:])
            gv = np.nanmean(_pearson(*matched["gv"]))
            print(
                f"\n{name}, unit {norm} ({l_reg:.4f} FAUST, {l_rem:.4f} 5k): eigenvalues "
                f"5k / FAUST median {ratio:.4f}, GV mean Pearson {gv:.4f}"
            )
            if norm == "diameter":  # what the pipeline does; the other is for comparison
                out[name] = matched
    return out


@pytest.mark.parametrize(
    "key, min_corr, max_rel",
    [
        # measured (k = 100): HKS corr 0.9997 / 0.9966, rel L2 0.042 / 0.064
        ("hks", 0.99, 0.15),
        # measured: GV corr 0.52 / 0.51, rel L2 0.92 / 0.89. 150 splines over ~100 eigenvalues
        # give each dimension about one eigenvalue, and the 5k eigenvalues come out ~2 %
        # higher after diameter normalisation, which moves the high bands a spline or more.
        ("gv", 0.4, None),
    ],
)
def test_descriptors_correlate_across_remeshing(pairs, key, min_corr, max_rel):
    for name, desc in pairs.items():
        a, b = desc[key]
        corr = _pearson(a, b)
        third = len(corr) // 3
        rel = _rel(a, b)
        print(
            f"\n{name} {key}: Pearson over matched vertices mean {np.nanmean(corr):.4f} "
            f"(min {np.nanmin(corr):.4f}; lowest third of dimensions "
            f"{np.nanmean(corr[:third]):.4f}, highest {np.nanmean(corr[-third:]):.4f}; "
            f"{np.isnan(corr).sum()} dimensions zero on both), relative L2 error {rel:.4f}"
        )
        assert np.isnan(corr).sum() <= 1, (name, key, "several descriptor dimensions are empty")
        assert np.nanmean(corr) >= min_corr, (name, key, np.nanmean(corr))
        if max_rel is not None:
            assert rel <= max_rel, (name, key, rel)
    if key == "gv":  # the low-frequency bands stay close
        assert all(np.nanmean(_pearson(*d[key])[: N_BASIS // 3]) >= 0.8 for d in pairs.values())


def test_descriptors_invariant_to_rigid_motion():
    v, f = sc.read_mesh_arrays(FAUST / "tr_reg_000.ply")
    rng = np.random.default_rng(0)
    moved = v @ Rotation.random(random_state=rng).as_matrix().T + rng.uniform(-1, 1, 3)
    (s0, m0), (s1, m1) = _spectrum(v, f), _spectrum(moved, f)
    d0, d1 = m0.geodesic_diameter(), m1.geodesic_diameter()
    s0, s1 = _unit(s0, d0), _unit(s1, d1)
    lambda_max = spectral.fit_geometry_vector_range([s0])
    a, b = _descriptors(s0, lambda_max), _descriptors(s1, lambda_max)
    errors = {key: _rel(a[key], b[key]) for key in a}
    print(f"\nrigid motion: diameter change {abs(d1 / d0 - 1):.1e}, relative errors {errors}")
    assert abs(d1 / d0 - 1) < 1e-9
    for key, err in errors.items():
        assert err < 1e-8, (key, err)  # measured 4e-14 (HKS), 2e-13 (GV)
