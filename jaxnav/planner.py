"""Model-predictive controllers on the env's own step that know the map: the references a policy is measured by.

Not in the paper. At every control step the planner samples ``samples`` action sequences of ``horizon``
steps around its current plan, rolls each out with ``NavEnv.step_env`` (vmapped over the samples, inside
one jit), scores them with the task's own quantities and moves the plan towards the cheap ones; the first
action is applied to the real env and the plan, shifted by one step, warm-starts the next control step.

**Model-predictive path integral control (MPPI), not the cross-entropy method.** MPPI's update is a
softmin-weighted mean of all samples, so every rollout informs the plan and one update per control step
suffices once the plan is warm-started: the cost is ``samples x horizon`` env steps per control step. The
cross-entropy method refits to an elite fraction, discarding the other samples' information, and is run
for several refits (each a sort) per step, a multiple of that cost on a CPU. ``iterations`` > 1 repeats
the MPPI update within a step. The temperature is relative: the weights are
``exp(-(c - c_min) / (temperature * (median(c) - c_min)))``, so one setting serves costs of any scale.

**The cost** of a sampled rollout is the sum, over its steps, of the stage cost ``sqrt(P^2 + (w h)^2)``:

- ``P``, the obstacle-free path distance to the target (``jaxnav.maps.path_distance_field``, the field the
  PATH reward reads, built with the task's collision distance plus its ``path_margin``: the params' own
  field when they hold one);
- ``h``, the unwrapped heading error ``|theta - ttheta|`` that Table 4's target test compares
  (``StepTerms.heading_after``): from a start heading below 0 the robot must turn up to 2 pi + pi/2
  anticlockwise, and this term pays for every radian of it; ``w`` is ``heading_weight`` (m per rad).

The two are joined as a Euclidean norm because both plain alternatives fail on this task. Their sum
``P + w h`` charges a turn away from the target heading before the drive that the turn allows pays it
back, so a short horizon stops the robot beside the target facing 3 pi/2; their maximum pays nothing for
the term that is not the larger, so the robot neither winds early nor decides when both are equal (on a
forward-only robot it circles 6 m from the target). Then the termination conditions the env itself
reports: a rollout that collides, leaves the map or passes the theta limit pays ``failure_cost`` once and
its stage cost at the failing pose on every remaining step (as if stuck there); one that reaches the
target pose earns ``reach_bonus`` and pays nothing after.

**It knows the map.** The path field is computed from the occupancy map, and every rollout steps the true
dynamics, lidar and termination tests. A learned policy sees only its observation (46 values, plus the
path hint where its env has one). Its success is an upper reference for the task, not a competitor.

**Or the time-to-go planner** (``method="time-to-go"``): no sampling. ``jaxnav.time_to_go`` first solves
the task's minimum time to the target pose over a grid of (x, y, theta) by value iteration on the robot's
kinematics; then at every control step each action of a lattice (``speeds`` x ``turn_rates`` commands) is
held for ``hold`` steps of the env's own ``step_env`` and scored by the steps it takes to reach the target,
``failure_cost`` if it ends otherwise, or ``hold`` plus the time-to-go where it stops. The cheapest action's
first step is applied. A rollout of a few steps suffices because the value function carries the rest of
the way, the winding of the heading included. It also knows the map.

    env, params = jaxnav.make("paper")
    planner = make_planner(env, params, samples=256, horizon=40)
    ceiling = make_planner(env, params, method="time-to-go")   # solves the value function first
    out = planner.episode()                       # the keys of Policy.episode
    many = planner.episodes(starts)               # (n, 3) starts: ended, steps, final_pose
"""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import maps, time_to_go
from jaxnav.env import COLLISION, DONE_REASONS, REACHED, RUNNING, EnvParams, NavEnv, validate_params
from jaxnav.errors import JaxnavError, did_you_mean, integer, real

