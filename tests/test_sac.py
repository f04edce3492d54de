"""SAC pieces and the on-device loop: losses by hand, log-prob, buffer, determinism, resume, config errors,
the loop across devices, and a learning test: SAC reaches a near target on a small map."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.sac import checkpoint, losses
from jaxnav.sac.buffer import Transition, buffer_add, buffer_add_sample, buffer_from, buffer_init, buffer_sample
from jaxnav.sac.driver import ExtendError, TrainingDiverged, extend_states, fit, load_state
from jaxnav.sac.networks import Actor, TwinCritic, log_prob_tanh_gaussian
from jaxnav.experiment.runs import build_runs
from jaxnav.sac.train import ConfigError, SACConfig, SACHyperparams, Trainer

TINY = SACConfig(episodes=3, max_episode_steps=20, hidden=(16, 16), batch_size=8, chunk_steps=10)


def tiny_trainer(config=TINY, rewards=("RFAC", "RFWSR"), seeds=(0,), **env_overrides):
    env, params = jaxnav.make("paper", max_steps=config.max_episode_steps, **env_overrides)
    batched, keys, spec = build_runs(params, rewards, seeds)
    return Trainer(config, env, batched), keys, spec


# ----------------------------------------------------------------------------------------------
# Networks and losses against hand computation
# ----------------------------------------------------------------------------------------------


def _np_mlp(layers, x):
    for i, (w, b) in enumerate(layers):
        x = x @ w + b
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return x


def _actor_layers(params):
    p = jax.tree_util.tree_map(np.asarray, params["params"])
    trunk = [(p["MLP_0"][f"Dense_{i}"]["kernel"], p["MLP_0"][f"Dense_{i}"]["bias"]) for i in range(2)]
    return trunk, (p["mean"]["kernel"], p["mean"]["bias"]), (p["std"]["kernel"], p["std"]["bias"])


def _np_actor(params, obs):
    trunk, mean_head, std_head = _actor_layers(params)
    h = obs
    for w, b in trunk:
        h = np.maximum(h @ w + b, 0.0)
    mean = h @ mean_head[0] + mean_head[1]
    std = np.log1p(np.exp(h @ std_head[0] + std_head[1])) + 1e-6
    return mean, std


def _np_critics(params, obs, action):
    p = jax.tree_util.tree_map(np.asarray, params["params"]["critics"])
    out = []
    for c in range(2):
        layers = [(p["MLP_0"][f"Dense_{i}"]["kernel"][c], p["MLP_0"][f"Dense_{i}"]["bias"][c]) for i in range(2)]
        layers.append((p["Dense_0"]["kernel"][c], p["Dense_0"]["bias"][c]))
        out.append(_np_mlp(layers, np.concatenate([obs, action], axis=-1))[..., 0])
    return np.stack(out)


def _np_log_prob(u, mean, std):
    a = np.tanh(u)
    log_normal = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    return np.sum(log_normal - np.log(1 - a * a), axis=-1)


@pytest.fixture(scope="module")
def tiny_nets():
    actor, critic = Actor(hidden=(3, 3)), TwinCritic(hidden=(3, 3))
    obs = jax.random.normal(jax.random.PRNGKey(0), (4, 5))
    act = jnp.tanh(jax.random.normal(jax.random.PRNGKey(1), (4, 2)))
    a_params = actor.init(jax.random.PRNGKey(2), obs)
    c_params = critic.init(jax.random.PRNGKey(3), obs, act)
    t_params = critic.init(jax.random.PRNGKey(4), obs, act)
    batch = Transition(obs=obs, action=act, reward=jnp.array([1.0, -2.0, 0.5, 3.0]),
                       next_obs=jax.random.normal(jax.random.PRNGKey(5), (4, 5)),
                       terminal=jnp.array([0.0, 1.0, 0.0, 0.0]))
    return actor, critic, a_params, c_params, t_params, batch


def test_networks_match_numpy_forward(tiny_nets):
    actor, critic, a_params, c_params, _, batch = tiny_nets
    mean, std = actor.apply(a_params, batch.obs)
    np_mean, np_std = _np_actor(a_params, np.asarray(batch.obs))
    np.testing.assert_allclose(mean, np_mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std, np_std, rtol=1e-5, atol=1e-6)
    q = critic.apply(c_params, batch.obs, batch.action)
    assert q.shape == (2, 4)
    np.testing.assert_allclose(q, _np_critics(c_params, np.asarray(batch.obs), np.asarray(batch.action)),
                               rtol=1e-5, atol=1e-6)
    assert not np.allclose(q[0], q[1]), "the twin critics must be initialised independently"


def test_critic_loss_by_hand(tiny_nets):
    actor, critic, a_params, c_params, t_params, batch = tiny_nets
    key = jax.random.PRNGKey(7)
    log_alpha, gamma = jnp.log(0.3), 0.9
    loss, _ = losses.critic_loss(c_params, t_params, a_params, log_alpha, batch, key, gamma, actor=actor,
                                 critic=critic)
    mean, std = _np_actor(a_params, np.asarray(batch.next_obs))
    eps = np.asarray(jax.random.normal(key, mean.shape))  # the same draw the loss makes
    u = mean + std * eps
    a_next = np.tanh(u)
    logp = _np_log_prob(u, mean, std)
    q_next = _np_critics(t_params, np.asarray(batch.next_obs), a_next).min(axis=0)
    y = np.asarray(batch.reward) + gamma * (1 - np.asarray(batch.terminal)) * (q_next - 0.3 * logp)
    q = _np_critics(c_params, np.asarray(batch.obs), np.asarray(batch.action))
    expected = sum(0.5 * np.mean((q[i] - y) ** 2) for i in range(2))
    np.testing.assert_allclose(loss, expected, rtol=1e-4)


def test_terminal_does_not_bootstrap():
    y = losses.soft_target(jnp.array([2.0, 2.0]), jnp.array([1.0, 0.0]), jnp.array([10.0, 10.0]),
                           jnp.array([-1.0, -1.0]), 0.5, 0.99)
    np.testing.assert_allclose(y, [2.0, 2.0 + 0.99 * (10.0 + 0.5)], rtol=1e-6)


def test_actor_loss_by_hand(tiny_nets):
    actor, critic, a_params, c_params, _, batch = tiny_nets
    key = jax.random.PRNGKey(11)
    loss, aux = losses.actor_loss(a_params, c_params, jnp.log(0.2), batch.obs, key, actor=actor, critic=critic)
    mean, std = _np_actor(a_params, np.asarray(batch.obs))
    u = mean + std * np.asarray(jax.random.normal(key, mean.shape))
    logp = _np_log_prob(u, mean, std)
    q = _np_critics(c_params, np.asarray(batch.obs), np.tanh(u)).min(axis=0)
    np.testing.assert_allclose(loss, np.mean(0.2 * logp - q), rtol=1e-4)
    np.testing.assert_allclose(aux["log_prob"], logp, rtol=1e-4)


def test_alpha_loss_and_gradient_by_hand():
    log_prob = jnp.array([-1.0, 0.5, 2.0])
    log_alpha = jnp.log(0.5)
    value, grad = jax.value_and_grad(losses.alpha_loss)(log_alpha, log_prob, -2.0)
    expected = 0.5 * np.mean(-np.array([-1.0, 0.5, 2.0]) + 2.0)
    np.testing.assert_allclose(value, expected, rtol=1e-6)
    np.testing.assert_allclose(grad, expected, rtol=1e-6)  # d/dlog_alpha of exp(log_alpha) c = alpha c


def test_polyak():
    out = losses.polyak({"w": jnp.array([0.0, 10.0])}, {"w": jnp.array([1.0, 0.0])}, 0.1)
    np.testing.assert_allclose(out["w"], [0.1, 9.0], rtol=1e-6)


# ----------------------------------------------------------------------------------------------
# tanh-Gaussian log-probability
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("u", [-3.0, -0.4, 0.0, 0.7, 2.5])
def test_log_prob_matches_change_of_variables(u):
    mean, std = jnp.array([0.3, -0.2]), jnp.array([0.8, 1.7])
    uu = jnp.array([u, -0.5 * u])
    a = np.tanh(np.asarray(uu, np.float64))
    # density of a: p_u(atanh(a)) / prod(1 - a^2), evaluated in float64 from scratch
    z = (np.arctanh(a) - np.asarray(mean, np.float64)) / np.asarray(std, np.float64)
    p_u = np.exp(-0.5 * z * z) / (np.asarray(std, np.float64) * math.sqrt(2 * math.pi))
    expected = np.sum(np.log(p_u / (1 - a * a)))
    np.testing.assert_allclose(log_prob_tanh_gaussian(uu, mean, std), expected, rtol=1e-5, atol=1e-5)


def test_log_prob_integrates_to_one():
    mean, std = jnp.array([0.4]), jnp.array([0.9])
    a = np.linspace(-1 + 1e-6, 1 - 1e-6, 200001)
    u = jnp.asarray(np.arctanh(a), jnp.float32)[:, None]
    density = np.exp(np.asarray(jax.vmap(lambda x: log_prob_tanh_gaussian(x, mean, std))(u), np.float64))
    assert abs(np.trapezoid(density, a) - 1.0) < 1e-3


def test_log_prob_finite_at_saturation():
    u = jnp.array([[30.0, -45.0], [1e4, -1e4]])
    assert np.all(np.tanh(np.asarray(u, np.float32)) ** 2 == 1.0)  # the naive log(1 - tanh^2) is -inf here
    lp = log_prob_tanh_gaussian(u, jnp.zeros(2), jnp.ones(2))
    assert np.all(np.isfinite(lp))
    grad = jax.grad(lambda x: log_prob_tanh_gaussian(x, jnp.zeros(2), jnp.ones(2)).sum())(u)
    assert np.all(np.isfinite(grad))


# ----------------------------------------------------------------------------------------------
# Replay buffer
# ----------------------------------------------------------------------------------------------


def _transition(i):
    return Transition(obs=jnp.full((3,), i, jnp.float32), action=jnp.full((2,), i, jnp.float32),
                      reward=jnp.asarray(i, jnp.float32), next_obs=jnp.full((3,), i + 0.5, jnp.float32),
                      terminal=jnp.asarray(i % 2, jnp.float32))


def test_buffer_wraps_around():
    buf = buffer_init(4, 3, 2)
    add = jax.jit(buffer_add)
    for i in range(6):
        buf = add(buf, _transition(i))
    assert int(buf.size) == 4 and int(buf.position) == 2
    np.testing.assert_array_equal(buf.data.reward, [4, 5, 2, 3])
    np.testing.assert_array_equal(buf.data.next_obs[:, 0], [4.5, 5.5, 2.5, 3.5])


def test_buffer_masked_write_changes_nothing():
    buf = buffer_add(buffer_init(4, 3, 2), _transition(1))
    same = buffer_add(buf, _transition(9), jnp.asarray(False))
    assert int(same.size) == 1 and int(same.position) == 1
    for a, b in zip(jax.tree_util.tree_leaves(buf), jax.tree_util.tree_leaves(same)):
        np.testing.assert_array_equal(a, b)


def test_buffer_samples_only_filled_entries_uniformly():
    buf = buffer_init(100, 3, 2)
    for i in range(1, 4):
        buf = buffer_add(buf, _transition(i))
    batch = buffer_sample(buf, jax.random.PRNGKey(0), 3000)
    values, counts = np.unique(np.asarray(batch.reward), return_counts=True)
    np.testing.assert_array_equal(values, [1, 2, 3])  # never the zero-filled empty slots
    assert counts.min() > 850  # uniform: about 1000 each


# ----------------------------------------------------------------------------------------------
# Configuration errors
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, message", [
    ({"episodes": 0}, "episodes must be at least 1"),
    ({"batch_size": 512, "episodes": 1, "max_episode_steps": 300}, "larger than the replay buffer"),
    ({"batch_size": 0}, "batch_size"),
    ({"chunk_steps": 0}, "chunk_steps"),
    ({"hidden": ()}, "hidden"),
])
def test_config_errors(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        SACConfig(**kwargs)


def test_capacity_is_capped_by_episodes():
    assert SACConfig().capacity == 300_000
    assert SACConfig(episodes=10_000).capacity == 1_000_000


def test_unknown_reward_and_bad_seeds():
    _, params = jaxnav.make("paper")
    with pytest.raises(ConfigError, match="unknown reward 'RFXX'"):
        build_runs(params, ["RFAC", "RFXX"], [0])
    with pytest.raises(ConfigError, match="distinct"):
        build_runs(params, ["RFAC"], [1, 1])
    with pytest.raises(ConfigError, match=r"gamma must be a number in \[0, 1\] \(default 0.99\), got 1.5"):
        SACHyperparams(gamma=1.5).validate()


# ----------------------------------------------------------------------------------------------
# The loop
# ----------------------------------------------------------------------------------------------


def _run_to_end(trainer, keys, **kw):
    states = trainer.init(keys)
    return fit(trainer, states, progress=False, **kw).states


def _assert_trees_equal(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def tiny():
    """One compiled trainer shared by the loop tests: rewards RFAC, RFWSR x seeds 0, 1."""
    return tiny_trainer(rewards=("RFAC", "RFWSR"), seeds=(0, 1))


@pytest.fixture(scope="module")
def finished(tiny):
    trainer, keys, spec = tiny
    return trainer, keys, spec, _run_to_end(trainer, keys)


@pytest.mark.integration
def test_runs_stop_after_their_episodes(finished):
    trainer, _, _, states = finished
    assert np.all(np.asarray(states.episode) == TINY.episodes)
    m = jax.device_get(states.metrics)
    assert np.all(m.steps >= 1) and np.all(m.steps <= TINY.max_episode_steps)
    assert np.all(np.isfinite(m.episode_return))
    # steps recorded per episode add up to the env steps the run took: nothing after its last episode
    np.testing.assert_array_equal(m.steps.sum(axis=1), np.asarray(states.total_steps))
    assert trainer.trace_count == 1  # the chunk compiled once for every call


@pytest.mark.integration
def test_learning_happens_in_loop(finished):
    _, _, _, states = finished
    m = jax.device_get(states.metrics)
    assert np.all(np.isfinite(m.critic_loss[:, 1:]))  # updates ran once the buffer held a minibatch
    assert np.all(np.asarray(states.buffer.size) == np.asarray(states.total_steps))


@pytest.mark.integration
def test_same_seed_same_metrics_and_seeds_differ(finished):
    trainer, keys, spec, states = finished
    _assert_trees_equal(states.metrics, _run_to_end(trainer, keys).metrics)
    m = jax.device_get(states.metrics)
    assert spec.labels[0] == ("RFAC", 0) and spec.labels[1] == ("RFAC", 1)
    assert not np.array_equal(m.episode_return[0], m.episode_return[1])
    # RFAC and RFWSR differ only in the accomplishment weight; 20-step episodes from the start never
    # reach the target, so with a shared seed (paired comparison) the runs are bit-identical.
    assert spec.labels[2] == ("RFWSR", 0)
    _assert_trees_equal(jax.tree_util.tree_map(lambda x: x[0], states.metrics),
                        jax.tree_util.tree_map(lambda x: x[2], states.metrics))


@pytest.mark.integration
def test_whole_loop_train_is_jittable():
    trainer, keys, _ = tiny_trainer(rewards=("RFAC",))
    states = jax.jit(trainer.train)(keys)
    assert int(states.episode[0]) == TINY.episodes


@pytest.mark.integration
def test_resume_is_bit_identical(tiny, finished, tmp_path):
    trainer, keys, _ = tiny
    full = finished[3]
    path = tmp_path / "ckpt.npz"
    fit(trainer, trainer.init(keys), progress=False, checkpoint_path=path, max_chunks=2)
    meta = checkpoint.read_meta(path)
    assert meta["chunks"] == 2
    states, meta = load_state(trainer, keys, path)  # from disk, as a fresh process would
    final = fit(trainer, states, progress=False, chunks_done=meta["chunks"]).states
    _assert_trees_equal(full, final)


@pytest.mark.integration
def test_a_longer_run_repeats_the_shorter_one_first_and_continues_it(finished):
    """Twice the episodes (so twice the replay capacity) trains the same first episodes bit for bit: a
    run's first N episodes do not depend on how many follow, so a longer screen pairs with its seed's
    shorter run (experiments/study_queue.py, screen-hint-long). So the finished shorter run, extended
    (``extend_states``) and trained on, ends in the longer run's state, every field bit for bit; its
    20-step episodes filled the buffer exactly, the case where the ring's next slot moves."""
    trainer, keys, _, states = finished
    longer, _, _ = tiny_trainer(dataclasses.replace(TINY, episodes=2 * TINY.episodes), rewards=("RFAC", "RFWSR"),
                                seeds=(0, 1))
    assert longer.config.capacity == 2 * trainer.config.capacity
    straight = _run_to_end(longer, keys)
    more = jax.device_get(straight.metrics)
    m = jax.device_get(states.metrics)
    for field in ("episode_return", "steps", "critic_loss", "actor_loss"):
        np.testing.assert_array_equal(getattr(more, field)[:, :TINY.episodes], getattr(m, field))
    assert np.all(np.asarray(states.buffer.size) == trainer.config.capacity)
    assert np.all(np.asarray(states.buffer.position) == 0)
    extended = extend_states(states, longer, keys)
    assert np.all(np.asarray(extended.buffer.position) == trainer.config.capacity)
    _assert_trees_equal(straight, fit(longer, jax.device_put(extended), progress=False).states)


