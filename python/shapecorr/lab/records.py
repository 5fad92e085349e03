"""The record of a run, ``docs/results/ID/``, as the report and the notes read it, and the
placeholders that fill a note's numbers from the records.

A record folder holds ``evaluation.json`` (the scores), ``run.json`` (how it was made),
``metrics.csv`` (a network's per-epoch log; a repeated row's ``metrics_tK-rR.csv``) and
``notes.md``: the prose on why the run was made and what it showed. No number in a note is
typed by hand: ``shapecorr report`` fills each placeholder ``{EXPR}`` or ``{EXPR:N}`` (N
decimals) from the records, where EXPR is a reference ``ID.FIELD`` (or ``FIELD``: the note's
own record's), a number, or such terms
joined by `` + ``, `` - ``, `` * ``, `` / `` (spaces around the operator) and parentheses:
``{t4.1-full-toolbox-r2.accuracy}``, ``{t4.1-full.epoch[15].test_accuracy}``,
``{t4.3-gc1.accuracy - t4.1-full.accuracy:1}``. The fields (:data:`FIELDS`; percentages
in %, printed with 2 decimals unless said, mean errors with 3):

- ``accuracy`` (the row's number: exact matches, pooled; a repeated row's mean over its
  runs), ``within_005`` (% within 0.05 √area, 1 decimal), ``mean_error`` (÷ √area),
  ``thesis`` (the experiment file's), ``gap`` (accuracy − thesis, points);
- ``epochs_run``, ``epochs_configured`` (``run.json``);
- ``shape[NAME].accuracy|within_005|mean_error``: one test shape's (``cat2``);
- ``epoch[N].COLUMN``: epoch N's value in ``metrics.csv``, COLUMN one of ``test_accuracy``,
  ``train_accuracy`` (%), ``test_loss``, ``train_loss`` (2 decimals), ``seconds`` (0);
- ``epochs[A-B].COLUMN.min|max``: the least or greatest over epochs A to B (inclusive);
  ``best.epoch`` and ``best.COLUMN``: the first epoch of highest test accuracy, and its value;
- a repeated row's ``run[K-R].accuracy|within_005|mean_error|seconds`` (test set K, repeat R),
  ``test_set[K].accuracy`` (the mean over its repeats), ``test_sets.accuracy.min|max``,
  ``runs.accuracy.min|max`` and ``test_sets.spread`` (the largest gap, in points, between
  the repeats of one test set).

A placeholder whose record is missing, or a field the record does not have, is an error
naming the note and the placeholder.
"""

from __future__ import annotations

import ast
import csv
import json
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from shapecorr.evaluation import metrics

#: The file of a record's prose, filled by :func:`fill`.
NOTES = "notes.md"


@dataclass(frozen=True)
class Result:
    """What the report needs of a recorded run."""

    accuracy: float  # exact matches, %
    within_005: float  # % within 0.05 √area
    mean_error: float  # ÷ √area
    evaluation: metrics.Evaluation
    run: dict
    spectral_scale: str  # of the scored cache; records before format 4 are all "diameter"
    protocol: dict | None = None  # a repeated row's runs (see _combine); accuracy: their mean


def load_result(folder: Path) -> Result | None:
    """The record in ``folder`` (``evaluation.json``, and ``run.json`` where there is one),
    or None where the experiment has not been recorded."""
    path = folder / "evaluation.json"
    if not path.is_file():
        return None
    scored = json.loads(path.read_text())
    ev = metrics.Evaluation.from_json(json.dumps(scored["sqrt_area"]))
    run_json = folder / "run.json"
    record = json.loads(run_json.read_text()) if run_json.is_file() else {}
    within = ev.within(0.05)
    scale = scored.get("spectral_scale", "diameter")
    protocol = scored.get("protocol")
    accuracy = protocol["mean_accuracy"] if protocol else ev.pooled_accuracy
    return Result(100 * accuracy, 100 * within, ev.pooled_mean_error, ev, record, scale, protocol)


