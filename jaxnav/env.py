"""The navigation environment, gymnax v1 style: static ``self``, traced ``EnvParams``, pure functions.

One step (SPEC sections 2-5): sanitise the action, integrate the unicycle over dt, cast the lidar,
build the 46-value observation, score the reward on the post-step state, and evaluate isDone.
``step`` auto-resets, keeping the final observation in ``info``; ``step_env`` is the bare step.
"""

from __future__ import annotations

import math
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav import lidar, maps, min_time, robot
from jaxnav.errors import JaxnavError, check_key, did_you_mean, is_number, numbers
from jaxnav.errors import choice as _choice
from jaxnav.errors import flag as _flag
from jaxnav.errors import integer as _integer
from jaxnav.maps import TABLE6_START, TABLE6_TARGET, MapError, OccupancyMap
from jaxnav.rewards import (REWARD_COMPONENTS, THETA_ERRORS, StepTerms, observation_terms, reward_components,
                            reward_weights, weighted_sum)

# How an episode ended, as stored in ``info["done_reason"]`` and in training metrics.
RUNNING, REACHED, COLLISION, THETA_LIMIT, OFF_MAP, TRUNCATED = range(6)
DONE_REASONS = ("running", "reached", "collision", "theta_limit", "off_map", "truncated")

OBS_SIZE_EXTRA = 10  # pose (3) + target (3) + error vector (3) + D_T (1)
# Not the paper's (docs/SPEC.md section 9): with ``NavEnv(target_frame=True)`` the observation ends with
# the target as the robot sees it: [D_ct, cos b, sin b, dtheta, cos dtheta, sin dtheta].
TARGET_FRAME_SIZE = 6
# Not the paper's (docs/SPEC.md section 9): with ``NavEnv(path_hint=True)`` the observation ends with the
# obstacle-free path to the target as a planner gives it: [P, cos h, sin h] (``path_hint_features``).
PATH_HINT_SIZE = 3

# Random start poses are drawn as this many candidates at once; the first collision-free one is used.
START_CANDIDATES = 32


@struct.dataclass
class ObsParts:
    """The observation's layout, named once: [x, y, theta, lidar.., tx, ty, ttheta, Ex, Ey, Etheta, D_T,
    target_frame.., path_hint..] (the last two parts empty unless the env has ``target_frame``, ``path_hint``)."""

    pose: jax.Array  # (..., 3)
    ranges: jax.Array  # (..., num_beams)
    target: jax.Array  # (..., 3)
    ex: jax.Array  # Eq. 3
    ey: jax.Array  # Eq. 4
    etheta: jax.Array  # Table 1
    d_t: jax.Array  # Eq. 7
    target_frame: jax.Array  # (..., 0) or (..., TARGET_FRAME_SIZE): ``target_frame_features``
    path_hint: jax.Array  # (..., 0) or (..., PATH_HINT_SIZE): ``path_hint_features``


def split_obs(obs: jax.Array, target_frame: bool = False, path_hint: bool = False) -> ObsParts:
    """Name the parts of an observation (any leading axes) of an env with or without ``target_frame`` and
    ``path_hint``; the beam count is what remains of its length."""
    obs = numbers("obs", obs, "an observation: an array of numbers")
    if obs.ndim < 1:
        raise JaxnavError("obs must be an observation vector (or a batch of them), got a single number")
    frame = TARGET_FRAME_SIZE if target_frame else 0
    hint = PATH_HINT_SIZE if path_hint else 0
    n = obs.shape[-1] - OBS_SIZE_EXTRA - frame - hint
    if n < 1:
        raise JaxnavError(f"an observation of length {obs.shape[-1]} has no lidar beams "
                         f"(target_frame={bool(target_frame)}, path_hint={bool(path_hint)})")
    tail = 10 + n
    return ObsParts(pose=obs[..., :3], ranges=obs[..., 3:3 + n], target=obs[..., 3 + n:6 + n],
                    ex=obs[..., 6 + n], ey=obs[..., 7 + n], etheta=obs[..., 8 + n], d_t=obs[..., 9 + n],
                    target_frame=obs[..., tail:tail + frame], path_hint=obs[..., tail + frame:tail + frame + hint])


def target_frame_features(pose: jax.Array, target: jax.Array) -> jax.Array:
    """The target in the robot's frame: [D_ct (Eq. 5), cos b, sin b, dtheta, cos dtheta, sin dtheta], b the
    target position's bearing from the robot's heading, dtheta = ttheta - theta unwrapped (as Table 4
    compares headings). Not the paper's: every value is a function of its observation, precomputed."""
    dx, dy = target[0] - pose[0], target[1] - pose[1]
    bearing = jnp.arctan2(dy, dx) - pose[2]
    dtheta = target[2] - pose[2]
    return jnp.stack([jnp.hypot(dx, dy), jnp.cos(bearing), jnp.sin(bearing), dtheta, jnp.cos(dtheta),
                      jnp.sin(dtheta)])


