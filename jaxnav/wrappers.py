"""Adapters from ``NavEnv`` to other RL interfaces: brax ``Env``, gymnasium ``Env``, and a gymnax-style logger.

- ``BraxNavEnv`` is a ``brax.envs.base.Env`` over one environment, without auto-reset (brax's training
  wrappers add episodes, vmap and auto-reset). ``done`` is terminated or truncated; the 300-step limit
  of Table 5 is reported in ``info["truncation"]``. brax's own ``EpisodeWrapper`` recomputes
  ``truncation`` from its step counter as ``1 - done`` and so would turn our time-limit ends into
  terminal ones; train with ``wrap_env_fn=wrap_for_training`` (keeps our truncation), or build the
  env with ``time_limit=False`` and pass ``episode_length=params.max_steps`` to brax's default wrap.
- ``GymnasiumNavEnv`` (``gymnasium.make("jaxnav/Nav-v0")`` once ``jaxnav.wrappers`` or
  ``jaxnav.gymnasium_env`` is imported, or ``gymnasium.make("jaxnav.gymnasium_env:jaxnav/Nav-v0")``,
  which skips the brax import) lives in ``jaxnav.gymnasium_env`` and is imported lazily, so the core
  package does not need gymnasium.
- ``LogWrapper`` adds episode return / length / end-reason bookkeeping to the auto-resetting
  gymnax-style ``NavEnv.step``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import contextlib
import io

# brax imports mujoco.mjx, which prints "Failed to import warp" when the optional warp GPU package is
# absent; that line is noise for a CPU or CUDA user of this env, so it is kept off stdout.
with contextlib.redirect_stdout(io.StringIO()):
    from brax.envs.base import Env as BraxEnv
    from brax.envs.base import State as BraxState
    from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper, VmapWrapper
from flax import struct

from jaxnav._compat import ensure_brax_compat
from jaxnav._adapters import GYMNASIUM_ID, register_gymnasium
from jaxnav._adapters import build as _build
from jaxnav.env import DONE_REASONS, RUNNING, TRUNCATED, EnvParams, EnvState, NavEnv
from jaxnav.errors import JaxnavError, check_key, integer
from jaxnav.errors import flag as _flag
from jaxnav.rewards import REWARD_COMPONENTS

# Per-step brax metrics: the weighted reward terms (they sum to the reward) and a one-hot of the end
# reason; brax's EpisodeWrapper sums them over an episode, so the reason metrics count how it ended.
REWARD_METRICS = tuple(f"reward_{name}" for name in REWARD_COMPONENTS)
DONE_METRICS = DONE_REASONS[1:]

ensure_brax_compat()  # brax 0.14's trainers call jax.device_put_replicated, removed in jax 0.10


class BraxNavEnv(BraxEnv):
    """A ``NavEnv`` + ``EnvParams`` as a brax ``Env`` (single environment, no auto-reset).

    Args:
        env: the env; with ``params``, or neither (then ``make_kwargs`` build both).
        params: its params, checked as ``jaxnav.make`` checks its own.
        time_limit: report the step limit as truncation (``info["truncation"]``); False leaves it to brax's
            ``episode_length``.
        **make_kwargs: ``jaxnav.make`` arguments (``map``, ``reward``, overrides) when no env is given.

    Raises:
        JaxnavError: a wrong argument, named.
    """

    def __init__(self, env: NavEnv | None = None, params: EnvParams | None = None, *, time_limit: bool = True,
                 **make_kwargs: Any):
        self.env, self.params = _build(env, params, make_kwargs)
        self.time_limit = _flag("time_limit", time_limit)

    def __repr__(self) -> str:
        return f"BraxNavEnv({self.env!r}, time_limit={self.time_limit})"

    @property
    def observation_size(self) -> int:
        """Observation length (46 for 36 beams; 6 more with the target frame, 3 with the path hint)."""
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        """Action length: (v, omega) in [-1, 1]."""
        return self.env.action_size

    @property
    def backend(self) -> str:
        """Name of the simulator: jaxnav's own kinematics, no brax physics pipeline."""
        return "jaxnav"

    def _metrics(self, components: jax.Array, reason: jax.Array, nonfinite: jax.Array) -> dict[str, jax.Array]:
        """Scalar per-step metrics: weighted reward terms, end-reason one-hot, non-finite-action flag."""
        weighted = self.params.reward_weights * components
        metrics = {name: weighted[i] for i, name in enumerate(REWARD_METRICS)}
        for code, name in enumerate(DONE_REASONS):
            if code != RUNNING:
                metrics[name] = (reason == code).astype(jnp.float32)
        metrics["action_nonfinite"] = nonfinite.astype(jnp.float32)
        return metrics

    def reset(self, rng: jax.Array) -> BraxState:
        """Start an episode at ``params.start``; ``rng`` (one PRNG key, else a JaxnavError) is kept in
        ``info["rng"]`` for later steps."""
        check_key(rng)
        rng, key = jax.random.split(rng)
        obs, env_state = self.env.reset_env(key, self.params)
        zero = jnp.zeros((), jnp.float32)
        reason = jnp.asarray(RUNNING, jnp.int32)
        components = jnp.zeros((len(REWARD_COMPONENTS),), jnp.float32)
        info = {
            "rng": rng,
            "truncation": zero,
            "done_reason": reason,
            "reward_components": components,
            "applied_action": jnp.zeros((self.action_size,), jnp.float32),
        }
        return BraxState(pipeline_state=env_state, obs=obs, reward=zero, done=zero,
                         metrics=self._metrics(components, reason, jnp.zeros((), bool)), info=info)

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        """One bare ``NavEnv.step_env``: done = terminated or truncated, no reset. ``state`` is the brax State
        ``reset`` or ``step`` returned, ``action`` (v, omega) (else a JaxnavError)."""
        if not isinstance(state, BraxState) or not isinstance(state.info, dict) or "rng" not in state.info:
            raise JaxnavError(f"state must be the brax State that reset or step returned, got {type(state).__name__}")
        rng, key = jax.random.split(state.info["rng"])
        obs, env_state, reward, terminated, truncated, env_info = self.env.step_env(
            key, state.pipeline_state, action, self.params)
        reason = env_info["done_reason"]
        if not self.time_limit:
            truncated = jnp.zeros_like(truncated)
            reason = jnp.where(reason == TRUNCATED, RUNNING, reason).astype(jnp.int32)
        done = (terminated | truncated).astype(jnp.float32)
        info = dict(state.info, rng=rng, truncation=truncated.astype(jnp.float32), done_reason=reason,
                    reward_components=env_info["reward_components"], applied_action=env_info["applied_action"])
        # Keep keys that outer wrappers added (brax's EvalWrapper puts "reward" there).
        metrics = dict(state.metrics, **self._metrics(env_info["reward_components"], reason,
                                                      env_info["action_nonfinite"]))
        return state.replace(pipeline_state=env_state, obs=obs, reward=reward, done=done, metrics=metrics,
                             info=info)


