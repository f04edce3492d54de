"""Test data shipped with the repository (real map files), found from any working directory, and the helpers
that several test files use to run the repository's commands and scripts."""

from __future__ import annotations

import contextlib
import io
import subprocess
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


def run_main(main, *args: str) -> subprocess.CompletedProcess:
    """A command's entry point (``cli.train_main``, ``cli.eval_main``) in this process, which keeps the programs
    it has traced and loaded for the next call: its exit code (returned, or raised by argparse), stdout and
    stderr, as ``subprocess.run`` gives a script's. Tests of what only a separate process shows (the script's
    own start, a signal, the shell's exit status, several processes) start one instead."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as stop:
            code = stop.code
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())
