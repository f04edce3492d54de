"""Several processes training one run directory as a job of JAX's multi-controller runtime, ``jax.distributed``.

The same ``jaxnav-train`` command runs once per process: under a launcher that ``jax.distributed.initialize()``
detects (SLURM, Open MPI, ...) with ``--distributed``; elsewhere with ``--coordinator HOST:PORT
--num-processes N --process-id K``; on one host ``--workers N`` starts N of them (``jaxnav.experiment.workers``).
Process k trains a contiguous block of whole run groups (``runs.shard_indices``) on its own devices and
writes its part of the checkpoint (``checkpoint-w<k>of<n>.npz`` with ``metrics-w<k>of<n>.csv``) into the
one run directory, on a file system every process sees. Before every chunk the processes exchange a few
numbers (``multihost_utils.process_allgather``) and so agree on training on, on stopping (a Ctrl-C or
SIGTERM in any process, a non-finite loss in any: each checkpoints) and on the end; process 0 writes
``config.json``, the merged ``metrics.csv`` and ``summary.json`` and shows the progress of the whole job.

Faults. A refusal before training (a busy or corrupt run directory, a bad checkpoint) is agreed like the
rest: every process stops with the message of the one that refused. A process that dies (kill -9, an
error of its own, out of memory) or stops answering is noticed by the others while they wait for it: its
connections close at once (a gloo error), or its heartbeat (a counter it bumps every ``BEAT_SECONDS`` in
the coordination service's key-value store) stops for ``STALE_SECONDS`` (a hung or stopped process, a
host cut off). The others then checkpoint and exit (code 2) with one line naming it and its runs, within
``STALE_SECONDS`` plus a chunk. Process 0 is different: it holds JAX's coordination service, and when it
dies JAX itself ends every other process at once ("Terminating process because the JAX distributed service
detected fatal errors"); their last periodic checkpoints are intact either way (every write is atomic),
and the same commands with ``--resume`` continue.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np

from jaxnav.errors import JaxnavError
from jaxnav.experiment.config import ExperimentConfig
from jaxnav.experiment.metrics import read_metrics_csv, rows_table, write_metrics_csv
from jaxnav.experiment.rundir import (METRICS_FILE, RunDirError, checkpoint_file, checkpoint_sources, metrics_file,
                                      status_file)
from jaxnav.experiment.summary import merge_commits, read_status, summary_record, write_summary
from jaxnav.sac.train import still_training
from jaxnav.sac.driver import BAR_FORMAT, eta_text, steps_left

BEAT_SECONDS = 0.5  # how often each process bumps its heartbeat counter
STALE_SECONDS = 20.0  # a process whose heartbeat has not moved for this long is taken for dead (hung, stopped, cut off)
AFTER_ERROR_SECONDS = 5.0  # once a collective failed (a peer's connections closed): the beat that stops in this long
POLL_SECONDS = 0.25  # how often a process waiting for the others looks at their heartbeats
# JAX's own heartbeat (the coordination service's): it aborts every process when one misses it this long, so
# it is kept well above STALE_SECONDS, a backstop behind the clean stop.
JAX_HEARTBEAT_SECONDS = 120
_KEY = "jaxnav"


class ProcessLost(RunDirError):
    """Another process of the job died or stopped answering; names it and its runs. Every checkpoint is kept."""


class JobRefused(RunDirError):
    """Another process of the job refused to go on (its message is given); this one stopped with it."""


def requested(cfg: ExperimentConfig) -> bool:
    """Whether the command line makes this process one of a jax.distributed job."""
    return bool(cfg.distributed or cfg.coordinator)


def summarise_names(names, most: int = 6) -> str:
    """Run names for one line: all of them, or the first ``most`` and how many more."""
    names = list(names)
    if len(names) <= most:
        return ", ".join(names)
    return ", ".join(names[:most]) + f" and {len(names) - most} more"


# JAX has no public accessor for its coordination service's key-value client, so the one private name used
# here is fenced: the jax releases it is tested on, and tests/test_distributed.py fails when the name moves.
CLIENT_TESTED = ((0, 4, 30), (0, 10, 2))


def jax_version() -> tuple[int, ...]:
    """The installed jax's version as numbers (0.10.2 -> (0, 10, 2))."""
    return tuple(int(part) for part in jax.__version__.split(".")[:3] if part.isdigit())


