"""The rooms' one-way data flow: the world imports neither the learner nor the experiment, the learner not
the experiment nor the reward table; the whole package's import graph, function-local imports included,
has no cycle."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "jaxnav"
# The world: every module at the package's top but the policy files (the world and the learner's actor) and
# the ``python -m jaxnav`` entry point (the experiment's command lines).
WORLD = sorted(p.stem for p in PACKAGE.glob("*.py") if p.stem not in {"__init__", "__main__", "policy"})
LEARNER = sorted(p.stem for p in (PACKAGE / "sac").glob("*.py"))
# Imported inside a function on purpose: matplotlib (an optional extra) only once eval's inputs are good.
DEFERRED_OK = {"jaxnav.experiment.figures"}


def module_name(path: Path) -> str:
    """The dotted name of a file under jaxnav/ (a package's __init__.py is the package)."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _resolve(name: str) -> str | None:
    """The jaxnav module an imported name loads: itself, or the longest module prefix of it."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(path: Path, local_only: bool = False) -> set[str]:
    """The jaxnav modules a file imports (every import statement, module-level and function-local; with
    ``local_only`` only those inside a function)."""
    tree = ast.parse(path.read_text())
    nodes = ast.walk(tree)
    if local_only:
        nodes = (n for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                 for n in ast.walk(f))
    here = module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found |= {_resolve(a.name) for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the file's package, up level - 1
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:
                found.add(_resolve(f"{base}.{alias.name}") if f"{base}.{alias.name}" in MODULES else _resolve(base))
    return {m for m in found if m is not None and m != here}


GRAPH = {name: imports_of(path) for name, path in MODULES.items()}


def reachable(start: str) -> set[str]:
    """Every jaxnav module importing ``start`` can load (its own imports, transitively)."""
    seen, todo = set(), [start]
    while todo:
        for m in GRAPH[todo.pop()] - seen:
            seen.add(m)
            todo.append(m)
    return seen


def cycles() -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(GRAPH[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    return out


def test_the_graph_sees_function_local_and_package_imports():
    """The parser finds what the checks rely on: a deferred import, `from package import module`."""
    assert "jaxnav.experiment.figures" in imports_of(MODULES["jaxnav.experiment.pipeline"], local_only=True)
    assert {"jaxnav.lidar", "jaxnav.maps", "jaxnav.robot"} <= GRAPH["jaxnav.env"]
    assert "jaxnav.policy" in GRAPH["jaxnav"]  # the root's lazy load_policy


def test_the_package_has_no_import_cycle():
    """No two jaxnav modules import each other, directly or around a circle, even inside functions."""
    assert cycles() == []


@pytest.mark.parametrize("module", WORLD)
def test_the_world_imports_no_learner_and_no_experiment(module):
    """World modules never import jaxnav.sac, jaxnav.policy (which loads the actor) or jaxnav.experiment,
    directly or through another module."""
    names = reachable(f"jaxnav.{module}") | GRAPH[f"jaxnav.{module}"]
    assert not {n for n in names if n.startswith(("jaxnav.sac", "jaxnav.experiment", "jaxnav.policy"))}


@pytest.mark.parametrize("module", LEARNER)
def test_the_learner_knows_no_experiment_and_no_paper(module):
    """The learner never imports the experiment, nor the reward table (it takes weights as data)."""
    name = module_name(PACKAGE / "sac" / f"{module}.py")
    assert not {n for n in GRAPH[name] if n.startswith(("jaxnav.experiment", "jaxnav.rewards", "jaxnav.policy"))}
    assert not {n for n in reachable(name) if n.startswith("jaxnav.experiment")}


def test_policy_files_need_only_the_world_and_the_actor():
    """jaxnav.policy (the policy file format) loads the world and jaxnav.sac.networks, nothing of the experiment."""
    assert {n for n in GRAPH["jaxnav.policy"] if n.startswith("jaxnav.sac")} == {"jaxnav.sac.networks"}
    assert not {n for n in reachable("jaxnav.policy") if n.startswith("jaxnav.experiment")}


@pytest.mark.integration
def test_the_root_imports_nothing_of_the_experiment():
    """jaxnav/__init__.py names no jaxnav.experiment module, not even lazily: neither in an import statement
    nor by importing every attribute it offers."""
    assert not {n for n in reachable("jaxnav") | GRAPH["jaxnav"] if n.startswith("jaxnav.experiment")}
    code = ("import sys, jaxnav; [getattr(jaxnav, n) for n in jaxnav.__all__]; "
            "print(sorted(m for m in sys.modules if m.startswith('jaxnav.experiment')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_the_experiment_defers_no_sibling_import():
    """Inside jaxnav/experiment every jaxnav import is at module level (so the graph above is the real
    one), but the figures module's, which brings matplotlib."""
    local = {m: imports_of(p, local_only=True) for m, p in MODULES.items() if m.startswith("jaxnav.experiment")}
    assert {m: names - DEFERRED_OK for m, names in local.items() if names - DEFERRED_OK} == {}


def test_the_experiment_package_map_names_every_module_it_has():
    """jaxnav/experiment/__init__.py maps the package module by module: every module named exactly once, and
    nothing named that is not a module."""
    import re

    named = re.findall(r"``(\w+)``", (PACKAGE / "experiment" / "__init__.py").read_text().split('"""')[1])
    modules = {p.stem for p in (PACKAGE / "experiment").glob("*.py")} - {"__init__"}
    assert sorted(named) == sorted(modules), (f"missing: {sorted(modules - set(named))}, "
                                              f"not modules: {sorted(set(named) - modules)}")
