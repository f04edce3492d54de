"""Who trains a run directory now: advisory locks held while a process (or a layout of workers) trains it.

One process (or the parent of ``--workers``) holds ``.train.lock`` exclusively; process k of a job of n
holds its own ``.train-w<k>of<n>.lock`` exclusively and ``.train.lock`` shared, unless its parent holds that
for it.
A lock goes when its process ends, however it ends, so a killed run never leaves a stale one; a process that
ends its training (or is refused) removes the lock file too, unless another process holds it.
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path

from jaxnav._files import is_locked, release_lock, try_lock
from jaxnav.experiment.rundir import RunDirError, worker_tag

DIR_LOCK = ".train.lock"
# Set by train_workers for the workers it starts: the parent holds DIR_LOCK for them (its value: the run dir).
PARENT_LOCK_ENV = "JAXNAV_TRAIN_LOCK_HELD_FOR"

_WORKER_LOCK = re.compile(r"\.train-w(\d+)of(\d+)\.lock")


class RunDirBusy(RunDirError):
    """A run directory that another live process is training now."""


def worker_lock_name(worker: int, workers: int) -> str:
    """The lock a worker holds in its run directory while it trains (hidden, empty)."""
    return f".train-{worker_tag(worker, workers)}.lock"


@contextlib.contextmanager
def training_lock(out, worker: tuple[int, int] = (0, 1)):
    """Hold a run directory's locks for the block; RunDirBusy where another live process trains it.

    One process (or the parent of --workers) holds ``DIR_LOCK`` exclusively. A worker holds its own lock
    exclusively, and ``DIR_LOCK`` shared unless its parent holds it, so workers of one layout run
    together, and nothing else does: no second process, and no worker of another layout.
    """
    out = Path(out)
    k, n = worker
    held = []

    def take(name: str, shared: bool = False):
        """Lock ``out/name`` or refuse, naming the lock another process holds."""
        lock = try_lock(out / name, shared=shared)
        if lock is None:
            raise RunDirBusy(f"{out} is being trained by another process now (it holds {out / name}); wait for "
                             f"it to finish or stop it first")
        held.append((lock, out / name))

    try:
        if n == 1 or os.environ.get(PARENT_LOCK_ENV) != str(out.resolve()):
            take(DIR_LOCK, shared=n > 1)
        if n > 1:
            other = [p for p in sorted(out.glob(worker_lock_name("*", "*")))
                     if (m := _WORKER_LOCK.fullmatch(p.name)) and int(m[2]) != n and is_locked(p)]
            if other:
                raise RunDirBusy(f"{out} is being trained by workers of another layout now (one holds {other[0]}); "
                                 f"wait for them to finish or stop them first")
            take(worker_lock_name(k, n))
        yield
    finally:
        for lock, path in reversed(held):
            release_lock(lock, path)


def held_by_parent(out) -> bool:
    """Whether this process was started by ``--workers`` for ``out`` (its parent holds the lock and reports)."""
    return os.environ.get(PARENT_LOCK_ENV) == str(Path(out).resolve())


def training_elsewhere(run_dir) -> bool:
    """Whether a live process is training ``run_dir`` now (it holds one of the directory's locks)."""
    run_dir = Path(run_dir)
    return run_dir.is_dir() and any(is_locked(p) for p in run_dir.glob(".train*.lock"))


__all__ = ["DIR_LOCK", "PARENT_LOCK_ENV", "RunDirBusy", "worker_lock_name", "training_lock", "held_by_parent",
           "training_elsewhere"]
