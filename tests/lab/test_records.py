"""The experiments are data and the documents' numbers come from the records (no training).

- every experiment file loads and is valid, and a wrong one is refused naming the file;
- ``shapecorr report`` regenerates docs/results.md and README's headline block
  byte-identically from the committed records (``docs/results/``);
- no committed document holds a percentage that no record, thesis number or bench output has.
"""

from __future__ import annotations

import csv
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from shapecorr import cli
from shapecorr.lab import experiments, records, report

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "docs" / "results"


# -- (c) the experiment files -------------------------------------------------------------


def test_every_experiment_file_loads_and_is_listed_once():
    files = sorted(p for p in experiments.EXPERIMENTS_DIR.glob("*.toml") if p.name != "tables.toml")
    loaded = [experiments.load_experiment(p) for p in files]
    assert {e.id for e in loaded} == {e.id for e in experiments.EXPERIMENTS}
    listed = [i for t in experiments.TABLE_SPECS.values() for i in t.rows]
    assert sorted(listed) == sorted(e.id for e in loaded)
    for exp in experiments.EXPERIMENTS:
        assert exp.method != "train" or experiments.config_path(exp.config).is_file()
        assert exp.same_as is None or exp.same_as in listed
    assert experiments.select("4.4") == experiments.select("t4.1-full")
    assert experiments.select("default-synthetic")[0].dataset == "synthetic"


def _folder(tmp_path, files: dict[str, str], tables: str | None = None) -> Path:
    for name, text in files.items():
        (tmp_path / f"{name}.toml").write_text(text)
    rows = ", ".join(f'"{n}"' for n in files)
    (tmp_path / "tables.toml").write_text(
        tables or f'[tables."4.1"]\ntitle = "T"\nrows = [{rows}]\n'
    )
    return tmp_path


def test_an_experiment_file_with_an_unknown_key_is_refused_naming_it(tmp_path):
    good = 'table = "4.1"\nrow = "r"\nmethod = "forest"\n'
    folder = _folder(tmp_path, {"x": good + "treez = 4\n"})
    with pytest.raises(ValueError, match=r"x\.toml: unknown key 'treez'"):
        experiments.load_tables(folder)
    (folder / "x.toml").write_text(good + "[baseline]\ntrees = 4\nleaves = 2\n")
    with pytest.raises(ValueError, match=r"x\.toml: .*no baseline option 'leaves'"):
        experiments.load_tables(folder)
    (folder / "x.toml").write_text(good + 'thesis = "12"\n')
    with pytest.raises(ValueError, match=r"x\.toml: thesis = '12' is not float or int"):
        experiments.load_tables(folder)
    (folder / "x.toml").write_text(good + '[baseline]\ndescriptors = ["gv", "hks"]\ntrees = 4\n')
    (exp,), tables, _ = experiments.load_tables(folder)
    assert exp.baseline_argv() == ["--descriptors", "gv", "hks", "--trees", "4"]
    assert exp.baseline_options()["forest_config"].n_trees == 4


def test_the_tables_must_list_every_experiment_once_in_its_own_table(tmp_path):
    row = 'table = "4.1"\nrow = "r"\nmethod = "fmap"\n'
    folder = _folder(tmp_path, {"a": row, "b": row}, '[tables."4.1"]\ntitle = "T"\nrows = ["a"]\n')
    with pytest.raises(ValueError, match=r"b\.toml is in no table"):
        experiments.load_tables(folder)
    (folder / "tables.toml").write_text('[tables."4.2"]\ntitle = "T"\nrows = ["a", "b"]\n')
    with pytest.raises(ValueError, match=r"a\.toml: table '4\.1', but .* lists it in '4\.2'"):
        experiments.load_tables(folder)
    (folder / "tables.toml").write_text('[tables."4.1"]\ntitle = "T"\nrows = ["a", "b", "c"]\n')
    with pytest.raises(ValueError, match="c is listed but has no file"):
        experiments.load_tables(folder)


