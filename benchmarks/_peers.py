"""The peers that live in venvs of their own (jaxmarl's JaxNav, rejax): what each needs and where its interpreter is.

Each venv is made with ``--system-site-packages`` over the main environment, so it reuses that environment's
jax, jaxlib, flax, optax, chex and numpy (the same XLA for ours and the peer), which its installs are
constrained never to change; ``python benchmarks/make_peer_venvs.py`` makes them. The benchmarks find an
interpreter by, in order: the script's ``--NAME-python`` flag, ``$NAME_PYTHON``, the venv made by that command,
and this interpreter if it can import the peer itself.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

VENVS_ENV = "JAXNAV_PEER_VENVS"  # where make_peer_venvs.py puts the venvs (default ~/venvs)

# name: (the module the benchmark imports, the pip requirements of its venv, why it is not a package dependency)
PEERS = {
    "jaxmarl": ("jaxmarl", ["jaxmarl==0.2.0"],
                "jaxmarl 0.2.0 needs gymnax, whose versions pin other gymnasium and jax ranges than jaxnav's"),
    "rejax": ("rejax", ["rejax==0.1.3", "gymnax<1.0"],
              "rejax 0.1.3 steps gymnax's pre-1.0 five-tuple API"),
}

# The main environment's packages that a peer's venv must reuse as they are.
SHARED = ("jax", "jaxlib", "flax", "optax", "chex", "numpy")


def venvs_dir() -> Path:
    """The folder of the peers' venvs: ``$JAXNAV_PEER_VENVS``, else ~/venvs."""
    return Path(os.environ.get(VENVS_ENV) or Path.home() / "venvs").expanduser()


def venv_python(name: str) -> Path:
    """The interpreter of peer ``name``'s venv (which may not exist)."""
    return venvs_dir() / name / "bin" / "python"


def peer_python(name: str, flag: str | None = None) -> tuple[str | None, str]:
    """(the interpreter that has peer ``name``, how it was found), or (None, why none was)."""
    module = PEERS[name][0]
    variable = f"{name.upper()}_PYTHON"
    for candidate, how in ((flag, f"--{name}-python"), (os.environ.get(variable), f"${variable}"),
                           (str(venv_python(name)), "the venv of make_peer_venvs.py")):
        if candidate and Path(candidate).exists():
            return candidate, how
        if candidate and how != "the venv of make_peer_venvs.py":
            return None, f"{how} is {candidate}, which does not exist"
    if importlib.util.find_spec(module) is not None:
        return sys.executable, "this interpreter"
    return None, (f"{module} is not importable here and no interpreter was found (--{name}-python, ${variable}, "
                  f"{venv_python(name)}); make its venv with `python benchmarks/make_peer_venvs.py`")
