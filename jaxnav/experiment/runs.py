"""The runs axis of an experiment: reward variants x seeds, their labels and their per-episode table.

The learner knows runs only as a leading array axis of env params and keys; which reward variant and
seed each run is, and how its episodes are tabulated, is the experiment's business.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.env import EnvParams
from jaxnav.experiment.study import named_weights
from jaxnav.sac.train import ConfigError, RunState


@dataclass(frozen=True)
class RunSpec:
    """Labels (reward variant, seed) of the runs axis, in order."""

    labels: tuple[tuple[str, int], ...]

    @classmethod
    def product(cls, rewards: Sequence[str], seeds: Sequence[int]) -> "RunSpec":
        """Every reward variant x every seed, reward-major."""
        return cls(tuple((r, int(s)) for r in rewards for s in seeds))

    @property
    def rewards(self) -> tuple[str, ...]:
        """The reward variants, in order of first appearance."""
        return tuple(dict.fromkeys(r for r, _ in self.labels))

    @property
    def seeds(self) -> tuple[int, ...]:
        """The seeds, in order of first appearance."""
        return tuple(dict.fromkeys(s for _, s in self.labels))

    def __len__(self) -> int:
        return len(self.labels)

    @property
    def names(self) -> tuple[str, ...]:
        """Each run named for messages: 'reward RFAC, seed 0'."""
        return tuple(f"reward {r}, seed {s}" for r, s in self.labels)

    def subset(self, indices) -> "RunSpec":
        """The runs at ``indices``, in that order."""
        return RunSpec(tuple(self.labels[int(i)] for i in indices))


def variant_weights(rewards: Sequence[str]) -> np.ndarray:
    """The weight vectors of reward variants (one row each, in order): where a training turns the names
    into weights, once; ConfigError names an unknown one."""
    if not tuple(rewards):
        raise ConfigError("at least one reward variant is needed")
    try:
        return np.stack([named_weights(r) for r in rewards])
    except ValueError as err:
        raise ConfigError(str(err)) from None


def build_runs(env_params: EnvParams, rewards: Sequence[str], seeds: Sequence[int], weights=None):
    """Stack ``env_params`` over rewards x seeds (reward-major); returns (batched params, keys, RunSpec).

    ``weights`` are the variants' weight vectors when the caller has them (``variant_weights(rewards)``)."""
    rewards = tuple(rewards)
    seeds = tuple(int(s) for s in seeds)
    if not rewards:
        raise ConfigError("at least one reward variant is needed")
    if not seeds:
        raise ConfigError("at least one seed is needed")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds must be distinct, got {list(seeds)}")
    weights = variant_weights(rewards) if weights is None else np.asarray(weights)
    spec = RunSpec.product(rewards, seeds)
    weights = np.repeat(weights, len(seeds), axis=0)
    n = len(spec)
    batched = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n,) + jnp.shape(x)), env_params)
    batched = batched.replace(reward_weights=jnp.asarray(weights))
    # Stacked on the host: jnp.stack of thousands of device arrays compiles one concatenate of them all, in
    # time that grows with the square of the run count (minutes for 10,000 runs, beyond the reach of Ctrl-C).
    keys = jnp.asarray(np.stack([np.asarray(jax.random.PRNGKey(seed)) for _, seed in spec.labels]))
    return batched, keys, spec


def shard_indices(num_runs: int, worker: int, workers: int, group: int = 0) -> np.ndarray:
    """The runs worker ``worker`` of ``workers`` trains: a contiguous, balanced block of whole groups."""
    size = group if group else num_runs
    groups = np.array_split(np.arange(num_runs // size), workers)[worker]
    return (groups[:, None] * size + np.arange(size)[None, :]).reshape(-1)


def metrics_table(states: RunState, spec: RunSpec) -> dict[str, np.ndarray]:
    """Flatten per-run, per-episode metrics into columns (one row per run and finished episode)."""
    m = jax.device_get(states.metrics)
    done = np.asarray(states.episode)
    cols: dict[str, list] = {k: [] for k in ("reward", "seed", "episode", "return", "steps", "done_reason",
                                             "final_x", "final_y", "final_theta", "critic_loss", "actor_loss",
                                             "alpha_loss", "alpha")}
    for i, (reward, seed) in enumerate(spec.labels):
        n = int(min(done[i], m.steps.shape[1]))
        cols["reward"] += [reward] * n
        cols["seed"] += [seed] * n
        cols["episode"] += list(range(1, n + 1))
        cols["return"] += m.episode_return[i, :n].tolist()
        cols["steps"] += m.steps[i, :n].tolist()
        cols["done_reason"] += m.done_reason[i, :n].tolist()
        cols["final_x"] += m.final_pose[i, :n, 0].tolist()
        cols["final_y"] += m.final_pose[i, :n, 1].tolist()
        cols["final_theta"] += m.final_pose[i, :n, 2].tolist()
        cols["critic_loss"] += m.critic_loss[i, :n].tolist()
        cols["actor_loss"] += m.actor_loss[i, :n].tolist()
        cols["alpha_loss"] += m.alpha_loss[i, :n].tolist()
        cols["alpha"] += m.alpha[i, :n].tolist()
    return {k: np.asarray(v) for k, v in cols.items()}


__all__ = ["RunSpec", "variant_weights", "build_runs", "shard_indices", "metrics_table"]
