"""The pieces of a jax.distributed job that need no second process: its flags, the verdicts of the agreement,
old run directories' retired field, and what a resume cleans up. The jobs themselves (processes started by
hand, stopped, killed, resumed) are tests/test_workers.py's."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from jaxnav.errors import JaxnavError
from jaxnav.experiment.config import ExperimentConfig
from jaxnav.experiment.distributed import Agreement, Job, summarise_names, superseded
from jaxnav.experiment.rundir import fingerprint, read_config, recorded, remove_leftovers, stored_fingerprint

REPO = Path(__file__).resolve().parents[1]


def test_process_flags_go_together():
    """--coordinator, --num-processes and --process-id come together (or with --distributed), the id in range,
    and never with --workers."""
    ExperimentConfig(coordinator="127.0.0.1:1234", num_processes=2, process_id=1).validate()
    ExperimentConfig(distributed=True).validate()
    ExperimentConfig(distributed=True, process_id=3, num_processes=4).validate()  # the rest detected
    for bad, words in [(dict(coordinator="127.0.0.1:1234"), "go together"),
                       (dict(num_processes=2, process_id=0), "go together"),
                       (dict(coordinator="h:1", num_processes=2, process_id=2), "--process-id must be 0 to"),
                       (dict(coordinator="h:1", num_processes=2, process_id=0, workers="2"), "--workers starts")]:
        with pytest.raises(JaxnavError, match=words):
            ExperimentConfig(**bad).validate()


def test_config_json_records_no_process_place():
    """config.json holds what the run is, not where one of its processes ran."""
    cfg = ExperimentConfig(coordinator="10.0.0.1:5000", num_processes=4, process_id=3, distributed=True)
    kept = json.loads(recorded(cfg).to_json())
    assert (kept["coordinator"], kept["num_processes"], kept["process_id"], kept["distributed"]) == ("", 0, -1, False)


def test_an_old_config_with_the_retired_worker_field_reads_with_its_fingerprint(tmp_path):
    """A config.json written with --worker's field (every published run's) reads, and the field is outside its
    fingerprint as it always was, so its checkpoints still resume."""
    source = REPO / "docs" / "results" / "choice-episode" / "config.json"
    data = json.loads(source.read_text())
    assert data["worker"] == ""
    shutil.copy(source, tmp_path / "config.json")
    read_config(tmp_path)
    assert stored_fingerprint(tmp_path) == fingerprint({k: v for k, v in data.items() if k != "worker"})


def _states(episode, steps, failed=None):
    """The fields of a RunState the agreement reads."""
    episode = np.asarray(episode)
    return SimpleNamespace(episode=episode, total_steps=np.asarray(steps),
                           failed=np.zeros(len(episode), bool) if failed is None else np.asarray(failed),
                           current=SimpleNamespace(steps=np.zeros(len(episode), np.int32)))


def test_agreement_verdicts_in_a_job_of_one():
    """Train on while a run is short of its episodes; stop on a stop request or a diverged run (saying whose);
    done when every run is; env step counts beyond 32 bits survive the int32 exchange."""
    job = Job(index=0, count=1, runs=[["RFAC/seed0", "RFWAC/seed0"]])
    agree = Agreement(job, episodes=3, progress=False)
    assert agree(_states([1, 3], [5_000_000_000, 7]), False) == "train"
    assert agree.start[1] == 5_000_000_007
    assert agree(_states([3, 3], [10, 20]), False) == "done"
    assert agree(_states([1, 2], [10, 20]), True) == "stop" and agree.stopped_by == [0]
    assert agree(_states([1, 2], [10, 20], failed=[False, True]), False) == "stop" and agree.diverged == [0]
    assert agree.stop_reason() == "a non-finite loss in process 0 of 1 (runs RFAC/seed0, RFWAC/seed0)"


def test_a_jobs_compilation_is_timed_at_its_first_agreement(capsys):
    """With several processes the compile line gets its time where the processes first agree (each compiles
    before it), as one process's does; the bar then shows the time left from the env steps left."""
    job = Job(index=0, count=1, runs=[["RFAC/seed0"]])
    agree = Agreement(job, episodes=3, progress=True, max_steps=10)
    assert capsys.readouterr().out == "compiling the training chunk... "
    assert agree(_states([0], [0]), False) == "train"
    out = capsys.readouterr().out
    assert re.fullmatch(r"\d+\.\d s\n", out), out
    agree(_states([1], [10]), False)
    agree.close()
    assert "left" in capsys.readouterr().err  # 2 episodes x 10 steps at the job's rate


