"""One host's cores as one jax.distributed job: ``--workers N`` starts N processes on this machine.

Runs never interact, so a run directory's runs can be trained by several processes, each owning a
contiguous block of whole run groups (``runs.shard_indices``). ``--workers N`` makes them the N processes
of one local jax.distributed job (``jaxnav.experiment.distributed``; coordinator on 127.0.0.1, a free
port), the very job several hosts run: each is ``python -m jaxnav train --out DIR --resume --coordinator
127.0.0.1:PORT --num-processes N --process-id K`` with single-threaded XLA and its own core. Process 0 shows
the job's progress here; the others write ``worker-w<k>of<n>.log``. This parent holds the directory's lock
for them, forwards Ctrl-C (every process finishes its chunk and checkpoints), and evaluates at the end.
Any process finds its runs in whatever checkpoints the directory holds, so a run trained with one process
count resumes with another.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax

from jaxnav.experiment.build import build
from jaxnav.experiment.config import ExperimentConfig
from jaxnav.experiment.distributed import summarise_names
from jaxnav.experiment.host import usable_cores
from jaxnav.experiment.locks import PARENT_LOCK_ENV, training_lock
from jaxnav.experiment.rundir import (SUMMARY_FILE, RunDirError, check_disk, checkpoint_sources, default_out,
                                      prepare_run_dir, worker_log_file)
from jaxnav.experiment.runs import shard_indices
from jaxnav.experiment.summary import run_names

# What makes a worker's XLA single-threaded; results are identical to the multi-threaded default
# (tests/test_workers.py checks metrics.csv byte for byte), only the cores are shared differently.
SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
CORE_ENV = "JAXNAV_WORKER_CORE"


class WorkerFailed(RunDirError):
    """A process of the local job failed; names it and its runs (empty where process 0 already said why on
    this terminal). Every last checkpoint is kept."""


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


def free_port() -> int:
    """A TCP port on the loopback that nothing listens on now (for the local job's coordinator)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def train_workers(cfg: ExperimentConfig, workers: int) -> tuple[Path, dict]:
    """Train ``cfg``'s runs (settled: ``training.settle_config``) as a local jax.distributed job of ``workers``
    processes, one per core; returns (run dir, summary)."""
    exp = build(cfg, demos=False)  # validate everything before the directory exists (each process plans its own)
    check_disk(default_out(cfg), exp.trainer.estimate_bytes())
    out, cfg, _ = prepare_run_dir(cfg)
    with training_lock(out):  # for the job's processes too (PARENT_LOCK_ENV)
        return _train_workers_holding_lock(cfg, out, workers)


def _train_workers_holding_lock(cfg: ExperimentConfig, out: Path, workers: int) -> tuple[Path, dict]:
    """Start the job's processes, forward signals, and report how they ended."""
    labels = [(r, int(s)) for r in cfg.rewards for s in cfg.seeds]
    cores = usable_cores()
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + SINGLE_THREAD_XLA).strip()
    env[PARENT_LOCK_ENV] = str(out.resolve())
    port = free_port()
    if cfg.resume and not checkpoint_sources(out):
        print(f"jaxnav: {out} has no checkpoint yet (it was stopped before its first one); training from the "
              f"start", flush=True)
    procs, logs = [], []
    for k in range(workers):
        runs = run_names(labels[i] for i in shard_indices(len(labels), k, workers, cfg.run_group))
        command = [sys.executable, "-m", "jaxnav", "train", "--out", str(out), "--resume", "--no-evaluate",
                   "--progress" if cfg.progress and k == 0 else "--no-progress", "--coordinator",
                   f"127.0.0.1:{port}", "--num-processes", str(workers), "--process-id", str(k)]
        core = cores[k % len(cores)]
        if cfg.one_core_workers:
            command = started_on_core(core, command[1:])
        # Process 0 speaks here (its bar, its messages: the job's); the others into their logs.
        log = None if k == 0 else open(out / worker_log_file(k, workers), "a")
        logs += [log] if log else []
        procs.append((k, runs, subprocess.Popen(command, env=dict(env, **{CORE_ENV: str(core)}), stdout=log,
                                                 stderr=subprocess.STDOUT if log else None, start_new_session=True)))
    print(f"jaxnav: {len(labels)} runs on {workers} processes of one jax.distributed job (127.0.0.1:{port}; "
          + "; ".join(f"process {k}: {summarise_names(runs)}" for k, runs, _ in procs)
          + f"), {'the log of process 1' if workers == 2 else f'the logs of processes 1 to {workers - 1}'} in {out}",
          flush=True)
    stopping = {"signal": None}

    def forward(signum, _frame):
        """Ctrl-C or SIGTERM: every process finishes its chunk and checkpoints; a second one kills them."""
        if stopping["signal"] is not None:
            for _, _, p in procs:
                p.send_signal(signal.SIGKILL)
            return
        stopping["signal"] = signum
        for _, _, p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)

    handlers = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while any(p.poll() is None for _, _, p in procs):
            time.sleep(0.2)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        for log in logs:
            log.close()
    codes = {k: p.returncode for k, _, p in procs}
    if codes[0] == 0 and all(c == 0 for c in codes.values()):
        return out, json.loads((out / SUMMARY_FILE).read_text())
    if codes[0] in (2, 75):  # process 0 said why (a lost process, a refusal, a diverged loss) on this stderr
        raise WorkerFailed("") from None
    if stopping["signal"] is not None or codes[0] == 130:
        raise KeyboardInterrupt
    # A process ended without a word of process 0's: process 0 itself (killed; JAX then ends the others
    # too), or another once the job was done.
    k = 0 if codes[0] != 0 else next(j for j, c in codes.items() if c != 0)
    code = codes[k]
    how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
    then = (", and with it the job's coordinator, so JAX ended the others" if k == 0 else " after the job had agreed "
            "on its end")
    raise WorkerFailed(f"process {k} of {workers} (runs {summarise_names(procs[k][1])}) died ({how}){then}; every "
                       f"last checkpoint is kept; continue with --out {out} --resume")


__all__ = ["train_workers", "resolve_workers", "pin_to_assigned_core", "started_on_core", "free_port", "WorkerFailed",
           "SINGLE_THREAD_XLA", "CORE_ENV"]