def path_hint_features(pose: jax.Array, field: jax.Array, occupancy_map: OccupancyMap, target: jax.Array) -> jax.Array:
    """The obstacle-free path as a planner hands it to a local controller: [P, cos h, sin h], P the path
    distance to the target (``maps.path_distance_at``) and h the direction in which it falls fastest (minus
    its gradient), measured from the heading; where the gradient vanishes, h is the target's bearing. Not the
    paper's (docs/SPEC.md section 9)."""
    xy = pose[:2]
    distance, gradient = jax.value_and_grad(lambda p: maps.path_distance_at(field, occupancy_map, p))(xy)
    norm = jnp.hypot(gradient[0], gradient[1])
    towards = jnp.asarray(target[:2], jnp.float32) - xy
    direction = jnp.where(norm > 1e-6, -gradient / jnp.maximum(norm, 1e-6),
                          towards / jnp.maximum(jnp.hypot(towards[0], towards[1]), 1e-6))
    cos_t, sin_t = jnp.cos(pose[2]), jnp.sin(pose[2])
    return jnp.stack([distance, direction[0] * cos_t + direction[1] * sin_t,
                      direction[1] * cos_t - direction[0] * sin_t])


@struct.dataclass
class EnvParams:
    """Everything traced about the task: map, poses, reward weights and physical constants.

    Every field is data of the compiled step, so another map of the same shape, another reward or other
    constants run without recompiling, and params of many tasks stack and ``vmap``. ``jaxnav.make`` builds
    them with every value checked; ``params.replace(dt=0.05)`` changes one (``validate_params`` checks it).
    The defaults are the paper's (Tables 4-7).
    """

    map: OccupancyMap
    """The occupancy map with its box cover (``jaxnav.maps``); the paper's reconstruction by default."""
    start: jax.Array = struct.field(default_factory=lambda: jnp.array(TABLE6_START))
    """(3,) the start pose (x, y, theta) of every episode without a random start; Table 6: (15, 15, pi/2)."""
    target: jax.Array = struct.field(default_factory=lambda: jnp.array(TABLE6_TARGET))
    """(3,) the target pose (x, y, theta); Table 6: (5, 5, 3 pi/2)."""
    reward_weights: jax.Array = struct.field(default_factory=lambda: jnp.asarray(reward_weights("RFAC")))
    """(terms,) a weight per term of ``jaxnav.REWARD_COMPONENTS`` (``jaxnav.rewards.reward_weights``); RFAC."""
    dt: float = 0.1
    """Sample time in seconds (Table 5)."""
    max_steps: int = 300
    """Episode maximum step (Table 5): the step that reaches it is truncated."""
    lidar_range: float = 20.0
    """Lidar maximum range in metres (MATLAB rangeSensor's default)."""
    collision_distance: float = 0.5
    """A reading below it is a collision (Table 4), in metres; start and target keep this much clearance."""
    goal_tolerance_xy: float = 0.5
    """The target is reached within this many metres in x and in y (Table 6) ..."""
    goal_tolerance_theta: float = 0.25
    """... and this many radians of the target heading (Table 6)."""
    theta_limit: float = 2 * np.pi
    """The episode ends when |theta| reaches it (Table 4: theta stays in (-2 pi, 2 pi))."""
    angle_radius: float = 1.0
    """Radius in metres within which the angle-correction term AC counts (Eq. 13)."""
    wheel_radius: float = 0.05
    """Wheel radius in metres (Table 7)."""
    track_width: float = 0.2
    """Distance between the wheels in metres (Table 7)."""
    max_wheel_speed: float = float("inf")
    """Wheel speed limit in rad/s (Table 7: [-inf, inf], unlimited)."""
    min_linear_velocity: float = -1.0
    """Not the paper's (SPEC section 9): the lowest linear velocity, in [-1, 0] m/s; the action's v in [-1, 1]
    maps linearly onto [min_linear_velocity, 1]. -1 is Eq. 8 (the robot may reverse at full speed); 0 is a
    robot that only drives forwards, action -1 stopping it. (Never above 0: the wheel-speed clip after it scales
    v towards 0.)"""
    random_start_prob: float = 0.0
    """Not the paper's (SPEC section 9): the probability that an episode starts at a random collision-free pose
    instead of ``start`` (the sampler is compiled in only with ``NavEnv(random_starts=True)``, which
    ``jaxnav.make`` sets when this is above 0)."""
    start_margin: float = 0.25
    """Metres beyond the collision distance a random start keeps from obstacles and the map's edge."""
    start_avoid_radius: float = 1.0
    """Metres a random start keeps from the target."""
    shaping_radius: float = 2.0
    """SPEC section 9: metres from the target within which the heading potentials of the shaped rewards count."""
    path_distance: jax.Array = struct.field(default_factory=lambda: jnp.zeros((0, 0), jnp.float32))
    """Not the paper's (SPEC section 9): ``maps.path_distance_field`` of the map towards the target, read by the
    path_progress reward term and ``NavEnv(path_hint=True)``; (0, 0) when nothing reads it
    (``with_path_distance`` builds it; ``jaxnav.make`` does when needed)."""
    path_margin: float = 0.0
    """Not the paper's (SPEC section 9): metres beyond the collision distance within which the path field
    charges a step 10 times its length (a planner's safety margin); 0 hugs obstacles at the collision distance.
    Read on the host when the field is built (``with_path_distance``), not in the step."""
    time_to_go: min_time.ValueGrid = struct.field(default_factory=min_time.empty_grid)
    """Not the paper's (SPEC section 9): the task's minimum steps to the target pose over (x, y, theta)
    (``jaxnav.time_to_go``), read by the time_progress reward term; no cells when no reward reads it
    (``with_time_to_go``). A training-time signal: policy files leave it out."""

    @property
    def max_steps_in_episode(self):
        """``max_steps`` under the name gymnax's params give it (rejax's evaluation reads it)."""
        return self.max_steps


