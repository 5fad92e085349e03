"""Cross-check of our geodesic polar coordinates against adobe-lagrange's DGPC engine.

Both implement discrete geodesic polar coordinates from a vertex source. Each places the
angle origin on its own (ours: an arbitrary first edge of the fan; lagrange: the projection
of ``ref_dir``), so per disk the two angle fields are aligned by the circular mean of their
difference before the residual is taken.

Orientation: lagrange's ``@polar_angle`` (in (-pi, pi]) increases counter-clockwise along the
face winding, the same sense as ours, so no mirroring is applied (``LAGRANGE_ORIENTATION =
+1``); ``test_orientation_is_the_same_not_mirrored`` checks this, since mirrored fields would
align just as well in a disk with two points and badly everywhere else.

The residuals are taken beyond the one-ring: there both codes set the angle from the fan's
corner angles directly and a bug would hide in the propagation, which starts at ring two.

Measured (lagrange 6.49), radius 3 % of the diameter, beyond the one-ring:

- FAUST tr_reg_000 (r = 0.0667, about four rings), the 30 sampled disks: pooled residual
  median 4.9e-4 rad, 90th percentile 9.5e-3, 99th 0.10, max 1.1; mirrored alignment median
  1.09. Distances: relative difference median 3e-16 (mostly bit-identical), 99th percentile
  2.7e-3, max 1.3e-2. Over all 6890 disks: pooled median 7e-4, p90 6.5e-3, p99 5.6e-2; the
  per-disk 90th percentile has median 1e-3, 99th percentile 0.07, and is >= 0.2 rad in 38
  disks (0.55 %).
- Synthetic ellipsoid (icosphere 6): both agree to 1e-13 rad and 1e-15 in distance.

Bounds: pooled median 0.05 (as specified) and pooled p90 0.05 (5-8x the measured values);
per-disk p90 0.2 rad, about half a GCNN angular bin (2 pi / 16 = 0.39) and 3x the 99th
percentile over all disks, so a disk only fails where a whole sector is misplaced.

Known failure (FAUST, reported, not loosened): ``test_polar_angles_agree_in_every_disk``
fails for source 4170 (p90 0.35 rad, 11 of 99 vertices > 0.3 rad off). In all 38 disks
over the bound, the first segment of an edge-flip geodesic (potpourri3d) from the centre,
measured in the same angle convention, sides with lagrange (per-disk p90 0.07 rad median)
and not with ours (0.62 rad median): a sector of our angles is misplaced, more often where
short edges lie near the centre (shortest edge within two rings: median 0.23 of the mean
edge in those disks, 0.57 elsewhere). E.g. source 4244, whose neighbour 4243 lies at 0.0016
(a tenth of the mean edge): over a 1.8 rad wide sector our angles run backwards, off by up
to 2.25 rad, while distances still agree to 1e-5.
"""

from __future__ import annotations

import numpy as np
import pytest

import shapecorr_rs as sc
from conftest import data_root

lagrange = pytest.importorskip("lagrange")

from pathlib import Path  # noqa: E402

FAUST_REL = Path("MPI-FAUST") / "training" / "registrations" / "tr_reg_000.ply"
RADIUS = 0.03  # of the geodesic diameter
N_SOURCES = 30
LAGRANGE_ORIENTATION = +1  # measured: same sense as ours (mirrored would be -1)

# Bounds, beyond the one-ring (see the module docstring for the measured values).
ANGLE_MEDIAN_MAX = 0.05  # rad, pooled over the sampled disks; measured 4.9e-4
ANGLE_P90_MAX = 0.05  # rad, pooled; measured 9.5e-3
DISK_P90_MAX = 0.2  # rad, in every disk: a misplaced sector shows here and not in the pools
MIRRORED_MEDIAN_MIN = 0.5  # rad; measured 1.09 (FAUST), 1.52 (ellipsoid)
DIST_REL_MEDIAN_MAX = 1e-3  # measured 3e-16
DIST_REL_P99_MAX = 2e-2  # measured 2.7e-3
PATTERN_MISMATCH_MAX = 0.02  # vertices only one side reports / common ones; measured 0.007


def _smooth_mesh() -> tuple[sc.Mesh, str]:
    path = data_root() / FAUST_REL
    if path.is_file():
        return sc.load_mesh(path), f"FAUST {path.name}"
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=6)
    v = np.asarray(s.vertices) * np.array([1.0, 0.8, 0.6])  # an ellipsoid: varying curvature
    return sc.Mesh(v, s.faces), "synthetic ellipsoid (icosphere 6), no FAUST data"


def _circ(x):
    return np.angle(np.exp(1j * np.asarray(x)))


