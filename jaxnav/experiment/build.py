"""From a configuration to the objects it describes: the env, the runs axis and the trainer.

Nothing here touches a run directory or allocates the training state on a device; ``build`` is what
every command does first, so a config that cannot be built is refused before anything is written.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import maps, rollout
from jaxnav.env import EnvParams, NavEnv, ensure_path_distance, ensure_time_to_go, make
from jaxnav.experiment.config import ExperimentConfig
from jaxnav.experiment.runs import RunSpec, build_runs, variant_weights
from jaxnav.planner import make_planner
from jaxnav.sac.buffer import ReplayBuffer, Transition, buffer_from
from jaxnav.sac.train import (ConfigError, SACConfig, SACHyperparams, Trainer, check_fits, sharded_devices,
                              tree_bytes)

# The key the demonstrations' starts are drawn with: one set of starts for every run and seed, part of the task
# like the map, so a run's demonstrations never depend on its seed or on the other runs.
DEMO_KEY = 0


@dataclass
class Experiment:
    """Everything built from a config: the env, the runs axis and the trainer."""

    config: ExperimentConfig
    env: NavEnv
    params: EnvParams  # unbatched
    spec: RunSpec
    keys: jax.Array
    trainer: Trainer


def sac_config(cfg: ExperimentConfig) -> SACConfig:
    """Static trainer configuration from an experiment config."""
    return SACConfig(episodes=cfg.episodes, max_episode_steps=cfg.max_steps, hidden=cfg.hidden,
                     batch_size=cfg.batch_size, buffer_size=cfg.buffer_size, chunk_steps=cfg.chunk_steps,
                     update_schedule=cfg.update_schedule, max_minibatches=cfg.max_minibatches,
                     demo_batch=cfg.demo_batch, run_group=max(cfg.run_group, 0))


def hyperparams(cfg: ExperimentConfig) -> SACHyperparams:
    """Traced SAC hyperparameters from an experiment config."""
    return SACHyperparams(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(SACHyperparams)})


def make_env(cfg: ExperimentConfig, weights=None):
    """The environment and unbatched params an experiment config describes; ``weights`` are its reward
    variants' weight vectors (``runs.variant_weights(cfg.rewards)``, computed here when not given)."""
    weights = variant_weights(cfg.rewards) if weights is None else weights
    if str(cfg.map).lower().endswith((".yaml", ".yml")):
        occupancy_map = maps.load(cfg.map)
    else:
        occupancy_map = maps.load(cfg.map, resolution=cfg.resolution)
    env, params = make(occupancy_map, reward=weights[0], start=cfg.start, target=cfg.target,
                       max_steps=cfg.max_steps, dt=cfg.dt, lidar_range=cfg.lidar_range,
                       theta_error=cfg.theta_error, integrator=cfg.integrator,
                       max_wheel_speed=cfg.max_wheel_speed, random_start_prob=cfg.random_start_prob,
                       min_linear_velocity=cfg.min_linear_velocity, target_frame=cfg.target_frame,
                       path_hint=cfg.path_hint, path_margin=cfg.path_margin)
    # The runs' rewards are set per run later; the fields must be there if any of them reads them.
    return env, ensure_time_to_go(env, ensure_path_distance(env, params, weights), weights)


def demonstrations(env: NavEnv, params: EnvParams, batched: EnvParams, starts: int) -> ReplayBuffer:
    """One demonstration buffer per run of ``batched`` (leading runs axis): the time-to-go planner's episodes
    from ``starts`` starts drawn as the env draws a training episode's start (from ``DEMO_KEY``), replayed
    under each run's params, so each run's rewards are its own."""
    keys = jax.random.split(jax.random.PRNGKey(DEMO_KEY), starts)
    _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    poses = np.asarray(jax.device_get(states.pose))
    planned = make_planner(env, params, method="time-to-go").demonstrations(poses)
    replayed = _replay_program(env)(batched, jnp.asarray(poses), jnp.asarray(planned["commands"]))
    replayed = {k: np.asarray(v) for k, v in jax.device_get(replayed).items()}
    lengths = replayed["valid"].sum(axis=-1)  # (runs, starts)
    if not (lengths == planned["steps"]).all():  # the replay must follow the planner's episodes step for step
        raise ConfigError(f"the demonstrations replayed to other episode lengths than the planner drove "
                          f"({int((lengths != planned['steps']).sum())} of {lengths.size} run x start episodes)")
    replayed = {k: v.reshape((v.shape[0], -1) + v.shape[3:]) for k, v in replayed.items()}
    valid = replayed.pop("valid")
    capacity = int(valid.sum(axis=1).max())
    buffers = [buffer_from(Transition(**{k: v[r] for k, v in replayed.items()}), valid[r], capacity)
               for r in range(valid.shape[0])]
    return jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *buffers)


