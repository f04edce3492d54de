"""Jitted env functions and made tasks shared by the test files: each program is traced once per static env
configuration (params are data, so every reward, start and map of one shape reuses it), not once per call."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav.experiment.study import STUDY_REWARDS


@functools.lru_cache(maxsize=None)
def step_env(env: jaxnav.NavEnv):
    """``jax.jit(env.step_env)``, one per env configuration."""
    return jax.jit(env.step_env)


@functools.lru_cache(maxsize=None)
def reset_to(env: jaxnav.NavEnv):
    """``jax.jit(env.reset_to)``, one per env configuration."""
    return jax.jit(env.reset_to)


@functools.lru_cache(maxsize=None)
def batch_reset(env: jaxnav.NavEnv):
    """``jax.jit(jax.vmap(env.reset))`` over a batch of keys with shared params, one per env configuration."""
    return jax.jit(jax.vmap(env.reset, in_axes=(0, None)))


@functools.lru_cache(maxsize=None)
def made(map_name: str = "paper", reward: str | None = None, **overrides):
    """``jaxnav.make(map_name, reward=...)`` (a core or a screened reward, by name), built once per arguments."""
    if reward is not None:
        overrides["reward"] = STUDY_REWARDS.get(reward, reward)
    return jaxnav.make(map_name, **overrides)


def step_from(pose, action, reward: str = "SHAPED", map_name: str = "empty", **overrides):
    """One jitted ``step_env`` from a reset at ``pose`` on a made task; the outputs as NumPy arrays."""
    env, params = made(map_name, reward, **overrides)
    _, state = reset_to(env)(jnp.asarray(pose, jnp.float32), params)
    out = step_env(env)(None, state, jnp.asarray(action, jnp.float32), params)
    return jax.tree_util.tree_map(np.asarray, out)
