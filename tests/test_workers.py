"""Several processes, one jax.distributed job: --workers and processes started by hand (--coordinator), equal
to one process byte for byte; stopped, killed or failing processes; resume with any count; summaries.

The tests that start train.py are marked integration. Their processes share the test session's compilation
cache (tests/conftest.py), except the one-core test's, which must compile for themselves. JAX writes that
cache from process 0 only, and process 1 (its device numbered apart) never finds its program there, so every
two-process job compiles process 1's chunk: the tests start as few jobs as they can. The runs that several
tests read are trained once per module: ``one_process`` in this process, ``two_workers`` a --workers job that
is stopped midway and resumed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from jaxnav.experiment import cli
from jaxnav.experiment.distributed import AFTER_ERROR_SECONDS
from jaxnav.experiment.rundir import RunDirError
from jaxnav.experiment.runs import shard_indices
from jaxnav.experiment.workers import SINGLE_THREAD_XLA, free_port, resolve_workers, started_on_core
from tests.shared_files import run_main

REPO = Path(__file__).resolve().parents[1]
SMOKE = ["--preset", "smoke", "--no-progress", "--no-evaluate", "--run-group", "2"]
# Episodes of the shared runs (the job tests retrain them). A smoke chunk is at most one episode and every
# episode a checkpoint, so a run this long still has several episodes to go after its first checkpoint,
# when a test holds its processes (SIGSTOP) to stop or kill them there.
EPISODES = 6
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


def job(run: Path, *args: str, port: int | None = None) -> list[subprocess.Popen]:
    """Two train.py processes started by hand as one jax.distributed job (--coordinator on the loopback), with
    the XLA flags --workers gives its processes, so they load what ``two_workers`` compiled (those flags change
    no bits: ``two_workers`` matches ``one_process``, which runs without them)."""
    port = port or free_port()
    return [train("--out", str(run), "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                  "--process-id", str(k), *args, wait=False, xla_flags=SINGLE_THREAD_XLA) for k in range(2)]


def finish(procs: list[subprocess.Popen], timeout: int = 600) -> list[tuple[int, str, str]]:
    """(exit code, stdout, stderr) of each process, once it ends."""
    ended = []
    for p in procs:
        out, err = p.communicate(timeout=timeout)
        ended.append((p.returncode, out, err))
    return ended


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
    """The four smoke runs in one process, this one (the reference for every split)."""
    run = tmp_path_factory.mktemp("w") / "one"
    proc = run_main(cli.train_main, *SMOKE, "--episodes", str(EPISODES), "--workers", "1", "--out", str(run))
    assert proc.returncode == 0, proc.stderr
    return run


def signal_pending(pid: int, signum: int) -> bool:
    """Whether ``signum`` waits, undelivered, for process ``pid`` (its /proc status masks)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    masks = [int(line.split()[1], 16) for line in status.splitlines() if line.startswith(("SigPnd:", "ShdPnd:"))]
    return any(mask & (1 << (signum - 1)) for mask in masks)


