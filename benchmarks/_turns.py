"""Turn-taking between measuring processes, so that ours and a peer, each in a process of its own, are timed in
alternation within one run.

The parent starts every process, then grants turns one at a time: a process waits for its turn (a file), does
that turn's work (its set-up, or one timed chunk or window) and answers with a file of its own; meanwhile the
others sleep in a 10 ms poll. Each timed piece so has the machine to itself, and a change of load between
rounds falls on ours and the peer alike. A process given no turn folder runs freely.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

POLL_S = 0.01  # how often a waiting side looks for its file


class Turn:
    """A measuring process's side: wait for a phase's turn, then say it is done."""

    def __init__(self, folder: Path | None, name: str, index: int = 0, timeout: float = 3600.0):
        """The process ``index`` of participant ``name``; ``folder`` None means no turns (run freely)."""
        self.folder, self.name, self.index, self.timeout = folder, name, index, timeout

    def begin(self, phase: int) -> None:
        """Block until the parent grants ``phase``."""
        if self.folder is None:
            return
        go, deadline = self.folder / f"go-{self.name}-{phase}", time.monotonic() + self.timeout
        while not go.exists():
            if time.monotonic() > deadline:
                raise TimeoutError(f"no turn {phase} for {self.name} within {self.timeout:g} s")
            time.sleep(POLL_S)

    def end(self, phase: int) -> None:
        """Tell the parent that ``phase`` is done."""
        if self.folder is not None:
            (self.folder / f"done-{self.name}-{phase}-{self.index}").touch()


class Turns:
    """The parent's side: grant each participant (one or more processes) its phases, one participant at a time."""

    def __init__(self, folder: Path, timeout: float = 3600.0):
        """Turn files live in ``folder``; a turn not answered within ``timeout`` seconds fails."""
        self.folder, self.timeout = folder, timeout
        folder.mkdir(parents=True, exist_ok=True)

    def grant(self, name: str, phase: int, procs: list[subprocess.Popen]) -> bool:
        """Let every process of ``name`` do ``phase`` (together) and wait until all have; False if one exited
        first or the turn timed out."""
        return self.grant_together({name: procs}, phase)[name]

    def grant_together(self, parts: dict[str, list[subprocess.Popen]], phase: int) -> dict[str, bool]:
        """``phase`` for every participant of ``parts`` at once (a smoke test's set-ups, which time nothing
        that is compared); which of them finished it."""
        for name in parts:
            (self.folder / f"go-{name}-{phase}").touch()
        done = {name: [self.folder / f"done-{name}-{phase}-{i}" for i in range(len(procs))]
                for name, procs in parts.items()}
        ok = {}
        deadline = time.monotonic() + self.timeout
        while len(ok) < len(parts):
            for name, procs in parts.items():
                if name in ok:
                    continue
                if all(d.exists() for d in done[name]):
                    ok[name] = True
                elif any(p.poll() is not None and not d.exists() for p, d in zip(procs, done[name])) or \
                        time.monotonic() > deadline:
                    ok[name] = False
            time.sleep(POLL_S)
        return ok
