"""Hand-computed observation, reward and isDone values for chosen poses (paper Eq. 3-16, Tables 1, 2, 4)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import maps
from jaxnav.env import NavEnv, split_obs, target_frame_features
from jaxnav.rewards import reward_weights
from tests import jitted

PI = math.pi
KEY = jax.random.PRNGKey(0)
N = 36
# Observation layout (SPEC section 3): pose 0-2, lidar 3-38, target 39-41, Ex 42, Ey 43, Etheta 44, D_T 45.
LIDAR = slice(3, 3 + N)
EX, EY, ETHETA, DT = 3 + N + 3, 3 + N + 4, 3 + N + 5, 3 + N + 6
D_TI = math.hypot(15.0 - 5.0, 15.0 - 5.0)  # Eq. 6 for the paper's start and target (Table 6)
TARGET_THETA = 3 * PI / 2

# Table 2 written out: weights on (R^2, v^2, omega^2, D_T, P, AC).
TABLE2 = {
    "RFAC": (0.01, 1, -1, 1, 2000, 1),
    "RFWAC": (0.01, 1, -1, 1, 2000, 0),
    "RFWSR": (0.01, 1, -1, 1, 0, 1),
    "RFWSRAC": (0.01, 1, -1, 1, 0, 0),
}


def _params(map_name="empty", reward="RFAC", **overrides):
    """``jaxnav.make`` parameters (built once per arguments by ``jitted.made``)."""
    return jitted.made(map_name, reward=reward, **overrides)[1]


def step_from(pose, action, params, env=jaxnav.NavEnv(), time=0):
    """One ``step_env`` from ``pose``, part-way through an episode that began at ``params.start`` (D_ti of
    Eq. 6 from there), with step count ``time``; returns (obs, state, reward, term, trunc, info)."""
    _, state = jitted.reset_to(env)(jnp.asarray(pose, jnp.float32), params, episode_start=params.start)
    state = state.replace(time=jnp.asarray(time, jnp.int32))
    out = jitted.step_env(env)(jax.random.PRNGKey(0), state, jnp.asarray(action, jnp.float32), params)
    return jax.tree_util.tree_map(np.asarray, out)


def reason_of(info) -> str:
    """The done reason as its name."""
    return jaxnav.DONE_REASONS[int(info["done_reason"])]


def small_map(block):
    """A 5 m x 5 m map at 0.1 m with one occupied rectangle ``block`` = (x0, y0, x1, y1) in metres."""
    return maps.from_grid(maps.rasterize_rectangles([block], 5.0, 0.1), 0.1)


def small_params(block, target=(1.0, 4.0, 0.0)):
    """Params on ``small_map(block)`` with a start and target away from the block."""
    return jaxnav.make(small_map(block), start=(1.0, 1.0, 0.0), target=target, validate=False)[1]


# -- Table 1 ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("current, target, expected", [
    (0.0, 1.0, 1.0),  # case 5: c == 0 gives t
    (0.0, -1.0, -1.0),  # case 5 with a negative target
    (0.5, 2.0, 1.5),  # case 1: t - c
    (0.5, -2.0, 2.0 + (PI - 0.5)),  # case 2: -t + (pi - c)
    (-0.5, 2.0, 2.0 + (PI + 0.5)),  # case 3: t + (pi - c)
    (-0.5, -2.0, -1.5),  # case 4: t - c
    (0.5, 0.0, -0.5),  # t == 0, c != 0: t - c (SPEC section 3)
    (-0.5, 0.0, 0.5),
    (4.0, TARGET_THETA, TARGET_THETA - 4.0),  # unwrapped theta beyond pi stays case 1
])
def test_theta_error_table1(current, target, expected):
    """Etheta in the observation follows the paper's Table 1 in the SPEC's order, quirks included."""
    params = _params().replace(target=jnp.array([5.0, 5.0, target], jnp.float32))
    obs, _ = jitted.reset_to(jaxnav.NavEnv())(jnp.array([12.0, 12.0, current], jnp.float32), params)
    np.testing.assert_allclose(float(obs[ETHETA]), expected, atol=2e-6)


@pytest.mark.parametrize("current, target, expected", [
    (0.5, -2.0, -2.5),
    (3.0, -3.0, 2 * PI - 6.0),
    (0.0, TARGET_THETA, -PI / 2),
    (-0.5, 2.0, 2.5),
    (6.0, 0.1, 0.1 - 6.0 + 2 * PI),
])
def test_theta_error_wrapped_option(current, target, expected):
    """``theta_error="wrapped"`` gives atan2(sin(t - c), cos(t - c)) in the observation."""
    env = jaxnav.NavEnv(theta_error="wrapped")
    params = _params().replace(target=jnp.array([5.0, 5.0, target], jnp.float32))
    obs, _ = jitted.reset_to(env)(jnp.array([12.0, 12.0, current], jnp.float32), params)
    np.testing.assert_allclose(float(obs[ETHETA]), expected, atol=2e-6)


def test_wrapped_option_feeds_angle_correction():
    """With the wrapped error, AC (Eq. 13) is pi - |wrapped error|: -pi/2 at heading 0 gives pi/2."""
    env = jaxnav.NavEnv(theta_error="wrapped")
    obs, _, reward, _, _, info = step_from((5.3, 5.4, 0.0), (0.0, 0.0), _params(), env)
    np.testing.assert_allclose(obs[ETHETA], -PI / 2, atol=2e-6)
    np.testing.assert_allclose(info["reward_components"][5], PI / 2, atol=2e-6)
    np.testing.assert_allclose(reward, 4.0 + (D_TI - 0.5) + PI / 2, atol=1e-4)


# -- Observation, Eq. 3-7 -----------------------------------------------------------------------------

def test_observation_values_on_paper_map():
    """At (15, 10.5, 0) on the paper map: pose, target, Eq. 3-7 terms and four hand-measured beams."""
    params = _params("paper")
    obs, state = jitted.reset_to(jaxnav.NavEnv())(jnp.array([15.0, 10.5, 0.0]), params, episode_start=params.start)
    obs = np.asarray(obs)
    assert obs.shape == (46,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:3], [15.0, 10.5, 0.0])
    np.testing.assert_allclose(obs[39:42], [5.0, 5.0, TARGET_THETA], rtol=1e-7)
    np.testing.assert_allclose(obs[EX], 10.0)  # Eq. 3
    np.testing.assert_allclose(obs[EY], 5.5)  # Eq. 4
    np.testing.assert_allclose(obs[ETHETA], TARGET_THETA, rtol=1e-7)  # Table 1 case 5
    np.testing.assert_allclose(obs[DT], D_TI - math.hypot(10.0, 5.5), atol=1e-5)  # Eq. 5-7
    lidar = obs[LIDAR]
    np.testing.assert_allclose(lidar[0], 4.0, atol=1e-5)  # +x: wall B's face x = 19
    np.testing.assert_allclose(lidar[9], 8.5, atol=1e-5)  # +y: wall A's face y = 19
    np.testing.assert_allclose(lidar[18], 11.0, atol=1e-5)  # -x: block C's face x = 4
    np.testing.assert_allclose(lidar[27], 20.0)  # -y: nothing below within 20 m
    np.testing.assert_allclose(lidar.min(), 4.0, atol=1e-5)  # the nearest obstacle is wall B, 4 m away
    np.testing.assert_array_equal(np.asarray(state.ranges), lidar)


def test_distance_term_is_zero_at_start_and_grows_toward_target():
    """D_T = D_ti - D_ct (Eq. 7): 0 at the start, D_ti at the target of an episode begun at the start."""
    env, params = jaxnav.NavEnv(), _params("paper")
    obs_start, _ = jitted.reset_to(env)(params.start, params)
    np.testing.assert_allclose(obs_start[DT], 0.0, atol=1e-6)
    obs_target, _ = jitted.reset_to(env)(jnp.array([5.0, 5.0, 0.0]), params, episode_start=params.start)
    np.testing.assert_allclose(obs_target[DT], D_TI, rtol=1e-6)


@pytest.mark.parametrize("pose", [(10.0, 5.0, 0.0), (20.0, 22.0, -1.0), (15.0, 15.0, PI / 2)])
def test_reset_to_starts_the_episode_at_its_pose(pose):
    """``reset_to(pose, params)`` begins an episode at ``pose``: its observation is bit for bit ``reset``'s
    with ``params.start = pose`` (D_T = 0, and D_ti of Eq. 6 measured from ``pose`` on later steps), both at
    the reset and after a step. ``episode_start`` places the robot mid-way through another episode."""
    env, params = jaxnav.NavEnv(), _params("paper")
    pose = jnp.asarray(pose, jnp.float32)
    moved = params.replace(start=pose)
    obs, state = jitted.reset_to(env)(pose, params)
    ref_obs, ref_state = jax.jit(env.reset)(jax.random.PRNGKey(0), moved)
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(ref_obs))
    np.testing.assert_array_equal(np.asarray(state.start), np.asarray(pose))
    assert float(obs[DT]) == 0.0
    action = jnp.asarray([1.0, 0.3])
    after = jitted.step_env(env)(KEY, state, action, params)
    ref_after = jitted.step_env(env)(KEY, ref_state, action, moved)
    for a, b in zip(jax.tree_util.tree_leaves(after), jax.tree_util.tree_leaves(ref_after)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    d_ti = math.hypot(float(pose[0]) - 5.0, float(pose[1]) - 5.0)
    d_ct = math.hypot(float(after[1].pose[0]) - 5.0, float(after[1].pose[1]) - 5.0)
    np.testing.assert_allclose(float(after[0][DT]), d_ti - d_ct, atol=1e-5)
    # Mid-task: the robot at ``pose`` in the episode that began at the paper's start (Table 6).
    mid, mid_state = jitted.reset_to(env)(pose, params, episode_start=params.start)
    np.testing.assert_array_equal(np.asarray(mid_state.start), np.asarray(params.start, np.float32))
    np.testing.assert_allclose(float(mid[DT]), D_TI - math.hypot(float(pose[0]) - 5.0, float(pose[1]) - 5.0),
                               atol=1e-5)
    np.testing.assert_array_equal(np.asarray(mid[:DT]), np.asarray(obs[:DT]))  # only D_T differs


# -- Reward, Eq. 9-13 ---------------------------------------------------------------------------------

@pytest.mark.parametrize("reward", list(TABLE2))
@pytest.mark.parametrize("pose, d_ct, ac", [
    ((5.3, 5.4, 4.0), 0.5, PI - abs(TARGET_THETA - 4.0)),  # inside 1 m, case 1
    ((5.3, 5.4, -0.5), 0.5, PI - (TARGET_THETA + PI + 0.5)),  # inside 1 m, case 3: AC goes negative
    ((5.0, 5.999, 4.0), 0.999, PI - abs(TARGET_THETA - 4.0)),  # just inside
    ((6.0, 5.0, 4.0), 1.0, 0.0),  # exactly 1 m: Eq. 13 needs D_ct < 1
    ((5.9, 5.6, 4.0), math.hypot(0.9, 0.6), 0.0),  # outside 1 m
])
def test_reward_and_angle_correction(reward, pose, d_ct, ac):
    """On the empty map (R = 20 m): r = 0.01 R^2 + v^2 - w^2 + D_T + 2000 P + AC with the Table 2 weights."""
    _, _, r, term, _, info = step_from(pose, (0.0, 0.0), _params(reward=reward))
    w = TABLE2[reward]
    components = info["reward_components"]
    np.testing.assert_allclose(components[:6], [400.0, 0.0, 0.0, D_TI - d_ct, 0.0, ac], atol=2e-5)
    expected = w[0] * 400.0 + w[3] * (D_TI - d_ct) + w[5] * ac
    np.testing.assert_allclose(r, expected, atol=1e-4)
    assert not term


@pytest.mark.parametrize("reward", list(TABLE2))
def test_reward_uses_applied_action_and_post_step_state(reward):
    """v^2 and w^2 use the clipped action, R and D_T the pose after the step (paper map)."""
    # From (15, 10.5, 0) with (3, 0): v is clipped to 1, the robot moves to x = 15.1, 3.9 m from wall B.
    _, state, r, _, _, info = step_from((15.0, 10.5, 0.0), (3.0, 0.0), _params("paper", reward))
    np.testing.assert_allclose(state.pose, [15.1, 10.5, 0.0], atol=1e-5)
    d_t = D_TI - math.hypot(10.1, 5.5)
    np.testing.assert_allclose(info["reward_components"][:6], [3.9 ** 2, 1.0, 0.0, d_t, 0.0, 0.0], atol=1e-4)
    w = TABLE2[reward]
    np.testing.assert_allclose(r, w[0] * 3.9 ** 2 + w[1] * 1.0 + w[3] * d_t, atol=1e-4)
    # Spinning in place: v = 0, omega clipped to -1, so the spin term is -1.
    _, _, r, _, _, info = step_from((15.0, 10.5, 0.0), (0.0, -7.0), _params("paper", reward))
    np.testing.assert_allclose(info["applied_action"], [0.0, -1.0])
    np.testing.assert_allclose(info["reward_components"][1:3], [0.0, 1.0])


# -- isDone, Table 4 ----------------------------------------------------------------------------------

@pytest.mark.parametrize("reward", list(TABLE2))
def test_reached_pays_accomplishment(reward):
    """Inside the Table 4 tolerances the episode ends as reached and P = 1 pays 2000 where Table 2 says so."""
    pose = (5.2, 4.7, TARGET_THETA + 0.1)
    _, _, r, term, trunc, info = step_from(pose, (0.0, 0.0), _params(reward=reward))
    assert reason_of(info) == "reached" and term and not trunc
    d_ct = math.hypot(0.2, 0.3)
    ac = PI - 0.1  # Etheta = t - c = -0.1 (case 1)
    np.testing.assert_allclose(info["reward_components"][:6], [400.0, 0, 0, D_TI - d_ct, 1.0, ac], atol=2e-5)
    w = TABLE2[reward]
    np.testing.assert_allclose(r, w[0] * 400 + w[3] * (D_TI - d_ct) + w[4] + w[5] * ac, rtol=1e-6, atol=1e-4)
    assert float(info["discount"]) == 0.0


@pytest.mark.parametrize("pose, reached", [
    ((5.2, 4.7, TARGET_THETA + 0.1), True),
    ((4.51, 5.49, TARGET_THETA - 0.24), True),
    ((5.5, 5.0, TARGET_THETA), False),  # |Ex| = 0.5 is not < 0.5
    ((5.0, 4.5, TARGET_THETA), False),  # |Ey| = 0.5
    ((5.0, 5.0, TARGET_THETA + 0.3), False),  # heading off by 0.3 > 0.25
    ((5.0, 5.0, TARGET_THETA - 2 * PI), False),  # same heading, but theta is not wrapped (SPEC section 2)
])
def test_reached_tolerances(pose, reached):
    """Reached needs |Ex| < 0.5, |Ey| < 0.5 and |theta - t| < 0.25 on the raw (unwrapped) theta."""
    _, _, _, term, _, info = step_from(pose, (0.0, 0.0), _params())
    assert (reason_of(info) == "reached") == reached
    assert bool(term) == reached
    assert float(info["reward_components"][4]) == float(reached)


@pytest.mark.parametrize("x, expected_range, collided", [(2.45, 0.55, False), (2.55, 0.45, True)])
def test_collision_at_half_a_metre(x, expected_range, collided):
    """Min lidar < 0.5 m ends the episode as a collision (Table 4); 0.55 m does not."""
    params = small_params((3.0, 2.0, 3.5, 3.0))
    obs, _, r, term, _, info = step_from((x, 2.5, 0.0), (0.0, 0.0), params)
    np.testing.assert_allclose(obs[3], expected_range, atol=1e-5)  # beam 0 faces the block
    np.testing.assert_allclose(obs[LIDAR].min(), expected_range, atol=1e-5)
    assert (reason_of(info) == "collision") == collided and bool(term) == collided
    np.testing.assert_allclose(info["reward_components"][0], expected_range ** 2, atol=1e-5)


def test_inside_an_obstacle_reads_zero():
    """A robot inside an occupied cell reads 0 on every beam and collides."""
    params = small_params((3.0, 2.0, 3.5, 3.0))
    obs, _, _, term, _, info = step_from((3.2, 2.5, 0.3), (0.0, 0.0), params)
    np.testing.assert_array_equal(obs[LIDAR], np.zeros(N, np.float32))
    assert reason_of(info) == "collision" and term


@pytest.mark.parametrize("theta, omega, out", [
    (2 * PI - 0.05, 1.0, True),  # crosses 2 pi
    (-2 * PI + 0.05, -1.0, True),  # crosses -2 pi
    (2 * PI - 0.15, 1.0, False),  # ends at 2 pi - 0.05
    (-2 * PI + 0.15, -1.0, False),
])
def test_theta_limit(theta, omega, out):
    """Theta must stay inside (-2 pi, 2 pi) (Table 4); theta itself is never wrapped."""
    _, state, _, term, _, info = step_from((15.0, 15.0, theta), (0.0, omega), _params())
    np.testing.assert_allclose(state.pose[2], theta + 0.1 * omega, atol=1e-6)
    assert (reason_of(info) == "theta_limit") == out and bool(term) == out


@pytest.mark.parametrize("pose, action, off", [
    ((24.98, 12.0, 0.0), (1.0, 0.0), True),  # x = 25.08 > 25
    ((0.05, 12.0, PI), (1.0, 0.0), True),  # x = -0.05 < 0
    ((12.0, 24.98, PI / 2), (1.0, 0.0), True),  # y > 25
    ((12.0, 0.05, -PI / 2), (1.0, 0.0), True),  # y < 0
    ((25.0, 12.0, 0.0), (0.0, 0.0), False),  # on the closed map rectangle's edge
    ((0.0, 0.0, 0.0), (0.0, 0.0), False),  # the corner
    ((24.9, 24.9, 0.0), (0.5, 0.0), False),
])
def test_off_map(pose, action, off):
    """Leaving the closed map rectangle [0, 25]^2 ends the episode (Table 4, open border, SPEC section 1)."""
    _, _, _, term, _, info = step_from(pose, action, _params())
    assert (reason_of(info) == "off_map") == off and bool(term) == off


@pytest.mark.parametrize("pose, action, off", [
    ((-3.0, 5.0, 0.0), (0.0, 0.0), False),
    ((12.0, 11.5, 0.0), (0.0, 0.0), False),
    ((-2.98, 5.0, PI), (1.0, 0.0), True),
    ((5.0, 1.52, -PI / 2), (1.0, 0.0), True),
])
def test_off_map_with_offset_origin(pose, action, off):
    """The map rectangle is [origin, origin + size]: here x in [-3, 12], y in [1.5, 11.5]."""
    occ = maps.from_grid(np.zeros((20, 30), bool), 0.5, (-3.0, 1.5))
    params = jaxnav.make(occ, start=(0.0, 5.0, 0.0), target=(5.0, 5.0, 0.0))[1]
    _, _, _, term, _, info = step_from(pose, action, params)
    assert (reason_of(info) == "off_map") == off and bool(term) == off


def test_priority_reached_over_collision():
    """A reached target next to an obstacle is 'reached' (first isDone row) and pays P."""
    params = small_params((2.9, 2.0, 3.2, 3.0), target=(2.5, 2.5, 0.0))
    obs, _, _, term, _, info = step_from((2.5, 2.5, 0.0), (0.0, 0.0), params)
    assert obs[LIDAR].min() < 0.5  # the collision condition holds too
    assert reason_of(info) == "reached" and term
    assert float(info["reward_components"][4]) == 1.0


def test_priority_collision_over_theta_limit():
    """Collision and theta limit together report collision."""
    params = small_params((3.0, 2.0, 3.5, 3.0))
    _, state, _, term, _, info = step_from((2.55, 2.5, 2 * PI - 0.05), (0.0, 1.0), params)
    assert state.pose[2] >= 2 * PI
    assert reason_of(info) == "collision" and term


def test_priority_theta_limit_over_off_map():
    """Theta limit and off map together report theta_limit."""
    _, state, _, term, _, info = step_from((24.98, 12.0, 2 * PI - 0.05), (1.0, 1.0), _params())
    assert state.pose[0] > 25.0 and state.pose[2] >= 2 * PI
    assert reason_of(info) == "theta_limit" and term


def test_termination_on_last_step_is_not_truncation():
    """Leaving the map on step 300 is terminated (no bootstrap), not truncated."""
    _, _, _, term, trunc, info = step_from((24.98, 12.0, 0.0), (1.0, 0.0), _params(), time=299)
    assert term and not trunc and reason_of(info) == "off_map"


def test_truncation_after_300_steps():
    """With no termination, step 300 (Table 5) is truncated and the 299 before it are running."""
    env, params = jaxnav.NavEnv(), _params()
    _, state = jitted.reset_to(env)(params.start, params)

    def body(state, _):
        """One zero-action step."""
        _, state, _, term, trunc, info = env.step_env(jax.random.PRNGKey(0), state, jnp.zeros(2), params)
        return state, (term, trunc, info["done_reason"], state.time)

    _, (term, trunc, reason, time) = jax.jit(lambda s: jax.lax.scan(body, s, None, length=301))(state)
    term, trunc, reason, time = map(np.asarray, (term, trunc, reason, time))
    assert not term.any()
    np.testing.assert_array_equal(np.nonzero(trunc)[0], [299, 300])  # step_env does not reset
    np.testing.assert_array_equal(time[:300], np.arange(1, 301))
    assert {jaxnav.DONE_REASONS[i] for i in reason[:299]} == {"running"}
    assert jaxnav.DONE_REASONS[int(reason[299])] == "truncated"


def test_max_steps_is_a_parameter():
    """``max_steps`` is data: 5 steps truncates at the fifth."""
    params = _params().replace(max_steps=5)
    _, _, _, term, trunc, info = step_from((15.0, 15.0, 0.0), (0.0, 0.0), params, time=4)
    assert trunc and not term and reason_of(info) == "truncated"
    _, _, _, _, trunc, info = step_from((15.0, 15.0, 0.0), (0.0, 0.0), params, time=3)
    assert not trunc and reason_of(info) == "running"


# -- Kinematics, Eq. 14-16 ------------------------------------------------------------------------------

def _drive(env, pose, action, steps, params):
    """Apply ``action`` for ``steps`` steps of ``step_env`` and return the poses."""
    _, state = jitted.reset_to(env)(jnp.asarray(pose, jnp.float32), params)
    step = jitted.step_env(env)
    poses = []
    for _ in range(steps):
        _, state, *_ = step(jax.random.PRNGKey(0), state, jnp.asarray(action, jnp.float32), params)
        poses.append(np.asarray(state.pose, np.float64))
    return np.array(poses)


def test_exact_arc_follows_the_circle():
    """v = 0.5, w = 1 from (10, 10, 0) traces the circle of radius 0.5 about (10, 10.5)."""
    poses = _drive(jaxnav.NavEnv(), (10.0, 10.0, 0.0), (0.5, 1.0), 20, _params())
    t = 0.1 * np.arange(1, 21)
    expected = np.stack([10 + 0.5 * np.sin(t), 10.5 - 0.5 * np.cos(t), t], axis=1)
    np.testing.assert_allclose(poses, expected, atol=1e-5)


def test_exact_arc_quarter_circle_with_long_dt():
    """With dt = pi/2, v = 1, w = 1 one step is exactly a quarter of the unit circle."""
    params = _params().replace(dt=PI / 2)
    poses = _drive(jaxnav.NavEnv(), (10.0, 10.0, 0.0), (1.0, 1.0), 1, params)
    np.testing.assert_allclose(poses[0], [11.0, 11.0, PI / 2], atol=1e-5)
    poses = _drive(jaxnav.NavEnv(), (10.0, 10.0, PI / 2), (1.0, -1.0), 1, params)
    np.testing.assert_allclose(poses[0], [11.0, 11.0, 0.0], atol=1e-5)


@pytest.mark.parametrize("omega", [0.0, 1e-7, -1e-7])
def test_exact_arc_straight_line_limit(omega):
    """For w = 0 (or tiny) the arc is the straight segment of length v dt along theta."""
    poses = _drive(jaxnav.NavEnv(), (10.0, 10.0, 0.7), (0.8, omega), 10, _params())
    np.testing.assert_allclose(poses[-1, :2], [10 + 0.8 * math.cos(0.7), 10 + 0.8 * math.sin(0.7)], atol=2e-5)
    assert np.all(np.isfinite(poses))


def test_euler_option():
    """``integrator="euler"`` moves along the heading at the start of the step."""
    env = jaxnav.NavEnv(integrator="euler")
    poses = _drive(env, (10.0, 10.0, 0.0), (1.0, 1.0), 2, _params())
    np.testing.assert_allclose(poses[0], [10.1, 10.0, 0.1], atol=1e-6)
    np.testing.assert_allclose(poses[1], [10.1 + 0.1 * math.cos(0.1), 10.0 + 0.1 * math.sin(0.1), 0.2], atol=1e-6)
    exact = _drive(jaxnav.NavEnv(), (10.0, 10.0, 0.0), (1.0, 1.0), 1, _params())
    np.testing.assert_allclose(exact[0], [10 + math.sin(0.1), 10 + 1 - math.cos(0.1), 0.1], atol=1e-6)
    assert abs(exact[0, 1] - poses[0, 1]) > 4e-3  # the two integrators really differ


@pytest.mark.parametrize("limit, action, applied", [
    (10.0, (1.0, 0.0), (0.5, 0.0)),  # both wheels 20 rad/s, clipped to 10
    (10.0, (0.0, 1.0), (0.0, 1.0)),  # wheels -2 and +2 rad/s, untouched
    (10.0, (1.0, 1.0), (0.5, 0.0)),  # wheels 18 and 22, both clipped to 10
    (8.0, (0.4, 1.0), (0.35, 0.5)),  # wheels 6 and 10 -> 6 and 8
    (float("inf"), (1.0, 1.0), (1.0, 1.0)),  # the default: unlimited (Table 7)
])
def test_wheel_speed_limit(limit, action, applied):
    """The wheel-speed option clips wL = (v - w d/2)/r, wR = (v + w d/2)/r (r = 0.05, d = 0.2)."""
    params = _params().replace(max_wheel_speed=limit)
    _, state, _, _, _, info = step_from((10.0, 10.0, 0.0), action, params)
    np.testing.assert_allclose(info["applied_action"], applied, atol=1e-6)
    if math.isinf(limit):  # unlimited wheels apply the action bit for bit (no float32 round trip)
        np.testing.assert_array_equal(info["applied_action"], np.asarray(action, np.float32))
    v, w = applied
    np.testing.assert_allclose(info["reward_components"][1:3], [v * v, w * w], atol=1e-6)
    if w == 0.0:
        expected = [10.0 + v * 0.1, 10.0, 0.0]
    else:
        expected = [10.0 + v / w * math.sin(w * 0.1), 10.0 + v / w * (1 - math.cos(w * 0.1)), w * 0.1]
    np.testing.assert_allclose(state.pose, expected, atol=1e-6)


@pytest.mark.parametrize("action, applied, flagged", [
    ((3.0, -3.0), (1.0, -1.0), False),
    ((np.nan, 0.5), (0.0, 0.5), True),
    ((0.5, np.inf), (0.5, 0.0), True),
    ((-np.inf, np.nan), (0.0, 0.0), True),
])
def test_action_sanitising(action, applied, flagged):
    """Actions are clipped to [-1, 1]; non-finite entries become 0 and are flagged (SPEC section 2)."""
    _, state, r, _, _, info = step_from((10.0, 10.0, 0.0), action, _params())
    np.testing.assert_allclose(info["applied_action"], applied)
    assert bool(info["action_nonfinite"]) == flagged
    assert np.all(np.isfinite(state.pose)) and np.isfinite(r)


def test_forward_only_robot_maps_the_action_onto_forward_speeds():
    """``min_linear_velocity=0``: the action's v in [-1, 1] maps linearly onto [0, 1] m/s (-1 stops the
    robot, 0 drives at 0.5 m/s); the default -1 applies the action as Eq. 8 gives it, reversing included."""
    pose = (8.0, 5.0, PI)
    for command, applied in ((-1.0, 0.0), (-0.7, 0.15), (0.0, 0.5), (0.4, 0.7), (1.0, 1.0), (-3.0, 0.0)):
        *_, info = jitted.step_from(pose, (command, 0.5), reward="POTENTIAL", min_linear_velocity=0.0)
        np.testing.assert_allclose(info["applied_action"], [applied, 0.5], atol=1e-7)
    _, stopped, *_ = jitted.step_from(pose, (-1.0, 0.5), reward="POTENTIAL", min_linear_velocity=0.0)
    np.testing.assert_allclose(stopped.pose, [8.0, 5.0, PI + 0.05], atol=1e-6)
    _, moved, *_ = jitted.step_from(pose, (-0.2, 0.0), reward="POTENTIAL", min_linear_velocity=0.0)
    np.testing.assert_allclose(moved.pose[:2], [7.96, 5.0], atol=1e-5)  # 0.4 m/s for 0.1 s
    for command in (-0.7, 0.3):
        _, _, _, _, _, info = jitted.step_from(pose, (command, 0.5), reward="POTENTIAL")
        assert info["applied_action"][0] == np.float32(command)  # the default: exactly the action
    with pytest.raises(ValueError, match="min_linear_velocity"):
        jaxnav.make("empty", min_linear_velocity=-2.0)


def test_random_starts_are_clear_and_prob_zero_is_the_start():
    """Random starts keep the clearance, the map margin and 1 m from the target; probability 0 is the start."""
    env, params = jitted.made("paper", "SHAPED", random_start_prob=1.0)
    assert env.random_starts
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    reset = jitted.batch_reset(env)  # the probability is data: one program for 1, 0 and 0.5
    _, states = reset(keys, params)
    poses = np.asarray(states.pose, np.float64)
    assert len(np.unique(poses[:, 0])) == 256
    clear = [maps.clearance(params.map, p[:2]) for p in poses]
    assert min(clear) > 0.75
    assert poses[:, :2].min() >= 0.25 and poses[:, :2].max() <= 24.75
    assert np.hypot(poses[:, 0] - 5, poses[:, 1] - 5).min() >= 1.0
    assert np.abs(poses[:, 2]).max() <= PI
    np.testing.assert_array_equal(np.asarray(states.start), poses)  # D_ti is measured from the episode's start
    never = params.replace(random_start_prob=0.0)
    _, states = reset(keys, never)
    np.testing.assert_array_equal(np.asarray(states.pose), np.broadcast_to(np.asarray(params.start), (256, 3)))
    half = params.replace(random_start_prob=0.5)
    _, states = reset(keys, half)
    at_start = np.all(np.asarray(states.pose) == np.asarray(params.start), axis=1).mean()
    assert 0.35 < at_start < 0.65


def test_fixed_start_env_has_no_sampler():
    """Without a random-start probability the env compiles no sampler (the paper's fixed start)."""
    env, params = jaxnav.make("paper")
    assert not env.random_starts
    _, a = env.reset(jax.random.PRNGKey(0), params)
    _, b = env.reset(jax.random.PRNGKey(1), params)
    np.testing.assert_array_equal(a.pose, b.pose)


def test_target_frame_features_by_hand():
    """``target_frame=True`` appends [D_ct, cos b, sin b, dtheta, cos dtheta, sin dtheta] after the paper's
    46 values, which stay as they were, at the reset and after a step."""
    paper_env, params = jaxnav.make("paper")
    env, _ = jaxnav.make("paper", target_frame=True)
    assert (paper_env.observation_size, env.observation_size) == (46, 52) and env != paper_env
    pose = jnp.asarray([12.0, 12.0, 0.0])
    obs, state = jitted.reset_to(env)(pose, params)
    paper_obs, paper_state = jitted.reset_to(paper_env)(pose, params)
    np.testing.assert_array_equal(obs[:46], paper_obs)
    # Target (5, 5) from (12, 12) facing +x: 7 sqrt 2 m away at bearing -3pi/4; heading to gain 3pi/2.
    expected = [7 * math.sqrt(2), -math.sqrt(0.5), -math.sqrt(0.5), TARGET_THETA, 0.0, -1.0]
    np.testing.assert_allclose(obs[46:], expected, atol=1e-5)
    parts = env.split_obs(obs)
    np.testing.assert_array_equal(parts.target_frame, obs[46:])
    np.testing.assert_array_equal(parts.pose, pose)
    assert parts.ranges.shape == (36,) and split_obs(paper_obs).target_frame.shape == (0,)
    action = jnp.asarray([0.5, 0.3])
    after = jitted.step_env(env)(None, state, action, params)
    paper_after = jitted.step_env(paper_env)(None, paper_state, action, params)
    np.testing.assert_array_equal(after[0][:46], paper_after[0])
    np.testing.assert_array_equal(after[2], paper_after[2])
    np.testing.assert_allclose(after[0][46:], target_frame_features(after[1].pose, params.target), atol=1e-6)
    with pytest.raises(ValueError, match="no lidar beams"):
        split_obs(jnp.zeros(15), target_frame=True)


def _hint_direction(obs, pose):
    """The world direction (unit x, y) of a path-hint observation's last two values, taken at ``pose``."""
    c, s = float(obs[-2]), float(obs[-1])
    cos_t, sin_t = math.cos(pose[2]), math.sin(pose[2])
    return np.array([c * cos_t - s * sin_t, c * sin_t + s * cos_t])


def test_path_hint_points_along_the_obstacle_free_path():
    """``path_hint=True`` appends [P, cos h, sin h] after the paper's values (and the target frame): on the
    empty map h is the target's bearing to within the 8-connected grid's 22.5 degrees and P the distance
    to within its 8.3 %; behind the paper map's wall at x = 19 it points around the wall's end, not at
    the target; the other values stay as they were."""
    paper_env, empty = jaxnav.make("empty")
    env, hinted = jaxnav.make("empty", path_hint=True)
    assert env.observation_size == 49 and hinted.path_distance.shape == hinted.map.shape
    assert jaxnav.make("paper", target_frame=True, path_hint=True)[0].observation_size == 55
    for pose in ([15.0, 15.0, PI / 2], [20.0, 8.0, 0.0], [9.0, 21.0, -2.0], [8.0, 5.5, PI]):
        obs, _ = jitted.reset_to(env)(jnp.asarray(pose, jnp.float32), hinted)
        np.testing.assert_array_equal(obs[:46], jitted.reset_to(paper_env)(jnp.asarray(pose, jnp.float32), empty)[0])
        np.testing.assert_allclose(float(np.hypot(obs[-2], obs[-1])), 1.0, atol=1e-5)
        towards = np.array([5.0 - pose[0], 5.0 - pose[1]])
        distance = float(np.hypot(*towards))
        assert np.dot(_hint_direction(obs, pose), towards / distance) > math.cos(math.radians(22.5))
        assert distance - 0.75 <= float(obs[-3]) <= distance * 1.083 + 0.75  # within a cell of the octile length
        parts = env.split_obs(obs)
        assert parts.path_hint.shape == (3,) and parts.target_frame.shape == (0,) and parts.ranges.shape == (36,)
    env, params = jaxnav.make("paper", target_frame=True, path_hint=True)
    pose = (21.0, 9.0, PI)  # east of the wall from (19, 5) to (19, 14); the target (5, 5) lies west
    obs, _ = jitted.reset_to(env)(jnp.asarray(pose, jnp.float32), params)
    direction = _hint_direction(obs, pose)
    assert direction[1] < -0.6  # south, round the wall's end
    parts = env.split_obs(obs)  # the hint after the target frame
    np.testing.assert_array_equal(parts.target_frame, obs[46:52])
    np.testing.assert_array_equal(parts.path_hint, obs[52:55])
    np.testing.assert_allclose(obs[46:52], target_frame_features(jnp.asarray(pose, jnp.float32), params.target),
                               atol=1e-5)
    assert float(obs[52]) == pytest.approx(float(maps.path_distance_at(params.path_distance, params.map,
                                                                        jnp.asarray(pose[:2], jnp.float32))), abs=1e-5)
    assert NavEnv(path_hint=True).default_params().path_distance.shape == params.map.shape
    with pytest.raises(ValueError, match="path_hint"):  # params without the field
        env.reset_to(jnp.asarray(pose), params.replace(path_distance=jnp.zeros((0, 0), jnp.float32)))


def test_ensure_path_distance_builds_the_field_only_where_it_is_read():
    """``ensure_path_distance`` builds the field for a hinted observation or for any of the given reward
    weights that weighs path_progress (the experiment's runs), keeps params without either as they are,
    and never rebuilds a field the params hold."""
    from jaxnav.env import ensure_path_distance

    env, paper = jaxnav.make("paper", reward="RFAC")
    assert ensure_path_distance(env, paper) is paper
    built = ensure_path_distance(env, paper, [reward_weights("RFAC"), reward_weights("PATH")])
    np.testing.assert_array_equal(built.path_distance, jaxnav.make("paper", reward="PATH")[1].path_distance)
    assert ensure_path_distance(env, built) is built
    assert ensure_path_distance(NavEnv(path_hint=True), paper).path_distance.shape == paper.map.shape
    assert ensure_path_distance(env, paper, np.stack([reward_weights("RFAC")] * 3)) is paper


def test_path_margin_widens_the_fields_clearance(capsys):
    """``path_margin`` builds the field keeping the collision distance plus the margin from obstacles: the
    same field as ``maps.path_distance_field`` with that clearance, longer than the margin-0 field where the
    wider band forces a detour, equal far from the walls; the experiment's --path-margin reaches the
    params, a negative one is refused, and the SPEC default 0 leaves the field as before."""
    from jaxnav.experiment.config import parse_args
    from jaxnav.experiment.build import make_env

    _, hugging = jaxnav.make("paper", reward="PATH")
    _, wide = jaxnav.make("paper", reward="PATH", path_margin=0.5)
    np.testing.assert_array_equal(
        wide.path_distance, maps.path_distance_field(wide.map, np.asarray(wide.target, float)[:2], clearance=1.0))
    at = lambda params, xy: float(maps.path_distance_at(params.path_distance, params.map, jnp.asarray(xy)))  # noqa: E731
    behind_the_wall = (22.0, 12.0)  # east of the vertical wall: the path passes round its end
    assert at(wide, behind_the_wall) > at(hugging, behind_the_wall) + 0.1
    assert at(wide, (6.0, 6.0)) == pytest.approx(at(hugging, (6.0, 6.0)), abs=1e-4)
    _, params = make_env(parse_args(["--preset", "shaped-path-hint", "--path-margin", "0.5"]))
    assert params.path_margin == 0.5
    np.testing.assert_array_equal(params.path_distance, wide.path_distance)
    with pytest.raises(SystemExit):
        parse_args(["--preset", "shaped-path-hint", "--path-margin", "-0.1"])
    assert "--path-margin must be in [0, inf], got -0.1" in capsys.readouterr().err
    np.testing.assert_array_equal(make_env(parse_args(["--preset", "shaped-path-hint"]))[1].path_distance,
                                  hugging.path_distance)
