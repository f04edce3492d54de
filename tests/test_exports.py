"""Every module's ``__all__`` names what it has, and every name the API reference documents is exported (so
``from jaxnav.x import *`` gives what docs/api shows)."""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "jaxnav"
# The optional extras a module may need; a module that cannot import without one is skipped, not failed.
EXTRAS = {"brax", "gymnasium", "gymnax", "matplotlib", "tensorboardX"}


def module_name(path: Path) -> str:
    """The dotted name of a file under jaxnav/ (a package's __init__.py is the package)."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def declared_all(path: Path) -> list[str] | None:
    """The names a module's ``__all__`` lists (a list or tuple of strings), None without one."""
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            return list(ast.literal_eval(node.value))
    return None


WITH_ALL = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py")) if declared_all(p) is not None}
DOCUMENTED = sorted({m for md in sorted((ROOT / "docs" / "api").glob("*.md"))
                     for m in re.findall(r"^:::\s+(\S+)", md.read_text(), re.M)})


def test_the_checks_see_the_modules():
    """The parsers find what the checks rely on: __all__ in the world and the experiment, the API's modules."""
    assert {"jaxnav", "jaxnav.env", "jaxnav.wrappers", "jaxnav.experiment.cli"} <= set(WITH_ALL)
    assert {"jaxnav.env", "jaxnav.wrappers", "jaxnav.gymnasium_env", "jaxnav.sac.train"} <= set(DOCUMENTED)
    assert "NavEpisodeWrapper" in declared_all(WITH_ALL["jaxnav.wrappers"])


@pytest.mark.parametrize("module", sorted(WITH_ALL))
def test_every_name_in_all_exists(module):
    """Each name a module's ``__all__`` lists is an attribute of the imported module (lazy ones included)."""
    try:
        loaded = importlib.import_module(module)
    except ModuleNotFoundError as error:
        if error.name and error.name.split(".")[0] in EXTRAS:
            pytest.skip(f"{module} needs the optional package {error.name} (an extra)")
        raise
    names = declared_all(WITH_ALL[module])
    assert len(names) == len(set(names)), f"{module}.__all__ lists a name twice"
    assert [n for n in names if not hasattr(loaded, n)] == []


@pytest.fixture(scope="module")
def api():
    """The package as griffe (mkdocstrings' reader) sees it, statically, loaded once."""
    griffe = pytest.importorskip("griffe", reason="griffe (the docs extra's mkdocstrings) reads the API statically")
    return griffe.GriffeLoader(search_paths=[str(ROOT)]).load("jaxnav")


@pytest.mark.parametrize("module", DOCUMENTED)
def test_every_documented_name_is_exported(module, api):
    """What mkdocstrings renders of a module (its own public objects with a docstring; imported names are not
    rendered) is in its ``__all__``; a module without one exports every public name already."""
    loaded = api[module.removeprefix("jaxnav.")] if module != "jaxnav" else api
    documented = {name for name, obj in loaded.members.items()
                  if not name.startswith("_") and not obj.is_alias and obj.docstring is not None}
    assert documented, f"{module} documents nothing"
    exported = declared_all(Path(loaded.filepath))
    if exported is not None:
        assert sorted(documented - set(exported)) == []