class NavEpisodeWrapper(EpisodeWrapper):
    """brax ``EpisodeWrapper`` that also keeps the inner env's own time-limit truncation."""

    def __init__(self, env: BraxEnv, episode_length: int, action_repeat: int):
        if not isinstance(env, BraxEnv):
            raise JaxnavError(f"env must be a brax Env (BraxNavEnv, or one wrapping it), got {type(env).__name__}")
        super().__init__(env, integer("episode_length", episode_length, low=1),
                         integer("action_repeat", action_repeat, low=1))

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        """brax episode step, then truncation = brax's time limit OR the env's ``done_reason == truncated``."""
        if not isinstance(state, BraxState):
            raise JaxnavError(f"state must be the brax State that reset or step returned, got {type(state).__name__}")
        state = super().step(state, action)
        env_truncated = (state.info["done_reason"] == TRUNCATED).astype(jnp.float32)
        state.info["truncation"] = jnp.maximum(state.info["truncation"], env_truncated)
        return state


def wrap_for_training(env: BraxEnv, episode_length: int = 1000, action_repeat: int = 1,
                      randomization_fn=None) -> BraxEnv:
    """Drop-in for ``brax.envs.training.wrap`` (pass as ``wrap_env_fn``) that keeps env truncation."""
    if randomization_fn is not None:
        raise JaxnavError("randomization_fn is not supported: jaxnav has no brax System to randomise; vary "
                          "EnvParams instead")
    if not isinstance(env, BraxEnv):
        raise JaxnavError(f"env must be a brax Env (BraxNavEnv), got {type(env).__name__}")
    return AutoResetWrapper(NavEpisodeWrapper(VmapWrapper(env), episode_length, action_repeat))


