"""The package's layers, read from its sources: no import cycle anywhere (imports inside
functions included; those under ``if TYPE_CHECKING:`` never run and do not count), the science
library never imports the workflow or the studies, and the workflow never imports the studies
(only the command line, ``kinetic.cli``, knows both)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# installed package name -> folder of the checkout (pyproject's package-dir)
PACKAGES = {
    "kinetic": ROOT / "kinetic",
    "kinetic.experiments": ROOT / "experiments",
    "kinetic.analysis": ROOT / "analysis",
}


def _modules() -> dict[str, Path]:
    modules = {}
    for package, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join([package, *parts])] = path
    return modules


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package's modules that module ``name`` imports when it runs (anywhere in it)."""
    tree = ast.parse(path.read_text())
    typing_only = {
        id(node)
        for branch in ast.walk(tree)
        if isinstance(branch, ast.If) and "TYPE_CHECKING" in ast.unparse(branch.test)
        for statement in branch.body
        for node in ast.walk(statement)
    }
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            submodules = [f"{source}.{alias.name}" for alias in node.names]
            submodules = [m for m in submodules if m in modules]
            found.update(submodules)
            if len(submodules) < len(node.names):  # a name defined in ``source`` itself
                found.add(source)
    return {module for module in found if module in modules and module != name}


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _layer(module: str) -> str:
    if module.startswith(("kinetic.experiments", "kinetic.analysis")):
        return "studies"
    if module == "kinetic.cli":
        return "cli"
    if module.startswith("kinetic.workflow"):
        return "workflow"
    return "science"


def test_no_import_cycle_in_the_package():
    graph = _graph()
    assert "kinetic.trajectory" in graph and "kinetic.workflow.sweep.grid" in graph
    cycles = _cycles(graph)
    detail = [
        f"{cycle}: " + "; ".join(f"{a} -> {sorted(graph[a] & set(cycle))}" for a in cycle)
        for cycle in cycles
    ]
    assert not cycles, "\n".join(detail)


def test_each_layer_imports_only_the_layers_below():
    below = {
        "science": {"science"},
        "workflow": {"science", "workflow"},
        "studies": {"science", "workflow", "studies"},
        "cli": {"science", "workflow", "studies", "cli"},
    }
    wrong = [
        f"{module} ({_layer(module)}) imports {target} ({_layer(target)})"
        for module, targets in sorted(_graph().items())
        for target in sorted(targets)
        if _layer(target) not in below[_layer(module)]
    ]
    assert not wrong, "\n".join(wrong)


def test_the_checker_sees_a_cycle_and_a_function_level_import(tmp_path):
    """The checker itself: a two-module cycle through an import inside a function is found,
    and one under TYPE_CHECKING is not."""
    graph = {"a": {"b"}, "b": {"a"}, "c": set()}
    assert _cycles(graph) == [["a", "b"]]
    source = (
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from .trajectory import Trajectory\n"
        "def f():\n    from .model import Model\n"
    )
    path = tmp_path / "probe.py"
    path.write_text(source)
    modules = {"kinetic.probe": path, "kinetic.model": path, "kinetic.trajectory": path}
    assert _imports("kinetic.probe", path, modules) == {"kinetic.model"}


def test_moved_modules_still_resolve_with_a_deprecation_warning():
    import importlib

    import pytest

    import kinetic

    moved = {
        "kinetic.functions": ("FrustratedMobility", kinetic.FrustratedMobility),
        "kinetic.stationary": ("stationary_profile", kinetic.stationary_profile),
        "kinetic.product_measure": ("stationary_law", kinetic.stationary_law),
        "kinetic.system_size": ("linear_noise", kinetic.linear_noise),
    }
    for old, (name, value) in moved.items():
        module = importlib.import_module(old)
        with pytest.warns(DeprecationWarning, match=rf"{old} moved to kinetic\."):
            assert getattr(module, name) is value
        with pytest.raises(AttributeError):
            module.no_such_name  # noqa: B018
