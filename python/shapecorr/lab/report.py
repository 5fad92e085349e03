"""``shapecorr report``: the recorded experiments (:mod:`shapecorr.lab.experiments`) set beside
the thesis's numbers in ``docs/results.md``.

It reads the record folders ``docs/results/ID/`` only, never a run or a cache, so every
number it prints names the run behind it: one row per experiment with the thesis's number,
ours, the gap, how the run was made and a link to its ``run.json``; the Princeton curves of
each table as a PNG; Table 4.4 from the complete model's per-epoch log.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from shapecorr.evaluation import metrics
from shapecorr.lab import experiments
from shapecorr.runtime import atomic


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


def _row_status(exp: experiments.Experiment, r: Result | None, link: str) -> str:
    if r is None:
        return "not run yet: `shapecorr experiment " + (exp.same_as or exp.id) + "`"
    bits = []
    if r.protocol:
        runs = [100 * run["accuracy"] for run in r.protocol["runs"]]
        what = f"{r.protocol['test_sets']} test sets" + (
            f" × {r.protocol['repeats']} seeds" if r.protocol["repeats"] > 1 else ""
        )
        bits.append(
            f"mean of {len(runs)} runs ({what}), {min(runs):.2f}–{max(runs):.2f} %, "
            f"sd {100 * r.protocol['sd_accuracy']:.2f}"
        )
    if exp.method == "train":
        seed = experiments.configured_seed(exp.config)
        seeds = f"seeds {seed}–{seed + exp.repeats - 1}" if exp.repeats > 1 else f"seed {seed}"
        bits.append(f"config `{exp.config}`, {seeds}")
    if "epochs_run" in r.run:
        short = r.run["epochs_run"] < r.run.get("epochs_configured", 0)
        bits.append(
            f"{r.run['epochs_run']}/{r.run['epochs_configured']} epochs"
            + (" (**shortened**)" if short else "")
        )
    if r.run.get("recorded_after_the_run"):
        bits.append("recorded after the run")
    if r.spectral_scale != "area" and exp.method != "blended":  # blended uses no spectra
        bits.append(f"spectra at unit {r.spectral_scale}")
    m = r.run.get("machine") or {}
    if m:
        bits.append(m.get("gpu") or f"CPU, {m.get('cores')} cores")
    seconds = r.run.get("training_seconds", r.run.get("seconds"))
    if seconds is not None:
        bits.append(f"{seconds / 3600:.2f} h" if seconds >= 360 else f"{seconds:.0f} s")
    bits.append(f"[record]({link})" + (f" of {exp.same_as}" if exp.same_as else ""))
    return ", ".join(bits)


ABLATION_TABLES = ("4.2", "4.3")


def _complete_model_log(results: Path, exp_id: str = "t4.1-full") -> list[dict] | None:
    """A recorded complete model's per-epoch metrics (``RESULTS/ID/metrics.csv``; by default
    t4.1-full's, the thesis's setting), or None when it has not been recorded."""
    path = results / exp_id / "metrics.csv"
    return experiments.metrics_log(path) if path.is_file() else None


def _complete_model_at_same_epochs(
    exp: experiments.Experiment, r: Result | None, results: Path
) -> str:
    """For an ablation trained for fewer epochs than the complete model on the same
    operator (:func:`shapecorr.lab.experiments.complete_model`): that model's test accuracy
    after the same number of epochs (from its recorded per-epoch log), the fair comparison
    for a shortened run; '' where it does not apply."""
    if r is None or exp.table not in ABLATION_TABLES or exp.same_as or "epochs_run" not in r.run:
        return ""
    complete = experiments.complete_model(exp)
    if complete is None:  # no complete model is listed on this operator
        return ""
    n = int(r.run["epochs_run"])
    rows = _complete_model_log(results, complete.id) or []
    if n >= len(rows):
        return ""
    acc = 100 * float(rows[n - 1]["test_accuracy"])
    other = load_result(results / complete.id)
    scale = ""
    if other is not None and other.spectral_scale != r.spectral_scale:
        scale = f", spectra at unit {other.spectral_scale} (this row: unit {r.spectral_scale})"
    return (
        f"after the same {n} epochs the complete model on the same operator "
        f"({complete.id}{scale}) had {acc:.2f} %, so this row is {r.accuracy - acc:+.2f} "
        "points from it: the comparison that holds while both are shortened."
    )


def _fmt(x: float | None, digits: int = 2) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def write(results: str | os.PathLike = "docs/results", out: str | os.PathLike | None = None) -> str:
    """``docs/results.md``: for each table, the thesis's number beside ours, how each run
    was made, and the Princeton curves of the recorded runs."""
    results = Path(results)
    out = Path(out or results.parent / "results.md")
    lines = [
        "# Results beside the thesis",
        "",
        "Written by `shapecorr report` from the run records in "
        f"`{results.as_posix()}/` (one folder per experiment, each with the commands that "
        "made it). Accuracy is the fraction of test vertices mapped to exactly the true "
        "reference vertex, pooled over the test shapes, as in the thesis. The curves and "
        "mean errors are geodesic on the reference, divided by the square root of its area "
        "(Princeton protocol).",
        "",
    ]
    complete_log = _complete_model_log(results)
    for table, title in experiments.TABLES.items():
        lines += [f"## {title}", ""]
        if table == "4.4":
            lines += _training_length(complete_log)
            continue
        lines += [
            "| Row | Thesis (%) | Ours (%) | Ours − thesis | ≤ 0.05 √area (%) | Mean error | Run |",
            "|---|---|---|---|---|---|---|",
        ]
        curves, whys = {}, []
        for exp in experiments.EXPERIMENTS:
            if exp.table != table:
                continue
            folder = results / (exp.same_as or exp.id)
            link = Path(os.path.relpath(folder / "run.json", out.parent)).as_posix()
            r = load_result(folder)
            ours = None if r is None else r.accuracy
            gap = None if ours is None or exp.thesis is None else ours - exp.thesis
            row = exp.row + (f" ({exp.note})" if exp.note else "")
            lines.append(
                f"| {row} | {_fmt(exp.thesis)} | {_fmt(ours)} | {_fmt(gap)} | "
                f"{_fmt(None if r is None else r.within_005, 1)} | "
                f"{_fmt(None if r is None else r.mean_error, 3)} | {_row_status(exp, r, link)} |"
            )
            if exp.why and r is not None:
                whys.append(f"- {exp.row}: {exp.why}")
            same = _complete_model_at_same_epochs(exp, r, results)
            if same:
                whys.append(f"- {exp.row}: {same}")
            if r is not None:
                curves[exp.row] = r.evaluation
        lines.append("")
        if whys:
            lines += [*whys, ""]
        if curves:
            png = results / f"table_{table}_curves.png"
            metrics.plot_curves(curves, png, title=title)
            rel = Path(os.path.relpath(png, out.parent)).as_posix()
            lines += [f"![{title}]({rel})", ""]
    lines += [
        "## Notes",
        "",
        "- Runs marked **shortened** stopped before the configured epochs (CPU only); their "
        "numbers are not comparable with the thesis's 100-epoch runs.",
        "- Reproduce any row with the command in its `run.json`, or `shapecorr experiment ID`.",
        "- Rows marked *spectra at unit diameter* were precomputed before cache format 4, "
        "with every shape scaled to unit geodesic diameter for its geometry vector and HKS; "
        "since then shapes are scaled to unit area, which keeps the descriptors of one "
        "surface in different poses alike (docs/precompute.md). Their commit reproduces "
        "them; `shapecorr precompute --spectral-scale diameter` gives their inputs.",
        "",
    ]
    text = "\n".join(lines)
    atomic.write_atomic_bytes(out, text.encode())
    return text


def _training_length(rows: list[dict] | None) -> list[str]:
    """Table 4.4 from the full model's per-epoch log (:func:`_complete_model_log`): accuracy
    and time against epochs."""
    lines = [
        "The thesis varies its 'test epochs' × 'training epochs' (50 or 100 each) on a K80: "
        "50 × 50 69.50 % (6 h), 50 × 100 73.61 % (10 h; its text says 72.66 %), 100 × 50 "
        "71.45 % (11 h), 100 × 100 73.14 % (20 h). The thesis defines a training epoch as "
        "'the number of times between the two test phases'; if that counts one-shape steps, "
        "as the loop of Masci et al.'s tutorial code does, 50 × 50 is 2,500 steps (31 of our "
        "80-shape epochs) and 100 × 100 is 10,000 (125); that is our reading, not the "
        "thesis's words. Ours: the full model's test accuracy after each epoch (80 steps) and "
        "the training time so far, from its `metrics.csv`:",
        "",
    ]
    if rows is None:
        return lines + ["Not run yet: `shapecorr experiment t4.1-full`.", ""]
    lines += ["| Epoch | Learning rate | Test accuracy (%) | Wall time (h) |", "|---|---|---|---|"]
    total = 0.0
    for r in rows:
        total += float(r["seconds"])
        acc = 100 * float(r["test_accuracy"])
        lr = f"{float(r['lr']):.0e}" if r.get("lr") else ""  # logs before the lr column
        lines.append(f"| {r['epoch']} | {lr} | {acc:.2f} | {total / 3600:.2f} |")
    return lines + [""]
