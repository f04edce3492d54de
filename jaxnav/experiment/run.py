"""Run directories and the training entry point used by ``train.py``.

A run directory holds ``config.json`` (everything to rerun it), ``metrics.csv`` (one row per run and
episode), ``checkpoint.npz`` (the full training state, atomic), ``summary.json`` and TensorBoard logs
in ``tb/``. It is never overwritten silently: ``--resume`` continues it, anything else is refused.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav._files import atomic_write, is_locked, try_lock
from jaxnav.env import DONE_REASONS, ensure_path_distance
from jaxnav.errors import JaxnavError
from jaxnav.experiment.config import ExperimentConfig, resolve_run_group
from jaxnav.sac import checkpoint
from jaxnav.sac.driver import (ExtendError, FitResult, TrainingDiverged, TrainingInterrupted, extend_states, fit,
                               state_template)
from jaxnav.experiment.runs import RunSpec, build_runs, metrics_table
from jaxnav.rewards import reward_weights
from jaxnav.sac.train import ConfigError, SACConfig, SACHyperparams, Trainer

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
CHECKPOINT_FILE = "checkpoint.npz"
SUMMARY_FILE = "summary.json"
TB_DIR = "tb"

# Fields left out of the checkpoint fingerprint: how a run is driven, not what it computes. (A resume
# still refuses an explicit flag that differs from config.json; one_core_workers is refused with one
# worker, where it would change the bits.)
RESUME_FREE_FIELDS = {"resume", "progress", "out", "preset", "workers", "one_core_workers", "worker", "extend"}


def config_fingerprint(cfg: ExperimentConfig) -> str:
    """sha256 of everything in the config that changes what is computed."""
    return _fingerprint(json.loads(cfg.to_json()))


def stored_fingerprint(run_dir) -> str:
    """The fingerprint of a run directory's config.json as written (kept in every checkpoint). Taken from
    the file, so a field that a later version of jaxnav adds, with its default, changes nothing."""
    try:
        return _fingerprint(json.loads((Path(run_dir) / CONFIG_FILE).read_text()))
    except (OSError, ValueError) as err:
        raise RunDirError(f"{run_dir}: unreadable {CONFIG_FILE} ({err})") from None


def _fingerprint(data: dict) -> str:
    kept = {k: v for k, v in data.items() if k not in RESUME_FREE_FIELDS}
    return hashlib.sha256(json.dumps(kept, sort_keys=True).encode()).hexdigest()


class RunDirError(JaxnavError, RuntimeError):
    """A run directory that is missing, partial, corrupt or would be overwritten."""


@dataclass
class Experiment:
    """Everything built from a config: the env, the runs axis and the trainer."""

    config: ExperimentConfig
    env: jaxnav.NavEnv
    params: jaxnav.EnvParams  # unbatched
    spec: RunSpec
    keys: jax.Array
    trainer: Trainer


def sac_config(cfg: ExperimentConfig) -> SACConfig:
    """Static trainer configuration from an experiment config."""
    return SACConfig(episodes=cfg.episodes, max_episode_steps=cfg.max_steps, hidden=cfg.hidden,
                     batch_size=cfg.batch_size, buffer_size=cfg.buffer_size, chunk_steps=cfg.chunk_steps,
                     update_schedule=cfg.update_schedule, max_minibatches=cfg.max_minibatches,
                     run_group=max(cfg.run_group, 0))


def hyperparams(cfg: ExperimentConfig) -> SACHyperparams:
    """Traced SAC hyperparameters from an experiment config."""
    return SACHyperparams(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(SACHyperparams)})


def make_env(cfg: ExperimentConfig):
    """The environment and unbatched params an experiment config describes."""
    if str(cfg.map).lower().endswith((".yaml", ".yml")):
        occupancy_map = jaxnav.maps.load(cfg.map)
    else:
        occupancy_map = jaxnav.maps.load(cfg.map, resolution=cfg.resolution)
    env, params = jaxnav.make(occupancy_map, reward=cfg.rewards[0], start=cfg.start, target=cfg.target,
                              max_steps=cfg.max_steps, dt=cfg.dt, lidar_range=cfg.lidar_range,
                              theta_error=cfg.theta_error, integrator=cfg.integrator,
                              max_wheel_speed=cfg.max_wheel_speed, random_start_prob=cfg.random_start_prob,
                              min_linear_velocity=cfg.min_linear_velocity, target_frame=cfg.target_frame,
                              path_hint=cfg.path_hint, path_margin=cfg.path_margin)
    # The runs' rewards are set per run later; the field must be there if any of them reads it.
    return env, ensure_path_distance(env, params, [reward_weights(r) for r in cfg.rewards])


def build(cfg: ExperimentConfig) -> Experiment:
    """Build env, runs and trainer (no device allocation of the training state yet); ConfigError or
    MapError name what cannot be built."""
    try:
        env, params = make_env(cfg)
    except jaxnav.MapError:
        raise
    except (ValueError, TypeError) as err:
        raise ConfigError(str(err)) from None
    batched, keys, spec = build_runs(params, cfg.rewards, cfg.seeds)
    trainer = Trainer(sac_config(cfg), env, batched, hyperparams(cfg))
    return Experiment(config=cfg, env=env, params=params, spec=spec, keys=keys, trainer=trainer)


# ----------------------------------------------------------------------------------------------
# Run directory
# ----------------------------------------------------------------------------------------------


def default_out(cfg: ExperimentConfig) -> Path:
    """runs/<preset> unless --out is given."""
    return Path(cfg.out) if cfg.out else Path("runs") / cfg.preset


def check_out_dir(out: Path) -> None:
    """Refuse an --out that is a file, before anything is built."""
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out}: --out is a file, not a directory")


def resume_config(cfg: ExperimentConfig, explicit=None) -> ExperimentConfig:
    """The stored config of ``cfg.out`` to resume, refusing explicitly given flags that differ from it.

    ``explicit`` names the fields given on the command line (None: every field counts, for API callers).
    """
    out = default_out(cfg)
    check_out_dir(out)
    if not (out / CONFIG_FILE).exists():
        raise RunDirError(f"{out}: nothing to resume (no {CONFIG_FILE}); drop --resume to start a new run")
    stored = read_config(out)
    names = [f for f in vars(stored) if f not in {"resume", "progress", "out", "workers", "worker", "extend"}]
    if explicit is not None:
        names = [f for f in names if f in explicit]
    elif "preset" in names:
        names.remove("preset")
    diffs = []
    for k in names:
        ours, theirs = getattr(cfg, k), getattr(stored, k)
        if ours == theirs:
            continue
        line = f"{k}: run has {theirs!r}, command line has {ours!r}"
        if k == "episodes" and ours > theirs:
            line += (f" (a run is continued for more episodes into a new directory: --extend {out} --episodes "
                     f"{ours} --out NEW)")
        diffs.append(line)
    if diffs:
        raise RunDirError(f"{out}: --resume with a different configuration (drop these flags, --resume reads "
                          f"{CONFIG_FILE}):\n  " + "\n  ".join(diffs))
    stored.progress, stored.workers, stored.worker = cfg.progress, cfg.workers, cfg.worker
    stored.out = str(out)
    stored.resume = True
    return stored


def prepare_run_dir(cfg: ExperimentConfig, shared: bool = False) -> tuple[Path, ExperimentConfig, bool]:
    """Create a new run directory (config.json written), or validate one for --resume; returns
    (dir, config to use, whether a checkpoint exists to resume from). Call after the config is known to build.
    ``shared``: a worker (or host) of several, which may find the directory made by another with the same
    config."""
    out = default_out(cfg)
    check_out_dir(out)
    if cfg.resume:
        return out, cfg, bool(checkpoint_sources(out))
    if shared:  # hosts may start together: the first writes config.json, the others must agree with it
        out.mkdir(parents=True, exist_ok=True)
        cfg.out = str(out)
        if not (out / CONFIG_FILE).exists():
            _atomic_write(out / CONFIG_FILE, cfg.to_json())
        if config_fingerprint(read_config(out)) != config_fingerprint(cfg):
            raise RunDirError(f"{out}: another configuration is training there (config.json differs)")
        return out, cfg, bool(checkpoint_sources(out))
    if out.exists() and any(out.iterdir()):
        raise RunDirError(f"{out} already exists and is not empty; pass --resume to continue it or --out to "
                          f"choose another directory (nothing was overwritten)")
    out.mkdir(parents=True, exist_ok=True)
    cfg.out = str(out)
    _atomic_write(out / CONFIG_FILE, cfg.to_json())
    return out, cfg, False


def start_extension(cfg: ExperimentConfig, explicit=None) -> ExperimentConfig:
    """Create ``cfg.out`` as run ``cfg.extend`` continued to ``cfg.episodes`` episodes; return its --resume config.

    The new directory gets the source's config.json with the new episode count (and ``extend`` naming the
    source), a checkpoint of the source's runs grown to that count (``extend_states``: the bits of a run
    trained that long from the start) and the metrics so far; the source is only read. Flags given
    explicitly (``explicit``; None: only episodes and out, for API callers) may not contradict the source.
    """
    source, out = Path(cfg.extend), default_out(cfg)
    stored = read_config(source)
    if not cfg.out or out.resolve() == source.resolve():
        raise RunDirError(f"--extend {source} needs --out NEW, a directory of its own (the source stays as it is)")
    check_out_dir(out)
    if cfg.episodes <= stored.episodes:
        raise RunDirError(f"--extend {source}: --episodes {cfg.episodes} is not more than its {stored.episodes}; "
                          f"give the longer run's episode count")
    names = [f for f in vars(stored) if f not in RESUME_FREE_FIELDS | {"episodes"} and f in (explicit or ())]
    diffs = [f"{k}: run has {getattr(stored, k)!r}, command line has {getattr(cfg, k)!r}" for k in names
             if getattr(cfg, k) != getattr(stored, k)]
    if diffs:
        raise RunDirError(f"--extend {source} continues its configuration with more episodes; drop these flags:\n  "
                          + "\n  ".join(diffs))
    longer = dataclasses.replace(stored, episodes=cfg.episodes, extend=str(source), out=str(out), resume=False,
                                 progress=cfg.progress, workers=cfg.workers, one_core_workers=cfg.one_core_workers)
    exp = build(longer)
    src_exp = build(stored)
    restored = restore(src_exp, source, stored_fingerprint(source))
    try:
        states = extend_states(restored.states, exp.trainer, exp.keys)
    except ExtendError as err:
        raise RunDirError(f"--extend {source}: {err}") from None
    out, longer, _ = prepare_run_dir(longer)
    checkpoint.save(out / CHECKPOINT_FILE, states, {
        "config_fingerprint": stored_fingerprint(out), "labels": [list(x) for x in exp.spec.labels], "worker": [0, 1],
        "chunks": restored.chunks, "wall_seconds": restored.wall_seconds,
        "extended_from": {"run_dir": str(source), "episodes_done": np.asarray(restored.states.episode).tolist()}})
    write_metrics_csv(out / METRICS_FILE, metrics_table(states, exp.spec))
    low, high = int(np.min(restored.states.episode)), int(np.max(restored.states.episode))
    print(f"jaxnav: {out} continues {source} ({low if low == high else f'{low}-{high}'} of {stored.episodes} "
          f"episodes done) to {cfg.episodes} episodes", flush=True)
    return dataclasses.replace(longer, resume=True)


def read_config(run_dir) -> ExperimentConfig:
    """Read and validate a run directory's config.json."""
    path = Path(run_dir) / CONFIG_FILE
    if not Path(run_dir).is_dir():
        raise RunDirError(f"{run_dir}: not a run directory (it does not exist)")
    if not path.exists():
        raise RunDirError(f"{run_dir}: not a run directory (no {CONFIG_FILE})")
    try:
        return ExperimentConfig.from_json(path.read_text())
    except (ValueError, TypeError) as err:
        raise RunDirError(f"{path}: corrupt config ({err})") from None


