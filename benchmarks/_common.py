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


def report_section(lines: list[str], args, watch: "LoadWatch") -> int:
    """Print a section (its first and last lines are its markers) and, with ``args.record``, write it into
    benchmarks/RESULTS.md in place of the old one, unless ``watch`` saw a busy machine (``finish_record``);
    the exit status."""
    marks = finish_record(args, watch)
    if marks:  # under the section's heading
        lines = [*lines[:3], *marks, *lines[3:]]
    print("\n".join(lines))
    print(watch.summary())
    if marks is None:
        return REFUSED
    if args.record:
        write_section(REPO / "benchmarks" / "RESULTS.md", "\n".join(lines) + "\n", lines[0], lines[-1])
    return 0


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


# -- recording on a quiet machine ---------------------------------------------------------------------

LOAD_PER_CORE = 0.75  # the most load per logical core at which a recording is trusted (1.5 on 2 cores)
UNDER_LOAD = "Recorded under load"  # how a --record-anyway section marks itself; the README quotes no such figure
BUSY_MARKS = (UNDER_LOAD, "The machine was busy")  # that mark, and the one older recordings carry
REFUSED = 3  # the exit status of a --record refused on a busy machine


def load_limit() -> float:
    """The 1-minute load, and the cores' worth of other work during a run, above which a recording is refused."""
    return LOAD_PER_CORE * (os.cpu_count() or 1)


def add_record_flags(parser, what: str = "its section of benchmarks/RESULTS.md") -> None:
    """``--record`` and ``--record-anyway`` (which records on a busy machine too, marking the section)."""
    parser.add_argument("--record", action="store_true",
                        help=f"write {what}; refused (exit {REFUSED}, nothing written) while the 1-min load or the "
                             f"other work during the run exceeds {LOAD_PER_CORE:g} per core")
    parser.add_argument("--record-anyway", action="store_true",
                        help=f"record even on a busy machine, the section marked '{UNDER_LOAD}'")


def _busy_cpu_seconds() -> float | None:
    """CPU seconds every process of the machine has used since boot (Linux /proc/stat), None elsewhere."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    # user nice system idle iowait irq softirq steal: busy is all but idle and iowait (guest is inside user)
    ticks = [int(v) for v in fields[1:9]]
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")


def _own_cpu_seconds() -> float:
    """CPU seconds of this process and of its children that have been waited for."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


class LoadWatch:
    """The machine's load around one measurement: the 1-min load average before and after, and the cores'
    worth of CPU that other processes used meanwhile (all CPU time less this script's own processes').

    The 1-min load after a run counts the run's own processes, so the check after the run is on the other
    work; before the run nothing of ours is running and the load average itself is checked."""

    def __init__(self, saved: dict | None = None):
        """Start watching now, or take a watch saved by ``as_dict`` (a report of saved measurements)."""
        if saved is not None:
            self.__dict__.update(saved)
            return
        self.before = load_average()
        self.after = None
        self.others = None
        self._start = (time.monotonic(), _busy_cpu_seconds(), _own_cpu_seconds())

    def stop(self) -> "LoadWatch":
        """End the watch: the load after and the other work's mean busy cores since the start."""
        wall = time.monotonic() - self._start[0]
        busy, own = _busy_cpu_seconds(), _own_cpu_seconds() - self._start[2]
        self.after = load_average()
        if busy is not None and self._start[1] is not None and wall > 0:
            self.others = max(0.0, (busy - self._start[1] - own) / wall)
        else:  # no /proc/stat: the load after less the cores this script kept busy on average
            after = one_minute_load(self.after)
            self.others = None if after is None or wall <= 0 else max(0.0, after - own / wall)
        return self

    def as_dict(self) -> dict:
        """What a JSON file keeps of the watch."""
        return {"before": self.before, "after": self.after, "others": self.others}

    def reasons(self) -> list[str]:
        """Why the machine counts as busy (empty when quiet)."""
        limit, out = load_limit(), []
        before = one_minute_load(self.before)
        if before is None or before > limit:
            out.append(f"the 1-min load was {before if before is not None else 'unknown'} before the run")
        if self.after is not None and (self.others is None or self.others > limit):
            shown = "unknown" if self.others is None else f"{self.others:.2f}"
            out.append(f"other work kept {shown} cores busy during it")
        return out

    def summary(self) -> str:
        """One line: the loads, the limit and the verdict."""
        others = "" if self.others is None else f"; other work {self.others:.2f} cores during the run"
        verdict = "busy: " + ", ".join(self.reasons()) if self.reasons() else "quiet"
        return (f"load before: {self.before}; after: {self.after}{others}; limit {load_limit():.2f} "
                f"({LOAD_PER_CORE:g} per core x {os.cpu_count()}): {verdict}")


def refuse_busy_start(args, watch: LoadWatch) -> None:
    """Exit at once, before measuring, when ``--record`` was asked on a machine already busy
    (``--record-anyway`` implies ``--record``)."""
    if getattr(args, "record_anyway", False):
        args.record = True
    if getattr(args, "record", False) and not getattr(args, "record_anyway", False) and watch.reasons():
        print(f"not recording: {watch.reasons()[0]}, above {load_limit():.2f} ({LOAD_PER_CORE:g} per core); "
              f"stop the other work and rerun, or pass --record-anyway to record it marked as under load")
        raise SystemExit(REFUSED)


def finish_record(args, watch: LoadWatch) -> list[str] | None:
    """After the run: the lines that mark a section recorded under load (none when quiet or not recording), or
    None, printing one line why, when ``--record`` must refuse (the caller exits ``REFUSED``, writing nothing)."""
    if watch.after is None:
        watch.stop()
    if getattr(args, "record_anyway", False):
        args.record = True
    if not getattr(args, "record", False) or not watch.reasons():
        return []
    why = ", ".join(watch.reasons())
    if not getattr(args, "record_anyway", False):
        print(f"not recorded: {why}, above {load_limit():.2f} ({LOAD_PER_CORE:g} per core); stop the other work "
              f"and rerun, or pass --record-anyway to record it marked as under load")
        return None
    return [f"**{UNDER_LOAD} ({why}; limit {load_limit():.2f}): indicative only, not for the README.**", ""]


# -- quick mode -------------------------------------------------------------------------------------

# The SACConfig fields of every script's --quick (a smoke test of the script, never a figure to record): tiny
# networks, minibatches and buffers, so that a quick run compiles and runs in seconds.
QUICK_SAC = {"hidden": (32, 32), "batch_size": 32, "episodes": 2}


def refuse_quick_record(parser, args) -> None:
    """``--quick`` measures tiny sizes: a parser error if it was asked to record them."""
    if getattr(args, "quick", False) and (getattr(args, "record", False) or getattr(args, "record_anyway", False)):
        parser.error("--quick measures tiny sizes for a smoke test: it cannot --record")


def peer_env() -> dict:
    """The environment of a peer's (or a worker's) subprocess: this checkout's jaxnav first on its path, whatever
    the interpreter (a peer's venv may have another jaxnav installed)."""
    path = os.environ.get("PYTHONPATH")
    return dict(os.environ, PYTHONPATH=str(REPO) + (os.pathsep + path if path else ""))