@struct.dataclass
class EnvState:
    """One episode's state: robot pose, its lidar scan at that pose, the step count and the pose the episode
    began at. ``reset`` and ``step`` return it; ``step`` takes it back (batched with ``vmap``)."""

    pose: jax.Array
    """(3,) x, y, theta; theta unwrapped (it may leave [-pi, pi), up to the theta limit)."""
    ranges: jax.Array
    """(num_beams,) the lidar readings at ``pose``, in metres."""
    time: jax.Array
    """() int32 steps taken in this episode."""
    start: jax.Array
    """(3,) the episode's initial pose (D_ti of Eq. 6 is measured from it)."""


class NavEnv:
    """Differential-drive robot with a lidar on an occupancy map (the paper's Simulink environment).

    The env holds only what sets a shape or a branch of the compiled step; everything else is ``EnvParams``.
    ``jaxnav.make`` builds both. Its methods are pure and jittable: ``reset``/``step`` (gymnax's, with
    auto-reset), ``reset_to`` (an episode from a given pose) and ``step_env`` (the bare step).

    Args:
        num_beams: lidar beams, evenly spaced from the heading (36, SPEC section 3); the observation has
            ``num_beams + 10`` values.
        theta_error: the heading error rule, ``"paper"`` (Table 1, its quirks kept) or ``"wrapped"``.
        integrator: the unicycle integration over ``dt``: ``"exact"`` (the closed-form arc) or ``"euler"``.
        random_starts: compile in the random-start sampler (``EnvParams.random_start_prob`` is its probability).
        target_frame: append the target as the robot sees it, 6 values (not the paper's, SPEC section 9).
        path_hint: append the obstacle-free path's length and direction, 3 values (not the paper's); the params
            must hold the path-distance field.

    Raises:
        JaxnavError: an option of the wrong type or value, named.
    """

    def __init__(self, num_beams: int = 36, theta_error: str = "paper", integrator: str = "exact",
                 random_starts: bool = False, target_frame: bool = False, path_hint: bool = False):
        # Static options set the compiled program (and the observation's length), so each is checked
        # here, by name, rather than failing later inside a trace.
        self.num_beams = _integer("num_beams", num_beams, low=1)
        self.theta_error = _choice("theta_error", theta_error, THETA_ERRORS)
        self.integrator = _choice("integrator", integrator, robot.INTEGRATORS)
        # Static: whether resets include the random-start sampler (its cost is paid on every step, as
        # ``step`` computes the reset of every env). ``params.random_start_prob`` is its traced probability.
        self.random_starts = _flag("random_starts", random_starts)
        # Static (it sets the observation's length): append ``target_frame_features`` (SPEC section 9).
        self.target_frame = _flag("target_frame", target_frame)
        # Static (it sets the observation's length): append ``path_hint_features`` (SPEC section 9); the
        # params must then hold the path-distance field (``with_path_distance``).
        self.path_hint = _flag("path_hint", path_hint)
        self._theta_error = THETA_ERRORS[theta_error]
        self._integrate = robot.INTEGRATORS[integrator]

    def __repr__(self) -> str:
        return (f"NavEnv(num_beams={self.num_beams}, theta_error={self.theta_error!r}, "
                f"integrator={self.integrator!r}, random_starts={self.random_starts}, "
                f"target_frame={self.target_frame}, path_hint={self.path_hint})")

    # The static configuration is the object's identity for jit caching.
    def _static(self):
        return (self.num_beams, self.theta_error, self.integrator, self.random_starts, self.target_frame,
                self.path_hint)

    def __hash__(self):
        return hash((type(self),) + self._static())

    def __eq__(self, other):
        return type(self) is type(other) and self._static() == other._static()

    @property
    def name(self) -> str:
        """Environment name."""
        return "jaxnav-nav"

    @property
    def observation_size(self) -> int:
        """Observation length: 46 for 36 beams (SPEC section 3), 6 more with ``target_frame``, 3 more with
        ``path_hint``."""
        return (self.num_beams + OBS_SIZE_EXTRA + (TARGET_FRAME_SIZE if self.target_frame else 0)
                + (PATH_HINT_SIZE if self.path_hint else 0))

    @property
    def action_size(self) -> int:
        """Action length: (v, omega)."""
        return 2

    def default_params(self, occupancy_map: OccupancyMap | None = None) -> EnvParams:
        """Paper defaults on ``occupancy_map`` (the paper map if None), with the path-distance field when
        this env's observation reads it (``path_hint``)."""
        if occupancy_map is not None and not isinstance(occupancy_map, OccupancyMap):
            raise JaxnavError(f"occupancy_map must be a jaxnav OccupancyMap or None, got "
                              f"{type(occupancy_map).__name__} (jaxnav.maps.load reads a name or a file; "
                              "jaxnav.make takes either)")
        return ensure_path_distance(self, EnvParams(map=maps.paper_map() if occupancy_map is None else occupancy_map))

    # -- argument checks: static (types, shapes, dtypes), so they hold under jit and vmap too --------

    @staticmethod
    def _check_params(params) -> EnvParams:
        """``params``, or JaxnavError unless they are EnvParams holding an OccupancyMap."""
        if not isinstance(params, EnvParams):
            raise JaxnavError(f"params must be jaxnav EnvParams (jaxnav.make builds them), got {type(params).__name__}")
        if not isinstance(params.map, OccupancyMap):
            raise JaxnavError(f"params.map must be a jaxnav OccupancyMap, got {type(params.map).__name__} "
                              "(jaxnav.make or jaxnav.maps.load builds one)")
        return params

    def _check_state(self, state) -> EnvState:
        """``state``, or JaxnavError unless it is an EnvState of this env's shapes (as ``reset`` returns it)."""
        if not isinstance(state, EnvState):
            raise JaxnavError(f"state must be the jaxnav EnvState that reset or step returned, got "
                              f"{type(state).__name__}")
        want = {"pose": (3,), "ranges": (self.num_beams,), "time": (), "start": (3,)}
        for name, shape in want.items():
            got = tuple(getattr(getattr(state, name), "shape", (None,)))
            if got != shape:  # static shapes: checked under jit and vmap (per env) too
                raise JaxnavError(f"state.{name} must have shape {shape}, got {got} (a state of another env, or a "
                                  "batch of states: vmap over them)")
        return state

    @staticmethod
    def _pose(name: str, pose) -> jax.Array:
        """``pose`` as a (3,) float32 array, or JaxnavError unless it is three numbers (x, y, theta)."""
        rule = "three numbers (x, y, theta)"
        pose = numbers(name, pose, rule)
        if pose.shape != (3,):  # a static shape: refused at trace time too
            raise JaxnavError(f"{name} must be {rule}, got shape {pose.shape}")
        return pose

    # -- pure functions ---------------------------------------------------------------------------

    def scan(self, pose: jax.Array, params: EnvParams) -> jax.Array:
        """Lidar ranges at ``pose``."""
        params = self._check_params(params)
        return lidar.scan(params.map, self._pose("pose", pose), self.num_beams, params.lidar_range)

    def reset_to(self, pose: jax.Array, params: EnvParams, episode_start: jax.Array | None = None
                 ) -> tuple[jax.Array, EnvState]:
        """Start an episode at ``pose``: the observation is the one ``reset`` gives when ``params.start`` is
        ``pose`` (D_ti of Eq. 6 measured from ``pose``), as training with random starts sees it.

        Jittable. Only the pose's shape is checked: check where it lies on the host first with
        ``maps.check_pose`` (as ``make`` checks ``start``), since a pose inside an obstacle starts an episode
        that collides on its first step.

        Args:
            pose: (3,) x, y, theta.
            params: the task.
            episode_start: (3,) the pose the episode began at, to place the robot part-way through an episode
                that began elsewhere (``episode_start=params.start``); D_ti is then measured from it. Default:
                ``pose``.

        Returns:
            ``(obs, state)``.

        Raises:
            JaxnavError: ``pose`` or ``episode_start`` is not three numbers (also under jit: the shape is
                static), or ``params`` are not EnvParams.
        """
        pose = self._pose("pose", pose)
        start = pose if episode_start is None else self._pose("episode_start", episode_start)
        return self._begin(pose, start, self._check_params(params))

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """Start an episode at ``params.start`` (the paper), or, when the env has ``random_starts``, with
        probability ``params.random_start_prob`` at a random collision-free pose (which is then the
        episode's initial position of Eq. 6)."""
        check_key(key)
        params = self._check_params(params)
        if not self.random_starts:
            return self._begin(params.start, params.start, params)
        k_use, k_pose = jax.random.split(key)
        use_random = jax.random.uniform(k_use) < params.random_start_prob
        pose = jnp.where(use_random, self.random_start(k_pose, params), jnp.asarray(params.start, jnp.float32))
        return self._begin(pose, pose, params)

    def _begin(self, pose, start, params: EnvParams) -> tuple[jax.Array, EnvState]:
        pose = jnp.asarray(pose, jnp.float32)
        state = EnvState(pose=pose, ranges=self.scan(pose, params), time=jnp.zeros((), jnp.int32),
                         start=jnp.asarray(start, jnp.float32))
        return self.get_obs(state, params), state

    def random_start(self, key: jax.Array, params: EnvParams) -> jax.Array:
        """A pose uniform over the map, theta uniform in [-pi, pi), clear of obstacles, map edge and target.

        The same distribution as ``jaxnav.rollout.sample_start_poses``; ``params.start`` when
        none of ``START_CANDIDATES`` candidates is clear (a map with almost no free space).
        """
        check_key(key)
        params = self._check_params(params)
        k_xy, k_theta = jax.random.split(key)
        occupancy = params.map
        low = occupancy.origin + params.start_margin
        high = occupancy.origin + occupancy.extent - params.start_margin
        xy = jax.random.uniform(k_xy, (START_CANDIDATES, 2), minval=low, maxval=high)
        theta = jax.random.uniform(k_theta, (START_CANDIDATES,), minval=-jnp.pi, maxval=jnp.pi)
        clear = maps.box_distance(occupancy.boxes, xy) > params.collision_distance + params.start_margin
        far = jnp.hypot(xy[:, 0] - params.target[0], xy[:, 1] - params.target[1]) >= params.start_avoid_radius
        ok = clear & far
        first = jnp.argmax(ok)
        pose = jnp.concatenate([xy[first], theta[first, None]])
        return jnp.where(ok.any(), pose, jnp.asarray(params.start, jnp.float32))

    def reset(self, key: jax.Array, params: EnvParams | None = None) -> tuple[jax.Array, EnvState]:
        """gymnax-style reset: ``reset_env`` with ``params`` (default: ``default_params()``).

        Args:
            key: one PRNG key (``jax.random.key(0)`` or ``jax.random.PRNGKey(0)``; ``vmap`` over a batch).
            params: the task.

        Returns:
            ``(obs, state)``: the observation (``observation_size`` values) and the episode's first state.

        Raises:
            JaxnavError: ``key`` is not one PRNG key, or ``params`` are not EnvParams.
        """
        return self.reset_env(key, self.default_params() if params is None else params)

    def observation_terms(self, pose: jax.Array, start: jax.Array, params: EnvParams):
        """The Eq. 3-7 terms at ``pose`` for an episode that began at ``start``."""
        pose, start = self._pose("pose", pose), self._pose("start", start)
        return observation_terms(pose, start, self._check_params(params).target, self._theta_error)

    def get_obs(self, state: EnvState, params: EnvParams) -> jax.Array:
        """The 46-value observation [x, y, theta, lidar.., tx, ty, ttheta, Ex, Ey, Etheta, D_T] (Eq. 3-7),
        then ``target_frame_features`` when the env has ``target_frame`` and ``path_hint_features`` when it
        has ``path_hint``."""
        state = self._check_state(state)
        terms = self.observation_terms(state.pose, state.start, params)
        return self._obs(state, terms, params)

    def split_obs(self, obs: jax.Array) -> ObsParts:
        """Name the parts of this env's observations (any leading axes); JaxnavError unless their length is
        this env's ``observation_size``."""
        obs = numbers("obs", obs, "an observation: an array of numbers")
        if obs.ndim < 1 or obs.shape[-1] != self.observation_size:
            raise JaxnavError(f"obs must end in this env's {self.observation_size} observation values, got shape "
                              f"{obs.shape} (an observation of another env?)")
        return split_obs(obs, self.target_frame, self.path_hint)

    def _obs(self, state: EnvState, terms, params: EnvParams) -> jax.Array:
        parts = [state.pose, state.ranges, params.target, terms.vector()]
        if self.target_frame:
            parts.append(target_frame_features(state.pose, params.target))
        if self.path_hint:
            if params.path_distance.size == 0:  # the field's shape is static: this fails at trace time
                raise JaxnavError("NavEnv(path_hint=True) reads params.path_distance, which is empty "
                                 "(jaxnav.env.with_path_distance builds it)")
            parts.append(path_hint_features(state.pose, params.path_distance, params.map, params.target))
        return jnp.concatenate(parts).astype(jnp.float32)

    def step_env(self, key: jax.Array | None, state: EnvState, action: jax.Array, params: EnvParams):
        """One step without auto-reset: (obs, state, reward, terminated, truncated, info). The step is
        deterministic: ``key`` (gymnax's signature) is unused, and may be None."""
        if key is not None:
            check_key(key)
        state, params = self._check_state(state), self._check_params(params)
        action = numbers("action", action, f"({self.action_size},) numbers (v, omega)")
        if action.shape != (self.action_size,):  # a static shape: refused at trace time, never in the step
            raise JaxnavError(f"action must have shape ({self.action_size},) = (v, omega), got {action.shape}")
        action, nonfinite = robot.sanitize_action(action)
        # Linear, not clipped: under a clip at 0 every command below 0 stops the robot alike, which leaves
        # the critic nothing to tell them apart by (a 5-seed run with the clip had 3 seeds without progress
        # at episodes 124-130; docs/remedy).
        v = robot.linear_velocity(action[0], params.min_linear_velocity)
        v, omega = robot.clip_wheel_speeds(v, action[1], params.wheel_radius, params.track_width,
                                           params.max_wheel_speed)
        pose = self._integrate(state.pose, v, omega, params.dt)
        ranges = self.scan(pose, params)
        new_state = EnvState(pose=pose, ranges=ranges, time=state.time + 1, start=state.start)
        before = self.observation_terms(state.pose, state.start, params)
        after = self.observation_terms(pose, state.start, params)
        obs = self._obs(new_state, after, params)

        target = params.target
        min_range = jnp.min(ranges)
        heading_after = jnp.abs(pose[2] - target[2])
        # isDone, Table 4.
        reached = ((jnp.abs(after.ex) < params.goal_tolerance_xy) & (jnp.abs(after.ey) < params.goal_tolerance_xy)
                   & (heading_after < params.goal_tolerance_theta))
        collision = min_range < params.collision_distance
        theta_out = jnp.abs(pose[2]) >= params.theta_limit
        low, high = params.map.origin, params.map.origin + params.map.extent
        off_map = (pose[0] < low[0]) | (pose[0] > high[0]) | (pose[1] < low[1]) | (pose[1] > high[1])
        terminated = reached | collision | theta_out | off_map
        truncated = ~terminated & (new_state.time >= params.max_steps)
        reason = jnp.select([reached, collision, theta_out, off_map, truncated],
                            [REACHED, COLLISION, THETA_LIMIT, OFF_MAP, TRUNCATED], RUNNING)

        terms = self.step_terms(state.pose, pose, params, before=before, after=after, min_range=min_range, v=v,
                                omega=omega, reached=reached, failed=terminated & ~reached)
        components = reward_components(terms)
        reward = weighted_sum(params.reward_weights, components)  # Eq. 9-12
        info = {
            "done_reason": reason.astype(jnp.int32),
            "reward_components": components,
            "action_nonfinite": nonfinite,
            "applied_action": jnp.stack([v, omega]),
            "discount": 1.0 - terminated.astype(jnp.float32),
            "final_pose": pose,
        }
        return obs, new_state, reward.astype(jnp.float32), terminated, truncated, info

    def step_terms(self, pose_before: jax.Array, pose_after: jax.Array, params: EnvParams, *, before, after,
                   min_range, v, omega, reached, failed) -> StepTerms:
        """What the rewards (Eq. 9-13, SPEC 9) read of a step from ``pose_before`` to ``pose_after``, given the
        step's observation terms (``observation_terms`` of each pose), nearest lidar range, applied (v,
        omega) and ending. A shaping term's sum over an episode is the difference of its potential at the
        episode's two ends, so one step from the start to the last pose gives that sum
        (experiments/start_split.py)."""
        pose_before, pose_after = self._pose("pose_before", pose_before), self._pose("pose_after", pose_after)
        target = self._check_params(params).target
        return StepTerms(before=before, after=after, heading_before=jnp.abs(pose_before[2] - target[2]),
                         heading_after=jnp.abs(pose_after[2] - target[2]), min_range=min_range, v=v, omega=omega,
                         reached=reached, failed=failed, angle_radius=jnp.asarray(params.angle_radius, jnp.float32),
                         shaping_radius=jnp.asarray(params.shaping_radius, jnp.float32),
                         path_before=self._path_distance(pose_before, params),
                         path_after=self._path_distance(pose_after, params),
                         time_before=self._time_to_go(pose_before, params),
                         time_after=self._time_to_go(pose_after, params))

    @staticmethod
    def _path_distance(pose, params: EnvParams) -> jax.Array:
        # The field's shape is static, so params without one cost nothing here.
        if params.path_distance.size == 0:
            return jnp.zeros((), jnp.float32)
        return maps.path_distance_at(params.path_distance, params.map, pose[:2])

    @staticmethod
    def _time_to_go(pose, params: EnvParams) -> jax.Array:
        # As the path field: the grid's shape is static, so params without one cost nothing here.
        if params.time_to_go.values.size == 0:
            return jnp.zeros((), jnp.float32)
        return params.time_to_go.at(pose)

    def step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams | None = None
             ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict]:
        """One step with auto-reset: an episode that ends is replaced by a fresh one (``reset_env``).

        Args:
            key: one PRNG key (the reset's).
            state: the EnvState ``reset`` or ``step`` returned.
            action: (2,) (v, omega) in [-1, 1] (Eq. 8); outside is clipped, a NaN or infinite entry is 0.
            params: the task (default: ``default_params()``).

        Returns:
            ``(obs, state, reward, terminated, truncated, info)``. ``info`` holds ``done_reason`` (an index
            into ``jaxnav.DONE_REASONS``), ``reward_components`` (per ``jaxnav.REWARD_COMPONENTS``, unweighted),
            ``action_nonfinite``, ``applied_action`` (the (v, omega) driven), ``discount``, ``final_pose``
            and ``final_obs`` (the observation that ended the episode; ``obs`` is then the new episode's).

        Raises:
            JaxnavError: a key, state, action or params of the wrong type or shape (at trace time under jit).
        """
        check_key(key)
        params = self.default_params() if params is None else params
        key_step, key_reset = jax.random.split(key)
        obs, state_st, reward, terminated, truncated, info = self.step_env(key_step, state, action, params)
        obs_re, state_re = self.reset_env(key_reset, params)
        done = terminated | truncated
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state_re, state_st)
        info = dict(info, final_obs=obs)
        return jnp.where(done, obs_re, obs), state, reward, terminated, truncated, info


