"""Random start poses (jaxnav.rollout.sample_start_poses): the heading ranges, collision-free, reproducible by
seed, and the default draw unchanged (the published results were evaluated from it); the episode programs,
traced once for equal tasks and policies."""

from __future__ import annotations

import math

import numpy as np
import pytest

import jaxnav
from jaxnav import JaxnavError, maps, rollout
from jaxnav.rollout import HEADINGS, check_headings, random_starts_for, sample_start_poses

N = 200


@pytest.fixture(scope="module")
def params():
    """The paper task's parameters (its map, collision distance and target)."""
    return jaxnav.make("paper")[1]


def historical_starts(params, n: int, seed: int, margin: float = 0.25) -> np.ndarray:
    """The sampler as it drew before heading ranges existed: x, y, then theta uniform in [-pi, pi), per try."""
    rng = np.random.default_rng(seed)
    occupancy = params.map
    low = np.asarray(occupancy.origin, float) + margin
    high = np.asarray(occupancy.origin, float) + np.asarray(occupancy.extent, float) - margin
    target = np.asarray(params.target, float)
    poses = []
    while len(poses) < n:
        xy = rng.uniform(low, high)
        theta = rng.uniform(-math.pi, math.pi)
        if maps.clearance(occupancy, xy) <= float(params.collision_distance) + margin:
            continue
        if math.hypot(xy[0] - target[0], xy[1] - target[1]) < 1.0:
            continue
        poses.append([xy[0], xy[1], theta])
    return np.asarray(poses, np.float64)


def test_the_default_is_the_historical_draw_bit_for_bit(params):
    for seed in (0, 7):
        expected = historical_starts(params, N, seed)
        assert np.array_equal(random_starts_for(params, N, seed=seed), expected)
        assert np.array_equal(random_starts_for(params, N, seed=seed, headings="wrapped"), expected)


@pytest.mark.parametrize("headings", list(HEADINGS))
def test_headings_lie_in_their_range_and_poses_are_collision_free(params, headings):
    poses = random_starts_for(params, N, seed=1, headings=headings)
    low, high = check_headings(headings)
    theta = poses[:, 2]
    assert poses.shape == (N, 3)
    assert np.all(theta >= low) and np.all(theta < high)
    if headings != "wrapped":
        assert np.all(theta > low)  # open at both ends
    # the draw covers its range: both halves are hit
    assert np.any(theta < (low + high) / 2) and np.any(theta > (low + high) / 2)
    assert all(maps.clearance(params.map, p[:2]) > float(params.collision_distance) + 0.25 for p in poses)
    assert np.all(np.abs(theta) < float(params.theta_limit))  # no start ends its episode at once


def test_ranges_share_positions_and_seeds_reproduce(params):
    wrapped, high, legal = (random_starts_for(params, N, seed=2, headings=h) for h in ("wrapped", "high", "legal"))
    assert np.array_equal(wrapped[:, :2], high[:, :2]) and np.array_equal(wrapped[:, :2], legal[:, :2])
    # the k-th heading is one uniform draw mapped onto each range
    np.testing.assert_allclose((wrapped[:, 2] + math.pi) / 2, high[:, 2] - math.pi, atol=1e-12)
    assert np.array_equal(high, random_starts_for(params, N, seed=2, headings="high"))
    assert not np.array_equal(high, random_starts_for(params, N, seed=3, headings="high"))
    # the first k of n starts are the k starts (the sampler draws in order)
    assert np.array_equal(high[:50], random_starts_for(params, 50, seed=2, headings="high"))


def test_an_unknown_range_is_refused_by_name(params):
    with pytest.raises(JaxnavError, match="'hihg'.*did you mean 'high'.*wrapped, high, legal"):
        random_starts_for(params, 3, headings="hihg")
    with pytest.raises(JaxnavError, match="start-heading range"):
        sample_start_poses(params.map, 3, headings=None)


def test_a_draw_on_the_low_end_moves_inside():
    """(pi, 2pi) and (-2pi, 2pi) are open: a uniform draw of exactly the low end becomes the next float."""

    class LowEnd:
        """A generator whose every uniform draw is the low end of its range."""

        def uniform(self, low, high):
            """The low end."""
            return float(low)

    assert rollout._heading(LowEnd(), "high") == math.nextafter(math.pi, 2 * math.pi)
    assert rollout._heading(LowEnd(), "legal") == math.nextafter(-2 * math.pi, 2 * math.pi)
    assert rollout._heading(LowEnd(), "wrapped") == -math.pi  # the historical [-pi, pi)


def test_equal_tasks_and_policies_share_one_episode_program():
    """An equal env, policy and episode layout give the same jitted episode (``episode_program``), so a second
    evaluation traces nothing; equal actors and controllers give the same policy function; another episode
    length is another program; a policy that cannot be hashed still runs, traced afresh."""
    import jax.numpy as jnp

    from jaxnav.controller import GoToPose
    from jaxnav.policy import actor_policy
    from jaxnav.sac.networks import Actor

    traces = []

    def act(_params, obs):
        """Stop at once; counts its traces."""
        traces.append(1)
        return jnp.zeros(2)

    starts = np.array([[15.0, 15.0, 1.0], [10.0, 15.0, 0.0]])
    env, params = jaxnav.make("paper", max_steps=4)
    first = rollout.episodes_from(env, act, None, params, starts)
    again = rollout.episodes_from(jaxnav.make("paper", max_steps=4)[0], act, None, params, starts)
    assert len(traces) == 1 and first["ended"] == again["ended"] == ["truncated", "truncated"]
    assert rollout.episode_program(env, act, 4) is rollout.episode_program(jaxnav.make("paper")[0], act, 4)
    assert rollout.episode_program(env, act, 4) is not rollout.episode_program(env, act, 5)
    assert actor_policy(Actor(hidden=(8, 8))) is actor_policy(Actor(hidden=(8, 8)))
    controller = GoToPose.for_env(env, params)
    assert rollout.controller_policy(controller) is rollout.controller_policy(GoToPose.for_env(env, params))
    unhashable = Actor(hidden=[8, 8])  # a list field: nothing to key on
    assert actor_policy(unhashable) is not actor_policy(unhashable)
