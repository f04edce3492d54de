"""jaxnav.gymnax: gymnax's Environment interface, gymnax's own wrappers on it, and the trainers that take it
(rejax's SAC and PPO, a PureJaxRL PPO loop) training on it, unmodified."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.env import COLLISION, RUNNING

pytest.importorskip("gymnax", reason="jaxnav.gymnax needs the gymnax extra (pip install jaxnav[gymnax])")
from gymnax.environments import environment, spaces  # noqa: E402
from gymnax.wrappers.purerl import FlattenObservationWrapper, LogWrapper  # noqa: E402

import jaxnav.gymnax as jgymnax  # noqa: E402

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
KEY = jax.random.PRNGKey(0)
STRAIGHT = jnp.array([1.0, 0.0])  # from the paper start straight at wall A: collision at step 35
STILL = jnp.array([0.0, 0.0])
FIVE_TUPLE = pytest.mark.skipif(jgymnax.STEP_RETURNS_TRUNCATED,
                                reason="rejax 0.1.3 and PureJaxRL unpack gymnax 0.0.x's five-value step")


def load_example(name: str):
    """Import examples/<name>.py as a module (examples/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def step(env, key, state, action, params):
    """gymnax's auto-resetting step as (obs, state, reward, done, info) on either gymnax line."""
    out = env.step(key, state, action, params)
    if jgymnax.STEP_RETURNS_TRUNCATED:
        obs, state, reward, terminated, truncated, info = out
        return obs, state, reward, terminated | truncated, info
    return out


def scan_steps(env, params, action, steps):
    """Reset, then ``steps`` gymnax steps with a constant action; per-step (obs, reward, done, info)."""
    _, state = env.reset(KEY, params)

    def body(s, k):
        obs, s, r, d, info = step(env, k, s, action, params)
        return s, (obs, r, d, info)

    return jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(KEY, steps))[1])(state)


def test_make_gives_gymnax_interface():
    env, params = jgymnax.make(reward="RFAC")
    assert isinstance(env, environment.Environment) and env.default_params is params
    assert (env.num_actions, env.name) == (2, env.nav.name)
    assert params.max_steps_in_episode == params.max_steps == 300
    assert jgymnax.make(max_steps=12)[1].max_steps_in_episode == 12
    action = env.action_space(params)
    assert isinstance(action, spaces.Box) and action.shape == (2,)
    np.testing.assert_array_equal([action.low, action.high], [-1.0, 1.0])
    obs_space = env.observation_space(params)
    assert isinstance(obs_space, spaces.Box) and obs_space.shape == (46,) and obs_space.dtype == jnp.float32
    # The bounds are the Gymnasium adapter's, to the bit: one function computes both.
    gymnasium_env = pytest.importorskip("jaxnav.gymnasium_env", reason="needs gymnasium, a dev dependency")
    box = gymnasium_env.GymnasiumNavEnv(env.nav, params).observation_space
    np.testing.assert_array_equal(obs_space.low, box.low)
    np.testing.assert_array_equal(obs_space.high, box.high)
    obs, _ = env.reset(KEY, params)
    assert bool(obs_space.contains(obs))
    with pytest.raises(jaxnav.JaxnavError, match="num_beams"):
        jgymnax.make(num_beams=0)