@pytest.mark.integration
def test_extend_states_refuses_what_a_longer_run_would_not_hold(finished):
    """A wrapped buffer (more steps than slots), fewer episodes than the runs were sized for, and another
    config's state are refused with what to do."""
    trainer, keys, _, states = finished
    longer, _, _ = tiny_trainer(dataclasses.replace(TINY, episodes=2 * TINY.episodes), rewards=("RFAC", "RFWSR"),
                                seeds=(0, 1))
    wrapped = states.replace(total_steps=states.total_steps.at[1].add(1))
    with pytest.raises(ExtendError, match="wrapped.*from the start"):
        extend_states(wrapped, longer, keys)
    shorter, _, _ = tiny_trainer(dataclasses.replace(TINY, episodes=2), rewards=("RFAC", "RFWSR"), seeds=(0, 1))
    with pytest.raises(ExtendError, match="sized for 3 episodes, more than the 2"):
        extend_states(states, shorter, keys)
    narrower, _, _ = tiny_trainer(dataclasses.replace(TINY, episodes=2 * TINY.episodes, hidden=(8, 8)),
                                  rewards=("RFAC", "RFWSR"), seeds=(0, 1))
    with pytest.raises(ExtendError, match="does not fit"):
        extend_states(states, narrower, keys)


def test_checkpoint_from_other_config_is_refused(tiny, tmp_path):
    trainer, keys, _ = tiny
    path = tmp_path / "ckpt.npz"
    checkpoint.save(path, trainer.init(keys))
    other, keys2, _ = tiny_trainer(SACConfig(episodes=3, max_episode_steps=20, hidden=(8, 8), batch_size=8,
                                             chunk_steps=10), rewards=("RFAC", "RFWSR"), seeds=(0, 1))
    with pytest.raises(checkpoint.CheckpointError, match="different configuration|another configuration"):
        load_state(other, keys2, path)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(checkpoint.CheckpointError, match="corrupt"):
        load_state(trainer, keys, path)


