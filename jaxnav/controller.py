"""A classical go-to-pose controller: the floor a learned policy should clear (not in the paper).

Turn towards the target, drive, then turn in place to the target heading; obstacles are avoided with
the lidar by steering towards the free beam direction nearest the target bearing (a memoryless
vector-field-histogram rule). It acts on the observation alone (the paper's 46 values of it), like a
learned policy, and is jittable and vmappable.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jaxnav.env import split_obs
from jaxnav.robot import linear_command


def _wrap(angle):
    return jnp.arctan2(jnp.sin(angle), jnp.cos(angle))


@dataclass(frozen=True)
class GoToPose:
    """Go-to-pose controller with lidar obstacle avoidance; ``act(obs) -> (v, omega)`` commands in [-1, 1]^2."""

    arrive_radius: float = 0.2  # m: within this distance only the final turn remains
    lookahead: float = 1.5  # m: a direction is free when this much (or the target distance) is clear within 30 deg
    side_clearance: float = 0.75  # m: ... and every return within 90 deg of it is farther than this
    clearance: float = 0.9  # m: slow down when the nearest return ahead is this close
    turn_gain: float = 2.0  # rad/s per rad of heading error
    speed_gain: float = 1.0  # m/s per m of distance to the target
    # The robot's lowest linear velocity (EnvParams.min_linear_velocity): the controller plans in m/s and
    # sends the command that drives at that speed, so it turns in place on a forward-only robot too.
    min_linear_velocity: float = -1.0
    # The observation's layout (NavEnv.target_frame, NavEnv.path_hint): the controller reads the paper's parts only.
    target_frame: bool = False
    path_hint: bool = False
    # Steer along the observation's path hint (NavEnv.path_hint) instead of the straight bearing: the
    # controller with a global planner's route, the fair floor for a policy that sees the hint.
    follow_path_hint: bool = False

    def __post_init__(self):
        if self.follow_path_hint and not self.path_hint:
            raise ValueError("GoToPose(follow_path_hint=True) reads the path hint: set path_hint=True "
                             "(observations of NavEnv(path_hint=True))")

    @classmethod
    def for_env(cls, env, params, **settings) -> "GoToPose":
        """The controller for ``env``'s observation layout and the robot of ``params`` (a forward-only robot
        included); ``settings`` override the other fields."""
        return cls(min_linear_velocity=float(params.min_linear_velocity), target_frame=env.target_frame,
                   path_hint=env.path_hint, **settings)

    def act(self, obs: jax.Array) -> jax.Array:
        """The action for one observation (vmap for a batch)."""
        parts = split_obs(jnp.asarray(obs, jnp.float32), self.target_frame, self.path_hint)
        x, y, theta = parts.pose[0], parts.pose[1], parts.pose[2]
        tx, ty, ttheta = parts.target[0], parts.target[1], parts.target[2]
        ranges = parts.ranges
        n = ranges.shape[-1]
        distance = jnp.hypot(tx - x, ty - y)
        bearing = jnp.arctan2(ty - y, tx - x)
        if self.follow_path_hint:  # the hint's direction, measured from the heading: [P, cos h, sin h]
            bearing = theta + jnp.arctan2(parts.path_hint[2], parts.path_hint[1])

        # Beam k points at theta + 2 pi k / n. Moving along beam k is allowed when the beams within 30 deg
        # of it are clear for the lookahead (or up to the target when it is nearer), and the beams within
        # 90 deg clear of the side margin, since the collision test of Table 4 looks all around.
        offsets = jnp.arange(n) * (2 * jnp.pi / n)
        apart = jnp.abs(_wrap(offsets[:, None] - offsets[None, :]))
        cone = jnp.min(jnp.where(apart <= jnp.pi / 6 + 1e-3, ranges[None, :], jnp.inf), axis=-1)
        half = jnp.min(jnp.where(apart <= jnp.pi / 2 + 1e-3, ranges[None, :], jnp.inf), axis=-1)
        free = (cone > jnp.minimum(self.lookahead, distance + 0.1)) & (half > self.side_clearance)
        mismatch = jnp.abs(_wrap(theta + offsets - bearing))
        choice = jnp.argmin(jnp.where(free, mismatch, jnp.inf))
        heading_error = jnp.where(free.any(), _wrap(offsets[choice]), _wrap(bearing - theta))

        ahead = jnp.min(jnp.where(jnp.abs(_wrap(offsets)) <= jnp.pi / 4, ranges, jnp.inf))
        slow = jnp.clip((ahead - 0.5) / (self.clearance - 0.5), 0.0, 1.0)
        v_drive = jnp.minimum(1.0, self.speed_gain * distance) * jnp.maximum(jnp.cos(heading_error), 0.0) ** 2
        drive = jnp.stack([v_drive * slow, jnp.clip(self.turn_gain * heading_error, -1.0, 1.0)])
        # Table 4 compares headings unwrapped, so the final turn closes the unwrapped difference.
        turn = jnp.stack([0.0, jnp.clip(self.turn_gain * (ttheta - theta), -1.0, 1.0)])
        velocities = jnp.where(distance < self.arrive_radius, turn, drive)
        return velocities.at[0].set(linear_command(velocities[0], self.min_linear_velocity))


__all__ = ["GoToPose"]
