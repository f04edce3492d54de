"""A run directory's training state read back: the runs gathered from every checkpoint it holds (any
worker layout), with the metrics rows written beside them, validated for training on or evaluating."""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np

from jaxnav.errors import one_line
from jaxnav.experiment.build import Experiment, build
from jaxnav.experiment.locks import training_elsewhere
from jaxnav.experiment.metrics import read_metrics_csv
from jaxnav.experiment.rundir import (CHECKPOINT_FILE, METRICS_FILE, RunDirError, check_fingerprint,
                                      checkpoint_sources, read_config, stored_fingerprint)
from jaxnav.maps import MapError
from jaxnav.sac import checkpoint
from jaxnav.sac.driver import state_template


@dataclass
class Restored:
    """Runs found in a run directory's checkpoints: the most advanced copy of each, and where it came from."""

    states: object  # RunState over the requested runs (fresh where a run has no checkpoint yet)
    sources: list  # per run: the (checkpoint, metrics) pair it came from, or None (no checkpoint held it)
    wall_seconds: float  # training time already spent (the longest of the sources: workers run in parallel)
    chunks: int
    commits: list = field(default_factory=list)  # the commits the runs were trained under, in order


def restore(exp: Experiment, run_dir, fingerprint: str, fresh=None) -> Restored:
    """Gather ``exp``'s runs from every checkpoint in ``run_dir`` (any worker layout), most advanced copy first.

    Runs without a checkpoint come from ``fresh`` (a RunState over ``exp``'s runs) when given. Raises
    RunDirError for a corrupt checkpoint, one trained under another config, or a run that is missing
    when there is no ``fresh`` state to start it from.
    """
    full_template = state_template(exp.trainer, exp.keys)
    want = {label: i for i, label in enumerate(exp.spec.labels)}
    best: dict[int, tuple] = {}
    wall, chunks, commits = 0.0, 0, {}
    for path, metrics_path in checkpoint_sources(run_dir):
        try:
            meta = checkpoint.read_meta(path)
            labels = [tuple(x) for x in meta.get("labels", exp.spec.labels if path.name == CHECKPOINT_FILE else [])]
            labels = [(str(r), int(s)) for r, s in labels]
            template = jax.tree_util.tree_map(
                lambda t: jax.ShapeDtypeStruct((len(labels),) + tuple(t.shape[1:]), t.dtype), full_template)
            tree, _ = checkpoint.load(path, template)
        except checkpoint.CheckpointError as err:
            raise RunDirError(str(err)) from None
        check_fingerprint(run_dir, meta, fingerprint)
        wall = max(wall, float(meta.get("wall_seconds", 0.0)))
        chunks = max(chunks, int(meta.get("chunks", 0)))
        commits.update(dict.fromkeys(meta.get("commits", [])))  # checkpoints from before the list hold none
        episodes = np.asarray(tree.episode)
        leaves = jax.tree_util.tree_leaves(tree)
        for j, label in enumerate(labels):
            i = want.get(label)
            if i is not None and (i not in best or episodes[j] > best[i][0]):
                best[i] = (int(episodes[j]), leaves, j, (path, metrics_path))
    found = np.array([i in best for i in range(len(exp.spec))])
    if not found.all() and fresh is None:
        missing = [f"{r}/seed{s}" for (r, s), ok in zip(exp.spec.labels, found) if not ok]
        if not found.any():
            raise RunDirError(f"{run_dir}: no {CHECKPOINT_FILE}; the run is partial or never started training")
        raise RunDirError(f"{run_dir}: no checkpoint holds {', '.join(missing)} (a worker that has not "
                          f"checkpointed yet?)")
    fresh_leaves = None if fresh is None else [np.asarray(x) for x in jax.tree_util.tree_leaves(jax.device_get(fresh))]

    def pick(i, leaf):
        """Leaf ``leaf`` of run ``i``: from its most advanced checkpoint, else from the fresh state."""
        if i in best:
            _, leaves, j, _ = best[i]
            return np.asarray(leaves[leaf][j])
        return fresh_leaves[leaf][i]

    treedef = jax.tree_util.tree_structure(full_template)
    leaves = [np.stack([pick(i, leaf) for i in range(len(exp.spec))]) for leaf in range(treedef.num_leaves)]
    states = jax.tree_util.tree_unflatten(treedef, leaves)
    sources = [best[i][3] if i in best else None for i in range(len(exp.spec))]
    return Restored(states=states, sources=sources, wall_seconds=wall, chunks=chunks, commits=list(commits))