# ------------------------------------------------------------------------------------------------
# gymnax-style episode logger
# ------------------------------------------------------------------------------------------------


@struct.dataclass
class LogEnvState:
    """``EnvState`` plus running and last-finished episode statistics."""

    env_state: EnvState
    episode_return: jax.Array  # () float32, return of the running episode
    episode_length: jax.Array  # () int32
    returned_episode_return: jax.Array  # () float32, return of the last finished episode
    returned_episode_length: jax.Array  # () int32
    returned_done_reason: jax.Array  # () int32, how the last finished episode ended (RUNNING if none yet)


class LogWrapper:
    """Wrap ``NavEnv`` (auto-resetting ``step``) to record episode returns, lengths and end reasons."""

    def __init__(self, env: NavEnv):
        if not isinstance(env, NavEnv):
            raise JaxnavError(f"env must be a jaxnav NavEnv, got {type(env).__name__}")
        self.env = env

    def __getattr__(self, name: str):
        """Forward everything else (observation_size, default_params, ...) to the wrapped env."""
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, key: jax.Array, params: EnvParams | None = None) -> tuple[jax.Array, LogEnvState]:
        """Reset the inner env with zeroed episode statistics."""
        obs, env_state = self.env.reset(key, params)
        zf, zi = jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32)
        return obs, LogEnvState(env_state, zf, zi, zf, zi, jnp.asarray(RUNNING, jnp.int32))

    def step(self, key: jax.Array, state: LogEnvState, action: jax.Array, params: EnvParams | None = None):
        """Auto-resetting step; ``info`` gains ``returned_episode`` and the last episode's statistics."""
        if not isinstance(state, LogEnvState):
            raise JaxnavError(f"state must be the LogEnvState that reset or step returned, got {type(state).__name__}")
        obs, env_state, reward, terminated, truncated, info = self.env.step(key, state.env_state, action, params)
        done = terminated | truncated
        ret = state.episode_return + reward
        length = state.episode_length + 1
        new = LogEnvState(
            env_state=env_state,
            episode_return=jnp.where(done, 0.0, ret),
            episode_length=jnp.where(done, 0, length),
            returned_episode_return=jnp.where(done, ret, state.returned_episode_return),
            returned_episode_length=jnp.where(done, length, state.returned_episode_length),
            returned_done_reason=jnp.where(done, info["done_reason"], state.returned_done_reason),
        )
        info = dict(info, returned_episode=done, returned_episode_return=new.returned_episode_return,
                    returned_episode_length=new.returned_episode_length,
                    returned_done_reason=new.returned_done_reason)
        return obs, new, reward, terminated, truncated, info


# ------------------------------------------------------------------------------------------------
# gymnasium (optional dependency; the class lives in jaxnav.gymnasium_env)
# ------------------------------------------------------------------------------------------------


def __getattr__(name: str):
    """Import ``GymnasiumNavEnv`` (and gymnasium) only when it is asked for."""
    if name == "GymnasiumNavEnv":
        from jaxnav.gymnasium_env import GymnasiumNavEnv

        return GymnasiumNavEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# The gymnasium id is registered by `import jaxnav` (as soon as gymnasium is imported), not here.

# GymnasiumNavEnv is the lazy attribute above, which static analysis cannot see (F822 on its line only).
__all__ = ["BraxNavEnv", "NavEpisodeWrapper", "wrap_for_training", "LogWrapper", "LogEnvState",
           "GymnasiumNavEnv",  # noqa: F822
           "register_gymnasium", "GYMNASIUM_ID", "REWARD_METRICS", "DONE_METRICS"]