def _replay_program(env: NavEnv):
    """``rollout.replay`` jitted over runs (their params) x starts (poses and commands)."""
    per_start = jax.vmap(lambda p, start, commands: rollout.replay(env, p, start, commands), in_axes=(None, 0, 0))
    return jax.jit(jax.vmap(per_start, in_axes=(0, None, None)))


def build(cfg: ExperimentConfig, demos: bool = True) -> Experiment:
    """Build env, runs and trainer (no device allocation of the training state yet); ConfigError or
    MapError name what cannot be built. The reward names become weights here, once. ``demos=False``: the
    trainer without the config's demonstrations (its state has the same shapes), for loading, checking or
    evaluating a run without planning them."""
    weights = variant_weights(cfg.rewards)
    try:
        env, params = make_env(cfg, weights)
    except maps.MapError:
        raise
    except (ValueError, TypeError) as err:
        raise ConfigError(str(err)) from None
    check_size(cfg, env, params, weights)
    batched, keys, spec = build_runs(params, cfg.rewards, cfg.seeds, weights)
    sac = sac_config(cfg)
    planned = demonstrations(env, params, batched, cfg.demo_starts) if cfg.demo_starts and demos else None
    if planned is None:
        sac = dataclasses.replace(sac, demo_batch=0)
    trainer = Trainer(sac, env, batched, hyperparams(cfg), demos=planned)
    return Experiment(config=cfg, env=env, params=params, spec=spec, keys=keys, trainer=trainer)


def check_size(cfg: ExperimentConfig, env: NavEnv, params: EnvParams, weights) -> None:
    """Refuse, before the runs are stacked, a config whose runs would not fit in memory: one run's training state
    and env params, measured on shapes alone (nothing is allocated), times the run count (``sac.train.check_fits``
    names the largest part). Stacking thousands of runs takes time and memory of its own, so a refusal comes
    first."""
    runs = len(cfg.rewards) * len(cfg.seeds)
    one, _, _ = build_runs(params, cfg.rewards[:1], cfg.seeds[:1], weights[:1])
    probe = Trainer(dataclasses.replace(sac_config(cfg), run_group=0, demo_batch=0), env, one, hyperparams(cfg))
    parts = {name: size * runs for name, size in probe.memory_parts().items()}
    parts["env params"] = tree_bytes(one) * runs
    check_fits(parts, runs, sharded_devices(runs))


def sub_experiment(exp: Experiment, indices) -> Experiment:
    """The experiment restricted to the runs at ``indices`` (a worker's share)."""
    indices = np.asarray(indices)
    take = lambda x: jnp.asarray(np.asarray(x)[indices])  # noqa: E731 - one slice of the runs axis
    env_params = jax.tree_util.tree_map(take, jax.device_get(exp.trainer.inputs.env_params))
    demos = exp.trainer.inputs.demos
    demos = None if demos is None else jax.tree_util.tree_map(take, jax.device_get(demos))
    trainer = Trainer(exp.trainer.config, exp.env, env_params, hyperparams(exp.config), demos=demos)
    return dataclasses.replace(exp, spec=exp.spec.subset(indices), keys=take(exp.keys), trainer=trainer)


__all__ = ["Experiment", "DEMO_KEY", "sac_config", "hyperparams", "make_env", "demonstrations", "build",
           "check_size", "sub_experiment"]
