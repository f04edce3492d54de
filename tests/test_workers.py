"""One process per core: worker-split equality, a killed or failing worker, resume, summaries, two hosts.

The tests that start train.py are marked integration. Their processes share the test session's compilation
cache (tests/conftest.py), except the one-core test's, which must compile for themselves; the runs that
several tests read are trained once per module (``one_process``, ``two_workers``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from jaxnav.experiment.rundir import RunDirError
from jaxnav.experiment.runs import shard_indices
from jaxnav.experiment.workers import SINGLE_THREAD_XLA, parse_worker, resolve_workers, started_on_core

REPO = Path(__file__).resolve().parents[1]
SMOKE = ["--preset", "smoke", "--no-progress", "--no-evaluate", "--run-group", "2"]
# Episodes of the shared runs. A smoke chunk is one episode and a checkpoint, so a run this long is still
# training well after its first checkpoint, when a test stops one of its workers.
EPISODES = 20
_ENV: dict[str, str] = {}
integration = pytest.mark.integration


@pytest.fixture(scope="module", autouse=True)
def _shared_cache(jax_cache_env):
    """``train`` starts its processes with the test session's compilation cache."""
    _ENV.update(jax_cache_env)


def train(*args: str, timeout: int = 600, wait: bool = True, xla_flags: str = ""):
    """train.py in a subprocess that shares the test session's compilation cache (``xla_flags`` added to XLA_FLAGS)."""
    command = [sys.executable, str(REPO / "train.py"), *SMOKE, *args]
    env = dict(os.environ, **_ENV)
    if xla_flags:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + xla_flags).strip()
    if not wait:
        return subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


def copy_run(source: Path, dest: Path) -> Path:
    """A copy of a run directory's files (not tb/)."""
    dest.mkdir()
    for p in source.iterdir():
        if p.is_file():
            (dest / p.name).write_bytes(p.read_bytes())
    return dest


