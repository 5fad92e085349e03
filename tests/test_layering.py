"""The package reads as the data flow: each stage imports only the stages before it.

Every import in ``python/shapecorr`` counts, those inside functions too (a lazy import is an
edge all the same). The stages, in order, are :data:`STAGES`; ``shapecorr_rs`` (the geometry
core) sits below all of them and imports none of them."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PYTHON = Path(__file__).resolve().parents[1] / "python"

#: The stages of ``shapecorr`` in data-flow order; the command line comes last.
STAGES = (
    "runtime",
    "data",
    "features",
    "cache",
    "nn",
    "training",
    "evaluation",
    "baselines",
    "lab",
    "cli",
)


def _imports(path: Path, package: str) -> set[str]:
    """The absolute ``shapecorr…`` modules that the file at ``path`` (in ``package``)
    imports, relative imports resolved."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            out |= {f"{base}.{a.name}" for a in node.names} | {base}
    return {m for m in out if m == "shapecorr" or m.startswith(("shapecorr.", "shapecorr_rs"))}


def _stage(module: str) -> str | None:
    """The stage of a ``shapecorr.X…`` module name (``shapecorr.cli`` → ``cli``)."""
    parts = module.split(".")
    return parts[1] if parts[0] == "shapecorr" and len(parts) > 1 else None


def _edges() -> list[tuple[str, str, str]]:
    """(file, importing stage, imported module) for every shapecorr import."""
    out = []
    for path in sorted((PYTHON / "shapecorr").rglob("*.py")):
        rel = path.relative_to(PYTHON).with_suffix("")
        module = ".".join(rel.parts)
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for imported in _imports(path, package.removesuffix(".__init__")):
            out.append((str(rel), _stage(module), imported))
    return out


def test_every_module_of_the_package_belongs_to_a_stage():
    found = {p.stem if p.is_file() else p.name for p in (PYTHON / "shapecorr").iterdir()}
    found -= {"__init__", "__pycache__", "configs"}
    assert found == set(STAGES)


def test_each_stage_imports_only_stages_before_it():
    upward = []
    for file, stage, imported in _edges():
        target = _stage(imported)
        if stage is None or target is None or target not in STAGES:
            continue  # the package's own __init__, shapecorr_rs, a name like shapecorr.cache
        if STAGES.index(target) > STAGES.index(stage):
            upward.append(f"{file} ({stage}) imports {imported} ({target})")
    assert not upward, "imports against the data flow:\n" + "\n".join(upward)


def test_the_geometry_core_imports_no_stage():
    for path in sorted((PYTHON / "shapecorr_rs").rglob("*.py")):
        imported = _imports(path, "shapecorr_rs")
        assert not {m for m in imported if m.startswith("shapecorr.")}, path


def test_no_module_imports_another_in_a_cycle():
    graph: dict[str, set[str]] = {}
    modules = {
        ".".join(p.relative_to(PYTHON).with_suffix("").parts).removesuffix(".__init__")
        for p in (PYTHON / "shapecorr").rglob("*.py")
    }
    for path in sorted((PYTHON / "shapecorr").rglob("*.py")):
        module = ".".join(path.relative_to(PYTHON).with_suffix("").parts)
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        module = module.removesuffix(".__init__")
        targets = {m if m in modules else m.rpartition(".")[0] for m in _imports(path, package)}
        # a package re-exporting its own modules is not a cycle
        graph[module] = {m for m in targets if m in modules and not m.startswith(module)}
        graph[module] -= {p for p in graph[module] if module.startswith(p + ".")}
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n) :] + [n] if n in stack else [m, n])
            elif n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


@pytest.mark.parametrize("stage", ["data", "features", "cache", "baselines"])
def test_stages_before_the_networks_import_without_torch(stage):
    import subprocess
    import sys

    code = (
        "import sys, importlib, pkgutil\n"
        f"import shapecorr.{stage} as p\n"
        "for m in pkgutil.walk_packages(p.__path__, p.__name__ + '.'):\n"
        "    importlib.import_module(m.name)\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
