"""The training entry point used by ``train.py``: one process trains a run directory's runs (or, as process k
of a jax.distributed job, its share of them), resumably, writing checkpoints, metrics, TensorBoard logs and
the summary.

A command settles its configuration once (``settle_config``: an --extend's new directory made, a
--resume's config.json read, ``run_group`` decided for this machine) and hands the settled config to
``train`` here or to ``jaxnav.experiment.workers.train_workers``.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import jax
import numpy as np

from jaxnav.experiment.build import build, sub_experiment
from jaxnav.experiment.config import ExperimentConfig, resolve_run_group
from jaxnav.experiment.distributed import Job, JobRefused, merge_metrics, summarise, summarise_names, superseded
from jaxnav.experiment.extend import start_extension
from jaxnav.experiment.locks import held_by_parent, training_lock
from jaxnav.experiment.metrics import write_metrics_csv
from jaxnav.experiment.restore import restore
from jaxnav.experiment.rundir import (RunDirError, check_disk, check_out_dir, checkpoint_file, checkpoint_sources,
                                      default_out, metrics_file, prepare_run_dir, remove_leftovers, resume_config,
                                      status_file, stored_fingerprint, tb_dir)
from jaxnav.experiment.runs import metrics_table, shard_indices
from jaxnav.experiment.summary import (code_version, merge_commits, run_names, summary_record, worker_status,
                                       write_status, write_summary)
from jaxnav.experiment.tb_logger import TensorBoardLogger
from jaxnav.sac.driver import FitResult, TrainingDiverged, TrainingInterrupted, fit
from jaxnav.sac.train import ConfigError


def settle_config(cfg: ExperimentConfig, explicit=None) -> ExperimentConfig:
    """The configuration a command trains, settled once: with --extend the new directory is made (and is
    then resumed); with --resume the run's own config.json is read, which the fields in ``explicit`` (given
    on the command line; None: every field, for API callers) may not contradict; otherwise ``run_group``
    -1 is decided for this machine."""
    check_out_dir(default_out(cfg))  # the output location first, before anything is built or computed
    if cfg.extend and not cfg.resume:
        cfg, explicit = start_extension(cfg, explicit), None
    return resume_config(cfg, explicit) if cfg.resume else resolve_run_group(cfg)


def train(cfg: ExperimentConfig, job: Job | None = None) -> tuple[Path, FitResult | None]:
    """Train the runs of ``cfg`` (settled: ``settle_config``) into its run directory, or, as process ``job.index``
    of a jax.distributed ``job``, its share of them (every process of the job calls this); resumable.

    Everything is validated (the config builds: map, env, trainer) before the run directory is created.
    A finished run is left as it is (None is returned for its result). Each process finds its runs in
    whatever checkpoints the directory holds (any earlier process count) and writes its own part; the
    processes agree before every chunk (``distributed.Agreement``), and process 0 writes the merged
    metrics.csv and summary.json.
    """
    k, n = (job.index, job.count) if job is not None else (0, 1)
    if cfg.run_group == -1:
        raise ConfigError("train() takes a settled configuration (settle_config decides run_group -1)")
    together = job.together if job is not None else (lambda fn: fn())
    exp, needed = together(lambda: _share(cfg, job))
    # Process 0 makes (or checks) the directory and writes config.json; the others then check it.
    out, cfg, _ = together(lambda: prepare_run_dir(cfg) if k == 0 else (None, cfg, None))
    if n > 1:
        out, cfg, _ = together(lambda: prepare_run_dir(cfg, shared=True))
    with contextlib.ExitStack() as held:  # the locks are released when training ends, however it ends
        together(lambda: held.enter_context(training_lock(out, (k, n))))
        return _train_holding_lock(cfg, exp, out, job, needed)


def _share(cfg: ExperimentConfig, job: Job | None):
    """The experiment of this process's share of the runs (all of them in one process), and its state's bytes."""
    k, n = (job.index, job.count) if job is not None else (0, 1)
    check_out_dir(default_out(cfg))
    if cfg.demo_starts and k == 0:
        print(f"jaxnav: planning the demonstrations (the time-to-go planner from {cfg.demo_starts} starts; about a "
              "minute on a CPU)...", flush=True)
    full = build(cfg)
    groups = len(full.spec) // cfg.run_group if cfg.run_group else 1
    if n > groups:
        raise RunDirError(f"{n} processes for {groups} group(s) of runs (run_group {cfg.run_group}): a process "
                          f"trains whole groups; use at most {groups} processes or a smaller --run-group")
    shares = [shard_indices(len(full.spec), j, n, cfg.run_group) for j in range(n)]
    if job is not None:
        job.runs = [run_names(full.spec.labels[i] for i in share) for share in shares]
    exp = full if n == 1 else sub_experiment(full, shares[k])
    needed = exp.trainer.check_memory()
    check_disk(default_out(cfg), needed)
    return exp, needed


def _train_holding_lock(cfg, exp, out: Path, job: Job | None, needed: int) -> tuple[Path, FitResult | None]:
    """``train`` once the directory is this job's: clean up, restore, fit, write the merged files."""
    k, n = (job.index, job.count) if job is not None else (0, 1)
    together = job.together if job is not None else (lambda fn: fn())
    ckpt_name, metrics_name = checkpoint_file(k, n), metrics_file(k, n)
    # What a killed process left half-written; the other processes of this job remove their own.
    own = {ckpt_name, metrics_name, status_file(k, n)}
    others = {name for j in range(n) if j != k
              for name in (checkpoint_file(j, n), metrics_file(j, n), status_file(j, n))}
    removed = remove_leftovers(out, lambda target: target not in others if k == 0 else target in own)
    if removed:
        print(f"jaxnav: removed what a killed process left half-written: {', '.join(removed)}", flush=True)
    has_checkpoint = bool(checkpoint_sources(out))
    fingerprint = stored_fingerprint(out)
    if cfg.resume and not has_checkpoint and k == 0 and not held_by_parent(out):  # --workers says it itself
        print(f"jaxnav: {out} has no checkpoint yet (it was stopped before its first one); training from the "
              f"start", flush=True)
    chunks_done, wall_before, commits = 0, 0.0, []
    states = exp.trainer.init(exp.keys)
    if has_checkpoint:
        restored = together(lambda: restore(exp, out, fingerprint, fresh=states))
        states, chunks_done, wall_before = restored.states, restored.chunks, restored.wall_seconds
        commits = restored.commits
        finished = exp.trainer.all_done(states)
        if job is not None:
            finished = bool(job.gather([finished])[:, 0].all())
        if finished:
            write_metrics_csv(out / metrics_name, metrics_table(states, exp.spec))
            if n > 1:
                done = FitResult(states=states, wall_seconds=0.0, env_steps=0, chunks=chunks_done,
                                 total_wall_seconds=wall_before)
                write_status(out, worker_status(states, exp.spec.labels, k, n, done, commits))
                _finish(job, exp, out, wrote=False)
            if k == 0:
                print(f"jaxnav: {out} has finished all {cfg.episodes} episodes; nothing to train (checkpoint left "
                      f"as it is, {'metrics.csv' if n == 1 else 'metrics.csv merged'} rewritten from it)", flush=True)
            return out, None
        states = jax.device_put(states)
    commits = merge_commits(commits, [code_version()])  # every checkpoint lists the commits so far
    # Episodes reach TensorBoard with the checkpoint that holds them, so a killed run never logs one twice.
    logger = TensorBoardLogger(out / tb_dir(k, n), exp.spec, already=np.asarray(states.episode))

    def save_metrics(s):
        """With every checkpoint: its metrics file, its episodes to TensorBoard (and a process's status)."""
        write_metrics_csv(out / metrics_name, metrics_table(s, exp.spec))
        logger.log(s, 0)
        if n > 1:
            write_status(out, worker_status(s, exp.spec.labels, k, n))

    names = run_names(exp.spec.labels)
    print(f"jaxnav: {len(exp.spec)} runs{'' if n == 1 else f' in process {k} of {n}'} "
          f"({summarise_names(names, most=8)}), "
          f"{cfg.episodes} episodes each, ~{needed / 2**20:.0f} MiB state, devices: "
          f"{[str(d) for d in jax.local_devices()]}", flush=True)
    agreement = job.agreement(cfg.episodes, cfg.progress, cfg.max_steps) if job is not None else None
    try:
        # metrics.csv is written with every checkpoint, so the two always describe the same episodes.
        result = fit(exp.trainer, states, labels=exp.spec.names, checkpoint_path=out / ckpt_name,
                     checkpoint_every=cfg.checkpoint_every, chunks_done=chunks_done,
                     progress=cfg.progress and job is None, wall_seconds_before=wall_before,
                     on_checkpoint=save_metrics, chunk_seconds=cfg.chunk_seconds, agree=agreement,
                     meta={"config_fingerprint": fingerprint, "labels": [list(x) for x in exp.spec.labels],
                           "worker": [k, n], "commits": commits})
    except TrainingInterrupted as stopped:
        logger.log(stopped.states, stopped.chunks)
        logger.close()
        if agreement is None:
            _supersede(out, 1)
            raise
        agreement.close()
        if agreement.lost is not None:  # no more collectives: the lost process's files are merged as they are
            if k == 0:
                merge_metrics(out, n, _labels(cfg))
            raise agreement.lost from None
        _finish(job, exp, out, wrote=True, summary=False)
        if agreement.diverged:
            raise JobRefused(f"stopped: {agreement.stop_reason()}; every process checkpointed (the diverged runs "
                             f"keep their last good checkpoint)") from None
        raise
    except TrainingDiverged:
        logger.close()
        if agreement is not None:
            agreement.close()
            _finish(job, exp, out, wrote=False, summary=False)
        raise
    logger.close()
    if agreement is None:
        steps = int(np.asarray(result.states.total_steps).sum())
        write_summary(out, summary_record(exp.spec.labels, np.asarray(result.states.episode).tolist(), steps,
                                          result.total_wall_seconds, result.compile_seconds, 1, result.env_steps,
                                          result.wall_seconds, commits))
        _supersede(out, 1)
        return out, result
    agreement.close()
    write_status(out, worker_status(result.states, exp.spec.labels, k, n, result, commits))
    _finish(job, exp, out, wrote=True)
    return out, result