@pytest.mark.integration
def test_non_finite_loss_stops_with_run_name(tiny, tmp_path):
    trainer, keys, spec = tiny
    original = trainer.inputs
    weights = np.asarray(original.env_params.reward_weights).copy()
    weights[3, 1] = np.inf  # RFWSR/seed 1: the straight-line weight makes reward, then critic loss, non-finite
    trainer.inputs = original.replace(env_params=original.env_params.replace(reward_weights=jnp.asarray(weights)))
    path = tmp_path / "ckpt.npz"
    try:
        with pytest.raises(TrainingDiverged, match=r"reward RFWSR, seed 1 at episode \d+") as err:
            fit(trainer, trainer.init(keys), labels=spec.names, progress=False, checkpoint_path=path,
                checkpoint_every=1)
    finally:
        trainer.inputs = original
    assert "RFAC" not in str(err.value)
    if path.exists():  # a checkpoint written before the failure holds only finite parameters
        saved, _ = checkpoint.load(path, jax.eval_shape(trainer.init, keys))
        assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(saved.learner))


def test_memory_estimate_counts_the_buffers():
    trainer, _, _ = tiny_trainer(SACConfig(episodes=10, max_episode_steps=100, hidden=(16, 16), batch_size=8))
    per_transition = (46 * 2 + 2 + 1 + 1) * 4
    buffers = 2 * 1000 * per_transition
    assert buffers <= trainer.estimate_bytes() < buffers * 1.5