def metrics_log(path: Path) -> list[dict]:
    """A training run's ``metrics.csv``, one dict of strings per epoch."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


#: The per-epoch columns a placeholder may read, with their scale and decimals.
COLUMNS = {
    "test_accuracy": (100.0, 2),
    "train_accuracy": (100.0, 2),
    "test_loss": (1.0, 2),
    "train_loss": (1.0, 2),
    "seconds": (1.0, 0),
}

#: The fields of a record (see the module's docstring), with their decimals.
FIELDS = {
    "accuracy": 2,
    "within_005": 1,
    "mean_error": 3,
    "thesis": 2,
    "gap": 2,
    "epochs_run": 0,
    "epochs_configured": 0,
}


class Record:
    """The values of one experiment's record that placeholders read (:meth:`value`)."""

    def __init__(self, folder: Path, thesis: float | None = None):
        self.folder, self.thesis = folder, thesis
        self.result = load_result(folder)

    @cached_property
    def log(self) -> list[dict]:
        path = self.folder / "metrics.csv"
        return metrics_log(path) if path.is_file() else []

    def _shape(self, name: str, field: str) -> float:
        ev = self.result.evaluation
        if name not in ev.names:
            raise KeyError(f"no test shape {name!r}")
        i = ev.names.index(name)
        if field == "within_005":
            return 100 * float(np.interp(0.05, ev.thresholds, ev.curves[i]))
        return float(ev.mean_error[i]) if field == "mean_error" else 100 * float(ev.accuracy[i])

    def _epoch(self, n: int) -> dict:
        if not 1 <= n <= len(self.log):
            raise KeyError(f"no epoch {n} in its metrics.csv ({len(self.log)} epochs)")
        return self.log[n - 1]

    def _column(self, row: dict, column: str) -> float:
        scale, _ = COLUMNS[column]
        return scale * float(row[column])

    def _runs(self) -> list[dict]:
        if not self.result.protocol:
            raise KeyError("it is not a repeated row")
        return self.result.protocol["runs"]

    def _test_set(self, k: int) -> float:
        runs = [100 * run["accuracy"] for run in self._runs() if run["test_set"] == k]
        if not runs:
            raise KeyError(f"no test set {k}")
        return sum(runs) / len(runs)

    def value(self, path: str) -> tuple[float, int]:
        """The value of field ``path`` (``accuracy``, ``epoch[3].test_loss``, …) and the
        decimals it is printed with by default."""
        r = self.result
        if r is None:
            raise KeyError(f"{self.folder} holds no record (evaluation.json)")
        if path in FIELDS:
            digits = FIELDS[path]
            if path in ("thesis", "gap") and self.thesis is None:
                raise KeyError("the experiment has no thesis number")
            if path in ("epochs_run", "epochs_configured"):
                if path not in r.run:
                    raise KeyError(f"its run.json has no {path}")
                return float(r.run[path]), digits
            values = {
                "accuracy": r.accuracy,
                "within_005": r.within_005,
                "mean_error": r.mean_error,
                "thesis": self.thesis,
                "gap": None if self.thesis is None else r.accuracy - self.thesis,
            }
            return values[path], digits
        m = re.fullmatch(r"shape\[([^\]]+)\]\.(accuracy|within_005|mean_error)", path)
        if m:
            return self._shape(m[1], m[2]), FIELDS[m[2]]
        m = re.fullmatch(r"epoch\[(\d+)\]\.(\w+)", path)
        if m and m[2] in COLUMNS:
            return self._column(self._epoch(int(m[1])), m[2]), COLUMNS[m[2]][1]
        m = re.fullmatch(r"epochs\[(\d+)-(\d+)\]\.(\w+)\.(min|max)", path)
        if m and m[3] in COLUMNS:
            values = [self._column(self._epoch(n), m[3]) for n in range(int(m[1]), int(m[2]) + 1)]
            return (min if m[4] == "min" else max)(values), COLUMNS[m[3]][1]
        m = re.fullmatch(r"best\.(\w+)", path)
        if m and (m[1] == "epoch" or m[1] in COLUMNS):
            if not self.log:
                raise KeyError("it has no metrics.csv")
            best = max(range(len(self.log)), key=lambda i: float(self.log[i]["test_accuracy"]))
            if m[1] == "epoch":
                return float(best + 1), 0
            return self._column(self.log[best], m[1]), COLUMNS[m[1]][1]
        m = re.fullmatch(r"run\[(\d+)-(\d+)\]\.(accuracy|within_005|mean_error|seconds)", path)
        if m:
            run = next(
                (x for x in self._runs() if (x["test_set"], x["repeat"]) == (int(m[1]), int(m[2]))),
                None,
            )
            if run is None:
                raise KeyError(f"no run of test set {m[1]}, repeat {m[2]}")
            if m[3] == "seconds":
                return run["seconds"], 0
            return (run[m[3]], 3) if m[3] == "mean_error" else (100 * run[m[3]], 2)
        m = re.fullmatch(r"test_set\[(\d+)\]\.accuracy", path)
        if m:
            return self._test_set(int(m[1])), 2
        if path == "test_sets.spread":
            runs = self._runs()
            spreads = []
            for k in {run["test_set"] for run in runs}:
                values = [100 * run["accuracy"] for run in runs if run["test_set"] == k]
                spreads.append(max(values) - min(values))
            return max(spreads), 2
        m = re.fullmatch(r"(test_sets|runs)\.accuracy\.(min|max)", path)
        if m:
            runs = self._runs()
            if m[1] == "runs":
                values = [100 * run["accuracy"] for run in runs]
            else:
                values = [self._test_set(k) for k in sorted({run["test_set"] for run in runs})]
            return (min if m[2] == "min" else max)(values), 2
        raise KeyError(f"no field {path!r} (see shapecorr.lab.records)")


