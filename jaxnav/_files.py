"""Atomic file writes, the one way every output of jaxnav reaches the disk."""

from __future__ import annotations

import os
import tempfile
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


def try_lock(path):
    """Open ``path`` and take an exclusive advisory lock on it (``fcntl.flock``); the open file holds it
    until closed or until the process ends, however it ends. None when another process holds it. Where
    ``fcntl`` is missing (Windows) the file is opened unlocked."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        return open(path, "a")
    f = open(path, "a")
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        return None
    return f


def is_locked(path) -> bool:
    """Whether another process holds ``try_lock(path)`` now (False for a missing file)."""
    if not Path(path).exists():
        return False
    held = try_lock(path)
    if held is None:
        return True
    held.close()
    return False