@pytest.mark.integration
def test_episode_schedule_learns_only_at_episode_ends():
    config = SACConfig(episodes=3, max_episode_steps=20, hidden=(16, 16), batch_size=8, chunk_steps=10,
                       update_schedule="episode", max_minibatches=5)
    trainer, keys, _ = tiny_trainer(config, rewards=("RFAC",))
    states = trainer.init(keys)
    before = jax.device_get(states.learner.actor_params)
    learner = jax.tree_util.tree_map(lambda x: x[0], states.learner)
    buffer = jax.tree_util.tree_map(lambda x: x[0], states.buffer)
    for i in range(20):
        buffer = buffer_add(buffer, Transition(obs=jnp.full((46,), 0.1 * i), action=jnp.zeros(2),
                                               reward=jnp.asarray(1.0), next_obs=jnp.full((46,), 0.1 * i),
                                               terminal=jnp.asarray(0.0)))
    hyper = jax.tree_util.tree_map(lambda x: x[0], trainer.inputs.hyper)
    learn_many = jax.jit(trainer._learn_many)
    new, sums, done, bad = learn_many(learner, buffer, jax.random.PRNGKey(0), hyper, jnp.asarray(3))
    assert int(done) == 3 and not bool(bad) and np.all(np.isfinite(np.asarray(sums)))
    _, _, none_done, _ = learn_many(learner, buffer, jax.random.PRNGKey(0), hyper, jnp.asarray(0))
    assert int(none_done) == 0
    states = fit(trainer, states, progress=False).states
    m = jax.device_get(states.metrics)
    # the first episode ends before the buffer holds a minibatch only if it is shorter than 8 steps
    assert np.all(np.isfinite(m.critic_loss[0][m.steps[0].cumsum() >= 8]))
    after = jax.device_get(states.learner.actor_params)
    assert not all(np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(before),
                                                        jax.tree_util.tree_leaves(after)))