def validate_params(params: EnvParams, source: str | None = None) -> None:
    """Check one task's params on the host (never on traced ones): JaxnavError naming a scalar of the wrong
    type or out of range (``check_scalars``), MapError when start or target is not a finite pose inside
    the map beyond the collision distance of obstacles, JaxnavError when a reward needs the path-distance
    field and the params hold none, or one of another map's shape."""
    if not isinstance(params, EnvParams):
        raise JaxnavError(f"params must be jaxnav EnvParams, got {type(params).__name__}")
    check_scalars({name: getattr(params, name) for name in (*SCALAR_RANGES, *INTEGER_FIELDS)})
    clearance = float(params.collision_distance)
    limit = float(params.theta_limit)
    maps.check_pose(params.map, params.start, "start", clearance, source, theta_limit=limit)
    maps.check_pose(params.map, params.target, "target", clearance, source, theta_limit=limit)
    field = np.asarray(params.path_distance)
    if field.size and field.shape != tuple(params.map.shape):
        raise JaxnavError(f"path_distance has shape {field.shape}, the map {tuple(params.map.shape)}")
    if not field.size and uses_path_distance(params.reward_weights):
        raise JaxnavError("the reward uses path_progress but the params hold no path_distance field "
                          "(jaxnav.env.with_path_distance builds it)")