@pytest.fixture(scope="module")
def two_workers(one_process, tmp_path_factory) -> Path:
    """The same four runs on two worker processes (--workers 2: a local jax.distributed job), stopped by Ctrl-C
    (SIGINT to the parent, which hands it to its processes) once both have checkpointed, then finished by the
    same command with --resume. Beside the run: ``two.out``, the parent's output of the resume (process 0
    speaks there), and ``stop.json``, how the stop ended."""
    run = tmp_path_factory.mktemp("w") / "two"
    parent = train("--episodes", str(EPISODES), "--workers", "2", "--out", str(run), wait=False)
    deadline = time.time() + 300
    while not all((run / f"checkpoint-w{k}of2.npz").exists() for k in range(2)) and time.time() < deadline:
        assert parent.poll() is None, parent.communicate()
        time.sleep(0.02)
    # Held from their first checkpoints until the parent has handed them the signal, so it finds them training
    # whatever the load.
    workers = children(parent.pid)
    held = len(workers) == 2 and all([stopped(pid) for pid in workers])
    parent.send_signal(signal.SIGINT)
    deadline = time.time() + 60
    while not all(signal_pending(pid, signal.SIGINT) for pid in workers) and time.time() < deadline:
        time.sleep(0.01)
    for pid in workers:
        os.kill(pid, signal.SIGCONT)
    out, err = parent.communicate(timeout=600)
    assert held, f"a process finished its {EPISODES} episodes before it could be stopped"
    (run.parent / "stop.json").write_text(json.dumps({
        "code": parent.returncode, "stdout": out, "stderr": err,
        "episodes": [json.loads((run / f"status-w{k}of2.json").read_text())["episodes"] for k in range(2)]}))
    proc = train("--out", str(run), "--resume", "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    (run.parent / "two.out").write_text(proc.stdout)
    return run


@integration
def test_two_workers_match_one_process(one_process, two_workers):
    """metrics.csv of 2 workers (one group of 2 runs each), stopped midway and resumed, is byte-identical to
    one process's (4 runs in two groups of 2)."""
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
    """Workers started without --one-core-workers see every usable core at their start (process 0 says so on
    the terminal, process 1 in its log)."""
    cores = len(os.sched_getaffinity(0))
    seen = f"XLA compiles for the {cores} core{'s' if cores > 1 else ''} the process saw"
    assert seen in (two_workers.parent / "two.out").read_text()
    assert seen in (two_workers / "worker-w1of2.log").read_text()


@integration
def test_eval_reads_worker_checkpoints(one_process, two_workers, tmp_path):
    """eval.py on a worker-trained run gives the results of the one-process run."""
    from jaxnav.experiment.pipeline import evaluate_run_dir

    a = evaluate_run_dir(one_process, out=tmp_path / "a", figures=False)
    b = evaluate_run_dir(two_workers, out=tmp_path / "b", figures=False)
    assert [r["final"] for r in a["runs"]] == [r["final"] for r in b["runs"]]


@integration
def test_ctrl_c_stops_every_worker_at_a_checkpoint_and_resume_finishes(two_workers):
    """Ctrl-C to --workers 2: each process checkpoints midway and the command exits 130 with the --resume
    command; the resume ends with the job's final line, read from summary.json."""
    stop = json.loads((two_workers.parent / "stop.json").read_text())
    assert stop["code"] == 130, stop["stderr"]
    assert all(episodes != [EPISODES] * 2 for episodes in stop["episodes"]), stop["episodes"]  # stopped midway
    assert f"--out {two_workers} --resume" in stop["stderr"]
    summary = json.loads((two_workers / "summary.json").read_text())
    latest = summary["this_session"]
    done = [line for line in (two_workers.parent / "two.out").read_text().splitlines() if line.startswith("done:")]
    assert done == [f"done: {two_workers} ({latest['env_steps']:,} env steps in {latest['wall_seconds']:,.1f} s on 2 "
                    f"processes, {latest['env_steps_per_second']:,.1f} steps/s)"]


@integration
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="holds the process with SIGSTOP, seen in /proc")
def test_a_killed_process_stops_the_job_and_resume_finishes(one_process, two_workers, tmp_path):
    """Two processes started by hand (--coordinator 127.0.0.1:PORT --num-processes 2 --process-id 0|1) train one
    directory, and no file needs moving. kill -9 of process 1: process 0 checkpoints and exits 2 within the
    documented time, with one line naming process 1 and its runs; every checkpoint is kept; --resume in one
    process (a resume may take any process count) finishes the job's runs from their parts and ends with
    the metrics of one process."""
    run = tmp_path / "killed"
    procs = job(run, "--episodes", str(EPISODES))
    deadline = time.time() + 300
    while not (run / "checkpoint-w1of2.npz").exists() and time.time() < deadline:
        assert all(p.poll() is None for p in procs), finish(procs)
        time.sleep(0.02)
    # Held from its first checkpoint until the kill, so the kill finds it training whatever the load.
    assert stopped(procs[1].pid), f"process 1 finished its {EPISODES} episodes before it could be stopped"
    os.kill(procs[1].pid, signal.SIGKILL)
    killed = time.monotonic()
    code, _, err = finish(procs[:1])[0]
    took = time.monotonic() - killed
    procs[1].communicate(timeout=60)
    assert code == 2, err
    line = err.strip().splitlines()
    assert len(line) == 1 and "process 1 of 2 (runs RFWSR/seed0, RFWSRAC/seed0) died" in line[0], err
    assert took < AFTER_ERROR_SECONDS + 15, took  # docs/cluster.md: a killed process is named in about 5 s
    assert (run / "checkpoint-w0of2.npz").exists() and (run / "checkpoint-w1of2.npz").exists()
    (run / "checkpoint-w1of2.npz.k1ll3d.tmp").write_bytes(b"half")  # what a kill during a checkpoint leaves
    proc = run_main(cli.train_main, *SMOKE, "--out", str(run), "--resume", "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    assert not (run / "checkpoint-w1of2.npz.k1ll3d.tmp").exists()
    assert "removed what a killed process left half-written: checkpoint-w1of2.npz.k1ll3d.tmp" in proc.stdout
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes_done"] == [EPISODES] * 4 and summary["workers"] == 1
    assert (run / "metrics.csv").read_bytes() == (one_process / "metrics.csv").read_bytes()
    config = json.loads((run / "config.json").read_text())
    assert config["coordinator"] == "" and config["process_id"] == -1  # how one command ran is not the run


@integration
def test_a_failing_process_names_its_error(two_workers, tmp_path):
    """A process that refuses (a corrupt checkpoint part) stops the job with its message, exit 2, one line."""
    run = copy_run(two_workers, tmp_path / "failing")
    (run / "checkpoint-w1of2.npz").write_bytes(b"broken")
    proc = train("--out", str(run), "--resume", "--workers", "2")
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "corrupt or truncated" in err[0], err
    assert (run / "checkpoint-w0of2.npz").exists()


def test_worker_counts_and_shares():
    """auto and explicit counts keep two runs per worker at least; shares are contiguous and balanced."""
    assert resolve_workers("3", 10, 2) == 3 and resolve_workers("8", 10, 2) == 5 and resolve_workers("2", 3) == 1
    assert resolve_workers("auto", 1) == 1 and resolve_workers("4", 10, 5) == 2
    with pytest.raises(RunDirError, match="positive integer or auto"):
        resolve_workers("0", 4)
    assert [list(shard_indices(10, k, 2, 5)) for k in range(2)] == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]
    assert [list(shard_indices(6, k, 2, 2)) for k in range(2)] == [[0, 1, 2, 3], [4, 5]]  # whole groups