METHODS = ("mppi", "time-to-go")
DEFAULTS = {"samples": 256, "horizon": 40, "iterations": 1, "temperature": 0.1, "noise": 0.5, "seed": 0,
            "heading_weight": 1.0, "reach_bonus": 1000.0, "failure_cost": 1000.0, "margin": None}
# The time-to-go planner's options: its value function's (``jaxnav.time_to_go.DEFAULTS``), and what an action
# that ends the episode otherwise than on the target costs (far above any time-to-go).
TIME_TO_GO_DEFAULTS = {**time_to_go.DEFAULTS, "failure_cost": 2 * time_to_go.UNREACHABLE}
# Control steps per compiled call: the host checks for ended episodes this often.
CHUNK = 10


def check_options(options: dict) -> dict:
    """The planner's options with defaults filled in (``method`` among them), or JaxnavError naming an unknown
    or bad option."""
    options = dict(options)
    method = options.pop("method", "mppi")
    if method not in METHODS:
        raise JaxnavError(f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}"
                          f"{did_you_mean(str(method), METHODS)}")
    defaults = DEFAULTS if method == "mppi" else TIME_TO_GO_DEFAULTS
    unknown = sorted(set(options) - set(defaults))
    if unknown:
        raise JaxnavError(f"make_planner(method={method!r}) got unknown option {unknown[0]!r}"
                          f"{did_you_mean(unknown[0], defaults)} (options: method, {', '.join(defaults)})")
    o = {**defaults, **options}
    if method == "time-to-go":
        failure_cost = real("failure_cost", o.pop("failure_cost"), 0.0, closed=True)
        return {"method": method, **time_to_go.check_options(o), "failure_cost": failure_cost}
    return {"method": method,
            "samples": integer("samples", o["samples"], low=2), "horizon": integer("horizon", o["horizon"], low=1),
            "iterations": integer("iterations", o["iterations"], low=1),
            "temperature": real("temperature", o["temperature"], 0.0),
            "noise": real("noise", o["noise"], 0.0), "seed": integer("seed", o["seed"], low=0, high=2 ** 31 - 1),
            "heading_weight": real("heading_weight", o["heading_weight"], 0.0, closed=True),
            "reach_bonus": real("reach_bonus", o["reach_bonus"], 0.0, closed=True),
            "failure_cost": real("failure_cost", o["failure_cost"], 0.0, closed=True),
            "margin": real("margin", o["margin"], 0.0, closed=True, allow_none=True)}


def _check_starts(starts) -> np.ndarray:
    """``starts`` as an (n, 3) float32 array of finite poses, n >= 1, or JaxnavError."""
    try:
        array = np.asarray(starts, np.float32)
    except (TypeError, ValueError):
        raise JaxnavError(f"starts must be an (n, 3) array of poses x, y, theta, got {starts!r}") from None
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] < 1 or not np.all(np.isfinite(array)):
        raise JaxnavError(f"starts must be an (n, 3) array of finite poses x, y, theta (n >= 1), got shape "
                          f"{array.shape}")
    return array


