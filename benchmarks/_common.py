"""Helpers shared by the benchmark scripts: machine description, git state and recording into RESULTS.md."""

from __future__ import annotations

import platform
import shlex
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def git_state(paths: list[str]) -> str:
    """HEAD's short hash, plus which of ``paths`` (the measured code) differ from it."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=10).stdout.strip() or "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--", *paths], cwd=REPO, capture_output=True,
                               text=True, timeout=10).stdout.splitlines()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    files = [line[3:] for line in dirty if line.strip()]
    return head + (f" + uncommitted changes in {', '.join(files)}" if files else "")


def write_section(path: Path, section: str, begin: str, end: str) -> None:
    """Replace the text between the ``begin``/``end`` markers of the results file (append if absent), atomically."""
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    if begin in text and end in text:
        before, rest = text.split(begin, 1)
        after = rest.split(end, 1)[1]
        text = before + section.rstrip("\n") + after
    else:
        text = text.rstrip("\n") + "\n\n" + section
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def command_line(script: str, argv: list[str]) -> str:
    """The command as typed from the repository root."""
    path = Path(script).resolve()
    try:
        path = path.relative_to(REPO)
    except ValueError:
        pass
    return shlex.join(["python", str(path), *argv])


def positive_int_list(what: str):
    """An argparse ``type`` parsing a comma-separated list of positive integers (``what`` names it in errors)."""
    import argparse

    def parse(text: str) -> list[int]:
        try:
            values = [int(s) for s in text.split(",") if s.strip()]
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{what} must be integers: {text!r}") from exc
        if not values or any(v < 1 for v in values):
            raise argparse.ArgumentTypeError(f"{what} must be positive integers: {text!r}")
        return values

    return parse