def children(pid: int) -> list[int]:
    """The PIDs of the processes whose parent is ``pid`` (field 4 of /proc/PID/stat)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])  # the name in parentheses may hold spaces
        except (OSError, IndexError, ValueError):  # a process that ended meanwhile
            continue
        if ppid == pid:
            found.append(int(stat.parent.name))
    return found


def worker_pid(parent: subprocess.Popen, worker: str) -> int | None:
    """The PID of the child of ``parent`` started with ``--worker WORKER`` (read from its /proc cmdline)."""
    for pid in children(parent.pid):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(a == b"--worker" and v == worker.encode() for a, v in zip(argv, argv[1:])):
            return pid
    return None


def stopped(pid: int) -> bool:
    """SIGSTOP ``pid``; True once /proc shows it stopped, False if it had ended first."""
    try:
        os.kill(pid, signal.SIGSTOP)
        while (state := Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) not in "TtZX":
            time.sleep(0.01)
    except (ProcessLookupError, FileNotFoundError):  # ended and already reaped by its parent
        return False
    return state in "Tt"


@pytest.fixture(scope="module")
def one_process(tmp_path_factory) -> Path:
    """The four smoke runs in one process (the reference for every split)."""
    run = tmp_path_factory.mktemp("w") / "one"
    proc = train("--episodes", str(EPISODES), "--workers", "1", "--out", str(run))
    assert proc.returncode == 0, proc.stderr
    return run


@pytest.fixture(scope="module")
def two_workers(one_process, tmp_path_factory) -> Path:
    """The same four runs on two worker processes."""
    run = tmp_path_factory.mktemp("w") / "two"
    proc = train("--episodes", str(EPISODES), "--workers", "2", "--out", str(run))
    assert proc.returncode == 0, proc.stderr
    return run


@integration
def test_two_workers_match_one_process(one_process, two_workers):
    """metrics.csv of 2 workers (one group of 2 runs each) is byte-identical to one process's (4 runs in
    two groups of 2)."""
    assert (two_workers / "metrics.csv").read_bytes() == (one_process / "metrics.csv").read_bytes()
    assert sorted(p.name for p in two_workers.glob("checkpoint*.npz")) == ["checkpoint-w0of2.npz",
                                                                        "checkpoint-w1of2.npz"]


@integration
def test_summary_counts_every_worker_without_compilation(one_process, two_workers):
    """summary.json: env steps over all workers, training wall time with compilation recorded apart."""
    one = json.loads((one_process / "summary.json").read_text())
    two = json.loads((two_workers / "summary.json").read_text())
    assert two["workers"] == 2 and one["workers"] == 1
    assert two["env_steps"] == one["env_steps"] > 0
    assert len(two["compile_seconds"]) == 2 and min(two["compile_seconds"]) > 0
    assert one["compile_seconds"] > 0
    for s in (one, two):
        assert s["env_steps_per_second"] == pytest.approx(s["env_steps"] / s["wall_seconds"])
    assert two["runs"] == one["runs"] and two["episodes_done"] == [EPISODES] * 4


@integration
@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="needs sched_getaffinity")
def test_plain_workers_compile_for_every_core(two_workers):
    """Workers started without --one-core-workers see every usable core at their start (their logs say so)."""
    cores = len(os.sched_getaffinity(0))
    seen = f"XLA compiles for the {cores} core{'s' if cores > 1 else ''} the process saw"
    for k in range(2):
        assert seen in (two_workers / f"worker-w{k}of2.log").read_text()


@integration
def test_eval_reads_worker_checkpoints(one_process, two_workers, tmp_path):
    """eval.py on a worker-trained run gives the results of the one-process run."""
    from jaxnav.experiment.pipeline import evaluate_run_dir

    a = evaluate_run_dir(one_process, out=tmp_path / "a")
    b = evaluate_run_dir(two_workers, out=tmp_path / "b")
    assert [r["final"] for r in a["runs"]] == [r["final"] for r in b["runs"]]


@integration
@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="finds the worker's PID in /proc")
def test_a_killed_worker_stops_the_run_and_resume_finishes(two_workers, tmp_path):
    """kill -9 of one worker: one message naming it and its runs, exit 2, checkpoints kept; --resume completes
    with the metrics of the uninterrupted run."""
    run = tmp_path / "killed"
    parent = train("--episodes", str(EPISODES), "--workers", "2", "--out", str(run), wait=False)
    deadline, worker = time.time() + 300, None
    while time.time() < deadline and parent.poll() is None and worker is None:
        if (run / "checkpoint-w1of2.npz").exists() and (run / "status-w1of2.json").exists():
            worker = worker_pid(parent, "1/2")
        time.sleep(0.02)
    assert parent.poll() is None, "the run ended before a worker could be killed"
    assert worker is not None, "worker 1 not found among the children of train.py"
    # Held from its first checkpoint until the kill, so the kill finds it training whatever the load.
    assert stopped(worker), f"worker 1 finished its {EPISODES} episodes before it could be stopped"
    while not (run / "checkpoint-w0of2.npz").exists() and parent.poll() is None:
        time.sleep(0.02)
    os.kill(worker, signal.SIGKILL)
    out, err = parent.communicate(timeout=300)
    assert parent.returncode == 2, out + err
    line = err.strip().splitlines()
    assert len(line) == 1 and "worker 1 (runs RFWSR/seed0, RFWSRAC/seed0) died (signal SIGKILL)" in line[0]
    assert (run / "checkpoint-w0of2.npz").exists() and (run / "checkpoint-w1of2.npz").exists()
    assert json.loads((run / "status-w1of2.json").read_text())["episodes"] != [EPISODES] * 2  # stopped midway
    proc = train("--out", str(run), "--resume", "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((run / "summary.json").read_text())["episodes_done"] == [EPISODES] * 4
    assert (run / "metrics.csv").read_bytes() == (two_workers / "metrics.csv").read_bytes()


@integration
def test_a_failing_worker_names_its_error(two_workers, tmp_path):
    """A worker that stops on an error (a corrupt checkpoint) ends the run with its message, exit 2."""
    run = copy_run(two_workers, tmp_path / "failing")
    (run / "checkpoint-w1of2.npz").write_bytes(b"broken")
    proc = train("--out", str(run), "--resume", "--workers", "2")
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "died (exit code 2)" in err[0] and "corrupt or truncated" in err[0], err
    assert (run / "checkpoint-w0of2.npz").exists()


@integration
def test_two_hosts_then_merge(two_workers, tmp_path):
    """Two processes playing two hosts (--worker 0/2, --worker 1/2) into one directory, then a merge.

    The hosts run with the XLA flags that --workers gives its workers, so they load what two_workers
    compiled; those flags change no bits (two_workers matches one_process, which runs without them)."""
    run = tmp_path / "hosts"
    hosts = [train("--episodes", str(EPISODES), "--out", str(run), "--worker", f"{k}/2", wait=False,
                   xla_flags=SINGLE_THREAD_XLA) for k in range(2)]
    for host in hosts:
        out, err = host.communicate(timeout=600)
        assert host.returncode == 0, out + err
    proc = train("--out", str(run), "--resume", "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    assert (run / "metrics.csv").read_bytes() == (two_workers / "metrics.csv").read_bytes()
    assert json.loads((run / "summary.json").read_text())["workers"] == 2


@integration
def test_resume_with_another_worker_count(two_workers, tmp_path):
    """A run checkpointed by 2 workers resumes in one process (its runs are found in the workers' files)."""
    run = copy_run(two_workers, tmp_path / "recount")
    proc = train("--out", str(run), "--resume", "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    assert "nothing to train" in proc.stdout
    assert (run / "metrics.csv").read_bytes() == (two_workers / "metrics.csv").read_bytes()


def test_worker_counts_and_shares():
    """auto and explicit counts keep two runs per worker at least; shares are contiguous and balanced."""
    assert resolve_workers("3", 10, 2) == 3 and resolve_workers("8", 10, 2) == 5 and resolve_workers("2", 3) == 1
    assert resolve_workers("auto", 1) == 1 and resolve_workers("4", 10, 5) == 2
    with pytest.raises(RunDirError, match="positive integer or auto"):
        resolve_workers("0", 4)
    assert [list(shard_indices(10, k, 2, 5)) for k in range(2)] == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]
    assert [list(shard_indices(6, k, 2, 2)) for k in range(2)] == [[0, 1, 2, 3], [4, 5]]  # whole groups
    assert parse_worker("1/2") == (1, 2)
    with pytest.raises(RunDirError, match="0 <= k < n"):
        parse_worker("2/2")


@integration
@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs two usable cores and sched_setaffinity")
def test_one_core_workers_compute_what_a_one_core_process_computes(tmp_path):
    """--one-core-workers starts each worker on its core alone, so XLA compiles it for one core, as it
    does a process started on one core: their metrics.csv are byte-identical. No compilation cache is
    shared here: an executable built for every core must not stand in for a one-core build. The two
    trainings run side by side (three one-core processes), which changes no bits."""
    core = min(os.sched_getaffinity(0))
    one, two = tmp_path / "one", tmp_path / "two"
    common = [sys.executable, str(REPO / "train.py"), *SMOKE, "--episodes", "4"]
    alone = subprocess.Popen(started_on_core(core, [*common[1:], "--workers", "1", "--out", str(one)]), cwd=REPO,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc = subprocess.run([*common, "--workers", "2", "--one-core-workers", "--out", str(two)], cwd=REPO,
                          capture_output=True, text=True, timeout=600)
    _, err = alone.communicate(timeout=600)
    assert alone.returncode == 0, err
    assert proc.returncode == 0, proc.stderr
    assert (two / "metrics.csv").read_bytes() == (one / "metrics.csv").read_bytes()
    for k in range(2):
        assert "XLA compiles for the 1 core the process saw" in (two / f"worker-w{k}of2.log").read_text()
    assert json.loads((two / "config.json").read_text())["one_core_workers"] is True


def test_one_core_workers_refuse_a_single_worker(tmp_path, capsys):
    """With one worker the runs would train in this process, which has seen every core: refused, nothing made."""
    from jaxnav.experiment import cli

    code = cli.train_main([*SMOKE, "--episodes", "1", "--workers", "1", "--one-core-workers",
                           "--out", str(tmp_path / "x")])
    assert code == 2 and "--one-core-workers needs 2 or more workers" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_training_lock_admits_one_trainer_or_one_worker_layout(tmp_path, monkeypatch):
    """A run directory is trained by one process, or by the workers of one layout, never by both: a second
    process, a worker beside a process, the same worker twice and a worker of another layout are refused;
    the workers that --workers starts run under their parent's lock."""
    from jaxnav.experiment.locks import PARENT_LOCK_ENV, RunDirBusy, training_elsewhere, training_lock

    def refused(worker=(0, 1)):
        with pytest.raises(RunDirBusy):
            with training_lock(tmp_path, worker):
                pass

    monkeypatch.delenv(PARENT_LOCK_ENV, raising=False)
    with training_lock(tmp_path):
        assert training_elsewhere(tmp_path)
        refused()
        refused((0, 2))
    assert not training_elsewhere(tmp_path)
    with training_lock(tmp_path, (0, 2)):
        with training_lock(tmp_path, (1, 2)):
            refused((1, 2))
        refused((0, 2))
        refused((0, 3))
        refused()
    monkeypatch.setenv(PARENT_LOCK_ENV, str(tmp_path.resolve()))
    with training_lock(tmp_path):  # the parent of --workers
        with training_lock(tmp_path, (0, 2)), training_lock(tmp_path, (1, 2)):
            refused((0, 3))
    assert not training_elsewhere(tmp_path)
