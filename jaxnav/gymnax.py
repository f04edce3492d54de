"""``NavEnv`` as a gymnax ``Environment``, for the trainers that take one (rejax, PureJaxRL, Stoix); needs the
``gymnax`` extra: ``pip install jaxnav[gymnax]``.

``jaxnav.gymnax.make(...)`` takes ``jaxnav.make``'s arguments and returns ``(env, params)`` as
``gymnax.make(env_id)`` does: ``env.action_space(params)``, ``env.observation_space(params)`` (the bounds of the
Gymnasium adapter), ``env.default_params``, ``env.num_actions``, ``env.name``, and ``params.max_steps_in_episode``
(the 300-step limit of Table 5). gymnax's own wrappers (``gymnax.wrappers.purerl.LogWrapper``,
``FlattenObservationWrapper``) run on it.

gymnax's ``step`` auto-resets and returns, on the gymnax installed:

- gymnax 0.0.x (what rejax 0.1.3 and PureJaxRL unpack; the extra pins it): ``(obs, state, reward, done, info)``,
  ``done`` = terminated or truncated, with ``info["terminated"]``, ``info["truncated"]`` and ``info["discount"]``
  (0 only when terminated) for a trainer that bootstraps through time-limit ends;
- gymnax 1.x: ``(obs, state, reward, terminated, truncated, info)``, truncated from gymnax's
  ``is_truncated`` (``state.time >= params.max_steps_in_episode``).

The module imports the ``gymnax`` package by its absolute name; ``jaxnav.gymnax`` does not shadow it.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from gymnax.environments import environment, spaces

from jaxnav._adapters import build as _build
from jaxnav._adapters import observation_bounds
from jaxnav.env import EnvParams, EnvState, NavEnv
from jaxnav.env import make as _make_nav

# gymnax 1.0 moved the time limit out of step_env into is_truncated and made step return six values.
STEP_RETURNS_TRUNCATED = hasattr(environment.Environment, "is_truncated")


class GymnaxNavEnv(environment.Environment):
    """A ``NavEnv`` and its default ``EnvParams`` as a gymnax ``Environment`` (Box(2,) [-1, 1] actions)."""

    def __init__(self, env: NavEnv | None = None, params: EnvParams | None = None, **make_kwargs: Any):
        super().__init__()
        self.nav, self._params = _build(env, params, make_kwargs)

    def __repr__(self) -> str:
        return f"GymnaxNavEnv({self.nav!r})"

    @property
    def default_params(self) -> EnvParams:
        """The params this env was built with (``gymnax``'s step uses them when given none)."""
        return self._params

    def step_env(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """One bare ``NavEnv.step_env`` as gymnax's ``step`` expects it: (obs, state, reward, done, info), done
        the end of the episode on gymnax 0.0.x and termination alone on gymnax 1.x (which adds truncation)."""
        obs, state, reward, terminated, truncated, info = self.nav.step_env(key, state, action, params)
        info = dict(info, terminated=terminated, truncated=truncated)
        done = terminated if STEP_RETURNS_TRUNCATED else terminated | truncated
        return obs, state, reward, done, info

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """``NavEnv.reset_env``: at ``params.start``, or a random start when the env has them."""
        return self.nav.reset_env(key, params)

    def get_obs(self, state: EnvState, params: EnvParams | None = None, key: jax.Array | None = None) -> jax.Array:
        """The observation of ``state`` (``NavEnv.get_obs``)."""
        return self.nav.get_obs(state, self._params if params is None else params)

    @property
    def name(self) -> str:
        """The environment's name (``NavEnv.name``)."""
        return self.nav.name

    @property
    def num_actions(self) -> int:
        """Action dimensions: (v, omega)."""
        return self.nav.action_size

    def action_space(self, params: EnvParams | None = None) -> spaces.Box:
        """Box(2,) float32 in [-1, 1]: (v, omega), the same for every params."""
        return spaces.Box(-1.0, 1.0, (self.nav.action_size,), jnp.float32)

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        """Box(observation_size,) float32 with the Gymnasium adapter's finite bounds for ``params`` (the default
        params if None); traced params (vmap over tasks) give traced bounds of the same shape."""
        low, high = observation_bounds(self.nav, self._params if params is None else params)
        return spaces.Box(low, high, (self.nav.observation_size,), jnp.float32)


def make(map: Any = "paper", reward: Any = "RFAC", **overrides: Any) -> tuple[GymnaxNavEnv, EnvParams]:
    """``(env, params)`` as ``gymnax.make`` returns them, for the task ``jaxnav.make(map, reward, **overrides)``
    builds (checked there: a JaxnavError names a bad argument)."""
    env = GymnaxNavEnv(*_make_nav(map, reward, **overrides))
    return env, env.default_params


__all__ = ["GymnaxNavEnv", "make", "STEP_RETURNS_TRUNCATED"]
