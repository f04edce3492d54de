"""Parity of the JAX environment with the float64 NumPy reference along random-action episodes.

Both environments are driven with the same (float32) actions; after every step the observation,
reward, reward components, terminated, truncated and done reason are compared, and the reference's
pose is re-synchronised to the JAX pose (exact in float64) so float32 rounding cannot accumulate into
a different trajectory. Episodes restart on both sides when either ends (``step_env`` never resets).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import maps
from jaxnav.env import uses_time_to_go
from jaxnav.experiment.study import STUDY_REWARDS
from tests.numpy_reference import NumpyNavEnv, paper_grid, raycast_bruteforce

OBS_RTOL = 1e-4
OBS_ATOL = 1e-4
LIDAR_ATOL = 1e-4  # metres
ANGLE_SLACK = 2e-6  # rad: float32 beam angles are within a few ulps of the float64 ones

ENV = jaxnav.NavEnv()
STEP = jax.jit(ENV.step_env)  # params are data: one compile per map shape
RESET = jax.jit(ENV.reset)
KEY = jax.random.PRNGKey(0)


def hand_grid() -> np.ndarray:
    """A 10 m x 8 m map at 0.25 m/cell with a wall, a single cell, a diagonal staircase and an L."""
    grid = np.zeros((32, 40), bool)  # rows (y) x cols (x), row 0 at the bottom
    grid[24:26, 4:30] = True  # wall: x in [-2, 4.5), y in [7.5, 8.0)
    grid[10, 30] = True  # lone cell
    for i in range(6):
        grid[6 + i, 8 + i] = True  # staircase touching only at corners
    grid[14:16, 20:24] = True  # L, foot
    grid[14:20, 20:22] = True  # L, leg
    return grid


HAND_ORIGIN = (-3.0, 1.5)
HAND_RES = 0.25


@functools.lru_cache(maxsize=None)
def _scenario(name):
    """(OccupancyMap, grid, resolution, origin, start, target, max_steps, episode plan, required reasons)."""
    if name == "paper":
        m = maps.paper_map()
        return (m, paper_grid(), 0.1, (0.0, 0.0), (15.0, 15.0, math.pi / 2), (5.0, 5.0, 3 * math.pi / 2),
                300, ("forward", "spin", "spin_cw", "uniform"), {"collision", "theta_limit"})
    if name == "hand":
        grid = hand_grid()
        m = maps.from_grid(grid, HAND_RES, HAND_ORIGIN)
        return (m, grid, HAND_RES, HAND_ORIGIN, (0.0, 5.5, 0.0), (1.0, 5.5, 0.0), 80,
                ("forward", "turn", "back", "spin", "still", "uniform", "uniform"),
                {"reached", "collision", "off_map", "theta_limit", "truncated"})
    if name == "random":
        draw = jax.jit(lambda key: maps.random_map(key, shape=(100, 100), resolution=0.1, num_blocks=8,
                                                   min_block_cells=5, max_block_cells=25,
                                                   keep_clear=((2.0, 2.0), (8.0, 8.0))))
        m = draw(jax.random.PRNGKey(4))  # jitted: one program, not op by op
        return (m, np.asarray(m.grid), 0.1, (0.0, 0.0), (2.0, 2.0, math.pi / 4), (8.0, 8.0, -math.pi / 4),
                80, ("forward", "back", "uniform", "turn", "spin_cw", "still"),
                {"collision", "off_map", "theta_limit", "truncated"})
    raise KeyError(name)


def _action(style: str, rng: np.random.Generator) -> np.ndarray:
    """One float32 action of an episode style; 3% of actions carry a NaN or inf entry."""
    if style == "forward":
        a = [rng.uniform(0.6, 1.0), rng.uniform(-0.15, 0.15)]
    elif style == "back":
        a = [rng.uniform(-1.2, -0.7), rng.uniform(-0.1, 0.1)]
    elif style == "turn":
        a = [rng.uniform(0.7, 0.9), rng.uniform(0.6, 0.9)]
    elif style == "spin":
        a = [rng.uniform(-0.05, 0.05), rng.uniform(0.95, 1.5)]  # omega often clipped to 1
    elif style == "spin_cw":
        a = [rng.uniform(-0.05, 0.05), rng.uniform(-1.5, -0.95)]
    elif style == "still":
        a = [rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02)]
    else:  # uniform, including values outside [-1, 1] that must be clipped
        a = rng.uniform(-1.3, 1.3, 2)
    a = np.asarray(a, np.float32)
    if rng.random() < 0.03:
        a[rng.integers(2)] = rng.choice([np.nan, np.inf, -np.inf])
    return a


def _assert_lidar(ref: NumpyNavEnv, pose: np.ndarray, got: np.ndarray, want: np.ndarray, where: str):
    """Lidar within LIDAR_ATOL of the reference, or within the range the reading spans over +-ANGLE_SLACK."""
    bad = np.abs(got - want) > LIDAR_ATOL
    if not bad.any():
        return
    # A beam grazing a face or passing a corner is ill-conditioned in its angle; the float32 angle may
    # legitimately see a different reading. Accept it only inside the float64 readings' envelope.
    k = np.nonzero(bad)[0]
    angles = pose[2] + k * (2 * math.pi / ref.num_beams)
    args = (ref.occupied, ref.resolution, ref.origin, pose[:2])
    lo_r = raycast_bruteforce(*args, angles - ANGLE_SLACK, ref.max_range)
    hi_r = raycast_bruteforce(*args, angles + ANGLE_SLACK, ref.max_range)
    low = np.minimum(np.minimum(lo_r, hi_r), want[k]) - LIDAR_ATOL
    high = np.maximum(np.maximum(lo_r, hi_r), want[k]) + LIDAR_ATOL
    ok = (got[k] >= low) & (got[k] <= high)
    assert ok.all(), (f"{where}: lidar beams {k[~ok].tolist()} read {got[k][~ok].tolist()}, "
                      f"reference {want[k][~ok].tolist()}")


def _run_parity(scenario: str, reward: str, seed: int, min_v: float = -1.0):
    """Drive both environments through the scenario's episode plan; return the done reasons seen."""
    occ_map, grid, res, origin, start, target, max_steps, plan, _ = _scenario(scenario)
    env, params = jaxnav.make(occ_map, reward=STUDY_REWARDS.get(reward, reward), start=start, target=target,
                              max_steps=max_steps, min_linear_velocity=min_v)
    assert env == ENV
    # The reference gets exactly the float32 poses the JAX side stores.
    ref = NumpyNavEnv(grid, resolution=res, origin=origin, reward=reward,
                      start=np.asarray(params.start, np.float64), target=np.asarray(params.target, np.float64),
                      max_steps=max_steps, min_v=min_v)
    n = ENV.num_beams
    rng = np.random.default_rng(seed)
    seen = []
    for episode, style in enumerate(plan):
        obs, state = RESET(KEY, params)
        ref_obs = ref.reset()
        obs = np.asarray(obs, np.float64)
        _assert_lidar(ref, ref.pose, obs[3:3 + n], ref_obs[3:3 + n], f"{scenario} reset")
        keep = np.r_[0:3, 3 + n:len(obs)]
        np.testing.assert_allclose(obs[keep], ref_obs[keep], rtol=OBS_RTOL, atol=OBS_ATOL)
        for t in range(max_steps + 1):
            where = f"{scenario}/{reward} episode {episode} ({style}) step {t + 1}"
            action = _action(style, rng)
            obs, state, reward_j, term, trunc, info = STEP(KEY, state, jnp.asarray(action), params)
            ref_obs, reward_r, term_r, trunc_r, info_r = ref.step(action.astype(np.float64))
            obs = np.asarray(obs, np.float64)
            pose = np.asarray(state.pose, np.float64)
            lidar = slice(3, 3 + n)
            _assert_lidar(ref, ref.pose, obs[lidar], ref_obs[lidar], where)
            rest = np.r_[0:3, 3 + n:len(obs)]
            np.testing.assert_allclose(obs[rest], ref_obs[rest], rtol=OBS_RTOL, atol=OBS_ATOL, err_msg=where)
            reason = jaxnav.DONE_REASONS[int(info["done_reason"])]
            assert reason == info_r["done_reason"], where
            assert bool(term) == term_r and bool(trunc) == trunc_r, where
            assert bool(info["action_nonfinite"]) == info_r["action_nonfinite"], where
            np.testing.assert_allclose(np.asarray(info["applied_action"]), info_r["applied_action"],
                                       rtol=1e-5, atol=1e-6, err_msg=where)
            comps = np.asarray(info["reward_components"], np.float64)
            comps_r = info_r["reward_components"]
            np.testing.assert_allclose(comps[1:], comps_r[1:], rtol=1e-4, atol=1e-4, err_msg=where)
            # R^2 (Eq. 9): the JAX component is its own scan's minimum squared, and differs from the
            # reference's by no more than the lidar readings were allowed to.
            r_j, r_r = float(np.min(obs[lidar])), float(np.min(ref_obs[lidar]))
            np.testing.assert_allclose(comps[0], r_j ** 2, rtol=1e-6, err_msg=where)
            r2_slack = np.max(np.abs(obs[lidar] - ref_obs[lidar])) * (r_j + r_r) + 1e-4 * r_r ** 2 + 1e-6
            assert abs(comps[0] - comps_r[0]) <= r2_slack, where
            tol = 1e-3 + 1e-4 * abs(reward_r) + abs(ref.weights[0]) * r2_slack
            assert abs(float(reward_j) - reward_r) <= tol, (where, float(reward_j), reward_r)
            ref.pose = pose  # resynchronise: float32 state is exactly representable in float64
            if term or trunc:
                seen.append(reason)
                break
        else:
            pytest.fail(f"{scenario}: episode {episode} did not end within max_steps + 1 steps")
    return seen