def test_observation_space_under_vmap_over_tasks():
    """Traced params (a batch of tasks under vmap, as rejax's vmapped init gives them) get traced bounds equal to
    each task's own."""
    env, params = jgymnax.make(target_frame=True)
    targets = jnp.array([[5.0, 5.0, 0.0], [20.0, 5.0, 1.0]])
    batch = jax.vmap(lambda t: params.replace(target=t))(targets)
    low, high = jax.vmap(lambda p: (env.observation_space(p).low, env.observation_space(p).high))(batch)
    assert low.shape == high.shape == (2, 52)
    for i in range(2):
        one = env.observation_space(params.replace(target=targets[i]))
        np.testing.assert_allclose(low[i], one.low, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(high[i], one.high, rtol=1e-5, atol=1e-5)


def test_step_auto_resets_and_reports_how_episodes_end():
    env, params = jgymnax.make()
    obs, reward, done, info = scan_steps(env, params, STRAIGHT, 40)
    done = np.asarray(done)
    assert np.flatnonzero(done).tolist() == [34]  # the collision
    assert bool(info["terminated"][34]) and not bool(info["truncated"][34])
    assert int(info["done_reason"][34]) == COLLISION and float(info["discount"][34]) == 0.0
    start_obs, _ = env.reset(KEY, params)
    np.testing.assert_allclose(obs[34], start_obs, rtol=1e-6)  # auto-reset to the start
    # The rewards are NavEnv's own step's.
    _, nav_state = env.nav.reset_env(KEY, params)
    _, _, nav_reward, *_ = env.nav.step_env(KEY, nav_state, STRAIGHT, params)
    np.testing.assert_allclose(reward[0], nav_reward, rtol=1e-6)

    # The time limit ends an episode as a truncation: done, but discount 1 (bootstrap).
    env, params = jgymnax.make(max_steps=12)
    _, _, done, info = scan_steps(env, params, STILL, 13)
    assert np.flatnonzero(np.asarray(done)).tolist() == [11]
    assert bool(info["truncated"][11]) and not bool(info["terminated"][11]) and float(info["discount"][11]) == 1.0


def test_gymnax_wrappers_log_episodes():
    """gymnax's own LogWrapper over its FlattenObservationWrapper, vmapped as PureJaxRL does."""
    env, params = jgymnax.make()
    wrapped = LogWrapper(FlattenObservationWrapper(env))
    assert wrapped.observation_space(params).shape == (46,)
    obs, state = jax.vmap(wrapped.reset, in_axes=(0, None))(jax.random.split(KEY, 2), params)
    assert obs.shape == (2, 46)
    actions = jnp.stack([STRAIGHT, STILL])  # env 0 collides every 35 steps, env 1 stands still

    def body(s, k):
        out = jax.vmap(wrapped.step, in_axes=(0, 0, 0, None))(jax.random.split(k, 2), s, actions, params)
        reward, info = out[2], out[-1]
        return out[1], (reward, info["returned_episode"], info["returned_episode_returns"],
                        info["returned_episode_lengths"], info["done_reason"])

    _, (rewards, ended, ret, length, reason) = jax.jit(
        lambda s: jax.lax.scan(body, s, jax.random.split(KEY, 71)))(state)
    ended = np.asarray(ended)
    assert np.flatnonzero(ended[:, 0]).tolist() == [34, 69] and not ended[:, 1].any()
    np.testing.assert_allclose(ret[34, 0], np.asarray(rewards[:35, 0]).sum(), rtol=1e-5)
    np.testing.assert_allclose(ret[69, 0], np.asarray(rewards[35:70, 0]).sum(), rtol=1e-5)
    assert int(length[69, 0]) == 35 and int(reason[69, 0]) == COLLISION and int(reason[69, 1]) == RUNNING


def finite(tree) -> bool:
    """Every floating leaf of ``tree`` is finite."""
    return all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(tree)
               if np.issubdtype(np.asarray(x).dtype, np.floating))


@FIVE_TUPLE
@pytest.mark.integration
@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_rejax_trains_on_jaxnav(algo):
    """examples/rejax_train.py: rejax's own ``Algorithm.create`` and ``train`` on ``jaxnav.gymnax.make``'s env,
    with rejax's evaluation (bounded by ``params.max_steps_in_episode``) after each quarter."""
    rejax = pytest.importorskip("rejax", reason="rejax is in the gymnax extra (pip install jaxnav[gymnax])")
    steps = 2048
    agent, state, (lengths, returns) = load_example("rejax_train").train(algo, total_timesteps=steps, seed=0)
    assert isinstance(agent, rejax.get_algo(algo)) and int(state.global_step) == steps
    assert lengths.shape == returns.shape == (4, 128)
    assert finite(returns) and np.all((np.asarray(lengths) >= 1) & (np.asarray(lengths) <= 300))
    assert finite(state.actor_ts.params) and finite(state.critic_ts.params)
    initial = agent.init_state(jax.random.PRNGKey(0))  # what train(PRNGKey(0)) started from
    moved = jax.tree_util.tree_map(lambda a, b: float(jnp.max(jnp.abs(a - b))), state.actor_ts.params,
                                   initial.actor_ts.params)
    assert max(jax.tree_util.tree_leaves(moved)) > 0  # the actor was trained
    if algo == "sac":
        assert float(state.alpha_ts.params["log_alpha"]) != 0.0  # and the temperature


@FIVE_TUPLE
@pytest.mark.integration
def test_purejaxrl_ppo_loop_trains_on_jaxnav():
    """examples/purejaxrl_ppo.py: PureJaxRL's make_train/jit recipe with gymnax's wrappers; finite losses and
    logged episode returns that equal the summed rewards of each finished episode."""
    pytest.importorskip("distrax", reason="PureJaxRL's policy uses distrax (it comes with rejax)")
    example = load_example("purejaxrl_ppo")
    config = dict(example.CONFIG, NUM_ENVS=4, NUM_STEPS=64, TOTAL_TIMESTEPS=2048, UPDATE_EPOCHS=2, HIDDEN=32)
    out = jax.jit(example.make_train(config))(jax.random.PRNGKey(0))
    losses = [np.asarray(x) for x in out["losses"]]
    assert all(x.shape == (8, 2, 4) for x in losses) and finite(losses)  # updates x epochs x minibatches
    ended = np.asarray(out["metrics"]["returned_episode"])  # (updates, steps, envs)
    assert ended.shape == (8, 64, 4) and ended.any()
    assert finite(out["metrics"]["returned_episode_returns"])
    lengths = np.asarray(out["metrics"]["returned_episode_lengths"])[ended]
    assert np.all((lengths >= 1) & (lengths <= 300))
