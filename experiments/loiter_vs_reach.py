"""Why SAC loiters under the paper's rewards: the return of loitering against the return of reaching.

    python experiments/loiter_vs_reach.py            # prints a markdown table

Two scripted policies drive from the paper's start (15, 15, pi/2) on the paper map, with no learning:
*reach* is the go-to-pose controller (jaxnav.controller.GoToPose), which ends on the target pose; *park*
is the same controller without its final turn, so it stops in the 0.5 m target box with the wrong
heading and stays there until the 300-step limit, which is what the faithful runs learned; *stand still*
sends (0, 0) at the start for 300 steps, what the remedy's deterministic policies did from some random
starts. Each episode's
reward sequence is scored under every reward variant, undiscounted and discounted with gamma = 0.99
(SAC's objective; a truncated episode is worth its discounted sum plus gamma^300 V(s_300), which the
bootstrap gives a loiterer and which this table leaves out, so it understates loitering).
"""

from __future__ import annotations

import argparse
import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav.controller import GoToPose
from jaxnav.env import split_obs, with_path_distance, with_time_to_go
from jaxnav.experiment.study import REWARD_NAMES, named_weights
from jaxnav.rewards import REWARD_COMPONENTS


@dataclass(frozen=True)
class Park:
    """GoToPose without the final turn: within the arrive radius it stands still."""

    controller: GoToPose = GoToPose()

    def act(self, obs):
        """The controller's drive, and (0, 0) once in the arrive radius."""
        parts = split_obs(obs)
        near = jnp.hypot(parts.ex, parts.ey) < self.controller.arrive_radius
        return jnp.where(near, jnp.zeros(2), self.controller.act(obs))


@dataclass(frozen=True)
class StandStill:
    """(0, 0) on every step: the robot stays at its start."""

    def act(self, obs):
        """Zero linear and angular velocity."""
        return jnp.zeros(2, obs.dtype)


@functools.lru_cache(maxsize=None)
def _task():
    """The paper's task with every field a term reads (path distance, time-to-go), whichever reward scores it."""
    env, params = jaxnav.make("paper")
    return env, with_time_to_go(env, with_path_distance(params))


def components(policy, steps: int = 300):
    """Per-step reward components of one deterministic episode from the paper start, and how it ended."""
    env, params = _task()
    obs, state = env.reset(jax.random.PRNGKey(0), params)
    step, act = jax.jit(env.step_env), jax.jit(policy.act)  # compiled once, not dispatched op by op
    rows, reason = [], "running"
    for _ in range(steps):
        obs, state, _, terminated, truncated, info = step(None, state, act(obs), params)
        rows.append(np.asarray(info["reward_components"], np.float64))
        if terminated or truncated:
            reason = jaxnav.DONE_REASONS[int(info["done_reason"])]
            break
    return np.stack(rows), reason


def main(argv=None) -> int:
    """Score both scripted episodes under every reward variant."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gamma", type=float, default=0.99)
    args = parser.parse_args(argv)
    episodes = {"reach (go-to-pose)": components(GoToPose()), "park in the box (no final turn)": components(Park()),
                "stand still": components(StandStill())}
    print(f"| reward | {' | '.join(f'{name}: return / discounted' for name in episodes)} |")
    print("|---|" + "---|" * len(episodes))
    for variant in REWARD_NAMES:  # the paper's and the remedy's, then the screened ones
        weights = named_weights(variant)
        cells = []
        for comps, _ in episodes.values():
            r = comps @ np.asarray(weights, np.float64)
            discounted = float(np.sum(r * args.gamma ** np.arange(len(r))))
            cells.append(f"{r.sum():,.0f} / {discounted:,.0f}")
        print(f"| {variant} | {' | '.join(cells)} |")
    for name, (comps, reason) in episodes.items():
        print(f"\n{name}: {len(comps)} steps, ended {reason}; terms summed: "
              + ", ".join(f"{t} {v:,.1f}" for t, v in zip(REWARD_COMPONENTS, comps.sum(axis=0)) if abs(v) > 1e-9))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