@integration
@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs two usable cores and sched_setaffinity")
def test_one_core_workers_compute_what_a_one_core_process_computes(tmp_path):
    """--one-core-workers starts each worker on its core alone, so XLA compiles it for one core, as it does a
    process started on one core: their metrics.csv are byte-identical. No compilation cache is shared here:
    an executable built for every core must not stand in for a one-core build. The two trainings run one
    after the other, so that no more processes than cores compete (that changes no bits, but costs time)."""
    core = min(os.sched_getaffinity(0))
    one, two = tmp_path / "one", tmp_path / "two"
    common = [str(REPO / "train.py"), *SMOKE, "--episodes", "4"]
    alone = subprocess.run(started_on_core(core, [*common, "--workers", "1", "--out", str(one)]), cwd=REPO,
                           capture_output=True, text=True, timeout=600)
    assert alone.returncode == 0, alone.stderr
    proc = subprocess.run([sys.executable, *common, "--workers", "2", "--one-core-workers", "--out", str(two)],
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert (two / "metrics.csv").read_bytes() == (one / "metrics.csv").read_bytes()
    for said in (proc.stdout, (two / "worker-w1of2.log").read_text()):  # process 0 here, process 1 in its log
        assert "XLA compiles for the 1 core the process saw" in said
    assert json.loads((two / "config.json").read_text())["one_core_workers"] is True


def test_one_core_workers_refuse_a_single_worker(tmp_path, capsys):
    """With one worker the runs would train in this process, which has seen every core: refused, nothing made."""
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