# The reference reads no time-to-go values, so the rewards that weigh time_progress are checked against the
# planner's own values instead (tests/test_time_to_go.py).
REFERENCE_REWARDS = [r for r in jaxnav.REWARDS if not uses_time_to_go(jaxnav.REWARDS[r])]


@pytest.mark.parametrize("reward", REFERENCE_REWARDS)
@pytest.mark.parametrize("scenario", ["paper", "hand", "random"])
def test_parity_random_episodes(scenario, reward):
    """JAX ``step_env`` matches the NumPy reference step by step for every reward on three maps."""
    seed = 10 * ["paper", "hand", "random"].index(scenario) + REFERENCE_REWARDS.index(reward)
    seen = _run_parity(scenario, reward, seed)
    required = _scenario(scenario)[-1]
    assert required <= set(seen), f"episodes ended by {seen}; the plan must exercise {sorted(required)}"


@pytest.mark.parametrize("scenario", ["paper", "hand"])
def test_parity_forward_only_robot(scenario):
    """With ``min_linear_velocity=0`` (a robot that cannot reverse) the JAX env still matches the reference."""
    seen = _run_parity(scenario, "POTENTIAL", 7, min_v=0.0)
    assert seen, "no episode ended"


def test_reference_maps_match_jaxnav_grids():
    """The reference's paper grid (SPEC section 1) is the grid jaxnav loads from its data file."""
    assert np.array_equal(np.asarray(maps.paper_map().grid), paper_grid())
    assert np.array_equal(np.asarray(maps.from_grid(hand_grid(), HAND_RES, HAND_ORIGIN).grid), hand_grid())