def test_run_that_cannot_fit_is_refused_before_allocation(monkeypatch):
    import jaxnav.sac.train as train_module

    trainer, keys, _ = tiny_trainer(SACConfig(episodes=1000, max_episode_steps=100, hidden=(8, 8), batch_size=8))
    monkeypatch.setattr(train_module, "available_device_bytes", lambda device=None: 10 * 2**20)
    with pytest.raises(ConfigError, match=r"needs 0\.0\d GiB .* has 0\.01 GiB free"):
        trainer.init(keys)


@pytest.mark.parametrize("write", [True, False])
def test_fused_add_sample_equals_add_then_sample(write):
    buf = buffer_init(5, 3, 2)
    for i in range(7):  # wrapped once
        buf = buffer_add(buf, _transition(i))
    key = jax.random.PRNGKey(3)
    fused_buf, fused_batch = jax.jit(buffer_add_sample, static_argnums=4)(buf, _transition(42), jnp.asarray(write),
                                                                          key, 400)
    ref_buf = buffer_add(buf, _transition(42), jnp.asarray(write))
    ref_batch = buffer_sample(ref_buf, key, 400)
    _assert_trees_equal(fused_buf, ref_buf)
    _assert_trees_equal(fused_batch, ref_batch)
    assert (42.0 in np.asarray(fused_batch.reward)) == write  # the fresh slot is sampled when written


