"""``shapecorr report``: the recorded experiments (:mod:`shapecorr.lab.experiments`) set beside
the thesis's numbers in ``docs/results.md``.

It reads the record folders ``docs/results/ID/`` only, never a run or a cache, so every
number it prints names the run behind it: one row per experiment with the thesis's number,
ours, the gap, how the run was made and a link to its ``run.json``; the Princeton curves of
each table as a PNG; Table 4.4 from the complete model's per-epoch log.
"""

from __future__ import annotations

import difflib
import os
import re
from pathlib import Path

from shapecorr.evaluation import metrics
from shapecorr.lab import experiments
from shapecorr.lab.records import Record, Records, Result, fill, load_result, read_notes
from shapecorr.runtime import atomic

__all__ = ["Record", "Records", "Result", "check", "headline", "load_result", "render", "write"]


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


def _complete_model_log(results: Path, exp_id: str | None = None) -> list[dict] | None:
    """A recorded complete model's per-epoch metrics (``RESULTS/ID/metrics.csv``; by default
    that of the experiment Table 4.4 is read off, t4.1-full, the thesis's setting), or None
    when it has not been recorded."""
    exp_id = exp_id or experiments.TABLE_SPECS["4.4"].log_of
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


def _records(results: Path) -> Records:
    return Records(results, {e.id: e.thesis for e in experiments.EXPERIMENTS})


def render(
    results: str | os.PathLike = "docs/results",
    out: str | os.PathLike | None = None,
    plots: bool = True,
) -> str:
    """The text of ``docs/results.md`` (``out``; links are relative to it): for each table,
    the thesis's number beside ours, how each run was made, the notes of the recorded runs
    (``RESULTS/ID/notes.md``, placeholders filled, :mod:`shapecorr.lab.records`) and, with
    ``plots``, the Princeton curves of the recorded runs (written as ``RESULTS/table_*.png``).
    A ``results`` folder that does not exist is a FileNotFoundError, not an empty report."""
    if not Path(results).is_dir():
        raise FileNotFoundError(
            f"no records folder {results} (`shapecorr experiment ID` records into docs/results)"
        )
    results = Path(results)
    out = Path(out or results.parent / "results.md")
    records = _records(results)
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
    for table, spec in experiments.TABLE_SPECS.items():
        title = spec.title
        lines += [f"## {title}", ""]
        if spec.log_of:
            intro = _table_thesis(spec.intro, spec.thesis)
            intro = fill(intro, records, f"table {table}") if intro else ""
            lines += _training_length(intro, _complete_model_log(results, spec.log_of), spec.log_of)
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
            notes = read_notes(results / exp.id, records) if r is not None else ""
            if notes:
                whys.append(f"- {exp.row}: {notes}")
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
            if plots:
                metrics.plot_curves(curves, png, title=title)
            rel = Path(os.path.relpath(png, out.parent)).as_posix()
            lines += [f"![{title}]({rel})", ""]
    lines += [
        "## Notes",
        "",
        "- Runs marked **shortened** stopped before the configured epochs (CPU only); their "
        "numbers are not comparable with the thesis's 100-epoch runs.",
        "- Reproduce any row with `shapecorr experiment ID`, or with the commands in its "
        "`run.json`. Those recorded before `shapecorr precompute` took `--preset` ran when its "
        "defaults were the thesis's (soft operator, radius 1 %): add `--preset thesis` to their "
        "precompute commands, which `shapecorr experiment` now does itself.",
        "- Rows marked *spectra at unit diameter* were precomputed before cache format 4, "
        "with every shape scaled to unit geodesic diameter for its geometry vector and HKS; "
        "since then shapes are scaled to unit area, which keeps the descriptors of one "
        "surface in different poses alike (docs/precompute.md). Their commit reproduces "
        "them; `shapecorr precompute --spectral-scale diameter` gives their inputs.",
        "",
    ]
    return "\n".join(lines)


def _table_thesis(text: str, thesis: dict[str, float]) -> str:
    """``text`` with each ``{thesis[KEY]}`` replaced by the table's thesis number KEY."""
    return re.sub(r"\{thesis\[([^\]]+)\]\}", lambda m: f"{thesis[m[1]]:.2f}", text)


#: The markers of the generated block in the README (:func:`headline`).
HEADLINE_BEGIN, HEADLINE_END = "<!-- report:headline -->", "<!-- /report:headline -->"


