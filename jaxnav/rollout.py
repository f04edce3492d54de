"""Deterministic episodes of a policy (paper section 4.2, SPEC section 7), and random start poses.

A policy is ``act(policy_params, obs) -> action``: a learned actor's tanh(mean) (``jaxnav.policy.actor_policy``)
or a controller that ignores its params (``controller_policy``). An episode is one jit-compiled
``lax.scan`` of ``max_steps`` steps with a done mask (the pose is held once the episode ends), so every
episode has the same static length and episodes vmap over start poses and over runs. Random start
poses are drawn collision-free on the map with a seeded generator, so they are fixed.

Only the world is needed here: the env, the map and the observation.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import maps
from jaxnav._memo import memoised
from jaxnav.env import DONE_REASONS
from jaxnav.errors import JaxnavError, did_you_mean


def make_episode(env, act, max_steps: int, record: bool = True, record_ranges: bool = True):
    """A pure function ``(policy_params, env_params, start_pose) -> dict`` running one deterministic episode.

    ``act(policy_params, obs) -> action`` is the policy (a learned actor's tanh(mean), or a controller
    that ignores its params). The episode is a ``lax.scan`` of ``max_steps`` steps; once it has ended
    (terminated or truncated) the state is frozen and rewards are masked, so every episode has the same
    static length. The episode begins at ``start_pose``, from which D_ti (Eq. 6) is measured. With
    ``record=False`` only the outcome (final pose, steps, how it ended) is returned; with
    ``record_ranges=False`` the trajectory is kept without its lidar scans.
    """
    key = jax.random.PRNGKey(0)  # step_env is deterministic; the key is unused

    def episode(policy_params, params, start_pose):
        """One deterministic episode of one policy from ``start_pose``."""
        params = params.replace(start=jnp.asarray(start_pose, jnp.float32))
        obs, state = env.reset_to(params.start, params)

        def body(carry, _):
            """One masked step: after the episode has ended the state is held and nothing accumulates."""
            obs, state, done, reason, steps = carry
            obs_n, state_n, reward, terminated, truncated, info = env.step_env(
                key, state, act(policy_params, obs), params)
            alive = ~done
            obs = jnp.where(alive, obs_n, obs)
            state = jax.tree_util.tree_map(lambda n, o: jnp.where(alive, n, o), state_n, state)
            ended = alive & (terminated | truncated)
            reason = jnp.where(ended, info["done_reason"], reason)
            steps = steps + alive.astype(jnp.int32)
            done = done | terminated | truncated
            out = (state.pose, state.ranges if record_ranges else None,
                   jnp.where(alive, info["applied_action"], 0.0), jnp.where(alive, reward, 0.0)) if record else None
            return (obs, state, done, reason, steps), out

        init = (obs, state, jnp.zeros((), bool), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))
        (_, last, _, reason, steps), out = jax.lax.scan(body, init, None, length=max_steps)
        result = {"final_pose": last.pose, "steps": steps, "done_reason": reason}
        if record:
            poses, ranges, actions, rewards = out
            result.update(poses=jnp.concatenate([params.start[None], poses]), actions=actions, rewards=rewards)
            if record_ranges:
                result["ranges"] = jnp.concatenate([env.scan(params.start, params)[None], ranges])
        return result

    return episode


def replay(env, params, start, commands) -> dict:
    """The transitions of ``commands`` (T, 2), actions in [-1, 1] applied in turn from ``start`` with
    ``step_env`` (pure, jittable, vmappable): ``obs``, ``action``, ``reward``, ``next_obs``, ``terminal``
    (1.0 only where the episode terminated, so a learner does not bootstrap there) and ``valid`` (the steps
    before the episode ended), each with a leading T axis. The env is deterministic, so commands recorded
    under one reward replay the same path under another, with that reward's values."""
    key = jax.random.PRNGKey(0)  # step_env is deterministic; the key is unused
    params = params.replace(start=jnp.asarray(start, jnp.float32))
    obs, state = env.reset_to(params.start, params)

    def body(carry, action):
        """One step while the episode runs; held (and invalid) once it has ended."""
        obs, state, done = carry
        obs_n, state_n, reward, terminated, truncated, _ = env.step_env(key, state, action, params)
        alive = ~done
        out = {"obs": obs, "action": action, "reward": reward, "next_obs": obs_n,
               "terminal": terminated.astype(jnp.float32), "valid": alive}
        state = jax.tree_util.tree_map(lambda n, o: jnp.where(alive, n, o), state_n, state)
        return (jnp.where(alive, obs_n, obs), state, done | terminated | truncated), out

    _, out = jax.lax.scan(body, (obs, state, jnp.zeros((), bool)), jnp.asarray(commands, jnp.float32))
    return out


