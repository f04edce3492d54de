"""Test data shipped with the repository (real map files), found from any working directory."""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"


def turtlebot3_map() -> Path:
    """The TurtleBot3 world map.yaml vendored under tests/data (Apache-2.0, see its README)."""
    return DATA / "turtlebot3_world" / "map.yaml"


EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
POLICIES = Path(__file__).resolve().parents[1] / "jaxnav" / "data" / "policies"  # the committed policy files


def load_experiment(name: str):
    """Import ``experiments/<name>.py`` (a script folder, not a package) as a module."""
    import importlib.util

    import sys

    spec = importlib.util.spec_from_file_location(f"experiments.{name}", EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # registered, as an import would, so its dataclasses can find their module
    spec.loader.exec_module(module)
    return module
