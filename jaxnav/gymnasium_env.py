"""``NavEnv`` as gymnasium environments (needs the ``gym`` extra: ``pip install jaxnav[gym]``).

- ``GymnasiumNavEnv`` (``gymnasium.make("jaxnav/Nav-v0")``): one env, one jitted ``NavEnv.step_env`` per
  ``step`` (no auto-reset; gymnasium's caller resets), numpy in and out.
- ``GymnasiumNavVectorEnv`` (``gymnasium.make_vec("jaxnav/Nav-v0", num_envs=N)``): a ``gymnasium.vector.VectorEnv``
  of N envs whose ``step`` is one jitted, vmapped call for all of them, with Gymnasium 1.x's autoreset modes
  (next-step by default, as ``SyncVectorEnv``) and its per-env ``info`` arrays with ``_key`` masks.

Terminated and truncated follow SPEC section 5; ``info["done_reason"]`` names the condition.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from jaxnav import maps
from jaxnav.env import DONE_REASONS, EnvParams, NavEnv, as_pose
from jaxnav.errors import JaxnavError, did_you_mean
from jaxnav.errors import integer as _integer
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
        # Programs shared by every env of the same NavEnv configuration (compiled once, not once per env).
        self._reset_fn = functools.partial(_single_reset, self.env)
        self._reset_to_fn = functools.partial(_single_reset_to, self.env)
        self._step_fn = functools.partial(_single_step, self.env)
        self._key = None
        self._state = None
        self._poses: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode as ``NavEnv.reset`` does (at ``params.start``, or a random start when the env
        has them), or at ``options["pose"]`` as ``NavEnv.reset_to`` does (D_ti of Eq. 6 measured from it);
        returns (obs, info). The pose is checked as ``jaxnav.make`` checks ``start``: finite, on the map,
        heading within the theta limits, farther than the collision distance from obstacles."""
        super().reset(seed=seed)
        pose = self._reset_pose(options)
        self._key, key = jax.random.split(_key_from(self.np_random))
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
        _check_options(options, RESET_OPTIONS, "reset")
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


VECTOR_RESET_OPTIONS = ("reset_mask",)
SEED_HIGH = 2 ** 31 - 1  # a reset seed becomes one PRNGKey through np_random.integers(0, SEED_HIGH)


def _key_from(np_random: np.random.Generator) -> jax.Array:
    """The PRNGKey an env seeded with ``np_random`` draws at reset (``GymnasiumNavEnv.reset`` and the vector env
    draw it alike, so env i of a vector env reset with seed s starts as a single env reset with seed s + i)."""
    return jax.random.PRNGKey(int(np_random.integers(0, SEED_HIGH)))


class GymnasiumNavVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` copies of the task as a ``gymnasium.vector.VectorEnv``: Box(N, 46) float32 observations, Box(N,
    2) [-1, 1] actions; each ``step`` is one jitted call of ``NavEnv.step_env`` vmapped over every env.

    ``autoreset_mode`` is Gymnasium's: ``NEXT_STEP`` (the default, as ``SyncVectorEnv``: the step after an
    episode ends resets that env, with reward 0 and its reset info), ``SAME_STEP`` (the ending step returns the
    reset observation, the last one in ``info["final_obs"]`` and its info in ``info["final_info"]``) or
    ``DISABLED`` (``reset(options={"reset_mask": ...})`` resets the envs that ended). ``reset(seed=s)`` seeds env
    i with s + i (or ``seed[i]`` from a list), as ``SyncVectorEnv`` does; later episodes draw from each env's own
    JAX key. ``info`` holds per-env arrays and ``_key`` masks, as ``SyncVectorEnv`` builds them."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, env: NavEnv | None = None, params: EnvParams | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP, render_mode: str | None = None,
                 **make_kwargs: Any):
        self.num_envs = _integer("num_envs", num_envs, low=1)
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise JaxnavError(f"autoreset_mode must be one of {', '.join(m.value for m in AutoresetMode)}, got "
                              f"{autoreset_mode!r}") from None
        if render_mode is not None:
            raise JaxnavError(f"the vector env does not render (render_mode {render_mode!r}); render one "
                              "GymnasiumNavEnv(render_mode='rgb_array') instead")
        self.render_mode = None
        self.env, self.params = _build(env, params, make_kwargs)
        self.autoreset_mode = mode
        self.metadata = dict(self.metadata, autoreset_mode=mode, render_fps=int(round(1.0 / float(self.params.dt))))
        low, high = observation_bounds(self.env, self.params)
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(self.env.action_size,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._reset_fn = functools.partial(_vector_reset, self.env)
        self._step_fn = functools.partial(_vector_step, self.env, mode)
        self._keys = None  # (N, 2) device keys, one per env
        self._states = None  # EnvState with a leading N axis, on the device
        self._autoreset = np.zeros(self.num_envs, bool)  # envs whose episode ended on the last step

    # -- gymnasium's API --------------------------------------------------------------------------

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset every env (or those in ``options["reset_mask"]``); returns (obs, info). ``seed``: None, an int s
        (env i gets s + i) or one seed (or None) per env, as ``SyncVectorEnv`` takes them."""
        mask = self._reset_mask(options)
        if self._states is None and not mask.all():
            raise JaxnavError("the first reset must reset every env: call reset() without a reset_mask")
        seeds = self._seeds(seed)
        if isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
        seeded = np.array([s is not None for s in seeds]) & mask
        if self._keys is None or seeded.any():
            # A seeded env draws its key as a single env seeded alike does; the others, on the first reset,
            # from this vector env's np_random.
            ints = self.np_random.integers(0, SEED_HIGH, size=self.num_envs) if self._keys is None else np.zeros(
                self.num_envs, np.int64)
            for i in np.flatnonzero(seeded):
                ints[i] = seeding.np_random(seeds[i])[0].integers(0, SEED_HIGH)
            fresh = jax.vmap(jax.random.PRNGKey)(jnp.asarray(ints, jnp.uint32))
            keys = fresh if self._keys is None else jnp.where(jnp.asarray(seeded)[:, None], fresh, self._keys)
        else:
            keys = self._keys
        self._keys, self._states, obs = self._reset_fn(keys, self._states, jnp.asarray(mask), self.params)
        self._autoreset = self._autoreset & ~mask
        return np.asarray(obs, np.float32).copy(), _vector_info(None, None, np.zeros_like(mask), mask)

    def _reset_mask(self, options) -> np.ndarray:
        """The envs to reset: all, or ``options["reset_mask"]`` checked as Gymnasium's vector envs check it."""
        if options is None:
            return np.ones(self.num_envs, bool)
        _check_options(options, VECTOR_RESET_OPTIONS, "vector reset", "; a start pose is a single env's option")
        mask = options.get("reset_mask")
        if mask is None:
            return np.ones(self.num_envs, bool)
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            raise JaxnavError(f"options['reset_mask'] must be a numpy bool array of shape ({self.num_envs},), got "
                              f"{getattr(mask, 'dtype', type(mask).__name__)} {getattr(mask, 'shape', '')}")
        if not mask.any():
            raise JaxnavError("options['reset_mask'] resets no env: set at least one True")
        return mask.copy()

    def _seeds(self, seed) -> list[int | None]:
        """One seed (or None) per env, from None, an int or a list, as ``SyncVectorEnv`` spreads them."""
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        if isinstance(seed, (list, tuple)) and len(seed) == self.num_envs and all(
                s is None or (isinstance(s, (int, np.integer)) and not isinstance(s, bool)) for s in seed):
            return [None if s is None else int(s) for s in seed]
        raise JaxnavError(f"seed must be None, an int or a list of {self.num_envs} ints or None, got {seed!r}")

    def step(self, actions):
        """Apply (v, omega) for every env, shape (num_envs, 2); returns (obs, rewards, terminations, truncations,
        info) as numpy arrays. A refused call (a JaxnavError) leaves every env as it was."""
        if self._states is None:
            raise ResetNeeded("call reset() before step()")
        try:
            actions = np.asarray(actions, np.float32)
        except (TypeError, ValueError):
            raise JaxnavError(f"actions must be numbers of shape ({self.num_envs}, {self.env.action_size}), got "
                              f"{type(actions).__name__}") from None
        if actions.shape != (self.num_envs, self.env.action_size):
            raise JaxnavError(f"actions must have shape ({self.num_envs}, {self.env.action_size}) (v, omega per env), "
                              f"got {actions.shape}")
        if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset.any():
            raise JaxnavError(f"envs {np.flatnonzero(self._autoreset).tolist()} ended and autoreset is disabled: "
                              "reset them first with reset(options={'reset_mask': mask})")
        out = self._step_fn(self._keys, self._states, jnp.asarray(self._autoreset), jnp.asarray(actions), self.params)
        self._keys, self._states = out[0], out[1]
        # One transfer to the host; the last observations only where the same-step mode returns them.
        same_step = self.autoreset_mode == AutoresetMode.SAME_STEP
        obs, reward, terminated, truncated, info, *final = jax.device_get(out[2:] if same_step else out[2:7])
        stepped = np.ones(self.num_envs, bool)
        reset = np.zeros(self.num_envs, bool)
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            reset, stepped = self._autoreset, ~self._autoreset
        elif same_step:
            reset, stepped = done, ~done
        out_info = _vector_info(info["done_reason"], info, stepped, reset)
        if same_step and done.any():
            last = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                last[i] = np.asarray(final[0][i], np.float32).copy()
            out_info.update(final_obs=last, _final_obs=done.copy(),
                            final_info=_vector_info(info["done_reason"], info, done, np.zeros_like(done)),
                            _final_info=done.copy())
        self._autoreset = done.copy()
        return (np.asarray(obs, np.float32).copy(), np.asarray(reward, np.float64), terminated.astype(bool),
                truncated.astype(bool), out_info)


@functools.partial(jax.jit, static_argnums=0)
def _single_reset(env: NavEnv, key, params):
    """``NavEnv.reset_env``, jitted once per env configuration."""
    return env.reset_env(key, params)


@functools.partial(jax.jit, static_argnums=0)
def _single_reset_to(env: NavEnv, pose, params):
    """``NavEnv.reset_to``, jitted once per env configuration."""
    return env.reset_to(pose, params)


@functools.partial(jax.jit, static_argnums=0)
def _single_step(env: NavEnv, key, state, action, params):
    """``NavEnv.step_env`` with the next key split off, jitted once per env configuration."""
    key, sub = jax.random.split(key)
    return key, env.step_env(sub, state, action, params)


@functools.partial(jax.jit, static_argnums=0)
def _vector_reset(env: NavEnv, keys, states, mask, params):
    """Reset the envs in ``mask`` (each splits its key as ``GymnasiumNavEnv.reset`` does) and keep the others;
    returns (keys, states, obs) of every env."""
    split = jax.vmap(jax.random.split)(keys)
    obs, fresh = jax.vmap(env.reset_env, in_axes=(0, None))(split[:, 1], params)
    if states is None:  # the first reset: every env
        return split[:, 0], fresh, obs
    states = jax.tree_util.tree_map(lambda a, b: jnp.where(_rows(mask, a), a, b), fresh, states)
    # A kept env's observation is that of its state, as its last step returned it.
    obs = jax.vmap(env.get_obs, in_axes=(0, None))(states, params)
    return jnp.where(mask[:, None], split[:, 0], keys), states, obs


@functools.partial(jax.jit, static_argnums=(0, 1))
def _vector_step(env: NavEnv, mode: AutoresetMode, keys, states, autoreset, actions, params):
    """Step every env (one vmapped ``NavEnv.step_env``) and reset those the autoreset mode says."""
    split = jax.vmap(lambda k: jax.random.split(k, 3))(keys)
    keys, step_keys, reset_keys = split[:, 0], split[:, 1], split[:, 2]
    obs, stepped, reward, terminated, truncated, info = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))(
        step_keys, states, actions, params)
    final_obs = obs
    if mode == AutoresetMode.DISABLED:
        return keys, stepped, obs, reward, terminated, truncated, info, final_obs
    reset = autoreset if mode == AutoresetMode.NEXT_STEP else terminated | truncated

    def with_resets(_):
        """The reset envs' start observations and states in place of their stepped ones."""
        obs_r, states_r = jax.vmap(env.reset_env, in_axes=(0, None))(reset_keys, params)
        pick = jax.tree_util.tree_map(lambda a, b: jnp.where(_rows(reset, a), a, b), states_r, stepped)
        return jnp.where(reset[:, None], obs_r, obs), pick

    # Most steps reset no env: the reset is computed only when one is due.
    obs, states = jax.lax.cond(jnp.any(reset), with_resets, lambda _: (obs, stepped), None)
    if mode == AutoresetMode.NEXT_STEP:  # a reset step has no reward and does not end
        reward = jnp.where(reset, 0.0, reward)
        terminated, truncated = terminated & ~reset, truncated & ~reset
    return keys, states, obs, reward, terminated, truncated, info, final_obs


def _rows(mask: jax.Array, leaf: jax.Array) -> jax.Array:
    """``mask`` (N,) broadcast against a leaf (N, ...)."""
    return mask.reshape(mask.shape + (1,) * (leaf.ndim - 1))


def _vector_info(codes, info, stepped: np.ndarray, reset: np.ndarray) -> dict:
    """Per-env info as ``SyncVectorEnv`` gathers the single env's: ``stepped`` envs carry a step's info (end reason,
    reward terms, flags), ``reset`` envs a reset's (end reason "running"); each key has its ``_key`` mask."""
    has = stepped | reset
    out = {}
    if has.any():
        reasons = np.full(len(has), None, dtype=object)
        names = np.asarray(DONE_REASONS, dtype=object)
        if stepped.any():
            reasons[stepped] = names[np.asarray(codes)[stepped]]
        reasons[reset] = DONE_REASONS[0]
        out.update(done_reason=reasons, _done_reason=has.copy())
    if info is None or not stepped.any():
        return out
    components = np.asarray(info["reward_components"], np.float64)
    out["reward_components"] = {name: np.where(stepped, components[:, i], 0.0) for i, name in
                                enumerate(REWARD_COMPONENTS)}
    out["reward_components"].update({f"_{name}": stepped.copy() for name in REWARD_COMPONENTS})
    out["_reward_components"] = stepped.copy()
    out["action_nonfinite"] = np.asarray(info["action_nonfinite"], bool) & stepped
    out["_action_nonfinite"] = stepped.copy()
    out["applied_action"] = np.where(stepped[:, None], np.asarray(info["applied_action"], np.float32), 0.0).astype(
        np.float32)
    out["_applied_action"] = stepped.copy()
    return out


register_gymnasium()

def _check_options(options, allowed, what: str, note: str = "") -> None:
    """JaxnavError unless ``options`` is a dict whose keys are all in ``allowed`` (a reset's options)."""
    if not isinstance(options, dict):
        raise JaxnavError(f"reset options must be a dict (keys: {', '.join(allowed)}), got {type(options).__name__}")
    unknown = sorted(set(options) - set(allowed), key=str)
    if unknown:
        raise JaxnavError(f"unknown {what} option(s) {', '.join(map(repr, unknown))}"
                          f"{did_you_mean(unknown[0], allowed)} (options: {', '.join(allowed)}{note})")


__all__ = ["GymnasiumNavEnv", "GymnasiumNavVectorEnv", "observation_bounds", "ResetNeeded", "RESET_OPTIONS",
           "VECTOR_RESET_OPTIONS"]