class Records:
    """The records under ``results`` by experiment id, loaded as placeholders ask for them;
    ``thesis``: each experiment's thesis number."""

    def __init__(self, results: Path, thesis: dict[str, float | None]):
        self.results, self.thesis, self._loaded = Path(results), thesis, {}

    def record(self, exp_id: str) -> Record:
        if exp_id not in self._loaded:
            self._loaded[exp_id] = Record(self.results / exp_id, self.thesis.get(exp_id))
        return self._loaded[exp_id]

    def reference(self, ref: str, own: str | None = None) -> tuple[float, int]:
        """``ID.FIELD`` (an id holds dots too: the longest id that fits), or ``FIELD`` of
        the record ``own``."""
        cuts = [i for i, c in enumerate(ref) if c == "."]
        for i in reversed(cuts):
            if ref[:i] in self.thesis:
                return self.record(ref[:i]).value(ref[i + 1 :])
        if own is None:
            raise KeyError(f"{ref!r} names no experiment")
        return self.record(own).value(ref)


_PLACEHOLDER = re.compile(r"\{([^{}]+)\}")
_NUMBER = re.compile(r"\d+(\.\d+)?")


def evaluate(expr: str, records: Records, own: str | None = None) -> tuple[float, int]:
    """The value of a placeholder's expression and its default decimals (its first
    reference's)."""
    tokens = expr.replace("(", " ( ").replace(")", " ) ").split()
    python, digits = [], []
    for token in tokens:
        if token in ("+", "-", "*", "/", "(", ")") or _NUMBER.fullmatch(token):
            python.append(token)
        else:
            value, d = records.reference(token, own)
            python.append(repr(float(value)))
            digits.append(d)
    if not digits:
        raise KeyError("it refers to no record")
    tree = ast.parse(" ".join(python), mode="eval")
    allowed = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Constant, ast.operator, ast.unaryop)
    if not all(isinstance(node, allowed) for node in ast.walk(tree)):
        raise KeyError("not an arithmetic expression")
    return float(eval(compile(tree, "<placeholder>", "eval"), {"__builtins__": {}})), digits[0]


def fill(text: str, records: Records, where: str = "", own: str | None = None) -> str:
    """``text`` with every placeholder replaced by its value (see the module docstring); a
    reference without an id (``{accuracy}``) is to the record ``own``."""

    def one(m: re.Match) -> str:
        expr, _, decimals = m[1].partition(":")
        try:
            value, digits = evaluate(expr, records, own)
            if decimals:
                digits = int(decimals)
        except (KeyError, ValueError, SyntaxError, ZeroDivisionError) as e:
            message = e.args[0] if e.args else type(e).__name__
            raise ValueError(f"{where}: placeholder {m[0]}: {message}") from None
        return f"{value:.{digits}f}"

    return _PLACEHOLDER.sub(one, text)


def placeholders(text: str) -> list[str]:
    """The placeholders in ``text``, as written."""
    return [m[0] for m in _PLACEHOLDER.finditer(text)]


def read_notes(folder: Path, records: Records) -> str:
    """A record's ``notes.md``, placeholders filled, as one line; '' where it has none."""
    path = folder / NOTES
    if not path.is_file():
        return ""
    return " ".join(fill(path.read_text(), records, str(path), own=folder.name).split())
