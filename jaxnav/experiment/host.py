"""The machine a training runs on, as the experiment sees it: the cores this process may use."""

from __future__ import annotations

import os


def usable_cores() -> list[int]:
    """The CPU cores this process may run on."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return list(range(os.cpu_count() or 1))


__all__ = ["usable_cores"]