def test_episode_length_has_one_source():
    """The trainer takes the env's max_steps; a SACConfig that disagrees is refused, not silently applied."""
    env, params = jaxnav.make("paper", max_steps=100)
    batched, _, _ = build_runs(params, ["RFAC"], [0])
    with pytest.raises(ConfigError, match="max_steps 100 differs from SACConfig.max_episode_steps 300"):
        Trainer(SACConfig(), env, batched)
    trainer = Trainer(SACConfig(max_episode_steps=100), env, batched)
    assert np.asarray(trainer.inputs.env_params.max_steps).tolist() == [100]


def test_checkpoint_marks_follow_the_runs_still_training():
    """A checkpoint when the most advanced run still training passes a multiple of N episodes; a run that
    finished (1000) no longer counts, so the others keep checkpointing; none once all are done."""
    from jaxnav.sac.driver import passes_checkpoint_mark

    assert passes_checkpoint_mark([24, 10], [26, 11], 1000, 25)
    assert not passes_checkpoint_mark([26, 10], [30, 11], 1000, 25)
    assert passes_checkpoint_mark([990, 10], [1000, 11], 1000, 25)  # the fast run finishing is a mark
    assert not passes_checkpoint_mark([1000, 740], [1000, 749], 1000, 25)
    assert passes_checkpoint_mark([1000, 749], [1000, 751], 1000, 25)  # the finished run left out
    assert not passes_checkpoint_mark([1000, 1000], [1000, 1000], 1000, 25)
    assert passes_checkpoint_mark([0], [3], 1000, 1)