def _labels(cfg: ExperimentConfig) -> list[tuple[str, int]]:
    """Every run's (reward, seed) label, in runs-axis order."""
    return [(r, int(s)) for r in cfg.rewards for s in cfg.seeds]


def _finish(job: Job, exp, out: Path, wrote: bool, summary: bool = True) -> None:
    """Once every process has written its part: process 0 merges metrics.csv, writes summary.json and, where
    every process wrote its checkpoint in this call, removes another layout's files."""
    wrote_all = bool(job.gather([wrote])[:, 0].all())
    job.agreed_exit = True  # every process has come this far: each may end as it ends
    if job.index != 0:
        return
    labels = _labels(exp.config)
    merge_metrics(out, job.count, labels)
    if summary:
        summarise(out, job.count, labels)
    if wrote_all:
        _supersede(out, job.count)


def _supersede(out: Path, processes: int) -> None:
    """Remove another layout's checkpoints, metrics and status files (their runs are in this layout's checkpoints
    now), and say so."""
    stale = superseded(out, processes)
    for path in stale:
        path.unlink(missing_ok=True)
    if stale:
        print(f"jaxnav: removed the files of an earlier process layout, whose runs this one's checkpoints hold now: "
              f"{', '.join(p.name for p in stale)}", flush=True)


__all__ = ["settle_config", "train"]
