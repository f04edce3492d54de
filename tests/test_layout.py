"""The rooms' one-way data flow: the world imports neither the learner nor the experiment, the learner not
the experiment nor the reward table."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "jaxnav"
WORLD = ["maps", "lidar", "robot", "rewards", "env", "controller", "render", "wrappers", "gymnasium_env",
         "_adapters", "_compat", "_files", "errors"]
LEARNER = sorted(p.stem for p in (PACKAGE / "sac").glob("*.py"))


def imported(path: Path) -> set[str]:
    """Every module a file imports (absolute names)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize("module", WORLD)
def test_the_world_imports_no_learner_and_no_experiment(module):
    """World modules never import jaxnav.sac or jaxnav.experiment."""
    names = imported(PACKAGE / f"{module}.py")
    assert not {n for n in names if n.startswith(("jaxnav.sac", "jaxnav.experiment"))}


@pytest.mark.parametrize("module", LEARNER)
def test_the_learner_knows_no_experiment_and_no_paper(module):
    """The learner never imports the experiment, nor the reward table (it takes weights as data)."""
    names = imported(PACKAGE / "sac" / f"{module}.py")
    assert not {n for n in names if n.startswith(("jaxnav.experiment", "jaxnav.rewards"))}