def test_experiment_files_are_no_network_configs():
    from shapecorr.nn.config import config_names, config_path

    assert "full" in config_names()
    assert not [n for n in config_names() if n.startswith("experiments")]
    with pytest.raises(FileNotFoundError):
        config_path("experiments/t4.1-full")


# -- (a) the report regenerates the documents byte-identically ------------------------------


@pytest.fixture
def checkout(tmp_path, monkeypatch):
    """A folder laid out as the checkout: docs/results (the committed records, linked),
    copies of docs/results.md and README.md."""
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "results").symlink_to(RESULTS)
    shutil.copyfile(REPO / "docs" / "results.md", tmp_path / "docs" / "results.md")
    shutil.copyfile(REPO / "README.md", tmp_path / "README.md")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_report_regenerates_results_md_and_the_readme_block_byte_identically(checkout):
    readme = checkout / "README.md"
    text = readme.read_text()
    if report.HEADLINE_BEGIN not in text:  # until the README has its markers, test a copy
        text += f"\n{report.HEADLINE_BEGIN}\nstale\n{report.HEADLINE_END}\n"
        readme.write_text(text)
        assert cli.main(["report", "--check"]) == 1
        report.write("docs/results", readme="README.md", plots=False)
    else:
        assert report.check("docs/results", readme="README.md") == []
    assert (checkout / "docs" / "results.md").read_bytes() == (
        REPO / "docs/results.md"
    ).read_bytes()
    assert cli.main(["report", "--check"]) == 0
    block = readme.read_text().split(report.HEADLINE_BEGIN)[1].split(report.HEADLINE_END)[0]
    assert block == "\n" + report.headline("docs/results", ".")
    assert "| 75.95 | 18 of 100 epochs |" in block  # t4.1-full-toolbox-r2's record
    results_md = (checkout / "docs" / "results.md").read_text()
    assert "not run yet: `shapecorr experiment t4.5-full-x5`" in results_md


def test_the_check_names_what_would_change(checkout, capsys):
    results_md = checkout / "docs" / "results.md"
    results_md.write_text(results_md.read_text().replace("75.95", "75.96", 1))
    assert cli.main(["report", "--check"]) == 1
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and "docs/results.md: 1 line differ" in out
    assert "75.96" in results_md.read_text()  # --check writes nothing


def test_a_placeholder_is_filled_from_the_records_or_refused(tmp_path):
    recs = report._records(RESULTS)
    assert records.fill("{t4.1-full-toolbox-r2.accuracy} %", recs) == "75.95 %"
    assert records.fill("{t4.1-full.epoch[15].test_accuracy:1}", recs) == "53.4"
    assert records.fill("{epochs_run} of {epochs_configured}", recs, own="t4.1-full") == "18 of 100"
    assert records.fill("{t4.1-full-toolbox-r2.accuracy - t4.1-full.thesis}", recs) == "2.34"
    assert records.fill("{t4.1-full.gap:1}", recs) == "-18.7"
    with pytest.raises(ValueError, match="no thesis number"):
        records.fill("{t4.1-full-toolbox-r2.gap}", recs)
    with pytest.raises(ValueError, match=r"where: placeholder \{t4.1-full.epoch\[99\]"):
        records.fill("{t4.1-full.epoch[99].test_accuracy}", recs, "where")
    with pytest.raises(ValueError, match="no field"):
        records.fill("{t4.1-full.speed}", recs)
    with pytest.raises(ValueError, match="holds no record"):
        records.fill("{t4.5-full-x5.accuracy}", recs)


# -- (b) no document holds a percentage its records do not -----------------------------------

#: A percentage as documents write them (``12.34 %``, ``12.34%``), and the first number of a
#: range of them (``2.3–10.6 %``).
_PERCENT = re.compile(r"(?<![\w.])(\d+\.\d+)\s?(?:%|[–-]\s?\d+(?:\.\d+)?\s?%)")


