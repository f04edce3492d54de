"""Test data shipped with the repository (real map files), found from any working directory."""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"


def turtlebot3_map() -> Path:
    """The TurtleBot3 world map.yaml vendored under tests/data (Apache-2.0, see its README)."""
    return DATA / "turtlebot3_world" / "map.yaml"