_PATH_TERM = REWARD_COMPONENTS.index("path_progress")


def uses_path_distance(weights) -> bool:
    """Whether any of these reward weight vectors (any leading axes) weighs the path_progress term."""
    return bool(np.any(np.asarray(weights)[..., _PATH_TERM] != 0))


def with_path_distance(params: EnvParams) -> EnvParams:
    """``params`` holding ``maps.path_distance_field`` of its map towards its target, keeping the collision
    distance plus ``path_margin`` from obstacles (SPEC section 9)."""
    field = maps.path_distance_field(params.map, np.asarray(params.target, np.float64)[:2],
                                     clearance=float(params.collision_distance) + float(params.path_margin))
    return params.replace(path_distance=jnp.asarray(field))


def ensure_path_distance(env: NavEnv, params: EnvParams, weights=None) -> EnvParams:
    """``params`` with the path-distance field if they lack it and ``env``'s observation (``path_hint``) or
    a reward reads it: ``weights`` (reward weight vectors, any leading axes), else the params' own."""
    weights = params.reward_weights if weights is None else weights
    if np.asarray(params.path_distance).size or not (env.path_hint or uses_path_distance(weights)):
        return params
    return with_path_distance(params)


_TIME_TERM = REWARD_COMPONENTS.index("time_progress")