class Planner:
    """MPPI or the time-to-go planner on ``NavEnv.step_env`` (module docstring): ``.episode(start)`` and the
    batched ``.episodes(starts)``."""

    def __init__(self, env: NavEnv, params: EnvParams, options: dict):
        self.env = env
        self.params = params
        self.options = options
        self.method = options["method"]
        self.time_to_go = None
        self.margin = None
        if self.method == "time-to-go":
            ttg = {k: v for k, v in options.items() if k in time_to_go.DEFAULTS}
            self.time_to_go = time_to_go.time_to_go(env, params, **ttg)
            self.field = self.time_to_go
            self.actions = time_to_go.lattice_actions(options["speeds"], options["turn_rates"])
        else:
            margin = float(params.path_margin) if options["margin"] is None else options["margin"]
            if np.asarray(params.path_distance).size and options["margin"] in (None, float(params.path_margin)):
                self.field = jnp.asarray(params.path_distance, jnp.float32)  # the field the task's PATH reward reads
            else:
                self.field = jnp.asarray(maps.path_distance_field(
                    params.map, np.asarray(params.target, np.float64)[:2],
                    clearance=float(params.collision_distance) + margin))
            self.margin = margin
        self._traces = collections.Counter()
        self._init_fn = jax.jit(self._init)
        self._init_many = jax.jit(jax.vmap(self._init, in_axes=(0, 0, None)))
        self._episode_fn = jax.jit(self._advance_one)
        self._episodes_fn = jax.jit(self._advance_many)
        self._commands_fn = jax.jit(self._commands)
        self._max_steps = int(params.max_steps)  # static: the length of a demonstration's scan

    def __repr__(self) -> str:
        shown = ", ".join(f"{k}={v!r}" for k, v in self.options.items())
        return f"Planner({self.env!r}, {shown})"

    @property
    def traces(self) -> dict:
        """How often each compiled function was traced: {'episode': n, 'episodes': m, 'commands': k} (one per
        configuration)."""
        return dict(self._traces)

    # -- the model-predictive controller (pure, jittable) ------------------------------------------

    def _stage(self, pose, params, field):
        """The stage cost at ``pose``: the norm of (path distance, heading_weight x unwrapped heading error)."""
        path = maps.path_distance_at(field, params.map, pose[:2])
        heading = self.options["heading_weight"] * jnp.abs(pose[2] - params.target[2])
        return jnp.sqrt(path * path + heading * heading)

    def _rollout_cost(self, state, actions, params, field):
        """The cost of one sampled action sequence (horizon, 2) from ``state``."""
        o = self.options
        key = jax.random.PRNGKey(0)  # step_env is deterministic; the key is unused

        def body(carry, action):
            """One imagined step; after an ending the state is held (reached: no more cost)."""
            state, outcome, cost = carry
            _, new, _, terminated, _, info = self.env.step_env(key, state, action, params)
            running = outcome == RUNNING
            state = jax.tree_util.tree_map(lambda n, s: jnp.where(running, n, s), new, state)
            reached = running & (info["done_reason"] == REACHED)
            failed = running & terminated & ~reached
            outcome = jnp.where(reached, REACHED, jnp.where(failed, COLLISION, outcome))
            stage = jnp.where(outcome == REACHED, 0.0, self._stage(state.pose, params, field))
            cost = cost + stage + o["failure_cost"] * failed - o["reach_bonus"] * reached
            return (state, outcome, cost), None

        init = (state, jnp.asarray(RUNNING, jnp.int32), jnp.zeros((), jnp.float32))
        (_, _, cost), _ = jax.lax.scan(body, init, actions)
        return cost

    def _held_cost(self, state, action, params, ttg):
        """The time-to-go planner's score of holding ``action`` from ``state``: the step it reaches the target,
        ``failure_cost`` if the episode ends otherwise first, else ``hold`` plus the time-to-go where it stops."""
        key = jax.random.PRNGKey(0)  # step_env is deterministic; the key is unused

        def body(carry, step):
            """One imagined step of the held action; after an ending the state and outcome are held."""
            state, cost, open_ = carry
            _, new, _, terminated, _, info = self.env.step_env(key, state, action, params)
            state = jax.tree_util.tree_map(lambda n, s: jnp.where(open_, n, s), new, state)
            reached = open_ & (info["done_reason"] == REACHED)
            failed = open_ & terminated & ~reached
            cost = jnp.where(reached, step.astype(jnp.float32), jnp.where(failed, self.options["failure_cost"], cost))
            return (state, cost, open_ & ~terminated), None

        hold = self.options["hold"]
        init = (state, jnp.zeros((), jnp.float32), jnp.ones((), bool))
        (state, cost, open_), _ = jax.lax.scan(body, init, jnp.arange(1, hold + 1))
        return jnp.where(open_, hold + ttg.at(state.pose), cost)

    def _plan(self, state, plan, key, params, field):
        """One control step: (action, next plan). MPPI: sampled updates of ``plan``; time-to-go: the cheapest
        held lattice action (``plan`` is unused)."""
        if self.method == "time-to-go":
            costs = jax.vmap(self._held_cost, in_axes=(None, 0, None, None))(state, self.actions, params, field)
            return self.actions[jnp.argmin(costs)], plan
        return self._mppi(state, plan, key, params, field)

    def _mppi(self, state, plan, key, params, field):
        """One control step: MPPI updates of ``plan`` (horizon, 2) from ``state``; (action, shifted plan)."""
        o = self.options

        def update(i, carry):
            """One MPPI update: sample around the plan (sample 0 is the plan itself), weight by softmin."""
            plan, key = carry
            key, k_noise = jax.random.split(key)
            noise = o["noise"] * jax.random.normal(k_noise, (o["samples"], *plan.shape))
            candidates = jnp.clip(plan[None] + noise.at[0].set(0.0), -1.0, 1.0)
            costs = jax.vmap(self._rollout_cost, in_axes=(None, 0, None, None))(state, candidates, params, field)
            best = jnp.min(costs)
            scale = o["temperature"] * jnp.maximum(jnp.median(costs) - best, 1e-6)
            weights = jax.nn.softmax(-(costs - best) / scale)
            return jnp.tensordot(weights, candidates, axes=1), key

        plan, _ = jax.lax.fori_loop(0, o["iterations"], update, (plan, key))
        return plan[0], jnp.concatenate([plan[1:], plan[-1:]])  # warm start: the plan shifted by one step

    def _init(self, start, key, params):
        """The planner's carry at the start of an episode at ``start``."""
        _, state = self.env.reset_to(start, params)
        length = self.options["horizon"] if self.method == "mppi" else 1  # the time-to-go planner keeps no plan
        plan = jnp.zeros((length, self.env.action_size), jnp.float32)
        zero = jnp.zeros((), jnp.int32)
        closest = jnp.linalg.norm(state.pose[:2] - params.target[:2])
        return state, plan, key, jnp.zeros((), bool), zero, zero, closest

    def _control(self, carry, params, field):
        """One real env step under the planner (held once the episode has ended); (carry, step record)."""
        state, plan, key, done, reason, steps, closest = carry
        key, k_plan = jax.random.split(key)
        action, next_plan = self._plan(state, plan, k_plan, params, field)
        _, new, reward, terminated, truncated, info = self.env.step_env(k_plan, state, action, params)
        alive = ~done
        state = jax.tree_util.tree_map(lambda n, s: jnp.where(alive, n, s), new, state)
        plan = jnp.where(alive, next_plan, plan)
        ended = alive & (terminated | truncated)
        reason = jnp.where(ended, info["done_reason"], reason)
        steps = steps + alive.astype(jnp.int32)
        closest = jnp.minimum(closest, jnp.linalg.norm(state.pose[:2] - params.target[:2]))
        record = (state.pose, state.ranges, jnp.where(alive, info["applied_action"], 0.0),
                  jnp.where(alive, reward, 0.0), jnp.where(alive, action, 0.0))
        return (state, plan, key, done | terminated | truncated, reason, steps, closest), record

    def _advance_one(self, carry, params, field):
        """CHUNK control steps of one episode, with the trajectory."""
        self._traces["episode"] += 1
        return jax.lax.scan(lambda c, _: self._control(c, params, field), carry, None, length=CHUNK)

    def _advance_many(self, carry, refill, starts, keys, params, field):
        """Restart the slots marked ``refill`` at ``starts`` (with ``keys``), then CHUNK control steps of every slot."""
        self._traces["episodes"] += 1
        fresh = jax.vmap(self._init, in_axes=(0, 0, None))(starts, keys, params)
        carry = jax.tree_util.tree_map(
            lambda f, c: jnp.where(refill.reshape(refill.shape + (1,) * (c.ndim - 1)), f, c), fresh, carry)

        def body(c, _):
            """One control step of every slot."""
            c, _ = jax.vmap(self._control, in_axes=(0, None, None))(c, params, field)
            return c, None

        carry, _ = jax.lax.scan(body, carry, None, length=CHUNK)
        return carry

    def _commands(self, starts, keys, params, field):
        """Whole episodes (``max_steps`` control steps) from every start: the commands the planner gave
        (zero once an episode has ended), the steps taken and how each ended."""
        self._traces["commands"] += 1

        def one(start, key):
            """One episode from ``start``."""
            carry, record = jax.lax.scan(lambda c, _: self._control(c, params, field),
                                         self._init(start, key, params), None, length=self._max_steps)
            return record[4], carry[5], carry[4]

        return jax.vmap(one)(starts, keys)

    # -- episodes (host) -------------------------------------------------------------------------

    def _keys(self, n: int) -> np.ndarray:
        """The planner's noise keys for the episodes of starts 0..n-1 (fixed by ``seed``, whatever the batch)."""
        base = jax.random.PRNGKey(self.options.get("seed", 0))  # the time-to-go planner draws no noise
        return np.asarray(jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(n)))

    def episode(self, start=None) -> dict:
        """One episode from ``start`` (default ``params.start``), with what ``Policy.episode`` returns:
        ``poses`` (steps + 1, 3), ``ranges`` (steps + 1, beams), ``actions`` (applied v, omega) and
        ``rewards`` (steps, ...), ``steps``, ``ended`` (one of ``DONE_REASONS``) and ``return``."""
        if start is not None and np.shape(start) != (3,):
            raise JaxnavError(f"start must be a pose x, y, theta (three numbers), got {start!r}")
        start = jnp.asarray(self.params.start if start is None else _check_starts([start])[0], jnp.float32)
        carry = self._init_fn(start, self._keys(1)[0], self.params)
        first_ranges = jax.device_get(carry[0].ranges)
        chunks = []
        while True:
            carry, record = self._episode_fn(carry, self.params, self.field)
            chunks.append(jax.device_get(record))
            if bool(carry[3]):
                break
        steps = int(carry[5])
        poses, ranges, actions, rewards, _ = (np.concatenate(parts)[:steps] for parts in zip(*chunks))
        first = np.asarray(start)[None]
        return {"poses": np.concatenate([first, poses]),
                "ranges": np.concatenate([np.asarray(first_ranges)[None], ranges]),
                "actions": actions, "rewards": rewards, "steps": steps,
                "ended": DONE_REASONS[int(carry[4])], "return": float(np.sum(rewards))}

    def episodes(self, starts, batch: int | None = 64) -> dict:
        """Episodes from every start of ``starts`` (n, 3), ``batch`` at a time in a vmapped pool of slots
        (a slot whose episode ends takes the next start), as numpy: ``final_pose`` (n, 3), ``steps`` (n,)
        and ``ended`` (n names from ``DONE_REASONS``), as ``jaxnav.rollout.episodes_from`` returns them, and
        ``closest`` (n,), the closest the robot came to the target position (m).
        Compiled once per (configuration, slot count); the slot count is ``min(batch, n)``."""
        starts = _check_starts(starts)
        n = len(starts)
        slots = min(integer("batch", batch, low=1), n)
        keys = self._keys(n)
        # A carry of the right structure; the first call restarts every slot anyway.
        carry = self._init_many(jnp.asarray(starts[:slots]), jnp.asarray(keys[:slots]), self.params)
        owner = np.full(slots, -1)  # the start each slot is running (-1: none)
        queue = 0
        final = np.zeros((n, 3), np.float32)
        steps = np.zeros(n, np.int64)
        reason = np.zeros(n, np.int64)
        closest = np.zeros(n, np.float32)
        refill = np.ones(slots, bool)
        while True:
            # Hand the next starts to the free slots (every slot in the first round).
            slot_starts = starts[:slots].copy()
            slot_keys = keys[:slots].copy()
            for s in np.flatnonzero(refill):
                if queue < n:
                    slot_starts[s], slot_keys[s] = starts[queue], keys[queue]
                    owner[s] = queue
                    queue += 1
                else:
                    owner[s] = -1
            if not (owner >= 0).any():
                break
            carry = self._episodes_fn(carry, jnp.asarray(refill), jnp.asarray(slot_starts), jnp.asarray(slot_keys),
                                      self.params, self.field)
            state, _, _, done, why, taken, near = jax.device_get(carry)
            refill = np.zeros(slots, bool)
            for s in np.flatnonzero(done & (owner >= 0)):
                i = owner[s]
                final[i], steps[i], reason[i], closest[i] = state.pose[s], taken[s], why[s], near[s]
                owner[s] = -1
                refill[s] = True
            refill |= owner < 0  # idle slots stay idle (and held) until a start is left for them
        return {"final_pose": final, "steps": steps, "ended": [DONE_REASONS[int(r)] for r in reason],
                "closest": closest}

    def demonstrations(self, starts) -> dict:
        """The planner's commands from every start of ``starts`` (n, 3), as numpy: ``commands``
        (n, max_steps, 2), the actions in [-1, 1] it gave ``step_env`` (zero after the episode's end),
        ``steps`` (n,) and ``ended`` (n names from ``DONE_REASONS``). Replayed with
        ``jaxnav.rollout.replay`` they give the transitions a learner can take as demonstrations.
        Compiled once per (configuration, start count)."""
        starts = _check_starts(starts)
        commands, steps, reason = jax.device_get(self._commands_fn(
            jnp.asarray(starts), jnp.asarray(self._keys(len(starts))), self.params, self.field))
        return {"commands": np.asarray(commands), "steps": np.asarray(steps),
                "ended": [DONE_REASONS[int(r)] for r in reason]}