def headline(results: str | os.PathLike = "docs/results", base: str | os.PathLike = ".") -> str:
    """The README's headline table: the thesis, its peers and ours on FAUST, one row per
    ``[[headline]]`` of ``tables.toml`` (:data:`shapecorr.lab.experiments.HEADLINE`), the
    epochs each run had stated; links are relative to ``base`` (the README's folder)."""
    results = Path(results)
    by_id = {e.id: e for e in experiments.EXPERIMENTS}
    lines = [
        "| Method (FAUST, 20 test shapes) | Thesis (%) | Ours (%) | Trained | Record |",
        "|---|---|---|---|---|",
    ]
    for h in experiments.HEADLINE:
        exp = by_id[h.id]
        thesis = exp.thesis if exp.thesis is not None else by_id[h.thesis_of].thesis
        folder = results / (exp.same_as or exp.id)
        r = load_result(folder)
        if r is None:
            ours, trained, record = "–", "–", f"not run yet: `shapecorr experiment {exp.id}`"
        else:
            ours = f"{r.accuracy:.2f}"
            runs = r.run.get("epochs_run")
            trained = "–" if runs is None else f"{runs} of {r.run['epochs_configured']} epochs"
            link = Path(os.path.relpath(folder / "run.json", Path(base))).as_posix()
            record = f"[{exp.id}]({link})"
        lines.append(f"| {h.label} | {_fmt(thesis)} | {ours} | {trained} | {record} |")
    return "\n".join(lines) + "\n"


def with_headline(readme: str, block: str) -> str | None:
    """``readme``'s text with the block between :data:`HEADLINE_BEGIN` and
    :data:`HEADLINE_END` replaced by ``block``; None where it has no such markers."""
    begin, end = readme.find(HEADLINE_BEGIN), readme.find(HEADLINE_END)
    if begin < 0 or end < begin:
        return None
    return readme[: begin + len(HEADLINE_BEGIN)] + "\n" + block + readme[end:]


def _outputs(results, out, readme) -> dict[Path, str]:
    """What the report writes: ``out`` and, where it has the markers, ``readme``."""
    results = Path(results)
    out = Path(out or results.parent / "results.md")
    texts = {out: render(results, out, plots=False)}
    readme = Path(readme) if readme is not None else None
    if readme is not None and readme.is_file():
        new = with_headline(readme.read_text(), headline(results, readme.parent))
        if new is not None:
            texts[readme] = new
    return texts


def write(
    results: str | os.PathLike = "docs/results",
    out: str | os.PathLike | None = None,
    readme: str | os.PathLike | None = None,
    plots: bool = True,
) -> str:
    """Write ``docs/results.md`` (:func:`render`; with ``plots``, the table curves too) and,
    where ``readme`` has the headline markers, its headline block (:func:`headline`).
    Returns the text of results.md."""
    results = Path(results)
    out = Path(out or results.parent / "results.md")
    text = render(results, out, plots=plots)
    atomic.write_atomic_bytes(out, text.encode())
    for path, new in _outputs(results, out, readme).items():
        if path != out and path.read_text() != new:
            atomic.write_atomic_bytes(path, new.encode())
    return text


def check(
    results: str | os.PathLike = "docs/results",
    out: str | os.PathLike | None = None,
    readme: str | os.PathLike | None = None,
) -> list[str]:
    """What :func:`write` would change, one line per file (``docs/results.md: 3 lines
    differ, the first at line 12``); empty when every document is up to date. Writes
    nothing, plots included."""
    problems = []
    for path, new in _outputs(results, out, readme).items():
        old = path.read_text() if path.is_file() else ""
        if old == new:
            continue
        a, b = old.splitlines(), new.splitlines()
        changed = [
            (i1, max(i2 - i1, j2 - j1))
            for tag, i1, i2, j1, j2 in difflib.SequenceMatcher(None, a, b).get_opcodes()
            if tag != "equal"
        ]
        n = sum(k for _, k in changed)
        first = changed[0][0] + 1 if changed else 1
        what = (
            "the headline block" if path != Path(out or Path(results).parent / "results.md") else ""
        )
        problems.append(
            f"{path.as_posix()}{' (' + what + ')' if what else ''}: "
            f"{n or 'the line endings of'} line{'s' if n != 1 else ''} differ"
            f"{'' if not n else f', the first at line {first}'}"
        )
    return problems


def _training_length(intro: str, rows: list[dict] | None, exp_id: str) -> list[str]:
    """Table 4.4 from the full model's per-epoch log (:func:`_complete_model_log`): accuracy
    and time against epochs, below ``intro``."""
    lines = [intro, ""] if intro else []
    if rows is None:
        return lines + [f"Not run yet: `shapecorr experiment {exp_id}`.", ""]
    lines += ["| Epoch | Learning rate | Test accuracy (%) | Wall time (h) |", "|---|---|---|---|"]
    total = 0.0
    for r in rows:
        total += float(r["seconds"])
        acc = 100 * float(r["test_accuracy"])
        lr = f"{float(r['lr']):.0e}" if r.get("lr") else ""  # logs before the lr column
        lines.append(f"| {r['epoch']} | {lr} | {acc:.2f} | {total / 3600:.2f} |")
    return lines + [""]