def uses_time_to_go(weights) -> bool:
    """Whether any of these reward weight vectors (any leading axes) weighs the time_progress term."""
    return bool(np.any(np.asarray(weights)[..., _TIME_TERM] != 0))


def with_time_to_go(env: NavEnv, params: EnvParams) -> EnvParams:
    """``params`` holding the task's minimum-time values (``jaxnav.time_to_go`` at its default grid, solved
    for ``env``'s integrator), as the time_progress term reads them (SPEC section 9). Deterministic: the same
    task on the same backend gives the same bits, so a resumed run re-derives what it trained with."""
    found, _, _ = min_time.solve(params, env.integrator)
    return params.replace(time_to_go=found)


def ensure_time_to_go(env: NavEnv, params: EnvParams, weights=None) -> EnvParams:
    """``params`` with the time-to-go values if they lack them and a reward reads them: ``weights`` (reward
    weight vectors, any leading axes), else the params' own."""
    weights = params.reward_weights if weights is None else weights
    if params.time_to_go.values.size or not uses_time_to_go(weights):
        return params
    return with_time_to_go(env, params)


def without_time_to_go(params: EnvParams) -> EnvParams:
    """``params`` without the time-to-go values: what a deployed policy keeps (its reward's time_progress
    term then reads 0; the values are a training-time signal, and 5 MB on the paper's map)."""
    return params.replace(time_to_go=min_time.empty_grid())