def _atomic_write(path: Path, text: str) -> None:
    atomic_write(path, lambda f: f.write(text))


def write_metrics_csv(path: Path, table: dict[str, np.ndarray]) -> None:
    """metrics.csv: one row per run and episode (reward, seed, episode, return, steps, how it ended, ...)."""
    names = list(table)

    def write(f):
        writer = csv.writer(f)
        writer.writerow([n if n != "done_reason" else "ended" for n in names])
        for i in range(len(table["episode"])):
            row = []
            for n in names:
                v = table[n][i]
                if n == "done_reason":
                    v = DONE_REASONS[int(v)]
                elif isinstance(v, (float, np.floating)):
                    v = f"{float(v):.6g}"
                row.append(v)
            writer.writerow(row)

    atomic_write(path, write)


def read_metrics_csv(path) -> list[dict]:
    """Rows of metrics.csv as dicts with numeric fields converted (ValueError for a corrupt file)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        if None in row or None in row.values():
            raise ValueError(f"{path}: a short or long row (corrupt metrics)")
        for k, v in row.items():
            if k in ("reward", "ended"):
                continue
            row[k] = int(v) if k in ("seed", "episode", "steps") else float(v)
    return rows


class TensorBoardLogger:
    """Per-run episode scalars to ``tb/`` (tensorboardX), written as episodes finish."""

    def __init__(self, log_dir: Path, spec: RunSpec, already=None):
        from tensorboardX import SummaryWriter

        self.writer = SummaryWriter(str(log_dir))
        self.spec = spec
        # Episodes a resumed run logged before its checkpoint are not logged again.
        self.written = np.zeros(len(spec), dtype=np.int64) if already is None else np.asarray(already, np.int64)

    def log(self, states, _chunk: int) -> None:
        """Write every episode finished since the last call."""
        done = np.asarray(states.episode)
        if (done <= self.written).all():
            return
        m = jax.device_get(states.metrics)
        for i, (reward, seed) in enumerate(self.spec.labels):
            for ep in range(int(self.written[i]), int(min(done[i], m.steps.shape[1]))):
                tag = f"{reward}/seed{seed}"
                self.writer.add_scalar(f"{tag}/return", float(m.episode_return[i, ep]), ep + 1)
                self.writer.add_scalar(f"{tag}/steps", int(m.steps[i, ep]), ep + 1)
                self.writer.add_scalar(f"{tag}/alpha", float(m.alpha[i, ep]), ep + 1)
                if np.isfinite(m.critic_loss[i, ep]):
                    self.writer.add_scalar(f"{tag}/critic_loss", float(m.critic_loss[i, ep]), ep + 1)
                    self.writer.add_scalar(f"{tag}/actor_loss", float(m.actor_loss[i, ep]), ep + 1)
            self.written[i] = max(self.written[i], int(done[i]))
        self.writer.flush()

    def close(self) -> None:
        """Flush and close."""
        self.writer.close()


def shard_files(worker: int, workers: int) -> tuple[str, str]:
    """The checkpoint and metrics file names of worker ``worker`` of ``workers`` (one process: the plain names)."""
    if workers == 1:
        return CHECKPOINT_FILE, METRICS_FILE
    return f"checkpoint-w{worker}of{workers}.npz", f"metrics-w{worker}of{workers}.csv"


DIR_LOCK = ".train.lock"
# Set by train_workers for the workers it starts: the parent holds DIR_LOCK for them (its value: the run dir).
PARENT_LOCK_ENV = "JAXNAV_TRAIN_LOCK_HELD_FOR"


class RunDirBusy(RunDirError):
    """A run directory that another live process is training now."""


def worker_lock_name(worker: int, workers: int) -> str:
    """The lock a worker holds in its run directory while it trains (hidden, empty)."""
    return f".train-w{worker}of{workers}.lock"


@contextlib.contextmanager
def training_lock(out, worker: tuple[int, int] = (0, 1)):
    """Hold a run directory's locks for the block; RunDirBusy where another live process trains it.

    One process (or the parent of --workers) holds ``DIR_LOCK`` exclusively. A worker holds its own lock
    exclusively, and ``DIR_LOCK`` shared unless its parent holds it, so workers of one layout run
    together, and nothing else does: no second process, and no worker of another layout.
    """
    out = Path(out)
    k, n = worker
    held = []

    def take(name: str, shared: bool = False):
        lock = try_lock(out / name, shared=shared)
        if lock is None:
            raise RunDirBusy(f"{out} is being trained by another process now (it holds {out / name}); wait for "
                             f"it to finish or stop it first")
        held.append(lock)

    try:
        if n == 1 or os.environ.get(PARENT_LOCK_ENV) != str(out.resolve()):
            take(DIR_LOCK, shared=n > 1)
        if n > 1:
            other = [p for p in sorted(out.glob(".train-w*of*.lock"))
                     if not p.name.endswith(f"of{n}.lock") and is_locked(p)]
            if other:
                raise RunDirBusy(f"{out} is being trained by workers of another layout now (one holds {other[0]}); "
                                 f"wait for them to finish or stop them first")
            take(worker_lock_name(k, n))
        yield
    finally:
        for lock in held:
            lock.close()


def training_elsewhere(run_dir) -> bool:
    """Whether a live process is training ``run_dir`` now (it holds one of the directory's locks)."""
    run_dir = Path(run_dir)
    return run_dir.is_dir() and any(is_locked(p) for p in run_dir.glob(".train*.lock"))


def shard_indices(num_runs: int, worker: int, workers: int, group: int = 0) -> np.ndarray:
    """The runs worker ``worker`` of ``workers`` trains: a contiguous, balanced block of whole groups."""
    size = group if group else num_runs
    groups = np.array_split(np.arange(num_runs // size), workers)[worker]
    return (groups[:, None] * size + np.arange(size)[None, :]).reshape(-1)


def checkpoint_sources(run_dir) -> list[tuple[Path, Path]]:
    """Every (checkpoint, its metrics file) in a run directory: the single-process pair and any workers'."""
    run_dir = Path(run_dir)
    pairs = [(run_dir / CHECKPOINT_FILE, run_dir / METRICS_FILE)] if (run_dir / CHECKPOINT_FILE).exists() else []
    for path in sorted(run_dir.glob("checkpoint-w*of*.npz")):
        pairs.append((path, path.with_name(path.name.replace("checkpoint-", "metrics-").replace(".npz", ".csv"))))
    return pairs


@dataclass
class Restored:
    """Runs found in a run directory's checkpoints: the most advanced copy of each, and where it came from."""

    states: object  # RunState over the requested runs (fresh where a run has no checkpoint yet)
    sources: list  # per run: the (checkpoint, metrics) pair it came from, or None (no checkpoint held it)
    wall_seconds: float  # training time already spent (the longest of the sources: workers run in parallel)
    chunks: int


def sub_experiment(exp: Experiment, indices) -> Experiment:
    """The experiment restricted to the runs at ``indices`` (a worker's share)."""
    indices = np.asarray(indices)
    take = lambda x: jnp.asarray(np.asarray(x)[indices])  # noqa: E731 - one slice of the runs axis
    env_params = jax.tree_util.tree_map(take, jax.device_get(exp.trainer.inputs.env_params))
    trainer = Trainer(exp.trainer.config, exp.env, env_params, hyperparams(exp.config))
    return dataclasses.replace(exp, spec=exp.spec.subset(indices), keys=take(exp.keys), trainer=trainer)


def restore(exp: Experiment, run_dir, fingerprint: str, fresh=None) -> Restored:
    """Gather ``exp``'s runs from every checkpoint in ``run_dir`` (any worker layout), most advanced copy first.

    Runs without a checkpoint come from ``fresh`` (a RunState over ``exp``'s runs) when given. Raises
    RunDirError for a corrupt checkpoint, one trained under another config, or a run that is missing
    when there is no ``fresh`` state to start it from.
    """
    full_template = state_template(exp.trainer, exp.keys)
    want = {label: i for i, label in enumerate(exp.spec.labels)}
    best: dict[int, tuple] = {}
    wall, chunks = 0.0, 0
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
        if i in best:
            _, leaves, j, _ = best[i]
            return np.asarray(leaves[leaf][j])
        return fresh_leaves[leaf][i]

    treedef = jax.tree_util.tree_structure(full_template)
    leaves = [np.stack([pick(i, leaf) for i in range(len(exp.spec))]) for leaf in range(treedef.num_leaves)]
    states = jax.tree_util.tree_unflatten(treedef, leaves)
    sources = [best[i][3] if i in best else None for i in range(len(exp.spec))]
    return Restored(states=states, sources=sources, wall_seconds=wall, chunks=chunks)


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


def train(cfg: ExperimentConfig, explicit=None, worker: tuple[int, int] | None = None,
          ) -> tuple[Path, FitResult | None]:
    """Train the runs of ``cfg`` (or worker ``k`` of ``n``'s share) into its run directory; resumable.

    Everything is validated (the config builds: map, env, trainer) before the run directory is created.
    With ``cfg.resume`` the run's own config.json is used; ``explicit`` (the fields given on the command
    line) may not contradict it. A finished run is left as it is (None is returned for its result).
    A worker finds its runs in whatever checkpoints the directory holds (any earlier worker count) and
    writes its own checkpoint and metrics file; ``jaxnav.experiment.workers`` runs the workers.
    """
    k, n = worker if worker is not None else (0, 1)
    if cfg.extend and not cfg.resume:
        cfg, explicit = start_extension(cfg, explicit), None
    cfg = resume_config(cfg, explicit) if cfg.resume else resolve_run_group(cfg)
    check_out_dir(default_out(cfg))
    full = build(cfg)
    groups = len(full.spec) // cfg.run_group if cfg.run_group else 1
    if n > groups:
        raise RunDirError(f"{n} workers for {groups} group(s) of runs (run_group {cfg.run_group}): a worker trains whole "
                          f"groups; use at most {groups} workers or a smaller --run-group")
    exp = full if n == 1 else sub_experiment(full, shard_indices(len(full.spec), k, n, cfg.run_group))
    needed = exp.trainer.check_memory()
    out, cfg, has_checkpoint = prepare_run_dir(cfg, shared=n > 1)
    with training_lock(out, (k, n)):  # released when training ends, however it ends
        has_checkpoint = bool(checkpoint_sources(out))  # as the lock found it: the last holder may just have written one
        fingerprint = stored_fingerprint(out)
        ckpt_name, metrics_name = shard_files(k, n)
        if cfg.resume and not has_checkpoint:
            print(f"jaxnav: {out} has no checkpoint yet (it was stopped before its first one); training from the "
                  f"start", flush=True)
        chunks_done, wall_before = 0, 0.0
        states = exp.trainer.init(exp.keys)
        if has_checkpoint:
            restored = restore(exp, out, fingerprint, fresh=states)
            states, chunks_done, wall_before = restored.states, restored.chunks, restored.wall_seconds
            if exp.trainer.all_done(states):
                write_metrics_csv(out / metrics_name, metrics_table(states, exp.spec))
                if n > 1:
                    done = FitResult(states=states, wall_seconds=0.0, env_steps=0, chunks=chunks_done,
                                     total_wall_seconds=wall_before)
                    _atomic_write(out / f"status-w{k}of{n}.json", json.dumps(_status(states, exp, k, n, done)))
                print(f"jaxnav: {out} has finished all {cfg.episodes} episodes{'' if n == 1 else f' of worker {k}'}; "
                      f"nothing to train (checkpoint left as it is, {metrics_name} rewritten from it)", flush=True)
                return out, None
            states = jax.device_put(states)
        logger = TensorBoardLogger(out / TB_DIR / (f"w{k}of{n}" if n > 1 else ""), exp.spec,
                                   already=np.asarray(states.episode))

        def save_metrics(s):
            write_metrics_csv(out / metrics_name, metrics_table(s, exp.spec))
            if n > 1:
                _atomic_write(out / f"status-w{k}of{n}.json", json.dumps(_status(s, exp, k, n)))

        def on_chunk(s, c):
            logger.log(s, c)
            if n > 1:
                _atomic_write(out / f"status-w{k}of{n}.json", json.dumps(_status(s, exp, k, n)))

        print(f"jaxnav: {len(exp.spec)} runs ({', '.join(f'{r}/seed{s}' for r, s in exp.spec.labels)}), "
              f"{cfg.episodes} episodes each, ~{needed / 2**20:.0f} MiB state, devices: "
              f"{[str(d) for d in jax.local_devices()]}", flush=True)
        try:
            # metrics.csv is written with every checkpoint, so the two always describe the same episodes.
            result = fit(exp.trainer, states, labels=exp.spec.names, checkpoint_path=out / ckpt_name,
                         checkpoint_every=cfg.checkpoint_every, chunks_done=chunks_done, progress=cfg.progress,
                         on_chunk=on_chunk, wall_seconds_before=wall_before, on_checkpoint=save_metrics,
                         meta={"config_fingerprint": fingerprint, "labels": [list(x) for x in exp.spec.labels],
                               "worker": [k, n]})
        except TrainingInterrupted as stopped:
            logger.log(stopped.states, stopped.chunks)
            logger.close()
            raise
        except TrainingDiverged:
            logger.close()
            raise
        logger.close()
        if n > 1:  # the parent writes the run's summary from every worker's status
            _atomic_write(out / f"status-w{k}of{n}.json", json.dumps(_status(result.states, exp, k, n, result)))
            return out, result
        steps = int(np.asarray(result.states.total_steps).sum())
        # Totals cover every session whose work reached a checkpoint (time lost to a hard kill is not counted);
        # "this_session" is the call that finished the run.
        summary = {
            "runs": [f"{r}/seed{s}" for r, s in exp.spec.labels],
            "episodes_done": np.asarray(result.states.episode).tolist(),
            "env_steps": steps,
            "wall_seconds": result.total_wall_seconds,
            "env_steps_per_second": steps / max(result.total_wall_seconds, 1e-9),
            "compile_seconds": result.compile_seconds,
            "workers": 1,
            "this_session": {"env_steps": result.env_steps, "wall_seconds": result.wall_seconds,
                             "env_steps_per_second": result.env_steps / max(result.wall_seconds, 1e-9)},
            "devices": [str(d) for d in jax.local_devices()],
            "jax_version": jax.__version__,
            "jaxnav_commit": code_version(),
        }
        _atomic_write(out / SUMMARY_FILE, json.dumps(summary, indent=2))
        return out, result


def _status(states, exp: Experiment, k: int, n: int, result: FitResult | None = None) -> dict:
    """What a worker reports to the parent (a small JSON file beside its checkpoint)."""
    status = {"worker": k, "workers": n, "runs": [f"{r}/seed{s}" for r, s in exp.spec.labels],
              "episodes": np.asarray(states.episode).tolist(), "env_steps": int(np.asarray(states.total_steps).sum()),
              "finished": result is not None}
    if result is not None:
        status.update(wall_seconds=result.total_wall_seconds, session_wall_seconds=result.wall_seconds,
                      session_env_steps=result.env_steps, compile_seconds=result.compile_seconds)
    return status


def code_version() -> str:
    """The git commit of the jaxnav checkout (with '+dirty' for local changes), or the package version."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return jaxnav.__version__


def _parsed_config_fingerprint(run_dir) -> str:
    """The hash those versions took: the parsed config (fields missing from the file at their defaults),
    with the list fields as the text the file holds, since they were strings then."""
    data = json.loads(read_config(run_dir).to_json())
    written = json.loads((Path(run_dir) / CONFIG_FILE).read_text())
    data.update({k: v for k, v in written.items() if isinstance(v, str) and isinstance(data.get(k), list)})
    return _fingerprint(data)


def check_fingerprint(run_dir, meta: dict, fingerprint: str) -> None:
    """Refuse a checkpoint trained under another config.json (one edited after training).

    ``fingerprint`` is the file's (``stored_fingerprint``); checkpoints written by jaxnav versions that
    hashed the parsed config instead (December 2026, before file fingerprints) match that hash."""
    stored = meta.get("config_fingerprint")
    if stored is not None and stored != fingerprint and stored != _parsed_config_fingerprint(run_dir):
        raise RunDirError(f"{run_dir}: {CONFIG_FILE} does not match the configuration {CHECKPOINT_FILE} was trained "
                          f"with (was it edited?); restore the original {CONFIG_FILE}")


def load_trained(run_dir, with_rows: bool = False):
    """Rebuild the experiment of a run directory and load its checkpointed state, from one process's
    checkpoint or any workers' (clear errors otherwise); with ``with_rows`` also the metrics rows written
    with those checkpoints."""
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    try:
        exp = build(cfg)
    except (ValueError, jaxnav.MapError) as err:
        raise RunDirError(f"{run_dir}: config.json cannot be built ({err})") from None
    restored = restore(exp, run_dir, stored_fingerprint(run_dir))
    states = jax.device_put(restored.states)
    if with_rows:
        return exp, states, restored_rows(exp, restored)
    return exp, states
