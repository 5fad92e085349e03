"""The thesis's experiments (its Tables 4.1–4.5 and the remeshing test) as named runs.

Every experiment is a short chain of the same commands a user types (``precompute``,
``train``, ``evaluate``, ``baseline``), run by ``shapecorr experiment ID`` (or a whole
table, ``shapecorr experiment 4.2``). The experiments are data: one TOML file each,
``configs/experiments/ID.toml`` (:func:`load_experiment`, the keys are :class:`Experiment`'s
fields, the baseline's options a ``[baseline]`` table), and ``configs/experiments/tables.toml``
with each table's title and its rows in order (:func:`load_tables`). Its record lands in
``docs/results/ID/``: ``evaluation.json`` (the scores, from ``evaluate`` or ``baseline``), the
curves, the training ``metrics.csv`` for learned methods and ``run.json`` (the commands, the
epochs run against the epochs configured, wall time, machine, git commit), beside the prose
``notes.md`` on what the run showed. ``shapecorr report`` (:mod:`shapecorr.lab.report`)
reads those folders only, so every number in ``docs/results.md`` names the run behind it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shapecorr import cache
from shapecorr.cache import CacheDir
from shapecorr.cache.driver import precompute
from shapecorr.evaluation import metrics
from shapecorr.lab.records import metrics_log
from shapecorr.nn.config import CONFIGS, EXPERIMENTS_FOLDER, config_path, load_config
from shapecorr.runtime import atomic
from shapecorr.runtime.provenance import git_commit, machine

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

#: The thesis's precompute settings (soft weights, radius 1 % of the geodesic diameter, 150
#: splines), which a row changes only where it says so (:meth:`Experiment.precompute_config`).
THESIS_PRECOMPUTE = cache.PrecomputeConfig.preset("thesis")

FAUST_TEST = "FAUST registrations, 80 train / 20 test, reference tr_reg_000"

#: Where the experiment files are: ``ID.toml`` each, and :data:`TABLES_FILE`.
EXPERIMENTS_DIR = CONFIGS / EXPERIMENTS_FOLDER
TABLES_FILE = "tables.toml"

#: The options of ``shapecorr baseline`` an experiment's ``[baseline]`` table may set, with
#: their types: ``descriptors`` (the forest's descriptor blocks), ``trees``, ``min_leaf``,
#: ``jobs`` (the forest's) and ``zoomout_samples`` (the functional map's).
BASELINE_OPTIONS = {
    "descriptors": list,
    "trees": int,
    "min_leaf": int,
    "jobs": int,
    "zoomout_samples": int,
}


@dataclass(frozen=True)
class Experiment:
    """One row of a thesis table.

    method: ``train`` (a network config), ``fmap``, ``forest`` or ``blended``; dataset:
    what is precomputed and trained on; test_dataset: where it is scored (FAUST_5k: the
    remeshed test); thesis: the thesis's exact-match accuracy (%); radius: the patch radius
    (fraction of the geodesic diameter) where it is not the default 1 %, precomputed into
    caches of its own (``cache/faust_r3`` for 3 %, and likewise for test_dataset); gv_basis:
    the geometry vector's B-splines where they are not the thesis's 150 (``…_gv50``);
    interpolation: the patch operator's weights where they are not ``soft`` (``…_toolbox``);
    options: the baseline's options (:data:`BASELINE_OPTIONS`), e.g. ``{"trees": 8}``;
    preset: the precompute preset the row starts from (:data:`shapecorr.cache.PRESETS`):
    ``thesis`` for the thesis's tables, ``best`` (caches ``…_best``) for rows that measure
    the command line's defaults.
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
    options: dict = field(default_factory=dict)  # the baseline's, see BASELINE_OPTIONS
    radius: float | None = None
    gv_basis: int | None = None
    interpolation: str | None = None
    preset: str = "thesis"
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
        if self.preset not in cache.PRESETS:
            raise ValueError(
                f"{self.id}: preset {self.preset!r} is not one of {list(cache.PRESETS)}"
            )
        if self.method not in ("train", "fmap", "forest", "blended"):
            raise ValueError(
                f"{self.id}: method {self.method!r} is not train, fmap, forest, blended"
            )
        if (self.method == "train") != (self.config is not None):
            raise ValueError(f"{self.id}: a config is what method train takes, and only it")
        for key, value in self.options.items():
            kind = BASELINE_OPTIONS.get(key)
            if kind is None or self.method == "train":
                raise ValueError(
                    f"{self.id}: no baseline option {key!r} (known: {', '.join(BASELINE_OPTIONS)})"
                )
            if not isinstance(value, kind) or isinstance(value, bool):
                raise ValueError(f"{self.id}: baseline option {key} = {value!r} is not {kind}")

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
        preset = "" if self.preset == "thesis" else f"_{self.preset}"
        return dataset + radius + gv + weights + preset

    def precompute_config(self, spectral_scale: str | None = None) -> cache.PrecomputeConfig:
        """The settings this row precomputes with: its preset's (the thesis's,
        :data:`THESIS_PRECOMPUTE`, unless it says otherwise) but for its radius,
        geometry-vector basis and patch weights."""
        changed = {
            "radius": self.radius,
            "gv_basis": self.gv_basis,
            "interpolation": self.interpolation,
            "spectral_scale": spectral_scale,
        }
        base = cache.PrecomputeConfig.preset(self.preset)
        return dataclasses.replace(base, **{k: v for k, v in changed.items() if v is not None})

    def baseline_argv(self) -> list[str]:
        """The row's baseline options as ``shapecorr baseline`` takes them (``--descriptors
        gv hks``, ``--trees 8``, …), in the order the experiment file gives them."""
        argv = []
        for key, value in self.options.items():
            argv += [
                "--" + key.replace("_", "-"),
                *map(str, value if isinstance(value, list) else [value]),
            ]
        return argv

    def baseline_options(self, seed: int = 0) -> dict:
        """The keyword arguments of :func:`shapecorr.baselines.runner.run_baseline` that
        this row's options (:data:`BASELINE_OPTIONS`) and ``seed`` stand for."""
        from shapecorr.baselines.blended import BlendedConfig
        from shapecorr.baselines.forest import ForestConfig
        from shapecorr.features.fmaps import FmapConfig

        given = self.options
        options = {
            "n_jobs": given.get("jobs", -1),  # the command line's default: every core
            "forest_config": ForestConfig(
                n_trees=given.get("trees", 16), min_samples_leaf=given.get("min_leaf", 5), seed=seed
            ),
            "fmap_config": FmapConfig(zoomout_samples=given.get("zoomout_samples", 0)),
            "blended_config": BlendedConfig(seed=seed),
        }
        if "descriptors" in given:
            options["forest_descriptors"] = tuple(given["descriptors"])
        return options

    def precompute(self, dataset: str, jobs: int) -> list[str]:
        """The precompute command line of ``dataset`` for this row (without extra options):
        the thesis's preset, which the row changes only where it says so (the command line's
        own default is another, the best measured)."""
        out = ["--out", f"cache/{self.cache_name(dataset)}", "--jobs", str(jobs)]
        out += ["--preset", self.preset]
        radius = [] if self.radius is None else ["--radius", f"{self.radius:g}"]
        gv = [] if self.gv_basis is None else ["--gv-basis", str(self.gv_basis)]
        weights = [] if self.interpolation is None else ["--interpolation", self.interpolation]
        return ["precompute", dataset, *out, *radius, *gv, *weights]


