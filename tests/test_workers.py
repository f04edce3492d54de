"""One process per core: worker-split equality, a killed or failing worker, resume, summaries, two hosts."""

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
from jaxnav.experiment.workers import parse_worker, resolve_workers, started_on_core

REPO = Path(__file__).resolve().parents[1]
SMOKE = ["--preset", "smoke", "--no-progress", "--run-group", "2"]
_ENV: dict[str, str] = {}


def train(*args: str, timeout: int = 600, wait: bool = True):
    """train.py in a subprocess that shares this module's compilation cache."""
    command = [sys.executable, str(REPO / "train.py"), *SMOKE, *args]
    env = dict(os.environ, **_ENV)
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


@pytest.fixture(scope="module")
def one_process(tmp_path_factory) -> Path:
    """The four smoke runs in one process (the reference for every split)."""
    _ENV.update(JAX_COMPILATION_CACHE_DIR=str(tmp_path_factory.mktemp("jax-cache")),
                JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    run = tmp_path_factory.mktemp("w") / "one"
    proc = train("--episodes", "6", "--workers", "1", "--out", str(run))
    assert proc.returncode == 0, proc.stderr
    return run


@pytest.fixture(scope="module")
def two_workers(one_process, tmp_path_factory) -> Path:
    """The same four runs on two worker processes."""
    run = tmp_path_factory.mktemp("w") / "two"
    proc = train("--episodes", "6", "--workers", "2", "--out", str(run))
    assert proc.returncode == 0, proc.stderr
    return run


def test_two_workers_match_one_process(one_process, two_workers):
    """metrics.csv of 2 workers (one group of 2 runs each) is byte-identical to one process's (4 runs in
    two groups of 2)."""
    assert (two_workers / "metrics.csv").read_bytes() == (one_process / "metrics.csv").read_bytes()
    assert sorted(p.name for p in two_workers.glob("checkpoint*.npz")) == ["checkpoint-w0of2.npz",
                                                                        "checkpoint-w1of2.npz"]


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
    assert two["runs"] == one["runs"] and two["episodes_done"] == [6] * 4


def test_eval_reads_worker_checkpoints(one_process, two_workers, tmp_path):
    """eval.py on a worker-trained run gives the results of the one-process run."""
    from jaxnav.experiment.pipeline import evaluate_run_dir

    a = evaluate_run_dir(one_process, out=tmp_path / "a")
    b = evaluate_run_dir(two_workers, out=tmp_path / "b")
    assert [r["final"] for r in a["runs"]] == [r["final"] for r in b["runs"]]


def test_a_killed_worker_stops_the_run_and_resume_finishes(two_workers, tmp_path):
    """kill -9 of one worker: one message naming it and its runs, exit 2, checkpoints kept; --resume completes
    with the metrics of the uninterrupted run."""
    run = tmp_path / "killed"
    parent = train("--episodes", "400", "--workers", "2", "--out", str(run), wait=False)
    status = run / "status-w1of2.json"
    deadline = time.time() + 300
    while time.time() < deadline and parent.poll() is None:
        if all((run / f"checkpoint-w{k}of2.npz").exists() for k in range(2)) and status.exists():
            break
        time.sleep(0.1)
    assert parent.poll() is None, "the run ended before a worker could be killed"
    worker = subprocess.run(["pgrep", "-f", "--", f"--out {run} --resume --no-progress --worker 1/2"], capture_output=True,
                            text=True).stdout.split()
    assert worker, "worker 1 not found"
    os.kill(int(worker[0]), signal.SIGKILL)
    out, err = parent.communicate(timeout=300)
    assert parent.returncode == 2, out + err
    line = err.strip().splitlines()
    assert len(line) == 1 and "worker 1 (runs RFWSR/seed0, RFWSRAC/seed0) died (signal SIGKILL)" in line[0]
    assert (run / "checkpoint-w0of2.npz").exists() and (run / "checkpoint-w1of2.npz").exists()
    proc = train("--out", str(run), "--resume", "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes_done"] == [400] * 4
    rows = (run / "metrics.csv").read_text().splitlines()[1:]
    assert len(rows) == 4 * 400 and rows[:6] == (two_workers / "metrics.csv").read_text().splitlines()[1:7]


def test_a_failing_worker_names_its_error(two_workers, tmp_path):
    """A worker that stops on an error (a corrupt checkpoint) ends the run with its message, exit 2."""
    run = copy_run(two_workers, tmp_path / "failing")
    (run / "checkpoint-w1of2.npz").write_bytes(b"broken")
    proc = train("--out", str(run), "--resume", "--workers", "2")
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "died (exit code 2)" in err[0] and "corrupt or truncated" in err[0], err
    assert (run / "checkpoint-w0of2.npz").exists()


def test_two_hosts_then_merge(two_workers, tmp_path):
    """Two processes playing two hosts (--worker 0/2, --worker 1/2) into one directory, then a merge."""
    run = tmp_path / "hosts"
    hosts = [train("--episodes", "6", "--out", str(run), "--worker", f"{k}/2", wait=False) for k in range(2)]
    for host in hosts:
        out, err = host.communicate(timeout=600)
        assert host.returncode == 0, out + err
    proc = train("--out", str(run), "--resume", "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    assert (run / "metrics.csv").read_bytes() == (two_workers / "metrics.csv").read_bytes()
    assert json.loads((run / "summary.json").read_text())["workers"] == 2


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


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs two usable cores and sched_setaffinity")
def test_one_core_workers_compute_what_a_one_core_process_computes(tmp_path):
    """--one-core-workers starts each worker on its core alone, so XLA compiles it for one core, as it
    does a process started on one core: their metrics.csv are byte-identical. Plain workers see every
    core at their start. No compilation cache is shared here: an executable built for every core must not
    stand in for a one-core build."""
    core = min(os.sched_getaffinity(0))
    one, two, plain = tmp_path / "one", tmp_path / "two", tmp_path / "plain"
    common = [sys.executable, str(REPO / "train.py"), *SMOKE, "--episodes", "4"]
    proc = subprocess.run(started_on_core(core, [*common[1:], "--workers", "1", "--out", str(one)]), cwd=REPO,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    for out, flags in ((two, ["--one-core-workers"]), (plain, [])):
        proc = subprocess.run([*common, "--workers", "2", *flags, "--out", str(out)], cwd=REPO, capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
    assert (two / "metrics.csv").read_bytes() == (one / "metrics.csv").read_bytes()
    cores = len(os.sched_getaffinity(0))
    for k in range(2):
        assert "XLA compiles for the 1 core the process saw" in (two / f"worker-w{k}of2.log").read_text()
        assert f"XLA compiles for the {cores} cores the process saw" in (plain / f"worker-w{k}of2.log").read_text()
    assert json.loads((two / "config.json").read_text())["one_core_workers"] is True


def test_one_core_workers_refuse_a_single_worker(tmp_path):
    """With one worker the runs would train in this process, which has seen every core: refused, nothing made."""
    proc = train("--episodes", "1", "--workers", "1", "--one-core-workers", "--out", str(tmp_path / "x"))
    assert proc.returncode == 2 and "--one-core-workers needs 2 or more workers" in proc.stderr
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