SHARDED_SCRIPT = textwrap.dedent("""
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    import jax, numpy as np, jaxnav
    from jaxnav.experiment.runs import build_runs
    from jaxnav.sac import SACConfig, Trainer
    from jaxnav.sac.driver import fit
    assert len(jax.devices()) == 4, jax.devices()
    env, params = jaxnav.make("paper", max_steps=15)
    cfg = SACConfig(episodes=2, max_episode_steps=15, hidden=(8, 8), batch_size=8, chunk_steps=10)
    batched, keys, spec = build_runs(params, list(jaxnav.rewards.PAPER_REWARDS), [0, 1])
    assert len(spec) == 8
    sharded = Trainer(cfg, env, batched)
    assert sharded._sharding is not None and len(sharded._sharding.mesh.devices.flat) == 4
    s = fit(sharded, sharded.init(keys), progress=False).states
    assert len(s.obs.sharding.device_set) == 4, s.obs.sharding
    single = Trainer(cfg, env, batched, devices=jax.devices()[:1])
    assert single._sharding is None
    r = fit(single, single.init(keys), progress=False).states
    for a, b in zip(jax.tree_util.tree_leaves(s), jax.tree_util.tree_leaves(r)):
        # XLA may fuse float ops differently per shard shape
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(s.metrics.done_reason), np.asarray(r.metrics.done_reason))
    np.testing.assert_array_equal(np.asarray(s.metrics.steps), np.asarray(r.metrics.steps))
    print("SHARDED-OK")
""")