def coordination_client():
    """This process's client of JAX's coordination service (``jax._src.distributed.global_state.client``);
    JaxnavError naming the jax release where that private name is not found."""
    try:
        from jax._src import distributed as jax_distributed

        return jax_distributed.global_state.client
    except (ImportError, AttributeError) as err:
        low, high = (".".join(map(str, v)) for v in CLIENT_TESTED)
        raise JaxnavError(f"jax {jax.__version__} has no coordination client where jaxnav looks for it ({err}); "
                          f"multi-process training is tested with jax {low} to {high}") from None


@dataclass
class Job:
    """This process's place in a jax.distributed job: its index, the process count, and what each trains."""

    index: int
    count: int
    runs: list = field(default_factory=list)  # per process: the names of the runs it trains (set by ``train``)
    _seen: dict = field(default_factory=dict)  # per peer: (last heartbeat read, when it last moved)
    _rounds: int = 0
    # Whether every process knows how this one ends (an outcome agreed on, or the end of a step all took),
    # so it may leave through JAX's shutdown barrier; otherwise it leaves at once (``abandon``).
    agreed_exit: bool = False

    @property
    def client(self):
        """The coordination service's client of this process (the key-value store JAX's own utilities use)."""
        return coordination_client()

    def describe(self, j: int) -> str:
        """'process 1 of 2 (runs RFWSR/seed0, RFWSRAC/seed0)'."""
        runs = f" (runs {summarise_names(self.runs[j])})" if j < len(self.runs) and self.runs[j] else ""
        return f"process {j} of {self.count}{runs}"

    # -- heartbeats and messages through the coordination service's key-value store ----------------------

    def start_heartbeat(self) -> None:
        """Bump this process's counter every BEAT_SECONDS, in a daemon thread, until ``stop_heartbeat``."""
        client = self.client
        self._quiet = threading.Event()

        def beat():
            count = 0
            while not self._quiet.is_set():
                count += 1
                try:
                    client.key_value_set(f"{_KEY}/beat/{self.index}", str(count), allow_overwrite=True)
                except Exception:  # noqa: BLE001 - the service is gone: the process is ending anyway
                    return
                self._quiet.wait(BEAT_SECONDS)

        self._beat = threading.Thread(target=beat, name="jaxnav-heartbeat", daemon=True)
        self._beat.start()

    def stop_heartbeat(self) -> None:
        """End the heartbeat thread (before the client goes: a thread the interpreter ends inside the
        client's C++ call would abort the process)."""
        if getattr(self, "_beat", None) is not None:
            self._quiet.set()
            self._beat.join()
            self._beat = None

    def post(self, message: str) -> None:
        """Leave this process's last word where the others read it when it is gone or refuses."""
        try:
            self.client.key_value_set(f"{_KEY}/error/{self.index}", message, allow_overwrite=True)
        except Exception:  # noqa: BLE001 - the service is gone: nobody is left to read it
            pass

    def posted(self, j: int) -> str | None:
        """Process ``j``'s last word (``post``), or None."""
        try:
            return self.client.key_value_try_get(f"{_KEY}/error/{j}") or None
        except Exception:  # noqa: BLE001 - not posted (NOT_FOUND) or the service is gone
            return None

    def _stale(self, limit: float) -> list[int]:
        """The peers whose heartbeat has not moved for ``limit`` seconds (counted from when this process first
        looked, so a peer that is slow to start is not taken for dead before it could beat)."""
        now, stale = time.monotonic(), []
        for j in range(self.count):
            if j == self.index:
                continue
            try:
                value = self.client.key_value_try_get(f"{_KEY}/beat/{j}")
            except Exception:  # noqa: BLE001 - not beating yet
                value = None
            last = self._seen.get(j)
            if last is None or last[0] != value:
                self._seen[j] = (value, now)
            elif now - last[1] > limit:
                stale.append(j)
        return stale

    def _lost(self, j: int | None, how: str) -> ProcessLost:
        """The one-line error of a lost process."""
        who = self.describe(j) if j is not None else "another process"
        lost = ProcessLost(f"{who} {how}; the other processes checkpointed and stopped, every last checkpoint is "
                           f"kept; continue with the same commands and --resume")
        return lost

    def _name_the_lost(self, error: Exception) -> ProcessLost:
        """After a failed collective: which process is gone, from its last word or its heartbeat stopping."""
        deadline = time.monotonic() + AFTER_ERROR_SECONDS + 2 * BEAT_SECONDS
        self._seen.clear()
        while True:
            for j in range(self.count):
                if j != self.index and (word := self.posted(j)):
                    return self._lost(j, f"stopped: {word}")
            stale = self._stale(AFTER_ERROR_SECONDS)
            if stale:
                return self._lost(stale[0], "died (its connections closed and its heartbeat stopped)")
            if time.monotonic() > deadline:
                return self._lost(None, f"failed ({' '.join(str(error).split())[:200]})")
            time.sleep(POLL_SECONDS)

    # -- collectives ----------------------------------------------------------------------------------

    def gather(self, row) -> np.ndarray:
        """Every process's ``row`` (small int32 vectors of one length), stacked in process order; the call is
        a collective (every process makes it, in the same order). ProcessLost when a peer is gone."""
        row = np.asarray(row, np.int32)
        if self.count == 1:
            return row[None]
        from jax.experimental import multihost_utils

        box: dict = {}

        def run():
            try:
                box["value"] = np.asarray(multihost_utils.process_allgather(row))
            except Exception as err:  # noqa: BLE001 - a peer gone (gloo: connection closed), named below
                box["error"] = err

        thread = threading.Thread(target=run, name="jaxnav-agreement", daemon=True)
        thread.start()
        if not self._seen:
            self._stale(STALE_SECONDS)  # start every peer's clock now
        while thread.is_alive():
            thread.join(POLL_SECONDS)
            if thread.is_alive() and (stale := self._stale(STALE_SECONDS)):
                raise self._lost(stale[0], f"stopped answering (no heartbeat for {STALE_SECONDS:.0f} s: hung, "
                                           f"stopped or cut off)")
        if "error" in box:
            raise self._name_the_lost(box["error"])
        self._rounds += 1
        return box["value"]

    def together(self, fn):
        """Run ``fn`` in every process and agree on its outcome: its result where it succeeded everywhere;
        its error where it failed here; JobRefused with the refusing process's message where it failed in
        another."""
        try:
            result, error = fn(), None
        except (JaxnavError, OSError) as err:
            result, error = None, err
            self.post(" ".join(str(err).split()))
        flags = self.gather([error is not None])[:, 0]
        if error is not None:
            self.agreed_exit = True
            raise error
        if flags.any():
            j = int(np.flatnonzero(flags)[0])
            self.agreed_exit = True
            raise JobRefused(f"{self.describe(j)} refused: {self.posted(j) or 'see its output'}")
        return result

    def agreement(self, episodes: int, progress: bool, max_steps: int = 300):
        """The ``agree`` hook of ``sac.driver.fit`` for this process (see there); on process 0 with
        ``progress`` it also shows how long the job's compilation took and drives the job's progress bar, with
        a rate and a time left from training time only (``sac.driver.eta_text``, episodes of ``max_steps``)."""
        return Agreement(self, episodes, progress and self.index == 0, max_steps)