#: The keys of an experiment file and their types (:func:`load_experiment`).
_FILE_KEYS = {
    "table": (str,),
    "row": (str,),
    "method": (str,),
    "thesis": (float, int),
    "config": (str,),
    "dataset": (str,),
    "test_dataset": (str,),
    "refine": (bool,),
    "note": (str,),
    "same_as": (str,),
    "baseline": (dict,),
    "radius": (float,),
    "gv_basis": (int,),
    "interpolation": (str,),
    "preset": (str,),
    "test_sets": (int,),
    "repeats": (int,),
}


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from e


def load_experiment(path: str | os.PathLike) -> Experiment:
    """One experiment file, ``ID.toml``: the keys of :data:`_FILE_KEYS` (``table``, ``row``
    and ``method`` required), the baseline's options as a ``[baseline]`` table. Unknown keys
    and wrong types are refused, naming the file."""
    path = Path(path)
    doc = _read_toml(path)
    problems = [f"unknown key {k!r}" for k in doc if k not in _FILE_KEYS]
    problems += [f"missing {k!r}" for k in ("table", "row", "method") if k not in doc]
    for key, value in doc.items():
        kinds = _FILE_KEYS.get(key, (object,))
        if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
            problems.append(f"{key} = {value!r} is not {' or '.join(k.__name__ for k in kinds)}")
    if problems:
        known = ", ".join(_FILE_KEYS)
        raise ValueError(f"{path}: " + "; ".join(problems) + f" (the keys are {known})")
    fields = {k: v for k, v in doc.items() if k != "baseline"}
    if "thesis" in fields:
        fields["thesis"] = float(fields["thesis"])
    try:
        return Experiment(
            id=path.stem,
            thesis=fields.pop("thesis", None),
            options=doc.get("baseline", {}),
            **fields,
        )
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from e


@dataclass(frozen=True)
class Table:
    """One table of ``tables.toml``: its key (``4.1``, ``remesh``), title, rows (experiment
    ids, in order), and for a table read off another experiment's per-epoch log (Table
    4.4), ``log_of``, that experiment, ``intro``, the text above it, and ``thesis``, the
    thesis's numbers (%) that the text shows as ``{thesis[KEY]}``."""

    key: str
    title: str
    rows: tuple[str, ...] = ()
    log_of: str | None = None
    intro: str = ""
    thesis: dict = field(default_factory=dict)


@dataclass(frozen=True)
class HeadlineRow:
    """A row of the README's headline table (``[[headline]]`` in ``tables.toml``): the
    experiment ``id``, its ``label``, and ``thesis_of``, the experiment whose thesis number
    it is set beside where it has none of its own."""

    id: str
    label: str
    thesis_of: str | None = None