@pytest.mark.integration
def test_eight_runs_on_four_devices_match_one_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    proc = subprocess.run([sys.executable, "-c", SHARDED_SCRIPT], env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "SHARDED-OK" in proc.stdout


@pytest.mark.slow
@pytest.mark.integration
def test_sac_learns_to_reach_a_near_target():
    """Small open map, target 1.5 m straight ahead, 30-step episodes: SAC learns to reach it."""
    small = jaxnav.maps.empty_map(6.0, 0.1)
    env, params = jaxnav.make(small, reward="RFAC", start=[2.0, 3.0, 0.0], target=[3.5, 3.0, 0.0], max_steps=30,
                              lidar_range=2.0)
    cfg = SACConfig(episodes=150, max_episode_steps=30, hidden=(64, 64), batch_size=64, chunk_steps=200)
    batched, keys, _ = build_runs(params, ["RFAC"], [0, 1, 2])
    trainer = Trainer(cfg, env, batched)
    states = fit(trainer, trainer.init(keys), progress=False).states
    reasons = np.asarray(jax.device_get(states.metrics.done_reason))
    reached = reasons == jaxnav.env.REACHED
    early, late = reached[:, :50].sum(axis=1), reached[:, -50:].sum(axis=1)
    assert late.max() >= 15, f"no seed learned to reach the target: early {early}, late {late}"
    assert late.sum() >= 3 * max(early.sum(), 1), f"success did not grow with training: early {early}, late {late}"


# ----------------------------------------------------------------------------------------------
# Demonstrations in the minibatch (demo_batch)
# ----------------------------------------------------------------------------------------------


def test_buffer_from_keeps_the_valid_rows_padded_to_the_capacity():
    rows = Transition(obs=np.arange(12.0).reshape(4, 3), action=np.ones((4, 2)), reward=np.arange(4.0),
                      next_obs=np.zeros((4, 3)), terminal=np.zeros(4))
    buf = buffer_from(rows, [True, False, True, False], capacity=5)
    assert buf.capacity == 5 and int(buf.size) == 2
    np.testing.assert_array_equal(buf.data.reward, [0.0, 2.0, 0.0, 0.0, 0.0])
    assert set(np.asarray(buffer_sample(buf, jax.random.PRNGKey(0), 200).reward)) == {0.0, 2.0}
    with pytest.raises(ValueError, match="1 to 5 valid transitions, got 0"):
        buffer_from(rows, [False] * 4, capacity=5)


def _demo_buffers(env, runs, reward=42.0, rows=6):
    """``runs`` demonstration buffers of ``rows`` transitions whose reward is ``reward``."""
    one = Transition(obs=np.zeros((rows, env.observation_size)), action=np.zeros((rows, env.action_size)),
                     reward=np.full(rows, reward), next_obs=np.zeros((rows, env.observation_size)),
                     terminal=np.zeros(rows))
    buf = buffer_from(one, np.ones(rows, bool))
    return jax.tree_util.tree_map(lambda x: jnp.stack([x] * runs), buf)


def test_demonstrations_are_given_exactly_when_the_minibatch_draws_from_them():
    env, params = jaxnav.make("paper", max_steps=TINY.max_episode_steps)
    batched, _, _ = build_runs(params, ["RFAC"], [0, 1])
    demo_config = dataclasses.replace(TINY, demo_batch=4)
    with pytest.raises(ConfigError, match="demo_batch=4 draws from demonstrations, but none were given"):
        Trainer(demo_config, env, batched)
    with pytest.raises(ConfigError, match="demo_batch is 0"):
        Trainer(TINY, env, batched, demos=_demo_buffers(env, 2))
    with pytest.raises(ConfigError, match=r"demos.data.obs must have shape \(runs=2, capacity\)"):
        Trainer(demo_config, env, batched, demos=_demo_buffers(env, 3))
    with pytest.raises(ConfigError, match=r"demo_batch must be in \[0, batch_size - 1\] = \[0, 7\]"):
        dataclasses.replace(TINY, demo_batch=8)
    assert dataclasses.replace(TINY, demo_batch=3).own_batch == 5 == dataclasses.replace(TINY, demo_batch=3).min_fill


def test_a_minibatch_ends_with_demo_batch_demonstrations():
    env, params = jaxnav.make("paper", max_steps=TINY.max_episode_steps)
    batched, _, _ = build_runs(params, ["RFAC"], [0])
    trainer = Trainer(dataclasses.replace(TINY, demo_batch=3), env, batched, demos=_demo_buffers(env, 1))
    own = Transition(obs=jnp.ones((5, env.observation_size)), action=jnp.ones((5, 2)), reward=jnp.full(5, -1.0),
                     next_obs=jnp.ones((5, env.observation_size)), terminal=jnp.zeros(5))
    demos = jax.tree_util.tree_map(lambda x: x[0], trainer.inputs.demos)
    batch = trainer._with_demos(own, demos, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(batch.reward, [-1.0] * 5 + [42.0] * 3)
    assert batch.obs.shape == (8, env.observation_size)


@pytest.mark.integration
def test_training_with_demonstrations_learns_from_them(finished):
    """The module's runs with demonstrations of reward 1000 train, and their critics, fed those rewards,
    differ from the same runs' without demonstrations (``finished``)."""
    trainer, keys, _, reference = finished
    with_demos = Trainer(dataclasses.replace(TINY, demo_batch=4), trainer.env, trainer.inputs.env_params,
                         demos=_demo_buffers(trainer.env, trainer.num_runs, reward=1000.0))
    states = fit(with_demos, with_demos.init(keys), progress=False).states
    assert (np.asarray(states.episode) == TINY.episodes).all() and not np.asarray(states.failed).any()
    q_demo = np.asarray(jax.tree_util.tree_leaves(states.learner.critic_params)[0])
    q_plain = np.asarray(jax.tree_util.tree_leaves(reference.learner.critic_params)[0])
    assert not np.allclose(q_demo, q_plain)
    assert np.nanmean(states.metrics.critic_loss) > 10 * np.nanmean(reference.metrics.critic_loss)