@memoised
def episode_program(env, act, max_steps: int, record: bool = True, record_ranges: bool = True, in_axes=None):
    """``make_episode(env, act, max_steps, record, record_ranges)`` jitted, vmapped with ``in_axes`` over
    (policy params, env params, start pose) unless it is None. Equal arguments (env, policy, length and
    layout) give the same jitted function, so a later evaluation of the same task reuses the trace."""
    episode = make_episode(env, act, max_steps, record=record, record_ranges=record_ranges)
    return jax.jit(episode if in_axes is None else jax.vmap(episode, in_axes=in_axes))


def episodes_from(env, act, policy_params, params, starts, record: bool = False) -> dict:
    """Deterministic episodes of ``act`` from each start pose of ``starts`` (n, 3), vmapped and compiled once,
    as numpy: ``final_pose``, ``steps``, ``ended`` (names from ``DONE_REASONS``) and, with ``record``, the
    trajectories without their lidar scans (``poses``, ``actions``, ``rewards``)."""
    program = episode_program(env, act, int(params.max_steps), record, False, (None, None, 0))
    out = jax.device_get(program(policy_params, params, jnp.asarray(starts, jnp.float32)))
    result = {name: np.asarray(value) for name, value in out.items()}
    result["ended"] = [DONE_REASONS[int(r)] for r in result.pop("done_reason")]
    return result


def episodes_per_run(env, act, max_steps: int, policy_params, params, start_poses, policy_axis=0) -> dict:
    """Outcomes of ``act`` from every start pose for every run of ``params`` (leading runs axis): paths
    (x, y), final poses, steps, endings and the closest approach to the target (m), each (runs, starts,
    ...), as numpy. ``policy_axis`` is 0 for per-run parameters, None for one set shared by all runs (a
    controller's)."""
    run_all = _per_run_program(env, act, max_steps, policy_axis)
    out = jax.device_get(run_all(policy_params, params, jnp.asarray(start_poses, jnp.float32)))
    return {k: np.asarray(v) for k, v in out.items()}


@memoised
def _per_run_program(env, act, max_steps: int, policy_axis):
    """``episodes_per_run``'s jitted program (runs x starts), one per distinct task, policy and layout."""
    episode = make_episode(env, act, max_steps, record=True, record_ranges=False)

    def per_run(policy_p, run_params, poses):
        """Every start pose for one run (inner vmap); paths keep x, y only."""
        out = jax.vmap(episode, in_axes=(None, None, 0))(policy_p, run_params, poses)
        paths = out["poses"][..., :2]
        closest = jnp.linalg.norm(paths - run_params.target[:2], axis=-1).min(axis=-1)
        return {"paths": paths, "final_pose": out["final_pose"], "steps": out["steps"],
                "done_reason": out["done_reason"], "closest": closest}

    return jax.jit(jax.vmap(per_run, in_axes=(policy_axis, 0, None)))


@memoised
def controller_policy(controller):
    """``act(_, obs)`` for a controller with ``act(obs)``, such as ``jaxnav.controller.GoToPose``."""
    def act(_params, obs):
        """The controller's action; it has no parameters."""
        return controller.act(obs)

    return act


