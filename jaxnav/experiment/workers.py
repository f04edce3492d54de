"""One training process per core: the runs axis split over worker processes (and, the same way, over hosts).

Runs never interact, so a run directory's runs can be trained by several processes, each owning a
contiguous block of the runs axis (``runs.shard_indices``). Worker k of n is the ordinary command line
``jaxnav-train --out DIR --worker k/n``: it trains its block with single-threaded XLA and writes
``checkpoint-w<k>of<n>.npz``, ``metrics-w<k>of<n>.csv`` and a small ``status-w<k>of<n>.json``. With
``--workers n`` the parent starts the n workers with the standard library's ``subprocess``, each pinned to
its own core, shows one progress bar, forwards Ctrl-C (each worker finishes its chunk and checkpoints),
stops all of them when one dies, and at the end writes the run's ``metrics.csv`` and ``summary.json``.

Several hosts are the same mechanism without the parent: host k runs ``--worker k/n`` into a directory
of its own (or a shared one); copy the workers' files into one directory and ``--resume`` it with
``--workers n`` to merge (a finished run only writes its metrics and summary). Any process finds its runs
in whatever checkpoints the directory holds, so a run trained with one worker count resumes with another.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jaxnav.experiment.build import Experiment, build
from jaxnav.experiment.config import ExperimentConfig
from jaxnav.experiment.host import usable_cores
from jaxnav.experiment.locks import PARENT_LOCK_ENV, training_lock
from jaxnav.experiment.metrics import read_metrics_csv, rows_table, write_metrics_csv
from jaxnav.experiment.rundir import (METRICS_FILE, RunDirError, checkpoint_file, checkpoint_sources, metrics_file,
                                      prepare_run_dir, status_file, worker_log_file)
from jaxnav.experiment.runs import shard_indices
from jaxnav.experiment.summary import merge_commits, read_status, run_names, summary_record, write_summary

# What makes a worker's XLA single-threaded; results are identical to the multi-threaded default
# (tests/test_workers.py checks metrics.csv byte for byte), only the cores are shared differently.
SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
CORE_ENV = "JAXNAV_WORKER_CORE"


class WorkerFailed(RunDirError):
    """A worker process died; names it and its runs. Every worker's last checkpoint is kept."""


def resolve_workers(value, num_runs: int, group: int = 0) -> int:
    """``auto``: one worker per usable core on a CPU backend, one on an accelerator; never more workers
    than groups of runs (``run_group``; 0 = one group), since a worker trains whole groups: a run's float
    results depend on its group's size, and so never on the worker count."""
    if str(value) == "auto":
        n = len(usable_cores()) if jax.default_backend() == "cpu" else 1
    else:
        try:
            n = int(value)
        except ValueError:
            raise RunDirError(f"--workers must be a positive integer or auto, got {value!r}") from None
        if n < 1:
            raise RunDirError(f"--workers must be a positive integer or auto, got {value!r}")
    groups = num_runs // group if group else 1
    return max(1, min(n, groups))


def pin_to_assigned_core() -> None:
    """In a worker started by ``train_workers``: run every thread of the process on the core it was given.

    XLA compiles for the cores a process may use when its CPU client starts: with two it splits loop
    fusions into two parallel tasks (``outer_dimension_partitions`` in the compiled HLO, the only
    difference), and the float results differ. So a worker starts its client while it still sees every
    core, computing what one process on every core computes, and pins its threads after; the tasks then
    take turns on one core, 8-10% slower here than a worker pinned from its start
    (``--one-core-workers``; benchmarks/RESULTS.md, "Why workers fall short of the floor")."""
    core = os.environ.get(CORE_ENV)
    if core is None or not hasattr(os, "sched_setaffinity"):
        return
    seen = len(os.sched_getaffinity(0))
    jax.devices()  # start the client, and with it its threads, before pinning them
    print(f"jaxnav: worker on core {core}; XLA compiles for the {seen} core{'s' if seen > 1 else ''} the "
          f"process saw at its start", flush=True)
    for tid in _thread_ids():
        try:
            os.sched_setaffinity(tid, {int(core)})
        except OSError:  # a thread that exited meanwhile
            pass


