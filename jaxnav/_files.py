"""Atomic file writes, the one way every output of jaxnav reaches the disk."""

from __future__ import annotations

import errno
import os
import tempfile
import time
from pathlib import Path
from typing import Callable, IO


def atomic_write(path, write: Callable[[IO], None], binary: bool = False, mode: int = 0o644) -> Path:
    """Write ``path`` through ``write(file)`` into a temporary file in the same folder, fsync it and
    rename it into place, so a reader sees the old file or the new one, never a part (and a full disk
    or a kill leaves the old one intact)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"newline": ""})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # mkstemp makes 0600; outputs are as readable as any other file
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def try_lock(path, shared: bool = False, wait: float = 1.0):
    """Open ``path`` and take an advisory lock on it (``fcntl.flock``; exclusive, or ``shared``), retrying
    for ``wait`` seconds; the open file holds it until released (``release_lock``) or closed, or until the
    process ends, however it ends. None when another process holds a conflicting lock. Where locks do not
    exist (Windows, a file system without flock) the file is opened unlocked, so nothing is refused there."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        return open(path, "a")
    mode = (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB
    deadline = time.monotonic() + wait
    while True:
        f = open(path, "a")
        try:
            fcntl.flock(f.fileno(), mode)
        except BlockingIOError:
            f.close()
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)  # is_locked's probe holds a lock for microseconds
            continue
        except OSError as err:
            if err.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                return f  # no locks on this file system
            f.close()
            raise
        # The holder before us may have removed the file as it released it (``release_lock``) after we opened
        # it: then this lock is on a file nobody else can find, and the name is locked anew.
        if _same_file(f, path):
            return f
        f.close()


def _same_file(f, path) -> bool:
    """Whether the open file ``f`` is the file ``path`` names now."""
    try:
        return os.path.samestat(os.fstat(f.fileno()), os.stat(path))
    except OSError:
        return False


def release_lock(lock, path) -> None:
    """Release a lock ``try_lock`` took on ``path`` and remove the file unless another process holds it (a
    shared lock) or is about to take it, so a run leaves no lock file behind; ``try_lock`` takes a removed
    file's lock anew."""
    try:
        import fcntl

        fcntl.flock(lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)  # granted only where nobody else holds it
        if _same_file(lock, path):
            os.unlink(path)
    except (ImportError, OSError):  # held by another process too, or no locks here: the file stays
        pass
    finally:
        lock.close()


def is_locked(path) -> bool:
    """Whether another process holds a lock on ``path`` now (False for a missing file, which is never
    created here). The probe takes the exclusive lock for an instant, which ``try_lock``'s retries ride out."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        return False
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    except OSError:  # no locks on this file system: nothing can hold one
        return False
    finally:
        os.close(fd)