_ENV_OPTIONS = ("num_beams", "theta_error", "integrator", "target_frame", "path_hint")
_MAKE_ARGS = ("map", "reward", "validate")


# Scalar params and the ranges they must lie in: (low, high, low inclusive). Only max_wheel_speed may be
# infinite (Table 7: unlimited wheels).
SCALAR_RANGES = {
    "dt": (0.0, math.inf, False), "lidar_range": (0.0, math.inf, False),
    "collision_distance": (0.0, math.inf, True), "goal_tolerance_xy": (0.0, math.inf, False),
    "goal_tolerance_theta": (0.0, math.inf, False), "theta_limit": (0.0, math.inf, False),
    "angle_radius": (0.0, math.inf, True), "wheel_radius": (0.0, math.inf, False),
    "track_width": (0.0, math.inf, False), "random_start_prob": (0.0, 1.0, True),
    "start_margin": (0.0, math.inf, True), "start_avoid_radius": (0.0, math.inf, True),
    "shaping_radius": (0.0, math.inf, False), "min_linear_velocity": (-1.0, 0.0, True),
    "path_margin": (0.0, math.inf, True), "max_wheel_speed": (0.0, math.inf, False),
}
_MAY_BE_INFINITE = ("max_wheel_speed",)
# Integer params: (low, high), both inclusive. The step counter is int32.
INTEGER_FIELDS = {"max_steps": (1, 2 ** 31 - 1)}


def as_pose(value, what: str, source: str | None = None) -> jax.Array:
    """``value`` as a (3,) float32 pose, or MapError (a JaxnavError) naming ``what`` unless it is three finite
    numbers, as ``maps.check_pose`` refuses it (``source``: the map's, for the message)."""
    pose = maps.finite_numbers(value, 3, f"{what} must be a pose (x, y, theta): three finite numbers", source)
    return jnp.asarray(pose, jnp.float32)


