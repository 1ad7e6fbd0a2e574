"""The house rules of issue 13, checked on the source: short functions, imports that point down, one
definition of each preset."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "agpose"
MAX_FUNCTION_LINES = 60


def _modules() -> list[Path]:
    return sorted(SRC.rglob("*.py"))


def _imports(path: Path) -> set[str]:
    """Every module that ``path`` imports (absolute names, ``from x import y`` gives ``x`` and ``x.y``)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_no_function_over_60_lines() -> None:
    long = []
    for path in _modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1  # type: ignore[operator]
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(SRC)}:{node.lineno} {node.name} ({lines} lines)")
    assert not long, long


def test_no_branch_on_a_layout_name() -> None:
    """A dataset's readers come from its Layout (agpose.data.layout.layout_of), never from a comparison of the
    config's layout name: a new layout is one module and one YAML, with no package module edited."""
    branch = re.compile(r"""\b(?:d|data|config|cfg|spec|self)\.(?:layout|get\(["']layout["']\))\s*(?:[!=]=|in\b)""")
    found = [
        f"{path.relative_to(SRC)}:{i}: {line.strip()}"
        for path in _modules()
        for i, line in enumerate(path.read_text().splitlines(), start=1)
        if branch.search(line)
    ]
    assert not found, found


@pytest.mark.parametrize("package", ["data", "metrics"])
def test_readers_and_metric_know_no_network(package: str) -> None:
    """The readers and the metric sit below the network and the Lightning module: they import neither."""
    wrong = {
        f"{path.relative_to(SRC)} imports {name}"
        for path in (SRC / package).rglob("*.py")
        for name in _imports(path)
        if name.startswith(("agpose.models", "agpose.lit_module", "agpose.train", "agpose.eval"))
    }
    assert not wrong, sorted(wrong)


def test_the_lightning_module_knows_no_reader() -> None:
    """The LightningModule takes batches and frames; what the readers decide (bad frames, their budget) stays on
    the data side (``data/bad_frames.py``, a callback)."""
    assert not {name for name in _imports(SRC / "lit_module.py") if name.startswith("agpose.data")}


def test_geometry_is_below_everything() -> None:
    assert not {name for name in _imports(SRC / "geometry.py") if name.startswith("agpose")}


def test_presets_are_defined_once_in_conf() -> None:
    """No Python table of presets beside conf/model/ and conf/loss/."""
    for path in [*(SRC / "models").rglob("*.py"), SRC / "losses.py"]:
        assert "PRESETS" not in path.read_text(), path


#: the bottom layer (docs/design.md): numpy, torch and Hydra, and each other only
BOTTOM = ("agpose.geometry", "agpose.errors", "agpose.config", "agpose.weights", "agpose.ops")


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_the_bottom_layer_imports_only_itself() -> None:
    """``ops/``, ``geometry``, ``errors``, ``config`` and ``weights`` import no other agpose module."""
    wrong = {
        f"{_module_name(path)} imports {name}"
        for path in _modules()
        if _module_name(path).startswith(BOTTOM)
        for name in _imports(path)
        if name.startswith("agpose.") and not name.startswith(BOTTOM) and name != "agpose.__version__"
    }
    assert not wrong, sorted(wrong)


def test_no_module_uses_another_modules_private_names() -> None:
    """No ``from agpose.x import _name`` and no ``x._name`` on an imported agpose module: what a module shares
    is public (named without ``_``)."""
    wrong = []
    for path in _modules():
        tree = ast.parse(path.read_text())
        modules: set[str] = set()  # local names bound to agpose modules
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("agpose"):
                for alias in node.names:
                    if alias.name.startswith("_") and not alias.name.startswith("__"):
                        wrong.append(f"{_module_name(path)}: from {node.module} import {alias.name}")
                    if (SRC.parent / node.module.replace(".", "/") / f"{alias.name}.py").is_file():
                        modules.add(alias.asname or alias.name)
            elif isinstance(node, ast.Import):
                modules.update(a.asname or a.name for a in node.names if a.name.startswith("agpose") and a.asname)
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in modules
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
            ):
                wrong.append(f"{_module_name(path)}:{node.lineno}: {node.value.id}.{node.attr}")
    assert not wrong, wrong


def _module_graph() -> dict[str, set[str]]:
    """agpose module -> the agpose modules it imports (at the top or inside a function: both load it). A
    package counts as its ``__init__``; ``from package import name`` names the submodule when there is one."""
    modules = {_module_name(path): path for path in _modules()}
    return {
        name: {imp for imp in _imports(path) if imp in modules and imp != name and imp != "agpose"}
        for name, path in modules.items()
    }


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``: every strongly connected set of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                found.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_circle() -> None:
    """No two modules import each other, directly or through others (a lazy import inside a function counts):
    the imports form layers, and a module can be read, tested and replaced from the bottom up."""
    assert not _cycles(_module_graph())


def test_the_circle_check_finds_a_circle() -> None:
    """The check itself: a graph with a circle through three modules is reported, one without is not."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