def _numbers(value, out: list[float]) -> None:
    if isinstance(value, bool):
        return
    if isinstance(value, (int, float)):
        out.append(float(value))
    elif isinstance(value, dict):
        for v in value.values():
            _numbers(v, out)
    elif isinstance(value, list):
        for v in value:
            _numbers(v, out)


#: The fields of a record that hold fractions, shown in documents as percentages.
_FRACTIONS = (
    "accuracy",
    "mean_accuracy",
    "sd_accuracy",
    "within_005",
    "test_accuracy",
    "train_accuracy",
)


def _fractions(value, out: list[float]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            if k in _FRACTIONS and isinstance(v, (int, float)) and not isinstance(v, bool):
                out.append(float(v))
            elif k not in ("curve", "thresholds"):
                _fractions(v, out)
    elif isinstance(value, list):
        for v in value:
            _fractions(v, out)


def _record_percentages(folder: Path) -> list[float]:
    """The percentages of one record: its accuracies (pooled, per shape, per run), the share
    within 0.05 of the pool and of each shape (not every point of its curves, which would
    hold nearly any number) and its per-epoch log's accuracies, each × 100."""
    fractions: list[float] = []
    for path in folder.glob("*.json"):
        scored = json.loads(path.read_text())
        _fractions(scored, fractions)
        for normaliser in ("sqrt_area", "diameter"):
            if normaliser in scored:
                ev = scored[normaliser]
                curves = [ev["pooled"]["curve"]] + [s["curve"] for s in ev["shapes"]]
                fractions += [float(np.interp(0.05, ev["thresholds"], c)) for c in curves]
    for path in folder.glob("*.csv"):
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                fractions += [float(row[k]) for k in _FRACTIONS if row.get(k)]
    return [100 * x for x in fractions]


def _known_values() -> set[str]:
    """Every percentage of every record (:func:`_record_percentages`), thesis number of the
    experiment files, and number of a bench output (as is and × 100), printed with 1 to 6
    decimals (a subnormal share is written 0.00003 %)."""
    values: list[float] = []
    for folder in RESULTS.iterdir():
        if folder.is_dir():
            values += _record_percentages(folder)
    values += [e.thesis for e in experiments.EXPERIMENTS if e.thesis is not None]
    values += [v for t in experiments.TABLE_SPECS.values() for v in t.thesis.values()]
    bench: list[float] = []
    for path in [*(REPO / "docs").glob("*.json"), *(REPO / "docs" / "benches").glob("*.json")]:
        _numbers(json.loads(path.read_text()), bench)
    values += bench + [100 * x for x in bench]
    return {f"{v:.{d}f}" for v in values for d in range(1, 7)}


def _documents() -> list[Path]:
    """README.md, docs/*.md (docs/results.md is generated whole: test (a) covers it; the
    dated journal, docs/journal/, is history) and the records' notes."""
    docs = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    docs = [p for p in docs if p.is_file() and p.name != "results.md"]
    return docs + sorted(RESULTS.glob("*/notes.md"))


def _strip_generated(text: str) -> str:
    """``text`` without placeholders and without README's generated block (kept as blank
    lines, so that line numbers still hold)."""
    begin, end = text.find(report.HEADLINE_BEGIN), text.find(report.HEADLINE_END)
    if 0 <= begin < end:
        block = text[begin:end]
        text = text[:begin] + "\n" * block.count("\n") + text[end:]
    return re.sub(r"\{[^{}\n]*\}", "{}", text)


def test_no_document_holds_a_percentage_that_no_record_holds():
    known = _known_values()
    offending = []
    for path in _documents():
        text = _strip_generated(path.read_text())
        for n, line in enumerate(text.splitlines(), 1):
            for m in _PERCENT.finditer(line):
                if m[1] not in known:
                    offending.append(f"{path.relative_to(REPO)}:{n}: {m[1]} %")
    assert not offending, (
        f"{len(offending)} percentages in committed documents are no record's, thesis number "
        "or bench output (use a placeholder in notes, shapecorr report for the README):\n"
        + "\n".join(offending)
    )
