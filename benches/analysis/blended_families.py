"""Blended intrinsic maps: how each family of candidate maps scores, beside its true error.

    python benches/analysis/blended_families.py [--cache cache/faust]
        [--shapes tr_reg_001,tr_reg_044] [--split train] [--families 4]
    python benches/analysis/blended_families.py --figure      # the test's bent synthetic figure

For each source shape, the families of candidate maps into the cache's reference come from
:func:`shapecorr.baselines.blended.candidate_families`, as the baseline builds them; for each of the
``--families`` with the most coverage, the family's blend is scored by everything the selection
rule could use (coverage, blend confidence, the best Möbius vote, and three geodesic
distortions of the blend, in √area units: among the samples, from the samples to every
vertex, from the samples to the vertices within 0.3 √area of them) and printed beside what
the rule cannot see, its exact matches and mean error against the ground truth.
``docs/baselines.md`` records what it showed. CPU only, one thread; about 20 s a FAUST shape.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import shapecorr_rs as sc
from shapecorr import cache
from shapecorr.baselines import blended
from shapecorr.cache import CacheDir
from shapecorr.data import datasets
from shapecorr.evaluation import metrics


def family_scores(source, target, distances, truth, config: blended.BlendedConfig):
    """One dict per family of candidate maps from ``source`` into ``target`` (FlatShapes),
    most coverage first (the order the baseline's selection starts from). distances:
    (V_T, V_T) target geodesics in its own units; truth: (V_S,) true target vertex of each
    source vertex, −1 where unknown."""
    d_src = source.sample_distances.astype(np.float64)  # (N, V_S), unit area
    d_ss = d_src[:, source.samples]
    d_ss = 0.5 * (d_ss + d_ss.T)
    known = truth >= 0
    out = []
    for coverage, maps in blended.candidate_families(source, target, distances, config):
        b = blended.blend(maps, distances)
        # The confidence of the map whose image the blend took, at each source vertex (what
        # the baseline's selection sums; written here from CandidateMaps' public fields).
        pick = np.argmax(maps.images == b[None, :], axis=0)
        confidence = maps.confidence[pick, np.arange(len(b))]
        bs = b[source.samples]
        d_sv = np.asarray(distances[bs][:, b], dtype=np.float64) / target.scale
        gap = np.abs(d_src - d_sv)
        err = np.asarray(distances[b[known], truth[known]], dtype=np.float64) / target.scale
        out.append(
            {
                "maps": len(maps.images),
                "coverage": coverage,
                "blend_confidence": float(confidence @ source.vertex_area),
                "vote": float(maps.votes.max()),
                "distortion_samples": float(np.abs(d_ss - d_sv[:, source.samples]).mean()),
                "distortion_vertices": float(gap.mean()),
                "distortion_local": float(gap[d_src < 0.3].mean()),
                "exact": float(np.mean(b[known] == truth[known])),
                "mean_error": float(err.mean()),
            }
        )
    return out


def _print(name: str, rows, n: int) -> None:
    for rank, r in enumerate(rows[:n]):
        print(
            f"{name} family {rank} by coverage: {r['maps']} maps, coverage {r['coverage']:.3f}, "
            f"blend confidence {r['blend_confidence']:.3f}, vote {r['vote']:.3f}, distortion "
            f"samples {r['distortion_samples']:.4f} / vertices {r['distortion_vertices']:.4f}"
            f" / local {r['distortion_local']:.4f}  |  exact {r['exact']:.3f}, mean error "
            f"{r['mean_error']:.3f}",
            flush=True,
        )


def _figure(n: int) -> None:
    """The bent, rotated, scaled figure of tests/baselines/test_blended.py onto itself."""
    v, f = datasets.synthetic(n_shapes=1, n_test=0, n_vertices=1000, seed=5).samples[0].arrays()
    distances = sc.Mesh(v, f).geodesic_distances(threads=1)
    bend = 0.05 * np.stack([np.sin(3 * v[:, 2]), np.cos(2 * v[:, 2] + v[:, 0]), 0 * v[:, 0]], 1)
    rotation = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    rotation *= np.sign(np.linalg.det(rotation))
    deformed = 1.3 * (v + bend) @ rotation.T + 2.0
    config = blended.BlendedConfig(n_samples=64, max_candidates=5000, n_dense=100)
    # as the test: 128 samples per shape (the default), 64 in the config
    source = blended.FlatShape.from_arrays(deformed, f)
    target = blended.FlatShape.from_arrays(v, f)
    rows = family_scores(source, target, distances, np.arange(len(v)), config)
    _print("figure", rows, n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default="cache/faust")
    ap.add_argument("--shapes", default="tr_reg_001,tr_reg_005,tr_reg_013,tr_reg_027,tr_reg_044")
    ap.add_argument("--split", default="train")
    ap.add_argument("--families", type=int, default=4)
    ap.add_argument("--figure", action="store_true", help="the test's synthetic figure instead")
    ns = ap.parse_args()
    if ns.figure:
        _figure(ns.families)
        return
    names = ns.shapes.split(",")
    labels = {
        s[4]["name"]: s[3]
        for s in CacheDir(ns.cache).descriptors(ns.split)
        if s[4]["name"] in names
    }
    missing = sorted(set(names) - set(labels))
    if missing:
        raise SystemExit(f"not among the {ns.split} shapes of {ns.cache}: {', '.join(missing)}")
    meshes = CacheDir(ns.cache).meshes({n: len(lab) for n, lab in labels.items()}, None)
    ref_v, ref_f = cache.read_reference(ns.cache)
    geodesics = metrics.ReferenceGeodesics.from_mesh(
        sc.Mesh(ref_v, ref_f), Path(ns.cache) / "geodesics"
    )
    config = blended.BlendedConfig()
    target = blended.FlatShape.from_arrays(ref_v, ref_f, config.n_samples)
    for name in names:
        source = blended.FlatShape.from_arrays(*meshes[name], config.n_samples)
        rows = family_scores(source, target, geodesics.distances, labels[name], config)
        _print(name, rows, ns.families)


if __name__ == "__main__":
    main()