def _aligned_residual(a_ours, a_peer):
    """|a_peer - a_ours - c| on the circle, c the circular mean of the difference."""
    d = _circ(a_peer - a_ours)
    return np.abs(_circ(d - np.angle(np.exp(1j * d).mean())))


@pytest.fixture(scope="module")
def disks():
    m, desc = _smooth_mesh()
    v = np.array(m.vertices)
    f = np.array(m.faces)
    n = len(v)
    r = m.absolute_radius(RADIUS)
    rng = np.random.default_rng(0)
    candidates = np.setdiff1d(np.arange(n), m.boundary_vertices)
    sources = np.sort(rng.choice(candidates, N_SOURCES, replace=False))

    polar = m.geodesic_polar(r, "absolute")

    lm = lagrange.SurfaceMesh()
    lm.add_vertices(v)
    lm.add_triangles(f.astype(np.uint32))
    engine = lagrange.geodesic.GeodesicEngineDGPC(lm)
    bcs = ([0.0, 0.0], [1.0, 0.0], [0.0, 1.0])  # corner k: p = (1-u-v) p0 + u p1 + v p2

    out = []
    for s in sources:
        face = int(np.flatnonzero((f == s).any(axis=1))[0])
        corner = int(np.flatnonzero(f[face] == s)[0])
        d_id, a_id = engine.single_source_geodesic(face, bcs[corner], radius=r)
        ld = np.array(lm.attribute(d_id).data)
        la = np.array(lm.attribute(a_id).data)
        lag_in = np.flatnonzero((ld >= 0) & (ld <= r))  # -1: not reached; it overshoots r
        row_d = polar.dist[[s]]
        row_a = polar.angle[[s]]
        ours_in = row_d.indices
        both, i_o, i_l = np.intersect1d(ours_in, lag_in, return_indices=True)
        one_ring = np.unique(f[(f == s).any(axis=1)])
        far = ~np.isin(both, one_ring)  # also drops the centre
        out.append(
            {
                "source": int(s),
                "n_ours": len(ours_in),
                "n_lagrange": len(lag_in),
                "n_both": len(both),
                "d_ours": row_d.data[i_o][far],
                "d_lag": ld[lag_in][i_l][far],
                "a_ours": row_a.data[i_o][far],
                "a_lag": LAGRANGE_ORIENTATION * la[lag_in][i_l][far],
                "a_lag_mirrored": -LAGRANGE_ORIENTATION * la[lag_in][i_l][far],
            }
        )
    return {"mesh": desc, "radius": r, "disks": out}


def test_disks_are_big_enough(disks):
    sizes = [len(d["a_ours"]) for d in disks["disks"]]
    assert min(sizes) >= 10, (disks["mesh"], sizes)


def test_orientation_is_the_same_not_mirrored(disks):
    same = np.concatenate([_aligned_residual(d["a_ours"], d["a_lag"]) for d in disks["disks"]])
    mirrored = np.concatenate(
        [_aligned_residual(d["a_ours"], d["a_lag_mirrored"]) for d in disks["disks"]]
    )
    assert np.median(same) < ANGLE_MEDIAN_MAX, np.median(same)
    assert np.median(mirrored) > MIRRORED_MEDIAN_MIN, np.median(mirrored)


def test_polar_angles_agree_pooled(disks):
    res = np.concatenate([_aligned_residual(d["a_ours"], d["a_lag"]) for d in disks["disks"]])
    med, p90 = np.median(res), np.percentile(res, 90)
    assert med < ANGLE_MEDIAN_MAX, (disks["mesh"], med)
    assert p90 < ANGLE_P90_MAX, (disks["mesh"], p90)


def test_polar_angles_agree_in_every_disk(disks):
    bad = []
    for d in disks["disks"]:
        res = _aligned_residual(d["a_ours"], d["a_lag"])
        p90 = np.percentile(res, 90)
        if p90 >= DISK_P90_MAX:
            bad.append((d["source"], round(float(p90), 3), int(np.sum(res > 0.3)), len(res)))
    assert not bad, f"{disks['mesh']}: (source, p90 rad, #>0.3 rad, #vertices): {bad}"


def test_distances_agree(disks):
    rel = np.concatenate([np.abs(d["d_ours"] - d["d_lag"]) / d["d_lag"] for d in disks["disks"]])
    assert np.median(rel) < DIST_REL_MEDIAN_MAX, np.median(rel)
    assert np.percentile(rel, 99) < DIST_REL_P99_MAX, np.percentile(rel, 99)
    for d in disks["disks"]:
        mismatch = (d["n_ours"] + d["n_lagrange"] - 2 * d["n_both"]) / d["n_both"]
        assert mismatch < PATTERN_MISMATCH_MAX, (d["source"], d["n_ours"], d["n_lagrange"])