def restored_rows(exp: Experiment, restored: Restored) -> list[dict]:
    """metrics rows of every run, each from the metrics file written with the checkpoint it was restored from."""
    cache: dict[Path, list[dict]] = {}
    rows = []
    for label, source in zip(exp.spec.labels, restored.sources):
        if source is None:
            continue
        path = source[1]
        if path not in cache:
            if not path.exists():
                raise RunDirError(f"{path.parent}: no {path.name}; the run is partial (Figures 9 and 10 need it)")
            try:
                cache[path] = read_metrics_csv(path)
            except (ValueError, KeyError, TypeError) as err:
                raise RunDirError(f"{path}: corrupt metrics ({' '.join(str(err).split())})") from None
        rows += [r for r in cache[path] if (r["reward"], r["seed"]) == label]
    return rows


def load_trained(run_dir, with_rows: bool = False):
    """Rebuild the experiment of a run directory and load its checkpointed state, from one process's
    checkpoint or any workers' (clear errors otherwise); with ``with_rows`` also the metrics rows written
    with those checkpoints."""
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    try:
        exp = build(cfg, demos=False)  # evaluation draws no minibatches
    except (ValueError, MapError) as err:
        raise RunDirError(f"{run_dir}: config.json cannot be built ({err})") from None
    restored = restore(exp, run_dir, stored_fingerprint(run_dir))
    states = jax.device_put(restored.states)
    if with_rows:
        return exp, states, restored_rows(exp, restored)
    return exp, states


def load_run_dir(run_dir, attempts: int = 3) -> tuple[Experiment, object, list[dict]]:
    """Load and validate everything eval needs (config, checkpoints, metrics); RunDirError with one line otherwise.

    The metrics rows of each run come from the metrics file written with the checkpoint its state came
    from (``metrics.csv``, or a worker's ``metrics-w<k>of<n>.csv``), and must cover every episode that
    checkpoint holds (later rows, which a run still training may have appended, are left out).
    """
    run_dir = Path(run_dir)
    for attempt in range(attempts):
        try:
            return _load_run_dir_once(run_dir)
        except RunDirError:
            # A live run writes its checkpoint, then its metrics: read in between, they disagree for a moment.
            if attempt == attempts - 1 or not training_elsewhere(run_dir):
                raise
            time.sleep(2.0)


def _load_run_dir_once(run_dir: Path) -> tuple[Experiment, object, list[dict]]:
    """One attempt of ``load_run_dir``."""
    try:
        exp, states, rows = load_trained(run_dir, with_rows=True)
    except RunDirError as err:
        raise RunDirError(one_line(err)) from None
    except (ValueError, TypeError, KeyError) as err:  # a config.json or metrics file whose values cannot be read
        raise RunDirError(f"{run_dir}: cannot rebuild the run ({one_line(err)})") from None
    done = np.minimum(np.asarray(states.episode), exp.config.episodes)
    # A run that is still training may write its next checkpoint and metrics after this process read the
    # checkpoint: the metrics are then ahead of it. Rows are only ever appended, so the checkpoint's
    # episodes are the first rows of each run.
    held = {label: int(n) for label, n in zip(exp.spec.labels, done)}
    rows = [r for r in rows if r["episode"] <= held.get((r["reward"], r["seed"]), 0)]
    counts = collections.Counter((r["reward"], r["seed"]) for r in rows)
    short = [f"{r}/seed{s} {counts[(r, s)]} of {int(n)}" for (r, s), n in zip(exp.spec.labels, done)
             if counts[(r, s)] != int(n)]
    if short:
        raise RunDirError(f"{run_dir}: its metrics do not match its checkpoints (episodes in {METRICS_FILE} of those "
                          f"in the checkpoint: {', '.join(short)}); the file was cut, emptied or is stale. "
                          f"`jaxnav-train --out {run_dir} --resume` rewrites it from the checkpoint")
    return exp, states, rows


__all__ = ["Restored", "restore", "restored_rows", "load_trained", "load_run_dir", "one_line"]
