"""What a training reports: ``summary.json`` of the run, and each worker's ``status-w<k>of<n>.json``.

The summary is built in one place (``summary_record``), whether one process trained the runs or the
parent of several workers adds up their status files. Totals cover every training call whose work reached
a checkpoint (time lost to a hard kill is not counted); ``this_session`` is the call that finished the run.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import jax
import numpy as np

from jaxnav import __version__
from jaxnav.experiment.rundir import SUMMARY_FILE, status_file, write_text


def code_version() -> str:
    """The git commit of the jaxnav checkout (with '+dirty' for local changes), or the package version."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return __version__


def run_names(labels) -> list[str]:
    """'RFAC/seed0' for each (reward, seed) label."""
    return [f"{r}/seed{s}" for r, s in labels]


def merge_commits(*lists) -> list[str]:
    """The commits of ``lists`` in order, each once (a run's history over its resumes)."""
    return list(dict.fromkeys(c for commits in lists for c in commits))


def summary_record(labels, episodes_done: list, env_steps: int, wall_seconds: float, compile_seconds,
                   workers: int, session_env_steps: int, session_wall_seconds: float, commits=()) -> dict:
    """The content of summary.json: the runs, their episodes, env steps, training wall time (compilation
    excluded) and the rate, over every call and this one; ``compile_seconds`` is one process's, or a list
    of every worker's; ``commits`` those the runs were trained under before (this one is added last)."""
    commit = code_version()
    return {
        "runs": run_names(labels),
        "episodes_done": episodes_done,
        "env_steps": env_steps,
        "wall_seconds": wall_seconds,
        "env_steps_per_second": env_steps / max(wall_seconds, 1e-9),
        "compile_seconds": compile_seconds,
        "workers": workers,
        "this_session": {"env_steps": session_env_steps, "wall_seconds": session_wall_seconds,
                         "env_steps_per_second": session_env_steps / max(session_wall_seconds, 1e-9)},
        "devices": [str(d) for d in jax.local_devices()],
        "jax_version": jax.__version__,
        "jaxnav_commit": commit,
        "commits": merge_commits(commits, [commit]),
    }


def summary_commits(run_dir) -> list[str]:
    """The commits a run directory's summary.json lists (one written before the list: its last commit), or
    none where it has no readable summary."""
    try:
        record = json.loads((Path(run_dir) / SUMMARY_FILE).read_text())
        commits = record.get("commits") or [record["jaxnav_commit"]]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return []
    return [str(c) for c in commits]


def write_summary(out: Path, record: dict) -> dict:
    """Write ``record`` as the run directory's summary.json, its ``commits`` after those of the summary it
    replaces (a run finished before, merged or resumed again); returns it."""
    record = dict(record, commits=merge_commits(summary_commits(out), record.get("commits", [])))
    write_text(Path(out) / SUMMARY_FILE, json.dumps(record, indent=2))
    return record


def worker_status(states, labels, worker: int, workers: int, result=None, commits=()) -> dict:
    """What a worker reports to the parent: its runs, their episodes and env steps, and once ``result`` (the
    ``FitResult`` of a finished training) is there, its times and the commits its runs were trained under."""
    status = {"worker": worker, "workers": workers, "runs": run_names(labels),
              "episodes": np.asarray(states.episode).tolist(), "env_steps": int(np.asarray(states.total_steps).sum()),
              "finished": result is not None}
    if result is not None:
        status.update(wall_seconds=result.total_wall_seconds, session_wall_seconds=result.wall_seconds,
                      session_env_steps=result.env_steps, compile_seconds=result.compile_seconds,
                      commits=list(commits))
    return status


def write_status(out: Path, status: dict) -> None:
    """Write a worker's status file (named after its ``worker`` and ``workers``) beside its checkpoint."""
    write_text(Path(out) / status_file(status["worker"], status["workers"]), json.dumps(status))


def read_status(out: Path, worker: int, workers: int) -> dict | None:
    """A worker's last status, or None while it has written none (or one cannot be read)."""
    try:
        return json.loads((Path(out) / status_file(worker, workers)).read_text())
    except (OSError, ValueError):
        return None


__all__ = ["code_version", "merge_commits", "summary_commits", "run_names", "summary_record", "write_summary",
           "worker_status", "write_status", "read_status"]