def started_on_core(core: int, python_args: list[str]) -> list[str]:
    """A command line running ``python <python_args>`` (``-m module ...`` or ``script ...``) on ``core`` alone
    from its start, before anything imports jax (no ``preexec_fn``: forking a process that runs jax warns)."""
    if python_args[0] == "-m":
        run = f"runpy.run_module({python_args[1]!r}, run_name='__main__', alter_sys=True)"
        rest = python_args[2:]
    else:
        script = os.path.abspath(python_args[0])  # its folder replaces -c's '' on sys.path, as `python script`
        run = f"sys.path[0] = {os.path.dirname(script)!r}; runpy.run_path({script!r}, run_name='__main__')"
        rest = python_args[1:]
    if not hasattr(os, "sched_setaffinity"):  # no affinity to set here: the plain command
        return [sys.executable, *python_args]
    code = f"import os, runpy, sys; os.sched_setaffinity(0, {{{int(core)}}}); {run}"
    return [sys.executable, "-c", code, *rest]


def _thread_ids() -> list[int]:
    """The kernel ids of this process's threads (Linux), or the process alone where /proc has none."""
    try:
        return [int(t) for t in os.listdir(f"/proc/{os.getpid()}/task")]
    except OSError:
        return [0]


def parse_worker(value: str) -> tuple[int, int]:
    """``k/n`` -> (k, n) with 0 <= k < n."""
    try:
        k, n = (int(v) for v in str(value).split("/"))
    except ValueError:
        raise RunDirError(f"--worker must be k/n (worker k of n, counted from 0), got {value!r}") from None
    if not 0 <= k < n:
        raise RunDirError(f"--worker must be k/n with 0 <= k < n, got {value!r}")
    return k, n


def merge_metrics(run_dir: Path, workers: int, labels) -> None:
    """The run's metrics.csv from the workers' files, in runs-axis order."""
    rows = []
    for k in range(workers):
        path = run_dir / metrics_file(k, workers)
        if path.exists():
            rows += read_metrics_csv(path)
    order = {label: i for i, label in enumerate(labels)}
    rows.sort(key=lambda r: (order.get((r["reward"], r["seed"]), len(order)), r["episode"]))
    if not rows:
        return
    write_metrics_csv(run_dir / METRICS_FILE, rows_table(rows))


def train_workers(cfg: ExperimentConfig, workers: int) -> tuple[Path, dict]:
    """Train ``cfg``'s runs (settled: ``training.settle_config``) with ``workers`` processes, one per core;
    returns (run dir, summary)."""
    exp = build(cfg)  # validate everything before the directory exists
    out, cfg, _ = prepare_run_dir(cfg)
    with training_lock(out):  # for the workers too (PARENT_LOCK_ENV), until their files are merged
        return _train_workers_holding_lock(cfg, exp, out, workers)


