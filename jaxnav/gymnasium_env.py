"""``NavEnv`` as a single gymnasium environment (needs the ``gym`` extra: ``pip install jaxnav[gym]``).

One jitted ``NavEnv.step_env`` per ``step`` (no auto-reset; gymnasium's caller resets), numpy in and out.
Terminated and truncated follow SPEC section 5; ``info["done_reason"]`` names the condition.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from jaxnav import maps
from jaxnav.env import DONE_REASONS, EnvParams, NavEnv, as_pose
from jaxnav.errors import JaxnavError, did_you_mean
from jaxnav.rewards import REWARD_COMPONENTS
from jaxnav._adapters import build as _build
from jaxnav._adapters import observation_bounds, register_gymnasium


RESET_OPTIONS = ("pose",)


class ResetNeeded(JaxnavError, RuntimeError):
    """``step`` or ``render`` before the first ``reset``."""


class GymnasiumNavEnv(gymnasium.Env):
    """The navigation task as a ``gymnasium.Env``: Box(46,) float32 observations (6 more with
    ``target_frame``, 3 with ``path_hint``), Box(2,) [-1, 1] actions."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # dt = 0.1 s, Table 5

    def __init__(self, env: NavEnv | None = None, params: EnvParams | None = None, render_mode: str | None = None,
                 **make_kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise JaxnavError(f"render_mode must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        self.env, self.params = _build(env, params, make_kwargs)
        self.render_mode = render_mode
        low, high = observation_bounds(self.env, self.params)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.env.action_size,), dtype=np.float32)
        self.metadata = dict(self.metadata, render_fps=int(round(1.0 / float(self.params.dt))))
        self._reset_fn = jax.jit(self.env.reset_env)
        self._reset_to_fn = jax.jit(self.env.reset_to)
        self._step_fn = jax.jit(self._step_with_key)
        self._key = None
        self._state = None
        self._poses: list[np.ndarray] = []

    def _step_with_key(self, key, state, action, params):
        key, sub = jax.random.split(key)
        return key, self.env.step_env(sub, state, action, params)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode as ``NavEnv.reset`` does (at ``params.start``, or a random start when the env
        has them), or at ``options["pose"]`` as ``NavEnv.reset_to`` does (D_ti of Eq. 6 measured from it);
        returns (obs, info). The pose is checked as ``jaxnav.make`` checks ``start``: finite, on the map,
        heading within the theta limits, farther than the collision distance from obstacles."""
        super().reset(seed=seed)
        pose = self._reset_pose(options)
        self._key, key = jax.random.split(jax.random.PRNGKey(int(self.np_random.integers(0, 2 ** 31 - 1))))
        if pose is None:
            obs, self._state = self._reset_fn(key, self.params)
        else:
            obs, self._state = self._reset_to_fn(pose, self.params)
        self._poses = [np.asarray(self._state.pose)]
        return np.asarray(obs, np.float32).copy(), {"done_reason": DONE_REASONS[0]}

    def _reset_pose(self, options) -> jax.Array | None:
        """The checked ``options["pose"]`` (None without one), or JaxnavError naming the option."""
        if options is None:
            return None
        if not isinstance(options, dict):
            raise JaxnavError(f"reset options must be a dict (keys: {', '.join(RESET_OPTIONS)}), got "
                              f"{type(options).__name__}")
        unknown = sorted(set(options) - set(RESET_OPTIONS), key=str)
        if unknown:
            raise JaxnavError(f"unknown reset option(s) {', '.join(map(repr, unknown))}"
                              f"{did_you_mean(unknown[0], RESET_OPTIONS)} (options: {', '.join(RESET_OPTIONS)})")
        if "pose" not in options:
            return None
        pose = as_pose(options["pose"], "options['pose']")
        maps.check_pose(self.params.map, pose, "options['pose']", float(self.params.collision_distance),
                        theta_limit=float(self.params.theta_limit))
        return pose

    def step(self, action):
        """Apply (v, omega); returns (obs, reward, terminated, truncated, info)."""
        if self._state is None:
            raise ResetNeeded("call reset() before step()")
        try:
            action = np.asarray(action, np.float32)
        except (TypeError, ValueError):
            raise JaxnavError(f"action must be {self.env.action_size} numbers (v, omega), got {action!r}") from None
        if action.size != self.env.action_size:
            raise JaxnavError(f"action must be {self.env.action_size} values (v, omega), got shape {action.shape}")
        action = jnp.asarray(action.reshape(self.env.action_size))
        self._key, (obs, self._state, reward, terminated, truncated, info) = self._step_fn(
            self._key, self._state, action, self.params)
        self._poses.append(np.asarray(self._state.pose))
        components = np.asarray(info["reward_components"])
        out_info = {
            "done_reason": DONE_REASONS[int(info["done_reason"])],
            "reward_components": {name: float(components[i]) for i, name in enumerate(REWARD_COMPONENTS)},
            "action_nonfinite": bool(info["action_nonfinite"]),
            "applied_action": np.asarray(info["applied_action"], np.float32).copy(),
        }
        return (np.asarray(obs, np.float32).copy(), float(reward), bool(terminated), bool(truncated), out_info)

    @property
    def pose(self) -> np.ndarray:
        """Current robot pose (x, y, theta)."""
        return np.asarray(self._state.pose).copy()

    @property
    def trajectory(self) -> np.ndarray:
        """Poses (T, 3) visited since the last reset, the start included."""
        return np.stack(self._poses)

    def render(self):
        """RGB array (H, W, 3) of the map, robot, lidar beams and the episode's path so far."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self._state is None:
            raise ResetNeeded("call reset() before render()")
        from jaxnav.render import render

        return render(self.params, poses=np.asarray(self._state.pose), ranges=np.asarray(self._state.ranges),
                      trajectory=self.trajectory)


register_gymnasium()

__all__ = ["GymnasiumNavEnv", "observation_bounds", "ResetNeeded", "RESET_OPTIONS"]