class Agreement:
    """What the processes agree on before every chunk: train on, stop, or done (``fit``'s ``agree``)."""

    def __init__(self, job: Job, episodes: int, progress: bool, max_steps: int = 300):
        self.job, self.episodes, self.progress, self.max_steps = job, episodes, progress, max_steps
        # Every process compiles before its first agreement, so the first one is where the job's compilation
        # ends: its time is shown there, as one process's compilation is.
        self.compiling_since = None
        if progress:
            print("compiling the training chunk...", end=" ", flush=True)
            self.compiling_since = time.perf_counter()
        self.bar = None
        self.start = None  # (time, env steps) at the first agreement: training time starts there
        self.diverged: list[int] = []  # processes whose loss went non-finite
        self.stopped_by: list[int] = []  # processes where a stop was asked for
        self.lost: ProcessLost | None = None  # a process that died or stopped answering

    def __call__(self, states, stop_requested: bool) -> str:
        """One round: this process's flags and counts out, everyone's in, the verdict back."""
        episode = np.asarray(states.episode)
        steps = int(np.asarray(states.total_steps).sum())
        failed = np.asarray(states.failed)
        left = steps_left(states, self.episodes, self.max_steps)
        row = [stop_requested, bool(failed.any()), not still_training(episode, failed, self.episodes).any(),
               int(np.minimum(episode, self.episodes).sum()), steps >> 20, steps & (2**20 - 1), left >> 20,
               left & (2**20 - 1)]
        try:
            rows = self.job.gather(row).astype(np.int64)
        except ProcessLost as lost:  # stop here too: this process checkpoints, then reports it
            self.lost = lost
            return "stop"
        total_steps = int((rows[:, 4] << 20).sum() + rows[:, 5].sum())
        if self.compiling_since is not None:
            print(f"{time.perf_counter() - self.compiling_since:.1f} s", flush=True)
            self.compiling_since = None
        if self.start is None:
            self.start = (time.perf_counter(), total_steps)
        if self.progress:
            self._show(rows, total_steps, int((rows[:, 6] << 20).sum() + rows[:, 7].sum()))
        self.diverged = np.flatnonzero(rows[:, 1]).tolist()
        self.stopped_by = np.flatnonzero(rows[:, 0]).tolist()
        if self.diverged or self.stopped_by:
            return "stop"
        return "done" if rows[:, 2].all() else "train"

    def rate(self, total_steps: int) -> float:
        """Env steps per second of the whole job since the first agreement (training time, as summary.json's)."""
        seconds = time.perf_counter() - self.start[0]
        return (total_steps - self.start[1]) / max(seconds, 1e-9)

    def _show(self, rows, total_steps: int, left: int) -> None:
        """The job's bar: episodes over every process, the rate over every process, the time left at most."""
        from tqdm.auto import tqdm

        done = int(rows[:, 3].sum())
        if self.bar is None:
            total = self.episodes * sum(len(r) for r in self.job.runs)
            self.bar = tqdm(total=total, initial=done, unit="ep", desc=f"training ({self.job.count} processes)",
                            dynamic_ncols=True, bar_format=BAR_FORMAT)
        self.bar.update(done - self.bar.n)
        rate = self.rate(total_steps)
        eta = eta_text(left, rate) if total_steps > self.start[1] else ""
        self.bar.set_postfix_str(f"{rate:,.0f} env steps/s" + (f", {eta}" if eta else ""))

    def close(self) -> None:
        """Close the bar."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def stop_reason(self) -> str:
        """Why the job stopped, in words (for the processes that did not cause it)."""
        if self.diverged:
            return "a non-finite loss in " + ", ".join(self.job.describe(j) for j in self.diverged)
        return "a stop asked for in " + ", ".join(f"process {j}" for j in self.stopped_by)


def initialize(cfg: ExperimentConfig) -> Job:
    """Join the jax.distributed job the command line describes (before anything starts a JAX backend):
    CPU collectives over gloo, JAX's heartbeat as a backstop, this process's heartbeat started."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    kwargs = {}
    if cfg.coordinator:
        kwargs = dict(coordinator_address=cfg.coordinator, num_processes=cfg.num_processes,
                      process_id=cfg.process_id)
    try:
        jax.distributed.initialize(**kwargs, heartbeat_timeout_seconds=JAX_HEARTBEAT_SECONDS)
    except (RuntimeError, ValueError, TypeError) as err:
        how = "--coordinator " + cfg.coordinator if cfg.coordinator else "--distributed"
        raise RunDirError(f"{how}: jax.distributed.initialize failed ({' '.join(str(err).split())[:300]})") from None
    job = Job(index=jax.process_index(), count=jax.process_count())
    if job.count > 1:
        job.start_heartbeat()
    return job