# -- the oracle itself, on cases with known answers ------------------------------------------------

ONE_CELL = np.zeros((3, 3), bool)
ONE_CELL[1, 2] = True  # cell [2, 3) x [1, 2) at resolution 1, origin (0, 0)


@pytest.mark.parametrize("position, angle, expected", [
    ((0.5, 1.5), 0.0, 1.5),  # straight into the left face
    ((0.5, 1.0), 0.0, 1.5),  # along the cell's bottom edge: y = 1 is inside [1, 2)
    ((0.5, 2.0), 0.0, 20.0),  # along the top edge: y = 2 is outside [1, 2)
    ((2.5, 1.5), 0.0, 0.0),  # starts inside
    ((3.5, 1.5), math.pi, 0.5),  # from the right: x1 = 3 is excluded, the entry distance is still 0.5
    ((0.5, 1.5), math.pi, 20.0),  # facing away
    ((2.5, -1.0), math.pi / 2, 2.0),  # from below
    ((1.0, 0.0), math.pi / 4, math.sqrt(2)),  # through the lower-left corner
    ((10.0, 1.5), math.pi, 7.0),  # from outside the grid (outside cells are free)
])
def test_reference_raycast_known_cases(position, angle, expected):
    """The brute-force oracle returns the exact entry distance on hand-checked single-cell cases."""
    got = raycast_bruteforce(ONE_CELL, 1.0, (0.0, 0.0), position, [angle], 20.0)
    np.testing.assert_allclose(got, [expected], atol=1e-12)


def test_reference_raycast_respects_origin_and_range():
    """Origin shifts the cells; hits beyond max_range read max_range."""
    got = raycast_bruteforce(ONE_CELL, 0.5, (-1.0, 2.0), (-3.0, 2.75), [0.0, 0.0], 20.0)
    np.testing.assert_allclose(got, [3.0, 3.0], atol=1e-12)  # cell x in [0, 0.5), y in [2.5, 3)
    got = raycast_bruteforce(ONE_CELL, 0.5, (-1.0, 2.0), (-3.0, 2.75), [0.0], 2.5)
    np.testing.assert_allclose(got, [2.5])