# How an episode that did not reach the target ended, for splitting failures (``failure_cause``).
CAUSES = ("collision", "off_map", "theta_limit", "heading", "time")


def failure_cause(ended: str, final_pose, params: EnvParams) -> str:
    """Why an episode that did not reach the target failed: its ending when it was terminated (``collision``,
    ``off_map``, ``theta_limit``: the heading wound past +-2 pi); when it ran out of steps, ``heading`` if it
    stopped inside the target's position box (its unwrapped heading not yet wound to the target's) and
    ``time`` elsewhere."""
    if ended == "reached":
        raise JaxnavError("failure_cause() is for episodes that did not reach the target")
    if ended != "truncated":
        return ended
    target = np.asarray(params.target, float)
    tolerance = float(params.goal_tolerance_xy)
    at_position = abs(final_pose[0] - target[0]) < tolerance and abs(final_pose[1] - target[1]) < tolerance
    return "heading" if at_position else "time"


def make_planner(env: NavEnv, params: EnvParams, **options) -> Planner:
    """A planner for ``env`` and ``params`` (module docstring), options checked by name. ``method="mppi"`` (the
    default): ``samples``, ``horizon``, ``iterations``, ``temperature``, ``noise``, ``seed``,
    ``heading_weight``, ``reach_bonus``, ``failure_cost``, ``margin`` (m beyond the collision distance for the
    path field; None: the params'). ``method="time-to-go"``: ``cell``, ``heading_cell``, ``speeds``,
    ``turn_rates``, ``hold``, ``max_sweeps`` (``jaxnav.time_to_go``) and ``failure_cost``."""
    if not isinstance(env, NavEnv):
        raise JaxnavError(f"env must be a jaxnav NavEnv, got {type(env).__name__}")
    validate_params(params)
    return Planner(env, params, check_options(options))


__all__ = ["METHODS", "DEFAULTS", "TIME_TO_GO_DEFAULTS", "CHUNK", "CAUSES", "Planner", "make_planner", "check_options",
           "failure_cause"]