def test_long_run_lists_are_summarised():
    """A message names a few runs and counts the rest."""
    names = [f"RFAC/seed{s}" for s in range(200)]
    assert summarise_names(names) == ", ".join(names[:6]) + " and 194 more"
    assert summarise_names(names[:2]) == "RFAC/seed0, RFAC/seed1"


def test_resume_cleans_up_what_a_killed_process_and_an_earlier_layout_left(tmp_path):
    """Half-written temporary files go (but another live process's); another layout's parts go once this
    layout's checkpoints hold their runs, the merged metrics.csv stays."""
    for name in ["checkpoint.npz.a1b2.tmp", "checkpoint-w0of2.npz.c3d4.tmp", "checkpoint-w1of2.npz.e5f6.tmp",
                 "metrics.csv.g7h8.tmp", "config.json"]:
        (tmp_path / name).write_text("x")
    removed = remove_leftovers(tmp_path, lambda target: target != "checkpoint-w1of2.npz")
    assert removed == ["checkpoint-w0of2.npz.c3d4.tmp", "checkpoint.npz.a1b2.tmp", "metrics.csv.g7h8.tmp"]
    assert (tmp_path / "checkpoint-w1of2.npz.e5f6.tmp").exists() and (tmp_path / "config.json").exists()
    for name in ["checkpoint.npz", "metrics.csv", "checkpoint-w0of3.npz", "metrics-w0of3.csv", "status-w2of3.json",
                 "checkpoint-w0of2.npz", "metrics-w0of2.csv", "status-w0of2.json"]:
        (tmp_path / name).write_text("x")
    assert sorted(p.name for p in superseded(tmp_path, 2)) == ["checkpoint-w0of3.npz", "checkpoint.npz",
                                                               "metrics-w0of3.csv", "status-w2of3.json"]
    assert sorted(p.name for p in superseded(tmp_path, 1)) == [
        "checkpoint-w0of2.npz", "checkpoint-w0of3.npz", "metrics-w0of2.csv", "metrics-w0of3.csv", "status-w0of2.json",
        "status-w2of3.json"]


def test_the_private_coordination_client_is_where_jaxnav_looks_in_the_installed_jax():
    """JAX has no public accessor for its key-value client: this fails when the private name moves or when jax
    is newer than the releases it was tested on (then test the multi-process job again and widen the fence)."""
    import jax._src.distributed as jax_distributed

    from jaxnav.experiment.distributed import CLIENT_TESTED, coordination_client, jax_version

    assert CLIENT_TESTED[0] <= jax_version() <= CLIENT_TESTED[1]
    assert hasattr(jax_distributed.global_state, "client")
    assert coordination_client() is jax_distributed.global_state.client  # None outside a job


def test_the_stop_rule_counts_a_failed_run_as_done():
    """The stop rule is one function: a run whose loss went non-finite trains no more, so a job whose other runs
    have finished agrees on 'done' as the loop and the driver do (the divergence itself stops it first)."""
    from jaxnav.sac.train import still_training

    episode, failed = np.array([5, 3]), np.array([False, True])
    assert not still_training(episode, failed, 5).any()
    assert still_training(episode, np.array([False, False]), 5).tolist() == [False, True]
