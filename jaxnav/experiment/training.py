"""The training entry point used by ``train.py``: one process trains a run directory's runs (or worker
k of n trains its share), resumably, writing checkpoints, metrics, TensorBoard logs and the summary.

A command settles its configuration once (``settle_config``: an --extend's new directory made, a
--resume's config.json read, ``run_group`` decided for this machine) and hands the settled config to
``train`` here or to ``jaxnav.experiment.workers.train_workers``.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from jaxnav.experiment.build import build, sub_experiment
from jaxnav.experiment.config import ExperimentConfig, resolve_run_group
from jaxnav.experiment.extend import start_extension
from jaxnav.experiment.locks import training_lock
from jaxnav.experiment.metrics import write_metrics_csv
from jaxnav.experiment.restore import restore
from jaxnav.experiment.rundir import (RunDirError, check_out_dir, checkpoint_file, checkpoint_sources, default_out,
                                      metrics_file, prepare_run_dir, resume_config, stored_fingerprint, tb_dir)
from jaxnav.experiment.runs import metrics_table, shard_indices
from jaxnav.experiment.summary import (code_version, merge_commits, summary_record, worker_status, write_status,
                                       write_summary)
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


def train(cfg: ExperimentConfig, worker: tuple[int, int] | None = None) -> tuple[Path, FitResult | None]:
    """Train the runs of ``cfg`` (settled: ``settle_config``), or worker ``k`` of ``n``'s share, into its run
    directory; resumable.

    Everything is validated (the config builds: map, env, trainer) before the run directory is created.
    A finished run is left as it is (None is returned for its result). A worker finds its runs in whatever
    checkpoints the directory holds (any earlier worker count) and writes its own checkpoint and metrics
    file; ``jaxnav.experiment.workers`` runs the workers.
    """
    k, n = worker if worker is not None else (0, 1)
    if cfg.run_group == -1:
        raise ConfigError("train() takes a settled configuration (settle_config decides run_group -1)")
    check_out_dir(default_out(cfg))
    full = build(cfg)
    groups = len(full.spec) // cfg.run_group if cfg.run_group else 1
    if n > groups:
        raise RunDirError(f"{n} workers for {groups} group(s) of runs (run_group {cfg.run_group}): a worker trains "
                          f"whole groups; use at most {groups} workers or a smaller --run-group")
    exp = full if n == 1 else sub_experiment(full, shard_indices(len(full.spec), k, n, cfg.run_group))
    needed = exp.trainer.check_memory()
    out, cfg, has_checkpoint = prepare_run_dir(cfg, shared=n > 1)
    with training_lock(out, (k, n)):  # released when training ends, however it ends
        # As the lock found it: the last holder may just have written one.
        has_checkpoint = bool(checkpoint_sources(out))
        fingerprint = stored_fingerprint(out)
        ckpt_name, metrics_name = checkpoint_file(k, n), metrics_file(k, n)
        if cfg.resume and not has_checkpoint:
            print(f"jaxnav: {out} has no checkpoint yet (it was stopped before its first one); training from the "
                  f"start", flush=True)
        chunks_done, wall_before, commits = 0, 0.0, []
        states = exp.trainer.init(exp.keys)
        if has_checkpoint:
            restored = restore(exp, out, fingerprint, fresh=states)
            states, chunks_done, wall_before = restored.states, restored.chunks, restored.wall_seconds
            commits = restored.commits
            if exp.trainer.all_done(states):
                write_metrics_csv(out / metrics_name, metrics_table(states, exp.spec))
                if n > 1:
                    done = FitResult(states=states, wall_seconds=0.0, env_steps=0, chunks=chunks_done,
                                     total_wall_seconds=wall_before)
                    write_status(out, worker_status(states, exp.spec.labels, k, n, done, commits))
                print(f"jaxnav: {out} has finished all {cfg.episodes} episodes{'' if n == 1 else f' of worker {k}'}; "
                      f"nothing to train (checkpoint left as it is, {metrics_name} rewritten from it)", flush=True)
                return out, None
            states = jax.device_put(states)
        commits = merge_commits(commits, [code_version()])  # every checkpoint lists the commits so far
        logger = TensorBoardLogger(out / tb_dir(k, n), exp.spec, already=np.asarray(states.episode))

        def save_metrics(s):
            """With every checkpoint: its metrics file (and a worker's status)."""
            write_metrics_csv(out / metrics_name, metrics_table(s, exp.spec))
            if n > 1:
                write_status(out, worker_status(s, exp.spec.labels, k, n))

        def on_chunk(s, c):
            """After every chunk: new episodes to TensorBoard (and a worker's status, for the parent's bar)."""
            logger.log(s, c)
            if n > 1:
                write_status(out, worker_status(s, exp.spec.labels, k, n))

        print(f"jaxnav: {len(exp.spec)} runs ({', '.join(f'{r}/seed{s}' for r, s in exp.spec.labels)}), "
              f"{cfg.episodes} episodes each, ~{needed / 2**20:.0f} MiB state, devices: "
              f"{[str(d) for d in jax.local_devices()]}", flush=True)
        try:
            # metrics.csv is written with every checkpoint, so the two always describe the same episodes.
            result = fit(exp.trainer, states, labels=exp.spec.names, checkpoint_path=out / ckpt_name,
                         checkpoint_every=cfg.checkpoint_every, chunks_done=chunks_done, progress=cfg.progress,
                         on_chunk=on_chunk, wall_seconds_before=wall_before, on_checkpoint=save_metrics,
                         meta={"config_fingerprint": fingerprint, "labels": [list(x) for x in exp.spec.labels],
                               "worker": [k, n], "commits": commits})
        except TrainingInterrupted as stopped:
            logger.log(stopped.states, stopped.chunks)
            logger.close()
            raise
        except TrainingDiverged:
            logger.close()
            raise
        logger.close()
        if n > 1:  # the parent writes the run's summary from every worker's status
            write_status(out, worker_status(result.states, exp.spec.labels, k, n, result, commits))
            return out, result
        steps = int(np.asarray(result.states.total_steps).sum())
        write_summary(out, summary_record(exp.spec.labels, np.asarray(result.states.episode).tolist(), steps,
                                          result.total_wall_seconds, result.compile_seconds, 1, result.env_steps,
                                          result.wall_seconds, commits))
        return out, result


__all__ = ["settle_config", "train"]
