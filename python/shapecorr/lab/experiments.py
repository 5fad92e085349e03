"""The thesis's experiments (its Tables 4.1–4.5 and the remeshing test) as named runs.

Every experiment is a short chain of the same commands a user types (``precompute``,
``train``, ``evaluate``, ``baseline``), run by ``shapecorr experiment ID`` (or a whole
table, ``shapecorr experiment 4.2``). Its record lands in ``docs/results/ID/``:
``evaluation.json`` (the scores, from ``evaluate`` or ``baseline``), the curves, the
training ``metrics.csv`` for learned methods and ``run.json`` (the commands, the epochs run
against the epochs configured, wall time, machine, git commit). ``shapecorr report``
(:mod:`shapecorr.lab.report`) reads those folders only, so every number in
``docs/results.md`` names the run behind it.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shapecorr import cache
from shapecorr.cache import CacheDir
from shapecorr.cache.driver import precompute
from shapecorr.evaluation import metrics
from shapecorr.nn.config import config_path, load_config
from shapecorr.runtime import atomic
from shapecorr.runtime.provenance import git_commit, machine

#: The thesis's precompute settings (soft weights, radius 1 % of the geodesic diameter, 150
#: splines), which a row changes only where it says so (:meth:`Experiment.precompute_config`).
THESIS_PRECOMPUTE = cache.PrecomputeConfig(radius=0.01, interpolation="soft", gv_basis=150)

FAUST_TEST = "FAUST registrations, 80 train / 20 test, reference tr_reg_000"


@dataclass(frozen=True)
class Experiment:
    """One row of a thesis table.

    method: ``train`` (a network config), ``fmap``, ``forest`` or ``blended``; dataset:
    what is precomputed and trained on; test_dataset: where it is scored (FAUST_5k: the
    remeshed test); thesis: the thesis's exact-match accuracy (%); radius: the patch radius
    (fraction of the geodesic diameter) where it is not the default 1 %, precomputed into
    caches of its own (``cache/faust_r3`` for 3 %, and likewise for test_dataset); gv_basis:
    the geometry vector's B-splines where they are not the thesis's 150 (``…_gv50``);
    interpolation: the patch operator's weights where they are not ``soft`` (``…_toolbox``).
    """

    id: str
    table: str
    row: str
    method: str
    thesis: float | None
    config: str | None = None
    dataset: str = "faust"
    test_dataset: str | None = None
    refine: bool = False
    note: str = ""
    same_as: str | None = None  # a row that shows another experiment's record
    options: tuple[str, ...] = ()  # extra arguments of the final command
    why: str = ""  # what we think explains the gap to the thesis, where we have evidence
    radius: float | None = None
    gv_basis: int | None = None
    interpolation: str | None = None
    # The thesis's Table 4.5 protocol: the row is the mean over ``test_sets`` test sets
    # (datasets.TOSCA_TEST_SETS) × ``repeats`` runs with seeds seed, seed + 1, …
    test_sets: int = 1
    repeats: int = 1

    def __post_init__(self):
        if self.test_sets < 1 or self.repeats < 1:
            raise ValueError(f"{self.id}: test_sets and repeats must be at least 1")
        if self.protocol and (self.test_dataset or self.same_as or self.refine):
            raise ValueError(f"{self.id}: a repeated row scores its own test sets only")
        if self.repeats > 1 and self.method in ("fmap", "blended"):
            raise ValueError(f"{self.id}: {self.method} has no seed to repeat with")

    @property
    def protocol(self) -> bool:
        """Whether the row averages several runs (test sets × repeats)."""
        return self.test_sets > 1 or self.repeats > 1

    def units(self) -> list[tuple[int, int]]:
        """(test set, repeat), both from 1, of every run behind the row."""
        return [(k, r) for k in range(1, self.test_sets + 1) for r in range(1, self.repeats + 1)]

    def unit_out(self, k: int, r: int) -> str:
        """Where run (test set k, repeat r) is scored: ``runs/ID``, or ``runs/ID/tK-rR``."""
        return f"runs/{self.id}/t{k}-r{r}" if self.protocol else f"runs/{self.id}"

    def unit_dataset(self, k: int) -> str:
        """The dataset with test set k held out (:func:`shapecorr.data.datasets.test_set_name`)."""
        from shapecorr.data.datasets import test_set_name

        return self.dataset if k == 1 else test_set_name(self.dataset, k)

    @property
    def scored_on(self) -> str:
        return self.test_dataset or self.dataset

    def cache_name(self, dataset: str) -> str:
        """The folder name under ``cache/`` of ``dataset`` precomputed for this row."""
        radius = "" if self.radius is None else f"_r{self.radius * 100:g}"
        gv = "" if self.gv_basis is None else f"_gv{self.gv_basis}"
        weights = "" if self.interpolation is None else f"_{self.interpolation}"
        return dataset + radius + gv + weights

    def precompute_config(self, spectral_scale: str | None = None) -> cache.PrecomputeConfig:
        """The settings this row precomputes with: the thesis's (:data:`THESIS_PRECOMPUTE`)
        but for its radius, geometry-vector basis and patch weights."""
        changed = {
            "radius": self.radius,
            "gv_basis": self.gv_basis,
            "interpolation": self.interpolation,
            "spectral_scale": spectral_scale,
        }
        return dataclasses.replace(
            THESIS_PRECOMPUTE, **{k: v for k, v in changed.items() if v is not None}
        )

    def baseline_options(self, seed: int = 0) -> dict:
        """The keyword arguments of :func:`shapecorr.baselines.runner.run_baseline` that
        this row's extra options (``--descriptors A B``, ``--trees N``, ``--min-leaf N``,
        ``--jobs N``, ``--zoomout-samples N``, as ``shapecorr baseline`` takes them) and
        ``seed`` stand for."""
        from shapecorr.baselines.blended import BlendedConfig
        from shapecorr.baselines.forest import ForestConfig
        from shapecorr.features.fmaps import FmapConfig

        given: dict[str, list[str]] = {}
        for word in self.options:
            if word.startswith("--"):
                given[word] = []
            elif given:
                given[next(reversed(given))].append(word)
        unknown = set(given) - {
            "--descriptors",
            "--trees",
            "--min-leaf",
            "--jobs",
            "--zoomout-samples",
        }
        if unknown or any(not v for v in given.values()):
            raise ValueError(f"{self.id}: cannot read the baseline options {self.options}")

        def number(flag: str, default: int) -> int:
            return int(given[flag][0]) if flag in given else default

        options = {
            "n_jobs": number("--jobs", -1),  # the command line's default: every core
            "forest_config": ForestConfig(
                n_trees=number("--trees", 16), min_samples_leaf=number("--min-leaf", 5), seed=seed
            ),
            "fmap_config": FmapConfig(zoomout_samples=number("--zoomout-samples", 0)),
            "blended_config": BlendedConfig(seed=seed),
        }
        if "--descriptors" in given:
            options["forest_descriptors"] = tuple(given["--descriptors"])
        return options

    def precompute(self, dataset: str, jobs: int) -> list[str]:
        """The precompute command line of ``dataset`` for this row (without extra options)."""
        out = ["--out", f"cache/{self.cache_name(dataset)}", "--jobs", str(jobs)]
        radius = [] if self.radius is None else ["--radius", f"{self.radius:g}"]
        gv = [] if self.gv_basis is None else ["--gv-basis", str(self.gv_basis)]
        weights = [] if self.interpolation is None else ["--interpolation", self.interpolation]
        return ["precompute", dataset, *out, *radius, *gv, *weights]


EXPERIMENTS: tuple[Experiment, ...] = (
    # Table 4.1: methods, one class (FAUST)
    Experiment(
        "t4.1-blended",
        "4.1",
        "Blended maps",
        "blended",
        6.78,
        why="8 of the 20 test shapes have mean errors of 0.49–0.62 √area, as a map turned "
        "round would (front to back and left to right, an orientation-preserving "
        "near-isometry of a body that the area criterion hardly penalises); the "
        "other 12 score 2.3–10.6 % exact. Our flattening is Haker et al.'s, not the paper's "
        "mid-edge one, and the map selection is ours (docs/baselines.md).",
    ),
    Experiment(
        "t4.1-fmap",
        "4.1",
        "Functional map (+ ICP, ZoomOut)",
        "fmap",
        31.23,
        why="The thesis does not say which descriptors or refinement its functional map used; "
        "ours uses HKS + SHOT (HKS or WKS alone mirrored some maps, docs/baselines.md), ICP and "
        "ZoomOut to 100 eigenfunctions.",
    ),
    Experiment(
        "t4.1-forest",
        "4.1",
        "Random forest",
        "forest",
        18.67,
        why="Above the thesis. Ours votes over 16 trees on all 795 descriptor dimensions, SHOT "
        "included; the thesis gives neither its forest's features nor its size.",
    ),
    Experiment(
        "t4.1-gcnn3",
        "4.1",
        "GCNN3",
        "train",
        60.27,
        config="gcnn3",
        why="Trained 32 of the 100 epochs on 2 CPU cores, inputs standardised as for the full "
        "model, spectra at unit area, lr 1e-3 throughout (configs/gcnn3.toml decays after 50), "
        "on our soft patch operator: 7.79, 22.09, 32.98, 36.35 and 37.12 % after epochs 3, 8, "
        "18, 23 and 32 (peak 38.42 after 31). It has levelled off, about 0.1 points an epoch "
        "over 23-32, with the test loss flat near 2.9 and training accuracy at 53 %, so 100 "
        "epochs at this rate would not reach 60.27 %. On the patch operator of Masci et al.'s "
        "own toolbox (t4.1-gcnn3-toolbox) the same network learns several times faster and "
        "has 54.62 % after 27 epochs (this run: 36.58 after 27). The complete model had "
        "54.89 % after 18 (1 % radius, unit diameter). On raw geometry vectors GCNN3 had "
        "15.37 % after 12; with dropout 0.5 before each GC layer, which Masci et al.'s network "
        "does not have, 0.44 % after 6.",
    ),
    Experiment(
        "t4.1-gcnn3-r3",
        "4.1",
        "GCNN3, patch radius 3 % of the diameter",
        "train",
        None,
        config="gcnn3",
        radius=0.03,
        note="not in the thesis: its radius is 1 %",
        why="2 epochs, to see whether the wider disk that lifted the complete model (t4.1-full-r3) "
        "also lifts Masci et al.'s network on the geometry vector alone: it does not, 0.42 and "
        "1.56 % after epochs 1–2 against 0.62 and 3.00 % at 1 % (t4.1-gcnn3, both at unit "
        "area); the training loss fell more slowly too (7.87 and 6.26 against 7.72 and 6.14). "
        "Its gap to the thesis is not the radius. Both epochs ran beside other trainings (3431 "
        "and 2286 s).",
    ),
    Experiment(
        "t4.1-gcnn3-toolbox",
        "4.1",
        "GCNN3 on the toolbox's patch operator",
        "train",
        None,
        config="gcnn3",
        interpolation="toolbox",
        note="not in the thesis: the weights of Masci et al.'s data-preparation toolbox, "
        "docs/geometry.md",
        why="The toolbox's operator (disks marched to 1.5 radii, each vertex shared among "
        "rings and rays, the first ring filled from 1.2-1.5 radii by its sigmoid's tail, the "
        "centre left out; docs/geometry.md) instead of our soft one, same config, seed and "
        "unit-area spectra as t4.1-gcnn3, 27 of the 100 epochs at lr 1e-3: 20.37, 33.02, "
        "45.58, 52.16 and 54.62 % after epochs 3, 5, 10, 17 and 27 against 7.79, 13.10, "
        "25.10, 31.57 and 36.58 % on the soft operator, which had 37.12 after 32; this run "
        "passed that after 7 (40.09). Levelled off: 0.8 points an epoch over 12-17, 0.25 over "
        "17-27 (peak 55.14 after 25), test loss up from 2.05 after 22 to 2.20, training "
        "accuracy 77.6 %. 5.65 points below the thesis's 60.27 %, before the config's decay "
        "after 50; the complete model on the same operator had 70.42 after 18. 283-402 s per "
        "epoch.",
    ),
    Experiment(
        "t4.1-gcnn3-toolbox-r2",
        "4.1",
        "GCNN3 on the toolbox's patch operator, patch radius 2 % of the diameter",
        "train",
        None,
        config="gcnn3",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the toolbox's weights (docs/geometry.md) and twice the "
        "thesis's 1 % radius",
        why="The radius that lifted the complete model by 5.5 points on this operator "
        "(t4.1-full-toolbox-r2), given to GCNN3: same config, seed and unit-area spectra as "
        "t4.1-gcnn3-toolbox, 16 of the 100 epochs at lr 1e-3 on 2 CPU cores. It does not "
        "close the gap: 13.64, 26.76, 44.78, 49.61 and 51.80 % after epochs 3, 5, 10, 13 and "
        "16 against 20.37, 33.02, 45.58, 49.61 and 51.22 % at 1 %. It makes fewer large "
        "errors: 86.8 % within 0.05 √area and mean error 0.065 against 78.1 % and 0.090 at "
        "1 % after 17, test loss 1.98 against 2.13 after 16. 8.47 points below the thesis's "
        "60.27 %; 335-516 s per epoch.",
    ),
    Experiment(
        "t4.1-full",
        "4.1",
        "Our method (full model)",
        "train",
        73.61,
        config="full",
        why="Trained for 18 of the 100 epochs on 2 CPU cores (no GPU was lent), with input "
        "standardisation (on raw inputs the same model had 13.48 % after 14 epochs) and a "
        "tenfold learning-rate decay after epoch 15 (the thesis keeps 1e-3). Test accuracy "
        "rose 35.4 → 52.3 % over epochs 1–12, levelled off at 53.4–54.1 % over 13–15, and "
        "the decay added about a point (54.9, 55.2, 54.9 % after 16–18), while training "
        "accuracy (under dropout) reached 91.0 %: the test subjects, unseen in training, are "
        "where it falls short, and more epochs at this setting are unlikely to close the gap.",
    ),
    Experiment(
        "t4.1-full-toolbox",
        "4.1",
        "Full model on the toolbox's patch operator",
        "train",
        None,
        config="full",
        interpolation="toolbox",
        note="not in the thesis: the weights of Masci et al.'s data-preparation toolbox, "
        "docs/geometry.md",
        why="The toolbox's operator at the thesis's 1 % (docs/geometry.md) instead of our soft "
        "one, config and seed of t4.1-full, spectra at unit area, 18 of the 100 epochs on 2 CPU "
        "cores (lr / 10 after 15). It leads the soft operator at 3 % (t4.1-full-r3) over epochs "
        "1-10 (61.43 against 57.62 % after 5, 67.23 against 66.02 after 10), falls behind from "
        "epoch 11 (68.83 against 69.95 after 15) and gains less from the decay (70.41, 70.29, "
        "70.42 after 16-18 against 72.38, 72.60, 72.43); at 1 % on the soft operator "
        "(t4.1-full, unit diameter) 54.89 after 18. Its operator has a third of the 3 % one's "
        "entries, and an epoch took 440-523 s (622 for the first, beside a precompute at nice "
        "19) against 845-1280. Training accuracy reached 95.4 %: the unseen test subjects are "
        "where it falls short, as in the soft runs.",
    ),
    Experiment(
        "t4.1-full-toolbox-r2",
        "4.1",
        "Full model on the toolbox's patch operator, patch radius 2 % of the diameter",
        "train",
        None,
        config="full",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the toolbox's weights (docs/geometry.md) and twice the "
        "thesis's 1 % radius",
        why="The toolbox's operator at 2 % (it marches to 3 %), config, seed and schedule of "
        "t4.1-full-toolbox (lr ÷ 10 after 15), spectra at unit area, 18 of 100 epochs. Behind "
        "the toolbox at 1 % over epochs 1-4 (58.68 against 58.78 % after 4), ahead from 5: "
        "71.61 against 67.23 after 10, 74.24 against 69.19 after 14, 75.95 against 70.42 "
        "after 18, 2.34 points above the thesis (first above it after 13: 73.75); the soft "
        "operator at 3 % (t4.1-full-r3) had 72.43 after 18. The decay added 1.6 points at "
        "once and nothing after; test loss levelled at 0.79, training accuracy 96.9 %. Its "
        "operator has 1.30 M entries per shape (1 %: 0.61 M); 470-693 s an epoch.",
    ),
    Experiment(
        "t4.1-full-zoomout",
        "4.1",
        "Full model + ZoomOut refinement",
        "train",
        None,
        config="full",
        refine=True,
        note="not in the thesis",
    ),
    Experiment(
        "t4.1-full-head-dropout",
        "4.1",
        "Full model + dropout before the classifier",
        "train",
        None,
        config="full_head_dropout",
        note="not in the thesis: our regularisation, 11 epochs",
        why="Dropout 0.5 on every part of the concatenation, trained from scratch for 11 "
        "epochs (decay after 8) to test whether the complete model's train-test gap (91.0 "
        "against 54.9 % after 18 epochs) is the classifier overfitting. It is not a remedy: "
        "test accuracy trailed the complete model's at every epoch (30.77 against 35.40 % "
        "after 1, 46.96 against 50.93 after 8) and stalled at 47.3-47.7 % at lr 1e-4, while "
        "training accuracy under dropout was only 55.1 %; the regularisation costs more "
        "fitting than it wins in generalisation (docs/training.md).",
    ),
    Experiment(
        "t4.1-full-r3",
        "4.1",
        "Full model, patch radius 3 % of the diameter",
        "train",
        None,
        config="full",
        radius=0.03,
        note="not in the thesis: its radius is 1 %",
        why="The thesis's 1 % radius is about 1.4 mean edge lengths on FAUST (454 of 6890 "
        "disks hold only their centre); 3 % gives every disk neighbours (16.8 instead of 4.0 "
        "operator entries per bin row). Trained 18 of the 100 epochs on 2 CPU cores, spectra "
        "at unit area, lr ÷ 10 after epoch 15: 69.00 % after 13, 70.06 and 69.95 after 14–15, "
        "72.38, 72.60 and 72.43 after 16–18 (test loss 0.92), training accuracy 96.6 %; "
        "1.18 points below the thesis on the standard split, whose test subjects are unseen "
        "(the thesis split at random: worth 8.4 points to the 1 % model, t4.1-full-random). "
        "The 1 % complete model had 54.89 % after 18 (unit diameter), the best 1 % model, one "
        "GC layer, 61.50 %. 845–1279 s per epoch, twice the 1 % model's time "
        "(docs/training.md).",
    ),
    Experiment(
        "t4.1-full-random",
        "4.1",
        "Full model, the thesis's random 80/20 split of FAUST (test subjects seen in training)",
        "train",
        73.61,
        config="full",
        dataset="faust_random",
        note="the split the thesis describes; the rows above use the standard one",
        why="The thesis split its 100 humans (FAUST and TOSCA) at random, so its test poses "
        "belong to subjects it trained on; the standard FAUST split holds out subjects 8 and "
        "9. Ours draws 20 of the 100 FAUST registrations with seed 0 (no TOSCA humans are in "
        "the shared data). Same config, seed and 18 of 100 epochs as the full-model row: "
        "38.23, 46.83, 50.17 % after epochs 1-3, 61.47 % after 15, 63.25 % after 18, against "
        "35.40, 41.99, 45.35, 53.40 and 54.89 % on the standard split. The protocol is worth "
        "8.4 points after 18 epochs, and 10.4 remain (docs/training.md).",
    ),
    # Table 4.2: techniques
    Experiment("t4.2-full", "4.2", "Complete model", "train", 73.61, "full", same_as="t4.1-full"),
    Experiment(
        "t4.2-no-md",
        "4.2",
        "No multiple descriptors",
        "train",
        69.56,
        config="no_multiple_descriptors",
        why="The geometry vector alone (150-d) learns at GCNN3's pace: 2.59 and 3.34 % after "
        "epochs 1–2 (GCNN3 on the same unit-diameter spectra: 0.63 and 2.05 %).",
    ),
    Experiment(
        "t4.2-no-concat",
        "4.2",
        "No concatenating layer",
        "train",
        67.48,
        config="no_concat",
        why="Without the concatenation the classifier sees only the last GC layer's 128 "
        "channels, and learning is as slow as GCNN3's: 1.09 and 2.95 % after epochs 1–2. The "
        "direct path from the 795 inputs to the classifier carries the complete model's early "
        "accuracy.",
    ),
    Experiment(
        "t4.2-no-both",
        "4.2",
        "No concatenating layer & multiple descriptors",
        "train",
        60.89,
        config="no_concat_no_multiple_descriptors",
    ),
    Experiment(
        "t4.2-full-toolbox-r2",
        "4.2",
        "Complete model on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="full",
        same_as="t4.1-full-toolbox-r2",
        note="not in the thesis: the toolbox's weights (docs/geometry.md) and twice the "
        "thesis's 1 % radius; the operator the rows below are trained on",
    ),
    Experiment(
        "t4.2-no-md-toolbox-r2",
        "4.2",
        "No multiple descriptors on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="no_multiple_descriptors",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the ablation on the operator where the complete model "
        "passes the thesis",
        why="The geometry vector alone (150-d) on the operator of t4.1-full-toolbox-r2, config "
        "and seed of t4.2-no-md, unit-area spectra, 8 of 100 epochs at lr 1e-3 on 2 CPU cores: "
        "5.54, 25.37, 36.63, 43.23 and 44.49 % after epochs 1, 3, 5, 7 and 8 against 38.58, "
        "54.73, 63.24, 67.83 and 68.77 % for the complete model; the gap narrows (33.0 points "
        "after 1, 26.6 after 5, 24.3 after 8), where the thesis has 4.05 after 100. Ahead of "
        "GCNN3 on the same input and operator at every epoch (40.57 after 8): the thesis's "
        "combined layers and concatenation are worth 3.9-11.7 points to this input so far, "
        "SHOT and HKS 24.3-34.5. Still rising, 1.3 points over epoch 8; training accuracy "
        "56.5 %. 589-686 s per epoch.",
    ),
    Experiment(
        "t4.2-no-concat-toolbox-r2",
        "4.2",
        "No concatenating layer on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="no_concat",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the ablation on the operator where the complete model "
        "passes the thesis",
        why="The three combined GC layers without the concatenating layer, on the operator of "
        "t4.1-full-toolbox-r2, config and seed of t4.2-no-concat, unit-area spectra, 10 of 100 "
        "epochs at lr 1e-3 on 2 CPU cores: 2.08, 10.88, 46.51, 63.30 and 67.42 % after epochs "
        "1, 2, 5, 8 and 10 against 38.58, 48.58, 63.24, 68.77 and 71.61 % for the complete "
        "model. It starts slowly, as on the soft 1 % operator (the concatenation carries the "
        "early accuracy), then closes the gap: 37.7 points after 2, 16.7 after 5, 4.2 after "
        "10, where the thesis has 6.13 after 100. After 8 epochs it is 18.8 points ahead of "
        "the geometry vector alone (44.49), where the thesis ranks it 2.08 below; here SHOT "
        "and HKS matter more than the concatenation. 97.9 % within 0.05 √area and a mean "
        "error of 0.0142, against 97.3 % and 0.0187 for the complete model after 18. Still "
        "rising, 1.4 points over epoch 10; training accuracy (with dropout) 64.5 %. 604-715 s "
        "per epoch.",
    ),
    Experiment(
        "t4.2-no-both-toolbox-r2",
        "4.2",
        "No concatenating layer & multiple descriptors on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="no_concat_no_multiple_descriptors",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the ablation on the operator where the complete model "
        "passes the thesis",
        why="The geometry vector alone (150-d) through three combined GC layers without the "
        "concatenating layer, on the operator of t4.1-full-toolbox-r2, config and seed of "
        "t4.2-no-both, unit-area spectra, 10 of 100 epochs at lr 1e-3 on 2 CPU cores: 1.42, "
        "6.88, 30.57, 43.65 and 46.95 % after epochs 1, 2, 5, 8 and 10 against 38.58, 48.58, "
        "63.24, 68.77 and 71.61 % for the complete model (24.7 points behind after 10; the "
        "thesis has 12.72 after 100). GCNN3 on the same input and operator, which also has no "
        "concatenation, is 0.4-4.0 points behind at every epoch (44.78 after 10), as in the "
        "thesis (60.27 against 60.89). After 8 epochs the concatenation adds 0.8 points to the "
        "geometry vector alone (44.49) and 5.5 to the full input (68.77 against 63.30), where "
        "the thesis has 8.67 and 6.13 after 100; SHOT and HKS add 19.7 without it and 24.3 "
        "with it (thesis: 6.59 and 4.05). 87.5 % within 0.05 √area, mean "
        "error 0.078. Still rising, 1.3 points over epoch 10; training accuracy (with "
        "dropout) 47.5 %. 512-608 s per epoch.",
    ),
    # Table 4.3: architecture
    Experiment(
        "t4.3-full",
        "4.3",
        "Complete model (3 combined GC layers)",
        "train",
        73.61,
        config="full",
        same_as="t4.1-full",
    ),
    Experiment(
        "t4.3-gc2",
        "4.3",
        "2 combined GC layers",
        "train",
        56.22,
        config="gc2",
        why="Ahead of the complete model after 2 epochs, with 85.1 % within 0.05 √area (the "
        "complete model: 81.3 % after 18). A smaller network learns faster early; whether it "
        "also ends higher needs the full training.",
    ),
    Experiment(
        "t4.3-gc1",
        "4.3",
        "1 combined GC layer",
        "train",
        40.09,
        config="gc1",
        why="Trained 18 epochs with the complete model's schedule (lr ÷ 10 after 15), it "
        "leads the complete model at every epoch and ends 6.6 points above it (61.50 against "
        "54.89 %), with a lower test loss (1.58 against 2.13) at the same training accuracy "
        "(91 %): trained on 80 FAUST shapes, the two further GC layers cost accuracy on the "
        "unseen subjects. The thesis has the opposite order (3 > 2 > 1 layers), after 100 "
        "epochs.",
    ),
    Experiment(
        "t4.3-gc1-r3",
        "4.3",
        "1 combined GC layer, patch radius 3 % of the diameter",
        "train",
        None,
        config="gc1",
        radius=0.03,
        note="not in the thesis: its radius is 1 %",
        why="After 2 epochs: 45.60 against 44.68 % at 1 %, test loss 2.61 against 2.71, 87.7 "
        "against 85.8 % within 0.05 √area; 1.8 times the time per epoch (about 870 s on 2 "
        "cores). One GC layer gains less from the wider disk than three do (docs/training.md).",
    ),
    Experiment(
        "t4.3-full-toolbox-r2",
        "4.3",
        "Complete model on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="full",
        same_as="t4.1-full-toolbox-r2",
        note="not in the thesis: the toolbox's weights (docs/geometry.md) and twice the "
        "thesis's 1 % radius; the operator the next two rows are trained on",
    ),
    Experiment(
        "t4.3-gc1-toolbox-r2",
        "4.3",
        "1 combined GC layer on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="gc1",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the ablation on the operator where the complete model "
        "passes the thesis",
        why="The complete model without its second and third combined GC layers, on the "
        "operator of t4.1-full-toolbox-r2, config and seed of t4.3-gc1, unit-area spectra, 12 "
        "of 100 epochs at lr 1e-3 on 2 CPU cores: 37.84, 47.22, 58.40, 63.90 and 64.59 % after "
        "epochs 1, 2, 5, 10 and 12 against 38.58, 48.58, 63.24, 71.61 and 72.03 % for the "
        "complete model. On this operator the thesis's order holds (3 layers above 1), where "
        "on the soft 1 % operator one layer led by 7.5 points after 12 (59.80 against 52.29): "
        "the gap grows from 0.7 points after 1 to 7.4 after 12 (thesis: 33.52 after 100), and "
        "the complete model's test loss is the lower one (0.93 against 1.31) at about the "
        "same training accuracy (92.8 against 91.7 %). The move from that operator (and "
        "unit-diameter spectra) to this one gave the one-layer model 4.8 points after 12, "
        "the complete model 19.7. 94.0 % within 0.05 √area, mean error "
        "0.033. Still rising, 0.3 points over epoch 12. 395-457 s per epoch.",
    ),
    Experiment(
        "t4.3-gc2-toolbox-r2",
        "4.3",
        "2 combined GC layers on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="gc2",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the ablation on the operator where the complete model "
        "passes the thesis",
        why="The complete model without its third combined GC layer, on the operator of "
        "t4.1-full-toolbox-r2, config and seed of t4.3-gc2, unit-area spectra, 10 of 100 "
        "epochs at lr 1e-3 on 2 CPU cores: 38.20, 47.80, 61.42 and 67.82 % after epochs 1, "
        "2, 5 and 10, between one layer (37.84, 47.22, 58.40, 63.90) and three (38.58, "
        "48.58, 63.24, 71.61) at every epoch, the thesis's order 3 > 2 > 1. After 10 it is "
        "3.8 points below three layers and 3.9 above one (thesis after 100: 17.39 and "
        "16.13), and its test loss (1.15) lies between theirs (0.97 and 1.36). 95.2 % within "
        "0.05 √area, mean error 0.028. Still rising, 0.8 points over epoch 10; training "
        "accuracy (with dropout) 90.9 %. 557-662 s per epoch.",
    ),
    Experiment("t4.3-input-linear", "4.3", "Input linear layer", "train", 73.59, "input_linear"),
    Experiment(
        "t4.3-input-linear-toolbox-r2",
        "4.3",
        "Input linear layer on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="input_linear",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the ablation on the operator where the complete model "
        "passes the thesis",
        why="The complete model with a 16-wide linear layer (+ ReLU) between the input and "
        "the first combined GC layer (the concatenation still takes the 795-d input), on "
        "the operator of t4.1-full-toolbox-r2, config and seed of t4.3-input-linear, "
        "unit-area spectra, 10 of 100 epochs at lr 1e-3 on 2 CPU cores: 37.05, 45.11, 61.80, "
        "65.85 and 65.54 % after epochs 1, 2, 6, 8 and 10, below the complete model at every "
        "epoch (38.58, 48.58, 65.07, 68.77, 71.61; 1.5 to 6.1 points), where the thesis has "
        "the two rows level after 100 (73.59 against 73.61 %). Behind the adjusted linear "
        "layer after every epoch but 6 and 8 (1.94 after 10, 67.48 %), ahead of one combined "
        "GC layer from epoch 6 (63.90 after 10). It slowed after epoch 8 (65.85, 64.93, "
        "65.54 %; test loss 1.26, 1.30, 1.27) while training accuracy rose to 88.8 % (the "
        "complete model: 90.7). Our guess, not tested: the width of 16, our choice after "
        "GCNN3's LIN16 (the thesis gives none), narrows what the GC layers see. 94.0 % within "
        "0.05 √area, mean error 0.036. 432-901 s per epoch.",
    ),
    Experiment(
        "t4.3-adjusted-linear", "4.3", "Adjusted linear layer", "train", 71.66, "adjusted_linear"
    ),
    Experiment(
        "t4.3-adjusted-linear-toolbox-r2",
        "4.3",
        "Adjusted linear layer on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="adjusted_linear",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the ablation on the operator where the complete model "
        "passes the thesis",
        why="The complete model with a 64-wide linear layer (+ ReLU) between each combined GC layer"
        " and the concatenation (the width is our choice; the thesis gives none), on the "
        "operator of t4.1-full-toolbox-r2, config and seed of t4.3-adjusted-linear, unit-area "
        "spectra, 10 of 100 epochs at lr 1e-3 on 2 CPU cores: 38.43, 61.44 and 67.48 % after "
        "epochs 1, 6 and 10, below the complete model at every epoch (38.58, 65.07, 71.61; 0.15"
        " to 4.93 points) as in the thesis (71.66 against 73.61 % after 100); 0.36 below the "
        "input linear layer after 6 (61.80), the thesis's order of the three rows, and 1.94 "
        "above it after 10 (65.54). It fits the training shapes less well than the complete "
        "model (training accuracy 87.2 against 90.7 % after 10; test loss 1.09 against 0.97). "
        "Ahead of one combined GC layer from epoch 5 (63.90 after 10), 0.34 behind two (67.82)."
        " 95.6 % within 0.05 √area, mean error 0.026. Still rising, 1.4 points over epoch 10. "
        "Epoch 1 took 1443 s beside another training, epochs 2-10 547-723 s alone (7-8 with "
        "THP_MEM_ALLOC_ENABLE=1, the others without).",
    ),
    # Table 4.5: several classes (TOSCA cats, dogs, horses; 251-d input)
    Experiment(
        "t4.5-fmap",
        "4.5",
        "Functional map",
        "fmap",
        30.22,
        dataset="tosca_mixed_7k",
        why="It succeeds within the reference's class (dog6 → dog0 43.42 % exact) and fails "
        "across classes (cat2 2.38, cat7 1.52, horse6 7.63 %): a cat or horse is not "
        "near-isometric to the reference dog0, which a functional map assumes. At full "
        "resolution the same shapes into a reference of their own class score 3.2–41.3 % "
        "(benches/tosca_fmap_classes.py, docs/baselines.md). One fixed split, where the "
        "thesis averaged 5 test sets × 3 repeats.",
    ),
    Experiment(
        "t4.5-fmap-x5",
        "4.5",
        "Functional map, the thesis's protocol",
        "fmap",
        30.22,
        dataset="tosca_mixed_7k",
        note="5 test sets, averaged; it has no seed to repeat",
        why="The five test sets score 13.74, 9.70, 11.07, 10.46 and 13.66 %; the first, the "
        "single-split row's, reproduces it exactly and is again the easiest. Cross-class maps "
        "fail as on that split (a cat or horse is not near-isometric to the reference dog0). "
        "Sets 2-5 took 252-1301 s each on one thread, most of them beside trainings.",
        test_sets=5,
    ),
    Experiment(
        "t4.5-forest",
        "4.5",
        "Random forest",
        "forest",
        17.29,
        dataset="tosca_mixed_7k",
        why="Above the thesis, as on FAUST, on all 795 descriptor dimensions (SHOT included; "
        "the thesis's networks here get 251); one fixed split (2 cats, 1 dog, 1 horse), where "
        "the thesis averaged 5 test sets × 3 repeats. 43.29 % on spectra at unit diameter.",
    ),
    Experiment(
        "t4.5-forest-x5",
        "4.5",
        "Random forest, the thesis's protocol",
        "forest",
        17.29,
        dataset="tosca_mixed_7k",
        note="5 test sets × 3 seeds, averaged",
        why="The test set moves it more than the seed: the five test sets average 39.8–47.9 %, "
        "the three seeds of one set are at most 1.5 points apart. The first test set, the "
        "one the single-split rows use, is the easiest of the five (47.9 %).",
        test_sets=5,
        repeats=3,
    ),
    Experiment(
        "t4.5-forest-251",
        "4.5",
        "Random forest on the networks' 251-d input (geometry vector + HKS)",
        "forest",
        None,
        dataset="tosca_mixed_7k",
        note="not in the thesis: what the 251-d descriptors alone tell apart",
        options=("--descriptors", "gv", "hks"),
    ),
    Experiment(
        "t4.5-forest-251-gv50",
        "4.5",
        "Random forest on the 251-d input with a 50-d geometry vector",
        "forest",
        None,
        dataset="tosca_mixed_7k",
        gv_basis=50,
        note="not in the thesis: 50 wider B-splines instead of 150, so 201-d",
        options=("--descriptors", "gv", "hks"),
        why="The same forest as t4.5-forest-251 on the same test set, with the geometry vector "
        "made of 50 B-splines over the same 300 eigenvalues: 19.48 against 14.74 % (cat2 16.38, "
        "cat7 6.03, dog6 26.49, horse6 29.02 %). On the geometry vector alone the gain is larger "
        "and grows as the splines get fewer and wider: 6.30 % with 150, 19.72 with 50, 31.12 "
        "with 20, 32.99 with 10 (8 trees, benches/gv_width.py, docs/precompute.md).",
    ),
    Experiment(
        "t4.5-forest-251-x5",
        "4.5",
        "Random forest on the 251-d input, the thesis's protocol",
        "forest",
        None,
        dataset="tosca_mixed_7k",
        note="not in the thesis; 5 test sets × 3 seeds, averaged",
        why="The five test sets average 9.1–14.9 %; the first, the single-split rows', is "
        "again the easiest, so the single-split 251-d rows are likely a little optimistic.",
        options=("--descriptors", "gv", "hks"),
        test_sets=5,
        repeats=3,
    ),
    Experiment(
        "t4.5-gcnn3",
        "4.5",
        "GCNN3",
        "train",
        45.23,
        config="tosca_gcnn3",
        dataset="tosca_mixed_7k",
        why="Trained 15 of the 100 epochs; on the 150-d geometry vector alone it learns as slowly "
        "as on FAUST: 0.81 % after 10 epochs, 1.36 % after 15, training accuracy 1.8 %, both "
        "still rising.",
    ),
    Experiment(
        "t4.5-gcnn3-toolbox-r2",
        "4.5",
        "GCNN3 on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="tosca_gcnn3",
        dataset="tosca_mixed_7k",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the operator on which GCNN3 reaches 51.80 % on FAUST "
        "(t4.1-gcnn3-toolbox-r2); its 150-d geometry vector",
        why="85 of 100 epochs, the config and seed of t4.5-gcnn3, unit-area spectra (t4.5-gcnn3: "
        "unit diameter), lr 1e-3 to epoch 50 and 1e-4 after. A slow start as on the soft "
        "operator, then a climb: 0.47, 2.26 and 7.55 % after epochs 5, 10 and 15 against 0.37, "
        "0.81 and 1.36 there; 26.03 after 30, 40.05 % after 50. The decay added 7.7 points in "
        "four epochs (47.76 % after 54; the 251-d network gained 1.2 from it), then 1.2 over "
        "epochs 55-85 (best 49.06 after 80) while training accuracy rose from 82.3 to 89.6 % "
        "and test loss from 3.25 to 4.07: 48.98 % after 85, 3.75 points above the thesis's "
        "45.23 after its 100. 66.7 % within 0.05 √area, mean error 0.130; cat2 47.37, cat7 "
        "28.97, dog6 54.00, horse6 65.58 %. Behind the 251-d network on the same operator "
        "(51.18 % after its 56, t4.5-full-toolbox-r2), as in the thesis, by 2.2 points instead "
        "of the thesis's 15.6. Epochs 31-54 slowed from 153 to 380 s with subnormal floats in a"
        " confident softmax; flushed to zero (shapecorr.runtime.denormals), epochs 55-85 took "
        "75-189 s "
        "(over 103 only beside tests or CI).",
    ),
    Experiment(
        "t4.5-full",
        "4.5",
        "Our method",
        "train",
        60.82,
        config="tosca",
        dataset="tosca_mixed_7k",
        why="20 of 100 epochs on the thesis's 251-d input (no SHOT), on spectra at unit area: "
        "test accuracy levels off near 9.8 % after epoch 15 (training accuracy 27.7 %); cat2 "
        "10.56, cat7 5.18, dog6 6.83, horse6 16.72 %. At unit geodesic diameter, which moves "
        "with pose and scaled every HKS value with it, the same run peaked at 4.10 % after "
        "12 and had 2.87 after 30. A random forest on the same 251 dimensions has 14.74 % "
        "(t4.5-forest-251), so the network learns less than these descriptors hold, and they "
        "hold far less than 60.82 %; with SHOT in the input the network passes the forest "
        "(the next row; docs/training.md).",
    ),
    Experiment(
        "t4.5-full-x5",
        "4.5",
        "Our method, the thesis's protocol",
        "train",
        60.82,
        config="tosca",
        dataset="tosca_mixed_7k",
        note="5 test sets × 3 seeds, averaged",
        test_sets=5,
        repeats=3,
    ),
    Experiment(
        "t4.5-full-r3",
        "4.5",
        "Our method, patch radius 3 % of the diameter",
        "train",
        None,
        config="tosca",
        dataset="tosca_mixed_7k",
        radius=0.03,
        note="not in the thesis: its radius is 1 %; the thesis's 251-d input",
        why="56 of 100 epochs: level with the 1 % run (t4.5-full) through epoch 9, then ahead "
        "while that one levels off near 9.8 %: 19.40 % after 20, 25.01 after 30, 31.80 after 50 "
        "at lr 1e-3 (about 0.3 points an epoch over 39-50); the config's tenfold decay after "
        "epoch 50 added 2 points at once (33.78 after 51) and then levelled, 33.80 % after 56 "
        "(peak 34.20 after 55); test loss 3.19, training accuracy 65.9 %. cat2 36.87, cat7 "
        "19.61, dog6 38.81, horse6 39.89 %. Far above the forest on the same 251 dimensions "
        "(14.74 %), still 27.02 points below the thesis: the wider disk helps the 251-d "
        "network, slowly. Trained on an AMD EPYC machine; the first run (Intel, 2026-12-15) "
        "had 18.22 % after 20 (docs/training.md).",
    ),
    Experiment(
        "t4.5-full-toolbox-r2",
        "4.5",
        "Our method on the toolbox's patch operator at 2 %",
        "train",
        None,
        config="tosca",
        dataset="tosca_mixed_7k",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the operator on which the complete model passes the thesis "
        "on FAUST (t4.1-full-toolbox-r2); the thesis's 251-d input",
        why="56 of 100 epochs, the config and seed of t4.5-full, unit-area spectra: level with "
        "the soft operators through epoch 5, then ahead and pulling away: 13.47, 29.85 and "
        "39.08 % after epochs 10, 20 and 30 against 10.43, 19.40 and 25.01 at 3 % (t4.5-full-r3; "
        "the 1 % run levels off near 9.8). 50.21 % after 50 at lr 1e-3 (about 0.56 points an "
        "epoch over 31-50, where the 3 % run had 31.80); the config's tenfold decay after "
        "epoch 50 added 1.2 points and levelled, peak 51.45 after 53 and 54, 51.18 % after 56 "
        "against 33.80 at 3 %. 70.5 against 61.7 % within 0.05 √area, mean error 0.116 against "
        "0.165; cat2 53.48, cat7 28.13, dog6 61.88, horse6 61.24 %; test loss 2.32, training "
        "accuracy 80.4 %. 9.64 points below the thesis. 121-274 s per epoch, alone but for "
        "host steal time, after the first (359 s, beside another training).",
    ),
    Experiment(
        "t4.5-full-gv50",
        "4.5",
        "Our method with a 50-d geometry vector",
        "train",
        None,
        config="tosca",
        dataset="tosca_mixed_7k",
        gv_basis=50,
        note="not in the thesis: 50 wider B-splines instead of 150, so a 201-d input",
        why="12 epochs at 1 %, the config and seed of t4.5-full: the wider geometry vector that "
        "lifts the forest (t4.5-forest-251-gv50) slows the network. Behind t4.5-full at every "
        "epoch: 1.04, 4.07, 7.27, 7.75 % after 1, 4, 10, 12 against 1.33, 5.90, 9.22, 9.50; "
        "training accuracy 10.7 against 20.3 % after 12 (cat2 8.31, cat7 5.40, dog6 4.58, "
        "horse6 12.73 %). 115-174 s per epoch, beside other jobs.",
    ),
    Experiment(
        "t4.5-full-gv20",
        "4.5",
        "Our method with a 20-d geometry vector",
        "train",
        None,
        config="tosca",
        dataset="tosca_mixed_7k",
        gv_basis=20,
        note="not in the thesis: 20 wider B-splines instead of 150, so a 121-d input",
        why="5 epochs at 1 %, the config and seed of t4.5-full, stopped early: slower still than "
        "the 50-spline run, 0.53, 1.54, 2.21, 2.83, 3.12 % after epochs 1-5 against 1.04, 2.33, "
        "3.53, 4.07, 5.15 (50 splines) and 1.33, 3.30, 4.71, 5.90, 7.37 (150, t4.5-full); "
        "training accuracy 2.9 % after 5. The fewer the splines, the slower the network learns, "
        "the opposite of the forest (benches/gv_width.py). 233-267 s per epoch beside the "
        "test suite.",
    ),
    Experiment(
        "t4.5-full-shot",
        "4.5",
        "Our method with SHOT (795-d input; the thesis: 251-d)",
        "train",
        None,
        config="tosca_shot",
        dataset="tosca_mixed_7k",
        why="20 of 100 epochs, still rising 0.05–0.6 points an epoch: 0.99 points above the "
        "thesis's 60.82 % for its 251-d network, on an input the thesis did not use here; "
        "56.90 % on spectra at unit diameter (docs/training.md).",
    ),
    Experiment(
        "t4.5-horses",
        "4.5",
        "Our method, trained on cats + dogs, tested on horses",
        "train",
        None,
        config="tosca",
        dataset="tosca_horses_7k",
        note="the thesis describes this task but gives no number",
        why="15 of 100 epochs on the 251-d input, unit-area spectra: no horse is seen in "
        "training, and every method fails on them (the next rows). 0.22 % exact, 6.3 % within "
        "0.05 √area, mean error 0.412, where a uniformly random map has 0.01 %, 1.1 % and 0.604 "
        "(benches/chance_map.py); test accuracy 0.18-0.25 % from epoch 2 while the test loss "
        "rises from 7.64 after 3 to 9.44 and training accuracy to 26.6 %. After 8 epochs at unit"
        " diameter it had 0.12 %. The thesis calls its own result on this task 'not "
        "satisfiable'.",
    ),
    Experiment(
        "t4.5-horses-toolbox-r2",
        "4.5",
        "Our method on the toolbox's patch operator at 2 %, trained on cats + dogs, tested on "
        "horses",
        "train",
        None,
        config="tosca",
        dataset="tosca_horses_7k",
        radius=0.02,
        interpolation="toolbox",
        note="the thesis describes this task but gives no number; the operator of "
        "t4.5-full-toolbox-r2",
        why="15 of 100 epochs, the config and seed of t4.5-horses, on the operator on which "
        "the same network reaches 51.18 % across the three classes with horses in training "
        "(t4.5-full-toolbox-r2; horse6 61.24 % exact, 78.9 % within 0.05 √area): on the 8 "
        "unseen horses 0.31 % exact, 8.7 % within 0.05 √area, mean error 0.442 (a uniformly "
        "random map: 0.01 %, 1.1 %, 0.604, benches/chance_map.py). The test loss is lowest "
        "after epoch 3 (7.72) and rises to 9.80, above the 8.84 of a uniform guess, while "
        "training accuracy climbs to 43.0 %: what the network learns of cats and dogs does not "
        "carry over, so more epochs would not help. A forest on the same 251 dimensions does "
        "as well (0.38 %, 9.2 %). 68-89 s per epoch alone.",
    ),
    Experiment(
        "t4.5-horses-shot-toolbox-r2",
        "4.5",
        "Our method with SHOT on the toolbox's patch operator at 2 %, trained on cats + dogs, "
        "tested on horses",
        "train",
        None,
        config="tosca_shot",
        dataset="tosca_horses_7k",
        radius=0.02,
        interpolation="toolbox",
        note="not in the thesis: the 795-d input of t4.5-full-shot on an unseen class",
        why="15 of 100 epochs, config tosca_shot, seed 0, the cache of t4.5-horses-toolbox-r2: "
        "SHOT doubles what the 251-d network finds on the unseen horses (0.67 against 0.31 % "
        "exact, 16.3 against 8.7 % within 0.05 √area, mean error 0.363 against 0.442), the "
        "best of the horse rows and still far from useful: with horses in training the 795-d "
        "network had 78.77 % exact on horse6 (t4.5-full-shot, soft 1 % operator). Test "
        "accuracy 0.62-0.78 % from epoch 2 on, test loss lowest after 2 (7.49) and 9.25 after "
        "15, training accuracy 92.9 %. The forest on the same 795 dimensions has 0.45 % and "
        "11.5 %. 89-115 s per epoch after the first two (252 and 145 s, beside a precompute "
        "and the forests at nice 19).",
    ),
    Experiment(
        "t4.5-horses-forest",
        "4.5",
        "Random forest, trained on cats + dogs, tested on horses",
        "forest",
        None,
        dataset="tosca_horses_7k",
        note="not in the thesis: the per-vertex peer of the networks on the unseen class",
        why="16 trees on all 795 descriptor dimensions of the 20 cats and dogs, scored on the 8 "
        "horses: 0.45 % exact, 11.5 % within 0.05 √area, mean error 0.403 (a uniformly "
        "random map: 0.01 %, 1.1 %, 0.604, benches/chance_map.py), against 48.66 % exact "
        "with horses in training (t4.5-forest). About what the networks find here; our "
        "reading: the descriptors of a horse are not those of the dog or cat point it "
        "corresponds to, so no classifier on them carries over.",
    ),
    Experiment(
        "t4.5-horses-forest-251",
        "4.5",
        "Random forest on the 251-d input, trained on cats + dogs, tested on horses",
        "forest",
        None,
        dataset="tosca_horses_7k",
        note="not in the thesis: geometry vector + HKS, the networks' input, on the unseen class",
        options=("--descriptors", "gv", "hks"),
        why="The forest of t4.5-horses-forest on the 251 dimensions the thesis's networks get: "
        "0.38 % exact, 9.2 % within 0.05 √area, mean error 0.449, level with the 251-d "
        "network on the toolbox's operator (0.31 %, 8.7 %); with horses in training 14.74 % "
        "(t4.5-forest-251).",
    ),
    # Robustness: trained on the registrations, scored on FAUST_5k
    Experiment(
        "remesh-full",
        "remesh",
        "Full model, tested on FAUST_5k",
        "train",
        None,
        config="full",
        test_dataset="faust_5k",
        why="Beyond the shortened training, the geometry vector (150 of the 795 inputs) "
        "changes under remeshing (Pearson 0.52 between FAUST and FAUST_5k, docs/spectral.md), "
        "and the patch operator and SHOT see another triangulation. Exact matches are against "
        "FAUST_5k's own template correspondence, itself about 0.4 % of the bounding box off.",
    ),
    Experiment(
        "remesh-full-r3",
        "remesh",
        "Full model, patch radius 3 %, tested on FAUST_5k",
        "train",
        None,
        config="full",
        test_dataset="faust_5k",
        radius=0.03,
        note="the model of t4.1-full-r3",
    ),
    Experiment(
        "remesh-full-toolbox",
        "remesh",
        "Full model on the toolbox's patch operator, tested on FAUST_5k",
        "train",
        None,
        config="full",
        test_dataset="faust_5k",
        interpolation="toolbox",
        note="the model of t4.1-full-toolbox",
        why="18 epochs (9.79 % after 16); the 3 % soft model after 18 has 13.84 % here and the "
        "1 % soft one 9.88 %: on the toolbox's operator the model keeps no more of its "
        "accuracy under remeshing (remesh-full says why the geometry vector and SHOT change).",
    ),
    Experiment(
        "remesh-full-toolbox-r2",
        "remesh",
        "Full model on the toolbox's patch operator at 2 %, tested on FAUST_5k",
        "train",
        None,
        config="full",
        test_dataset="faust_5k",
        radius=0.02,
        interpolation="toolbox",
        note="the model of t4.1-full-toolbox-r2",
        why="18 epochs; 3.0 points above the 1 % toolbox model here (9.80 %) but 1.1 below the "
        "3 % soft one (13.84 %), though 3.5 points above it on the registrations: the wider "
        "toolbox disk helps less under remeshing (remesh-full says why the geometry vector "
        "and SHOT change).",
    ),
    Experiment(
        "remesh-forest",
        "remesh",
        "Random forest, tested on FAUST_5k",
        "forest",
        None,
        test_dataset="faust_5k",
    ),
    Experiment(
        "remesh-fmap",
        "remesh",
        "Functional map on FAUST_5k",
        "fmap",
        None,
        test_dataset="faust_5k",
    ),
)

TABLES = {
    "4.1": "Table 4.1: methods on one class (FAUST)",
    "4.2": "Table 4.2: techniques",
    "4.3": "Table 4.3: architecture",
    "4.4": "Table 4.4: training length against accuracy and time",
    "4.5": "Table 4.5: several classes (TOSCA at 6890 points)",
    "remesh": "Robustness: trained on FAUST registrations, tested on FAUST_5k (remeshed)",
}


def select(key: str) -> list[Experiment]:
    """Experiments by id or by table (``4.2``, ``remesh``); ``all`` for every one."""
    by_id = {e.id: e for e in EXPERIMENTS}
    if key == "4.4":  # read off the full model's per-epoch log
        key = "t4.1-full"
    chosen = [e for e in EXPERIMENTS if key in ("all", e.id, e.table)]
    chosen = list({(by_id[e.same_as] if e.same_as else e).id: None for e in chosen})
    chosen = [by_id[i] for i in chosen]
    if not chosen:
        ids = ", ".join(e.id for e in EXPERIMENTS)
        raise KeyError(f"no experiment or table {key!r}; tables {', '.join(TABLES)}; ids {ids}")
    return chosen


def complete_model(exp: Experiment) -> Experiment | None:
    """The complete model (config ``full``, Table 4.1) trained on the same precomputed data
    as ``exp`` (same dataset, radius, geometry vector and patch weights, so the same
    ``cache_name``): the row an ablation on that operator is set beside. None where no such
    row is listed."""
    for e in EXPERIMENTS:
        plain = not (e.same_as or e.refine or e.test_dataset or e.options or e.protocol)
        if (
            e.table == "4.1"
            and e.method == "train"
            and e.config == "full"
            and plain
            and e.cache_name(e.dataset) == exp.cache_name(exp.dataset)
        ):
            return e
    return None


def _configured_epochs(config: str) -> int:
    return load_config(config_path(config))[1].epochs


def configured_seed(config: str) -> int:
    return load_config(config_path(config))[1].seed


@dataclass(frozen=True)
class Step:
    """One command of an experiment: ``argv``, the ``shapecorr`` command line a user would
    type for it (what ``--list`` prints and ``run.json`` records), and ``call``, the library
    call that runs it."""

    argv: list[str]
    call: Callable[[], None]


def commands(exp: Experiment, epochs: int | None = None, jobs: int = 2) -> list[list[str]]:
    """The ``shapecorr`` command lines an experiment runs, in order: precompute (only into
    an empty cache folder), then train + evaluate or the baseline; for a repeated row
    (:attr:`Experiment.protocol`) that chain for every test set and seed."""
    return [step.argv for _, chain in plan(exp, epochs, jobs) for step in chain]


def plan(
    exp: Experiment,
    epochs: int | None = None,
    jobs: int = 2,
    should_stop: Callable[[], bool] | None = None,
) -> list[tuple[tuple[int, int], list[Step]]]:
    """The steps of every run behind the row, by (test set, repeat): the second
    repeat of a test set trains with the config's seed + 1 into a run folder of its own
    (``runs/CACHE-CONFIG-seed1``), and so on; a cache is precomputed once. A training step
    asks ``should_stop`` after each epoch (:func:`shapecorr.training.loop.train`)."""
    planned, caches = [], set()
    for k, r in exp.units():
        dataset, out = exp.unit_dataset(k), exp.unit_out(k, r)
        chain = _chain(exp, dataset, r - 1, out, epochs, jobs, caches, should_stop)
        planned.append(((k, r), chain))
    return planned


def _precompute_step(
    exp: Experiment,
    dataset: str,
    jobs: int,
    gv_range_from: str | None = None,
    spectral_scale: str | None = None,
) -> Step:
    argv = exp.precompute(dataset, jobs)
    argv += [] if gv_range_from is None else ["--gv-range-from", gv_range_from]
    argv += [] if spectral_scale is None else ["--spectral-scale", spectral_scale]
    config = exp.precompute_config(spectral_scale)
    out = f"cache/{exp.cache_name(dataset)}"

    def call():
        report = precompute(dataset, out, config, jobs=jobs, gv_range_from=gv_range_from)
        print(report.summary())
        if not report.ok:
            raise RuntimeError(f"`shapecorr {' '.join(argv)}` failed for {sorted(report.failed)}")

    return Step(argv, call)


def _chain(
    exp: Experiment,
    dataset: str,
    repeat: int,
    out: str,
    epochs: int | None,
    jobs: int,
    planned: set[str],
    should_stop: Callable[[], bool] | None = None,
) -> list[Step]:
    """One run's steps: ``dataset`` precomputed if its cache is empty and not in
    ``planned`` (the caches earlier chains precompute; this one's are added), trained with
    seed offset ``repeat`` (or the baseline drawn with seed ``repeat``), scored into ``out``."""
    steps, train_cache = [], f"cache/{exp.cache_name(dataset)}"
    if not CacheDir(train_cache).has_samples() and train_cache not in planned:
        steps.append(_precompute_step(exp, dataset, jobs))
        planned.add(train_cache)
    test_cache = train_cache
    if exp.test_dataset:
        test_cache = f"cache/{exp.cache_name(exp.test_dataset)}"
        if not CacheDir(test_cache).has_samples():
            # the test set in the training cache's units
            scale = CacheDir(train_cache).spectral_scale()
            steps.append(_precompute_step(exp, exp.test_dataset, jobs, train_cache, scale))
    if exp.method == "train":
        steps += _train_steps(
            exp, dataset, repeat, train_cache, test_cache, out, epochs, should_stop
        )
    else:
        steps.append(_baseline_step(exp, repeat, train_cache, test_cache, out))
    return steps


def _train_steps(
    exp: Experiment,
    dataset: str,
    repeat: int,
    train_cache: str,
    test_cache: str,
    out: str,
    epochs: int | None,
    should_stop: Callable[[], bool] | None,
) -> list[Step]:
    from shapecorr.evaluation.predict import evaluate_model
    from shapecorr.training.loop import train_config

    run = _run_folder(exp, dataset, repeat)  # shared by rows that train the same model
    seed = configured_seed(exp.config) + repeat if repeat else None
    argv = ["train", "--cache", train_cache, "--config", exp.config, "--out", run, "--resume"]
    argv += [] if seed is None else ["--seed", str(seed)]
    argv += [] if epochs is None else ["--epochs", str(epochs)]

    def train():
        train_config(
            train_cache,
            exp.config,
            run,
            epochs=epochs,
            seed=seed,
            resume=True,
            should_stop=should_stop,
        )

    model = f"{run}/model.pt"
    evaluate = ["evaluate", "--model", model, "--cache", test_cache, "--out", out]
    evaluate += ["--refine"] if exp.refine else []
    command = "shapecorr " + " ".join(evaluate)

    def score():
        evaluate_model(model, test_cache, out, refine=exp.refine, command=command)

    return [Step(argv, train), Step(evaluate, score)]


def _baseline_step(
    exp: Experiment, repeat: int, train_cache: str, test_cache: str, out: str
) -> Step:
    from shapecorr.baselines.runner import run_baseline

    argv = ["baseline", exp.method, "--cache", test_cache, "--out", out]
    other_train = exp.method == "forest" and test_cache != train_cache
    argv += ["--train-cache", train_cache] if other_train else []
    argv += ["--seed", str(repeat)] if repeat else []
    argv += list(exp.options)
    command = "shapecorr " + " ".join(argv)

    def call():
        run_baseline(
            exp.method,
            test_cache,
            out,
            train_cache=train_cache if other_train else None,
            command=command,
            **exp.baseline_options(seed=repeat),
        )

    return Step(argv, call)


def _run_folder(exp: Experiment, dataset: str, repeat: int = 0) -> str:
    """The training run of ``dataset`` for this row: ``runs/CACHE-CONFIG``, shared by rows
    that train the same model, and ``…-seedN`` for the Nth repeat."""
    return f"runs/{exp.cache_name(dataset)}-{exp.config}" + (f"-seed{repeat}" if repeat else "")


def run(
    exp: Experiment,
    results: str | os.PathLike = "docs/results",
    epochs: int | None = None,
    execute: bool = True,
    should_stop: Callable[[], bool] | None = None,
) -> Path:
    """Run one experiment and record it under ``results/ID``.

    With ``execute=False`` nothing is run: the output of an earlier run (``runs/ID``) is
    recorded, with the command, machine and commit that its ``evaluation.json`` names (or
    null where an older one names none), after checking that it scored the cache and method
    this experiment stands for."""
    planned = plan(exp, epochs, should_stop=should_stop)
    done = []
    t0 = time.time()
    if execute:
        for step in (step for _, chain in planned for step in chain):
            step.call()
            done.append("shapecorr " + " ".join(step.argv))
    units = {}
    for (k, r), chain in planned:
        evaluation = Path(exp.unit_out(k, r)) / "evaluation.json"
        if not evaluation.is_file():
            raise FileNotFoundError(f"{evaluation} is missing: run the experiment first")
        units[(k, r)] = json.loads(evaluation.read_text())
        _check_matches(exp, units[(k, r)], chain[-1].argv, evaluation.parent)
    scored = _combine(exp, units) if exp.protocol else units[(1, 1)]
    dest = Path(results) / exp.id
    dest.mkdir(parents=True, exist_ok=True)
    for f in Path(f"runs/{exp.id}").iterdir():
        if f.is_file() and f.suffix in (".json", ".csv", ".png"):
            shutil.copyfile(f, dest / f.name)
    record = {
        "experiment": exp.id,
        "recorded_after_the_run": not execute,
        # what ran: every command when run here; else only what the evaluation names
        "commands": done if execute else [c for c in [scored.get("command")] if c],
        "seconds": scored.get("seconds", round(time.time() - t0, 1) if execute else None),
        "machine": scored.get("machine", machine() if execute else None),
        "commit": scored.get("commit", git_commit() if execute else None),
        "finished": scored.get("finished", time.strftime("%Y-%m-%d %H:%M:%S") if execute else None),
    }
    if exp.method == "train":
        trained, seconds = [], 0.0
        for (k, r), unit in units.items():
            run_dir = Path(_run_folder(exp, exp.unit_dataset(k), r - 1))
            rows = metrics_log(run_dir / "metrics.csv")
            n = unit.get("epochs_trained", len(rows) if execute else None)
            if n is None:
                raise ValueError(f"{exp.unit_out(k, r)} does not say how many epochs it had")
            rows = rows[:n]  # the model that was scored, not later epochs
            name = f"metrics_t{k}-r{r}.csv" if exp.protocol else "metrics.csv"
            atomic.write_atomic_csv(dest / name, rows)
            trained.append(n)
            seconds += sum(float(row["seconds"]) for row in rows)
        record["epochs_run"] = min(trained)
        record["epochs_configured"] = _configured_epochs(exp.config)
        record["training_seconds"] = round(seconds, 1)
    atomic.write_atomic_bytes(dest / "run.json", json.dumps(record, indent=1).encode())
    return dest


def _combine(exp: Experiment, units: dict[tuple[int, int], dict]) -> dict:
    """The evaluations of a repeated row's runs as one ``runs/ID/evaluation.json``: every
    test shape of every run (named ``tK-rR/shape``) pooled together, and under
    ``protocol.runs`` each run's own pooled scores; the row's number is their mean, as the
    thesis averages its 5 test sets × 3 repeats. Also writes the pooled curves (CSV, PNG)."""
    out = Path(f"runs/{exp.id}")
    first = next(iter(units.values()))
    scales = {u.get("spectral_scale", "diameter") for u in units.values()}
    if len(scales) != 1:
        raise ValueError(f"{exp.id}: its runs mix spectral scales {sorted(scales)}")
    evaluations = {
        normaliser: {
            (k, r): metrics.Evaluation.from_json(json.dumps(u[normaliser]))
            for (k, r), u in units.items()
        }
        for normaliser in ("sqrt_area", "diameter")
        if all(normaliser in u for u in units.values())
    }
    combined = {
        normaliser: metrics.Evaluation.combined({f"t{k}-r{r}": ev for (k, r), ev in evs.items()})
        for normaliser, evs in evaluations.items()
    }
    runs = []
    for (k, r), ev in evaluations["sqrt_area"].items():
        unit = units[(k, r)]
        runs.append(
            {
                "test_set": k,
                "repeat": r,
                "test": list(ev.names),
                "accuracy": ev.pooled_accuracy,
                "within_005": ev.within(0.05),
                "mean_error": metrics.finite_or_none(ev.pooled_mean_error),
                "epochs_trained": unit.get("epochs_trained"),
                "command": unit.get("command"),
                "commit": unit.get("commit"),
                "seconds": unit.get("seconds"),
            }
        )
    accuracies = np.array([run["accuracy"] for run in runs])
    commits = sorted({str(u.get("commit")) for u in units.values()})
    seconds = [u["seconds"] for u in units.values() if u.get("seconds") is not None]
    scored = {key: first[key] for key in ("method", "baseline", "model", "split") if key in first}
    scored |= {
        "cache": first.get("cache"),
        "spectral_scale": scales.pop(),
        "protocol": {
            "test_sets": exp.test_sets,
            "repeats": exp.repeats,
            "mean_accuracy": float(accuracies.mean()),
            "sd_accuracy": float(accuracies.std(ddof=1)) if len(runs) > 1 else 0.0,
            "runs": runs,
        },
        "seconds": round(sum(seconds), 1) if seconds else None,
        "machine": first.get("machine"),
        "commit": commits[0] if len(commits) == 1 else ", ".join(commits),
        "finished": max(str(u.get("finished")) for u in units.values()),
    }
    if exp.method == "train":
        scored["epochs_trained"] = min(u.get("epochs_trained") or 0 for u in units.values())
    for normaliser, ev in combined.items():
        scored[normaliser] = ev.to_dict()
        ev.to_csv(out / f"curve_{normaliser}.csv")
        metrics.plot_curves({exp.row: ev}, out / f"curve_{normaliser}.png", title=exp.id)
    atomic.write_atomic_csv(
        out / "runs.csv",
        [
            {key: run[key] for key in run if key != "test"} | {"test": " ".join(run["test"])}
            for run in runs
        ],
    )
    atomic.write_atomic_bytes(out / "evaluation.json", json.dumps(scored, indent=1).encode())
    return scored


def _check_matches(exp: Experiment, scored: dict, final: list[str], where: Path) -> None:
    """Refuse to record an evaluation (in folder ``where``) that is not this experiment's."""
    cache_dir = final[final.index("--cache") + 1]
    problems = []
    if Path(scored.get("cache", "")) != Path(cache_dir):
        problems.append(f"it scored {scored.get('cache')}, the experiment scores {cache_dir}")
    if exp.method == "train":
        if "model" not in scored:
            problems.append("it is a baseline's, the experiment trains a network")
        if bool(scored.get("refine")) != exp.refine:
            problems.append(f"refine {scored.get('refine')!r} against {exp.refine}")
    elif scored.get("baseline") != exp.method:
        problems.append(f"it is {scored.get('baseline') or 'a network'}'s, not {exp.method}'s")
    if problems:
        raise ValueError(f"{where}/evaluation.json is not {exp.id}'s: " + "; ".join(problems))


def metrics_log(path: Path) -> list[dict]:
    """A training run's ``metrics.csv``, one dict of strings per epoch."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