def shutdown(job: Job) -> None:
    """Leave the job in step with the others (JAX's shutdown barrier), so process 0 and its coordination
    service go last."""
    job.stop_heartbeat()
    if jax.distributed.is_initialized():
        jax.distributed.shutdown()


def abandon(job: Job, message: str, code: int) -> None:
    """End this process now, skipping the shutdown barrier that the others, stopped or gone, will not reach;
    ``message`` is left for them (``Job.post``)."""
    job.post(message)
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    os._exit(code)


# -- the run directory's merged files ----------------------------------------------------------------------


def merge_metrics(run_dir: Path, processes: int, labels) -> None:
    """The run's metrics.csv from the processes' metrics files, in runs-axis order."""
    rows = []
    for k in range(processes):
        path = Path(run_dir) / metrics_file(k, processes)
        if path.exists():
            rows += read_metrics_csv(path)
    order = {label: i for i, label in enumerate(labels)}
    rows.sort(key=lambda r: (order.get((r["reward"], r["seed"]), len(order)), r["episode"]))
    if rows:
        write_metrics_csv(Path(run_dir) / METRICS_FILE, rows_table(rows))


def summarise(out: Path, processes: int, labels) -> dict:
    """summary.json over every process's status: env steps, training wall time (compilation excluded), the rate."""
    statuses = [read_status(out, k, processes) or {} for k in range(processes)]
    steps = sum(int(s.get("env_steps", 0)) for s in statuses)
    wall = max((float(s.get("wall_seconds", 0.0)) for s in statuses), default=0.0)  # side by side
    session_steps = sum(int(s.get("session_env_steps", 0)) for s in statuses)
    session_wall = max((float(s.get("session_wall_seconds", 0.0)) for s in statuses), default=0.0)
    return write_summary(out, summary_record(
        labels, [e for s in statuses for e in s.get("episodes", [])], steps, wall,
        [float(s.get("compile_seconds", 0.0)) for s in statuses], processes, session_steps, session_wall,
        merge_commits(*(s.get("commits", []) for s in statuses))))


