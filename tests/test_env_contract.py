"""The environment's API contract: jit/vmap shapes, one compilation per map shape, determinism,
auto-reset semantics, and robustness to any action (hypothesis)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxnav
from jaxnav import maps
from jaxnav.env import uses_time_to_go, with_path_distance

KEY = jax.random.PRNGKey(0)
N_ENVS = 4096

# One compiled program per function and map shape, shared by the tests below.
ENV, PAPER = jaxnav.make("paper")
STEP = jax.jit(ENV.step)
STEP_ENV = jax.jit(ENV.step_env)
RESET = jax.jit(ENV.reset)
RESET_TO = jax.jit(ENV.reset_to)
START, TARGET = (15.0, 15.0), (5.0, 5.0)


def _random_poses(key, n):
    """Poses spread over (and a little beyond) the 25 m map, headings within (-2 pi, 2 pi)."""
    k1, k2 = jax.random.split(key)
    xy = jax.random.uniform(k1, (n, 2), minval=-0.5, maxval=25.5)
    theta = jax.random.uniform(k2, (n, 1), minval=-6.0, maxval=6.0)
    return jnp.concatenate([xy, theta], axis=1)


def test_jit_vmap_step_4096_envs():
    """``jax.jit(jax.vmap(env.step))`` over 4096 envs: shapes, dtypes, finiteness and per-env flags."""
    env, params = ENV, PAPER
    k_pose, k_act, k_nan = jax.random.split(jax.random.PRNGKey(1), 3)
    poses = _random_poses(k_pose, N_ENVS)
    _, state = jax.jit(jax.vmap(env.reset_to, in_axes=(0, None)))(poses, params)
    actions = jax.random.uniform(k_act, (N_ENVS, 2), minval=-3.0, maxval=3.0)
    nan_rows = jax.random.bernoulli(k_nan, 0.1, (N_ENVS,))
    actions = actions.at[:, 0].set(jnp.where(nan_rows, jnp.nan, actions[:, 0]))
    keys = jax.random.split(KEY, N_ENVS)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    obs, new_state, reward, term, trunc, info = step(keys, state, actions, params)

    assert obs.shape == (N_ENVS, 46) and obs.dtype == jnp.float32
    assert info["final_obs"].shape == (N_ENVS, 46) and info["final_obs"].dtype == jnp.float32
    assert reward.shape == (N_ENVS,) and reward.dtype == jnp.float32
    assert term.shape == trunc.shape == (N_ENVS,) and term.dtype == trunc.dtype == jnp.bool_
    assert info["done_reason"].shape == (N_ENVS,) and info["done_reason"].dtype == jnp.int32
    assert info["reward_components"].shape == (N_ENVS, len(jaxnav.REWARD_COMPONENTS))
    assert new_state.pose.shape == (N_ENVS, 3) and new_state.ranges.shape == (N_ENVS, 36)
    assert new_state.time.shape == (N_ENVS,) and new_state.time.dtype == jnp.int32
    for x in (obs, info["final_obs"], reward, new_state.pose, new_state.ranges):
        assert bool(jnp.all(jnp.isfinite(x)))
    ranges = info["final_obs"][:, 3:39]
    assert bool(jnp.all((ranges >= 0.0) & (ranges <= 20.0)))
    np.testing.assert_array_equal(np.asarray(info["action_nonfinite"]), np.asarray(nan_rows))
    assert bool(jnp.all(jnp.abs(info["applied_action"]) <= 1.0))
    # Random poses over the paper map end episodes in several ways in a single step.
    reasons = {jaxnav.DONE_REASONS[i] for i in np.unique(np.asarray(info["done_reason"]))}
    assert {"running", "collision", "off_map"} <= reasons
    # The batched step agrees with the unbatched one.
    for i in (0, 1, 2, N_ENVS - 1):
        s_i = jax.tree_util.tree_map(lambda x: x[i], state)
        o_i, _, r_i, *_ = STEP(keys[i], s_i, actions[i], params)
        np.testing.assert_allclose(np.asarray(o_i), np.asarray(obs[i]), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(float(r_i), float(reward[i]), rtol=1e-6, atol=1e-6)


# The variants that read no time-to-go values (PATHTIME's, a 30 s solve per task, are tests/test_time_to_go.py's).
UNTIMED = {name: w for name, w in jaxnav.REWARDS.items() if not uses_time_to_go(w)}


def test_reward_variants_vmap_as_data():
    """Every reward variant (Table 2 and the remedy) vmaps as one batched parameter (SPEC section 4)."""
    env, params = ENV, PAPER
    weights = jnp.stack([jnp.asarray(w) for w in UNTIMED.values()])
    batched = params.replace(reward_weights=weights)
    axes = jax.tree_util.tree_map(lambda _: None, params).replace(reward_weights=0)
    _, state = RESET_TO(jnp.array([5.2, 4.8, 3 * math.pi / 2 - 0.1]), params)  # reached, AC active
    action = jnp.array([0.5, 0.5])  # moving and turning: every potential term changes
    out = jax.jit(jax.vmap(env.step_env, in_axes=(None, None, None, axes)))(KEY, state, action, batched)
    rewards = np.asarray(out[2])
    for i, name in enumerate(UNTIMED):
        single = STEP_ENV(KEY, state, action, params.replace(reward_weights=jnp.asarray(UNTIMED[name])))
        np.testing.assert_allclose(rewards[i], float(single[2]), rtol=1e-6)
    assert len(set(np.round(rewards, 3).tolist())) == len(UNTIMED)  # P and AC nonzero: all distinct


def test_step_compiles_once_across_rewards_and_maps():
    """One trace of ``step`` serves all four rewards and two different maps of one shape (SPEC section 1)."""
    env = jaxnav.NavEnv()
    traces = []

    def counted_step(key, state, action, params):
        """``env.step`` that records each Python-side trace."""
        traces.append(1)  # runs only while tracing
        return env.step(key, state, action, params)

    step = jax.jit(counted_step)
    capacity = 16
    paper = maps.paper_map().with_box_capacity(capacity)
    draw = jax.jit(lambda key: maps.random_map(key, shape=paper.shape, num_blocks=capacity, keep_clear=(START, TARGET)))
    rnd = draw(jax.random.PRNGKey(3)).with_box_capacity(capacity)  # jitted: one program, not op by op
    assert not np.array_equal(np.asarray(paper.grid), np.asarray(rnd.grid))
    first_obs = []
    for occ in (paper, rnd):
        for name in UNTIMED:
            _, params = jaxnav.make(occ, reward=name)
            # PATH's params carry a path-distance field, whose shape is part of the program: give every
            # reward one, as a run set that includes PATH does (jaxnav.experiment.run.make_env).
            params = params if params.path_distance.size else with_path_distance(params)
            _, state = RESET(KEY, params)
            obs, *_ = step(KEY, state, jnp.array([0.5, 0.2]), params)
            first_obs.append(np.asarray(obs))
    assert len(traces) == 1
    assert not np.allclose(first_obs[0], first_obs[-1])  # the maps really differ in the scan
    # The counter does count: params without a field, or a different grid shape, are other programs.
    _, params = jaxnav.make(paper, reward="RFAC")
    step(KEY, RESET(KEY, params)[1], jnp.array([0.5, 0.2]), params)
    assert len(traces) == 2
    _, params = jaxnav.make(maps.empty_map(20.0).with_box_capacity(capacity))
    _, state = jax.jit(env.reset)(KEY, params)
    step(KEY, state, jnp.array([0.5, 0.2]), params)
    assert len(traces) == 3


def _rollout(key, env, params, steps=60):
    """Actions drawn from ``key``; returns stacked (obs, reward, done) of an auto-resetting rollout."""
    _, state = env.reset(key, params)

    def body(carry, k):
        """One step with an action drawn from ``k``."""
        state = carry
        k_act, k_step = jax.random.split(k)
        action = jax.random.uniform(k_act, (2,), minval=-1.0, maxval=1.0)
        obs, state, reward, term, trunc, _ = env.step(k_step, state, action, params)
        return state, (obs, reward, term | trunc)

    return jax.lax.scan(body, state, jax.random.split(key, steps))[1]


def test_same_key_same_result():
    """The same key gives a bit-identical rollout; another key gives another rollout."""
    env, params = ENV, PAPER
    run = jax.jit(lambda k: _rollout(k, env, params))
    a, b = run(jax.random.PRNGKey(7)), run(jax.random.PRNGKey(7))
    c = run(jax.random.PRNGKey(8))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a[0]), np.asarray(c[0]))
    o1, s1 = RESET(jax.random.PRNGKey(7), params)
    o2, s2 = RESET(jax.random.PRNGKey(7), params)
    np.testing.assert_array_equal(np.asarray(o1), np.asarray(o2))


@pytest.mark.parametrize("pose, time, reason", [
    ((24.98, 12.0, 0.0), 0, "off_map"),  # terminated
    ((12.0, 12.0, 0.0), 299, "truncated"),  # truncated at max_steps
])
def test_auto_reset_keeps_final_obs(pose, time, reason):
    """On done, ``step`` returns the reset observation and state, and keeps the last one in ``final_obs``."""
    params = PAPER
    _, state = RESET_TO(jnp.asarray(pose, jnp.float32), params)
    state = state.replace(time=jnp.asarray(time, jnp.int32))
    action = jnp.array([1.0, 0.0])
    obs_bare, state_bare, r_bare, term_bare, trunc_bare, info_bare = STEP_ENV(KEY, state, action, params)
    obs, new_state, r, term, trunc, info = STEP(KEY, state, action, params)
    obs_reset, state_reset = RESET(KEY, params)
    assert jaxnav.DONE_REASONS[int(info["done_reason"])] == reason
    assert bool(term | trunc) and bool(term) == bool(term_bare) and bool(trunc) == bool(trunc_bare)
    np.testing.assert_array_equal(np.asarray(info["final_obs"]), np.asarray(obs_bare))
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(obs_reset))
    np.testing.assert_array_equal(np.asarray(new_state.pose), np.asarray(state_reset.pose))
    np.testing.assert_array_equal(np.asarray(new_state.ranges), np.asarray(state_reset.ranges))
    assert int(new_state.time) == 0
    assert float(r) == float(r_bare)  # the reward is the terminal transition's, not the reset's
    assert not np.array_equal(np.asarray(obs), np.asarray(obs_bare))


def test_no_reset_while_running():
    """While the episode runs, ``step`` equals ``step_env`` and ``final_obs`` is the observation."""
    params = PAPER
    _, state = RESET(KEY, params)
    action = jnp.array([0.3, -0.2])
    bare = STEP_ENV(KEY, state, action, params)
    full = STEP(KEY, state, action, params)
    np.testing.assert_array_equal(np.asarray(full[0]), np.asarray(bare[0]))
    np.testing.assert_array_equal(np.asarray(full[5]["final_obs"]), np.asarray(bare[0]))
    np.testing.assert_array_equal(np.asarray(full[1].pose), np.asarray(bare[1].pose))
    assert int(full[1].time) == 1


# -- hypothesis: any action, any pose ------------------------------------------------------------------

any_float = st.floats(width=32, allow_nan=True, allow_infinity=True)
extreme = st.sampled_from([np.nan, np.inf, -np.inf, 3.4e38, -3.4e38, 1e-45, -0.0, 1.0, -1.0])
component = st.one_of(any_float, extreme)
poses = st.tuples(st.floats(-1.0, 26.0), st.floats(-1.0, 26.0), st.floats(-6.5, 6.5))


@settings(max_examples=60, deadline=None)
@given(pose=poses, v=component, omega=component)
def test_any_action_keeps_state_finite(pose, v, omega):
    """Extreme and NaN/inf actions: finite state and obs, flagged when non-finite, readings in [0, 20]."""
    _, state = RESET_TO(jnp.asarray(pose, jnp.float32), PAPER)
    action = jnp.asarray([v, omega], jnp.float32)
    obs, new_state, reward, term, trunc, info = STEP(KEY, state, action, PAPER)
    raw = np.asarray(action)
    nonfinite = not np.all(np.isfinite(raw))
    assert bool(info["action_nonfinite"]) == nonfinite
    assert np.all(np.isfinite(np.asarray(new_state.pose))) and np.isfinite(float(reward))
    assert np.all(np.isfinite(np.asarray(obs))) and np.all(np.isfinite(np.asarray(info["final_obs"])))
    for ranges in (np.asarray(new_state.ranges), np.asarray(info["final_obs"][3:39])):
        assert np.all((ranges >= 0.0) & (ranges <= 20.0))
    expected = np.clip(np.where(np.isfinite(raw), raw, 0.0), -1.0, 1.0)
    np.testing.assert_allclose(np.asarray(info["applied_action"]), expected, rtol=1e-6, atol=1e-7)
    # A sanitised action gives exactly the step of the equivalent clean action.
    clean = STEP_ENV(KEY, state, jnp.asarray(expected, jnp.float32), PAPER)
    np.testing.assert_allclose(np.asarray(info["final_obs"]), np.asarray(clean[0]), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(float(reward), float(clean[2]), rtol=1e-6, atol=1e-5)


def test_the_environment_page_says_what_a_nonfinite_action_does():
    """docs/environment.md says what the step does with a NaN or infinite action, and the step does that: the
    command [0, 0], flagged in info["action_nonfinite"], the robot of the paper standing still."""
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "environment.md").read_text()
    assert 'info["action_nonfinite"]' in page and "command [0, 0]" in page and 'info["applied_action"]' in page
    _, state = RESET_TO(jnp.asarray([15.0, 15.0, 1.0]), PAPER)
    _, new_state, _, _, _, info = STEP(KEY, state, jnp.asarray([np.nan, np.inf]), PAPER)
    assert bool(info["action_nonfinite"]) and np.asarray(info["applied_action"]).tolist() == [0.0, 0.0]
    np.testing.assert_array_equal(np.asarray(new_state.pose), np.asarray(state.pose))


def test_help_of_make_names_the_maps_rewards_and_options():
    """help(jaxnav.make) teaches its arguments: every named map and reward, every env option with its default
    and every EnvParams field it takes (a name added to either is missing here until the docstring says it)."""
    import inspect
    import re

    doc = inspect.getdoc(jaxnav.make)
    for section in ("Args:", "Returns:", "Raises:", "Examples:"):
        assert section in doc
    for name in [*maps.NAMED_MAPS, *jaxnav.REWARDS]:
        assert re.search(rf'``"{re.escape(name)}"``', doc), name
    defaults = inspect.signature(jaxnav.NavEnv).parameters
    for name in ("num_beams", "theta_error", "integrator", "target_frame", "path_hint"):
        value = defaults[name].default
        assert f"``{name}={value!r}``".replace("'", '"') in doc, name
    derived = {"map", "reward_weights", "path_distance", "time_to_go"}  # set by map and reward, or built
    for name in set(jaxnav.EnvParams.__dataclass_fields__) - derived:
        assert f"``{name}``" in doc, name