def load_tables(
    folder: str | os.PathLike = EXPERIMENTS_DIR,
) -> tuple[tuple[Experiment, ...], dict[str, Table], tuple[HeadlineRow, ...]]:
    """Every experiment of ``folder`` in the order of its tables (``tables.toml``), the
    tables by key, and the headline rows. Refuses an experiment listed in no table or in
    two, a listed id without a file, a row in a table other than its file's, and a
    ``same_as``, ``log_of`` or headline id that is no experiment."""
    folder = Path(folder)
    path = folder / TABLES_FILE
    doc = _read_toml(path)
    unknown = sorted(set(doc) - {"tables", "headline"})
    if unknown:
        raise ValueError(
            f"{path}: unknown key(s) {unknown}; expected [tables.KEY] and [[headline]]"
        )
    tables = {}
    for key, spec in doc.get("tables", {}).items():
        extra = sorted(set(spec) - {"title", "rows", "log_of", "intro", "thesis"})
        if extra or "title" not in spec:
            raise ValueError(f"{path}: table {key!r}: unknown key(s) {extra} or no title")
        tables[key] = Table(
            key,
            spec["title"],
            tuple(spec.get("rows", ())),
            spec.get("log_of"),
            " ".join(spec.get("intro", "").split()),
            {k: float(v) for k, v in spec.get("thesis", {}).items()},
        )
    files = {p.stem: p for p in sorted(folder.glob("*.toml")) if p.name != TABLES_FILE}
    listed = [i for t in tables.values() for i in t.rows]
    problems = [f"{i} is listed twice" for i in sorted({i for i in listed if listed.count(i) > 1})]
    problems += [f"{i} is listed but has no file {i}.toml" for i in listed if i not in files]
    problems += [f"{files[i]} is in no table" for i in files if i not in listed]
    if problems:
        raise ValueError(f"{path}: " + "; ".join(problems))
    experiments = []
    for table in tables.values():
        for i in table.rows:
            exp = load_experiment(files[i])
            if exp.table != table.key:
                raise ValueError(
                    f"{files[i]}: table {exp.table!r}, but {path} lists it in {table.key!r}"
                )
            experiments.append(exp)
    ids = {e.id for e in experiments}
    headline = []
    for spec in doc.get("headline", []):
        extra = sorted(set(spec) - {"id", "label", "thesis_of"})
        if extra or not {"id", "label"} <= set(spec):
            raise ValueError(f"{path}: headline row {spec}: unknown key(s) {extra} or no id/label")
        headline.append(HeadlineRow(**spec))
    refs = [(e.id, e.same_as) for e in experiments if e.same_as]
    refs += [(f"table {t.key}", t.log_of) for t in tables.values() if t.log_of]
    refs += [("headline", i) for h in headline for i in (h.id, h.thesis_of) if i]
    missing = [f"{who} names {i}, which is no experiment" for who, i in refs if i not in ids]
    if missing:
        raise ValueError(f"{path}: " + "; ".join(missing))
    return tuple(experiments), tables, tuple(headline)


#: Every experiment, in the order of the tables; the tables by key; the README's headline rows.
EXPERIMENTS, TABLE_SPECS, HEADLINE = load_tables()

#: The tables' titles by key (``4.1`` … ``4.5``, ``remesh``, ``synthetic``), in order.
TABLES = {key: t.title for key, t in TABLE_SPECS.items()}


def select(key: str) -> list[Experiment]:
    """Experiments by id or by table (``4.2``, ``remesh``); ``all`` for every one."""
    by_id = {e.id: e for e in EXPERIMENTS}
    table = TABLE_SPECS.get(key)
    if table is not None and table.log_of:  # read off an experiment's per-epoch log
        key = table.log_of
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


def _check_cache(exp: Experiment, cache_dir: str) -> None:
    """Refuse a filled cache folder whose patch operator is not of the kind ``exp`` needs:
    ``shapecorr precompute faust --out cache/faust`` with the command line's defaults (the
    toolbox operator) fills the folder a thesis row expects its soft operator in, and it
    would be trained on as it is. Other settings may differ (small test caches do)."""
    folder = CacheDir(cache_dir)
    if not folder.has_samples():
        return
    have, want = folder.config().interpolation, exp.precompute_config().interpolation
    if have != want:
        raise ValueError(
            f"{cache_dir} holds shapes precomputed with the {have} patch operator, {exp.id} "
            f"needs the {want} one: move the folder away and the experiment precomputes its own"
        )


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
    _check_cache(exp, train_cache)
    if not CacheDir(train_cache).has_samples() and train_cache not in planned:
        steps.append(_precompute_step(exp, dataset, jobs))
        planned.add(train_cache)
    test_cache = train_cache
    if exp.test_dataset:
        test_cache = f"cache/{exp.cache_name(exp.test_dataset)}"
        _check_cache(exp, test_cache)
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
    argv += exp.baseline_argv()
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
