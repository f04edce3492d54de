"""Locating the project's shared/ folder (real map files) from any working directory."""

from __future__ import annotations

import os
from pathlib import Path


def shared_dir() -> Path:
    """The shared/ folder beside the repository checkout, else $JAXNAV_SHARED."""
    beside = Path(__file__).resolve().parents[2] / "shared"
    if beside.is_dir():
        return beside
    env = os.environ.get("JAXNAV_SHARED")
    if env and Path(env).is_dir():
        return Path(env)
    raise FileNotFoundError(f"shared/ not found at {beside} and $JAXNAV_SHARED is not set to a folder")