def _train_workers_holding_lock(cfg: ExperimentConfig, exp: Experiment, out: Path, workers: int) -> tuple[Path, dict]:
    """Start the workers, show their progress, forward signals, then merge their files and write the summary."""
    labels = exp.spec.labels
    cores = usable_cores()
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + SINGLE_THREAD_XLA).strip()
    env[PARENT_LOCK_ENV] = str(out.resolve())
    procs, logs = [], []
    started = time.time()
    for k in range(workers):
        runs = run_names(labels[i] for i in shard_indices(len(labels), k, workers, cfg.run_group))
        (out / status_file(k, workers)).unlink(missing_ok=True)
        log = open(out / worker_log_file(k, workers), "a")
        logs.append(log)
        command = [sys.executable, "-m", "jaxnav", "train", "--out", str(out), "--resume", "--no-progress",
                   "--worker", f"{k}/{workers}"]
        core = cores[k % len(cores)]
        if cfg.one_core_workers:
            command = started_on_core(core, command[1:])
        procs.append((k, runs, subprocess.Popen(command, env=dict(env, **{CORE_ENV: str(core)}), stdout=log,
                                                 stderr=subprocess.STDOUT, start_new_session=True)))
    print(f"jaxnav: {len(labels)} runs on {workers} worker processes ("
          + "; ".join(f"worker {k}: {', '.join(runs)}" for k, runs, _ in procs) + f"), logs in {out}", flush=True)

    stopping = {"signal": None}

    def forward(signum, _frame):
        """Ctrl-C or SIGTERM: each worker finishes its chunk and checkpoints; a second one kills them."""
        if stopping["signal"] is not None:  # a second Ctrl-C: stop at once
            for _, _, p in procs:
                p.send_signal(signal.SIGKILL)
            return
        stopping["signal"] = signum
        print(f"\n{signal.Signals(signum).name}: each worker finishes its chunk and checkpoints (again to stop "
              f"at once)", flush=True)
        for _, _, p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)

    handlers = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.episodes * len(labels), unit="ep", desc="training", dynamic_ncols=True)
    failed = None
    try:
        while any(p.poll() is None for _, _, p in procs):
            time.sleep(1.0)
            if bar is not None:
                done = 0
                for k in range(workers):
                    st = read_status(out, k, workers)
                    if st:
                        done += int(np.minimum(st["episodes"], cfg.episodes).sum())
                bar.update(done - bar.n)
            for k, runs, p in procs:
                code = p.poll()
                if failed is None and code not in (None, 0, 130) and stopping["signal"] is None:
                    failed = (k, runs, code)
                    for _, _, other in procs:
                        if other.poll() is None:
                            other.send_signal(signal.SIGINT)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        if bar is not None:
            bar.close()
        for log in logs:
            log.close()
    merge_metrics(out, workers, labels)
    codes = {k: p.returncode for k, _, p in procs}
    if failed is not None:
        k, runs, code = failed
        how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
        tail = _log_tail(out / worker_log_file(k, workers)) if code > 0 else ""  # an exception's message
        raise WorkerFailed(f"worker {k} (runs {', '.join(runs)}) died ({how}){': ' + tail if tail else ''}; the "
                           f"other workers checkpointed and stopped, every last checkpoint is kept; continue with "
                           f"--out {out} --resume")
    if stopping["signal"] is not None or any(c == 130 for c in codes.values()):
        raise KeyboardInterrupt
    summary = summarise_workers(out, workers, labels)
    # Another layout's checkpoints are superseded only where every worker wrote its own in this call: a
    # worker whose runs were all finished writes none, and the old file is then the only copy of its runs.
    if all((out / checkpoint_file(k, workers)).is_file()
           and (out / checkpoint_file(k, workers)).stat().st_mtime >= started for k in range(workers)):
        for path, metrics_path in stale_checkpoints(out, workers):
            path.unlink(missing_ok=True)
            if metrics_path.name != METRICS_FILE:  # metrics.csv is the run's own, merged from the workers' above
                metrics_path.unlink(missing_ok=True)
    return out, summary


def _log_tail(path: Path) -> str:
    """The last non-empty line a worker printed (its error), on one line."""
    try:
        lines = [line.strip() for line in path.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return ""
    return lines[-1][:300] if lines else ""


def summarise_workers(out: Path, workers: int, labels) -> dict:
    """summary.json over every worker's status: env steps, training wall time (compilation excluded), the rate."""
    statuses = [read_status(out, k, workers) or {} for k in range(workers)]
    steps = sum(int(s.get("env_steps", 0)) for s in statuses)
    wall = max((float(s.get("wall_seconds", 0.0)) for s in statuses), default=0.0)  # workers run side by side
    session_steps = sum(int(s.get("session_env_steps", 0)) for s in statuses)
    session_wall = max((float(s.get("session_wall_seconds", 0.0)) for s in statuses), default=0.0)
    return write_summary(out, summary_record(
        labels, [e for s in statuses for e in s.get("episodes", [])], steps, wall,
        [float(s.get("compile_seconds", 0.0)) for s in statuses], workers, session_steps, session_wall,
        merge_commits(*(s.get("commits", []) for s in statuses))))


def stale_checkpoints(run_dir: Path, workers: int) -> list[tuple[Path, Path]]:
    """(checkpoint, metrics) pairs of another worker layout than ``workers`` (superseded once every worker
    has checkpointed)."""
    mine = {checkpoint_file(k, workers) for k in range(workers)}
    return [pair for pair in checkpoint_sources(run_dir) if pair[0].name not in mine]


__all__ = ["train_workers", "resolve_workers", "parse_worker", "pin_to_assigned_core", "started_on_core",
           "merge_metrics", "summarise_workers", "stale_checkpoints", "WorkerFailed", "SINGLE_THREAD_XLA", "CORE_ENV"]
