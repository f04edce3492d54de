"""Helpers shared by the benchmark scripts: machine description, git state and recording into RESULTS.md."""

from __future__ import annotations

import os
import platform
import resource
import shlex
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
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
    from jaxnav._files import atomic_write

    atomic_write(path, lambda f: f.write(text))


def report_section(lines: list[str], record: bool) -> None:
    """Print a section (its first and last lines are its markers) and, if ``record``, write it into
    benchmarks/RESULTS.md in place of the old one."""
    section = "\n".join(lines)
    print(section)
    if record:
        write_section(REPO / "benchmarks" / "RESULTS.md", section + "\n", lines[0], lines[-1])


@contextmanager
def baseline_checkout(commit: str | None, where: Path) -> Iterator[Path | None]:
    """A detached ``git worktree`` of ``commit`` at ``where`` for the block's duration, removed afterwards even on
    failure; yields None (and checks out nothing) when ``commit`` is None."""
    if commit is None:
        yield None
        return
    subprocess.run(["git", "worktree", "add", "--detach", str(where), commit], cwd=REPO, check=True,
                   capture_output=True)
    try:
        yield where
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(where)], cwd=REPO, capture_output=True)


def command_line(script: str, argv: list[str]) -> str:
    """The command as typed from the repository root."""
    path = Path(script).resolve()
    try:
        path = path.relative_to(REPO)
    except ValueError:
        pass
    return shlex.join(["python", str(path), *argv])


def positive_int_list(what: str, allow_zero: bool = False):
    """An argparse ``type`` parsing a comma-separated list of positive integers (``what`` names it in errors;
    ``allow_zero`` also admits 0)."""
    import argparse

    least = 0 if allow_zero else 1

    def parse(text: str) -> list[int]:
        try:
            values = [int(s) for s in text.split(",") if s.strip()]
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{what} must be integers: {text!r}") from exc
        if not values or any(v < least for v in values):
            kind = "non-negative" if allow_zero else "positive"
            raise argparse.ArgumentTypeError(f"{what} must be {kind} integers: {text!r}")
        return values

    return parse


# -- machine ----------------------------------------------------------------------------------------

def usable_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def load_average() -> str:
    """The 1, 5 and 15 minute load averages and the time, as one line."""
    try:
        one, five, fifteen = os.getloadavg()
    except OSError:
        return "unknown"
    return f"{time.strftime('%H:%M:%S')} load average: {one:.2f}, {five:.2f}, {fifteen:.2f}"


def one_minute_load(line: str) -> float | None:
    """The 1-minute figure of a ``load_average()`` line."""
    try:
        return float(line.split("load average:")[1].split(",")[0])
    except (IndexError, ValueError):
        return None


def peak_rss_mb() -> float:
    """This process's peak resident set size in MiB (ru_maxrss is KiB on Linux, bytes on macOS)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024 * 1024) if sys.platform == "darwin" else rss / 1024


def versions(*names: str) -> dict:
    """Installed versions of the named distributions (None when missing)."""
    from importlib import metadata

    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


_ROLE = {"name": "", "role": ""}


def set_log_role(name: str, role: str = "") -> None:
    """Tag later ``log`` lines with the script's name and the process role (a worker subprocess)."""
    _ROLE.update(name=name, role=role)


def log(msg: str) -> None:
    """Progress line on stderr, tagged with the script and process role."""
    tag = _ROLE["name"] + ("/" + _ROLE["role"] if _ROLE["role"] else "")
    print(f"[{tag}] {msg}", file=sys.stderr, flush=True)