def check_scalars(values: dict) -> None:
    """JaxnavError naming a scalar env parameter of the wrong type or out of range (dt = 0 would train a
    robot that never moves); ``max_steps`` is stored back as an int. Host-side: the values must be concrete."""
    for name, (low, high, closed) in SCALAR_RANGES.items():
        if name not in values:
            continue
        value = values[name]
        if not is_number(value, "iuf"):
            raise JaxnavError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
        v = float(value)
        ok = (v >= low if closed else v > low) and v <= high and not math.isnan(v)
        if not ok or (name not in _MAY_BE_INFINITE and math.isinf(v)):
            if name in _MAY_BE_INFINITE:
                raise JaxnavError(f"{name} must be > {low:g} (inf: unlimited), got {value!r}")
            raise JaxnavError(f"{name} must be {'>=' if closed else '>'} {low:g}"
                              + (f" and <= {high:g}" if math.isfinite(high) else " and finite") + f", got {v}")
    for name, (low, high) in INTEGER_FIELDS.items():
        if name not in values:
            continue
        value = values[name]
        if not is_number(value, "iu") or not low <= int(value) <= high:
            raise JaxnavError(f"{name} must be a positive integer (at most {high}), got {value!r}")
        values[name] = int(value)


def make(map: Any = "paper", reward: Any = "RFAC", validate: bool = True, **overrides: Any
         ) -> tuple[NavEnv, EnvParams]:
    """Build ``(env, params)``, every value checked on the host before anything is traced.

    Args:
        map: a named map, ``"paper"`` (the paper's 25 m x 25 m world, Figure 7 reconstructed) or ``"empty"``
            (25 m without obstacles); a file path (a ROS map_server ``.yaml``, an image ``.png``/``.pgm``/...,
            an ASCII grid ``.txt``/``.map``); an occupancy array; or an ``OccupancyMap``.
        reward: a named reward: the paper's ``"RFAC"`` (Eq. 9), ``"RFWAC"`` (Eq. 10), ``"RFWSR"`` (Eq. 11),
            ``"RFWSRAC"`` (Eq. 12), or the remedy's ``"PATH"`` and ``"PATHTIME"`` (SPEC section 9); a
            ``{term: weight}`` dict over ``jaxnav.REWARD_COMPONENTS``; or a full weight vector. All-zero
            weights are refused.
        validate: check start and target on the map (``validate_params``); False skips it.
        **overrides: ``NavEnv`` options (``num_beams=36``, ``theta_error="paper"``, ``integrator="exact"``,
            ``target_frame=False``, ``path_hint=False``) or ``EnvParams`` fields (``start``, ``target``, ``dt``,
            ``max_steps``, ``lidar_range``, ``collision_distance``, ``goal_tolerance_xy``,
            ``goal_tolerance_theta``, ``theta_limit``, ``angle_radius``, ``wheel_radius``, ``track_width``,
            ``max_wheel_speed``, ``min_linear_velocity``, ``random_start_prob``, ``start_margin``,
            ``start_avoid_radius``, ``shaping_radius``, ``path_margin``; their defaults are the paper's, listed
            with ``EnvParams``). ``random_start_prob > 0`` compiles the random-start sampler in.

    Returns:
        The env (static options) and its params (traced data). The path-distance field is built when the
        reward or the observation reads it, and the time-to-go values (a solve of about 30 s on the paper's
        map on two CPU cores) when the reward does.

    Raises:
        JaxnavError: a wrong name, type or value, naming the argument (a ``MapError`` for the map and the
            poses on it); an unknown option gets the closest name.

    Examples:
        >>> env, params = jaxnav.make("paper", reward="RFAC")
        >>> env, params = jaxnav.make("empty", reward={"progress": 10, "accomplish": 500}, start=(5, 5, 0))
    """
    fields = sorted(set(EnvParams.__dataclass_fields__) - {"map", "reward_weights"})
    unknown = sorted(set(overrides) - set(_ENV_OPTIONS) - set(fields))
    if unknown:
        accepted = [*_MAKE_ARGS, *_ENV_OPTIONS, *fields]
        raise JaxnavError(f"make() got unknown option(s) {', '.join(repr(k) for k in unknown)}"
                          f"{did_you_mean(unknown[0], accepted)} (arguments: {', '.join(_MAKE_ARGS)}; env "
                          f"options: {', '.join(_ENV_OPTIONS)}; params: {', '.join(fields)})")
    validate = _flag("validate", validate)
    env_kwargs = {k: overrides.pop(k) for k in _ENV_OPTIONS if k in overrides}
    source = str(map) if isinstance(map, (str, os.PathLike)) else None
    for key in ("start", "target"):
        if key in overrides:
            overrides[key] = as_pose(overrides[key], key, source)
    check_scalars(overrides)
    # The sampler is compiled in only where it is used, so the paper's fixed start costs nothing extra.
    env = NavEnv(**env_kwargs, random_starts=float(overrides.get("random_start_prob", 0.0)) > 0)
    occupancy_map = maps.load(map)
    params = EnvParams(map=occupancy_map, reward_weights=jnp.asarray(reward_weights(reward)), **overrides)
    params = ensure_time_to_go(env, ensure_path_distance(env, params))
    if validate:
        validate_params(params, source=source)
    return env, params


__all__ = ["NavEnv", "EnvParams", "EnvState", "ObsParts", "split_obs", "target_frame_features", "path_hint_features",
           "make", "validate_params", "check_scalars", "as_pose", "with_path_distance", "ensure_path_distance",
           "uses_path_distance", "uses_time_to_go", "with_time_to_go", "ensure_time_to_go", "without_time_to_go",
           "DONE_REASONS", "REWARD_COMPONENTS", "MapError", "JaxnavError"]