# Start-heading ranges of ``sample_start_poses``: (low, high) of the uniform draw, and how it reads. The paper's
# world allows any heading with |theta| < 2 pi (Table 4's theta limit) and compares the unwrapped heading with
# the target's 3 pi/2, so a start heading's winding, not only its direction, decides how far the robot must turn.
HEADINGS = {
    "wrapped": ((-math.pi, math.pi), "[-π, π)"),  # the default, eval.py's starts before heading ranges existed
    "high": ((math.pi, 2 * math.pi), "(π, 2π)"),  # the winding the target heading 3 pi/2 lies in
    "legal": ((-2 * math.pi, 2 * math.pi), "(-2π, 2π)"),  # every heading that does not end the episode at once
}


def check_headings(headings: str) -> tuple[float, float]:
    """The (low, high) of a start-heading range by name (``HEADINGS``), or JaxnavError naming the choices."""
    if not isinstance(headings, str) or headings not in HEADINGS:
        raise JaxnavError(f"unknown start-heading range {headings!r}{did_you_mean(str(headings), HEADINGS)}; "
                          f"choose from {', '.join(HEADINGS)}")
    return HEADINGS[headings][0]


def _heading(rng, headings: str) -> float:
    """One start heading drawn from the named range; the open ends are kept open (a draw of exactly the low
    end, probability 2^-53, moves to the next float inside)."""
    low, high = check_headings(headings)
    theta = rng.uniform(low, high)
    if headings != "wrapped" and theta <= low:  # "wrapped" keeps its historical [-pi, pi), bit for bit
        theta = math.nextafter(low, high)
    return theta


def sample_start_poses(occupancy_map, n: int, seed: int = 0, clearance: float = 0.5, margin: float = 0.25,
                       avoid=None, avoid_radius: float = 1.0, max_tries: int = 1000,
                       headings: str = "wrapped") -> np.ndarray:
    """``n`` random start poses (x, y, theta), uniform over the map with theta uniform in the ``headings``
    range: ``wrapped`` [-pi, pi) (the default), ``high`` (pi, 2pi) or ``legal`` (-2pi, 2pi).

    A pose is rejected when it is within ``clearance + margin`` of an occupied cell, within ``margin`` of
    the map's edge (leaving the map ends an episode), or within ``avoid_radius`` of the ``avoid`` point
    (the target, which would make the episode trivial). The generator is seeded, so the poses are fixed.
    Every range draws the same numbers from the generator (one uniform each for x, y and theta), so for one
    seed the positions are the same whatever the range, and the k-th heading is the same uniform draw
    mapped onto each range.
    """
    if n < 0:
        raise ValueError(f"the number of start poses must be >= 0, got {n}")
    check_headings(headings)
    rng = np.random.default_rng(seed)
    origin = np.asarray(occupancy_map.origin, float)
    extent = np.asarray(occupancy_map.extent, float)
    low, high = origin + margin, origin + extent - margin
    poses = []
    tries = 0
    while len(poses) < n:
        tries += 1
        if tries > max_tries * max(n, 1):
            raise ValueError(f"found only {len(poses)} of {n} collision-free start poses on this map")
        xy = rng.uniform(low, high)
        theta = _heading(rng, headings)
        if maps.clearance(occupancy_map, xy) <= clearance + margin:
            continue
        if avoid is not None and math.hypot(xy[0] - avoid[0], xy[1] - avoid[1]) < avoid_radius:
            continue
        poses.append([xy[0], xy[1], theta])
    return np.asarray(poses, np.float64).reshape(n, 3)


def random_starts_for(params, n: int, seed: int = 0, margin: float = 0.25, headings: str = "wrapped") -> np.ndarray:
    """eval.py's ``n`` random start poses for a task (its ``--starts``, ``--seed``, ``--margin`` and
    ``--headings``): ``sample_start_poses`` on its map, clear of obstacles by its collision distance plus
    ``margin``, away from its target."""
    return sample_start_poses(params.map, n, seed=seed, clearance=float(params.collision_distance), margin=margin,
                              avoid=np.asarray(params.target, float)[:2], headings=headings)


__all__ = ["HEADINGS", "check_headings", "make_episode", "episode_program", "episodes_from", "episodes_per_run",
           "replay", "controller_policy", "sample_start_poses", "random_starts_for"]