def superseded(run_dir: Path, processes: int) -> list[Path]:
    """Files of another process layout than ``processes`` (checkpoints, their metrics, status files): the
    runs they hold are in this layout's checkpoints once every process of it has written one."""
    run_dir = Path(run_dir)
    mine = {checkpoint_file(k, processes) for k in range(processes)}
    found = []
    for path, metrics_path in checkpoint_sources(run_dir):
        if path.name not in mine:
            found.append(path)
            if metrics_path.name != METRICS_FILE and metrics_path.exists():
                found.append(metrics_path)
    mine_status = {status_file(k, processes) for k in range(processes)}
    found += [p for p in sorted(run_dir.glob(status_file("*", "*"))) if p.name not in mine_status]
    if processes > 1:  # one process keeps its plain metrics.csv; several merge into it
        found += [p for p in sorted(run_dir.glob(metrics_file("*", "*"))) if p not in found
                  and p.name not in {metrics_file(k, processes) for k in range(processes)}]
    return found


__all__ = ["Job", "Agreement", "ProcessLost", "JobRefused", "requested", "initialize", "shutdown", "abandon",
           "summarise_names", "merge_metrics", "summarise", "superseded", "BEAT_SECONDS", "STALE_SECONDS",
           "JAX_HEARTBEAT_SECONDS", "CLIENT_TESTED", "jax_version", "coordination_client"]
