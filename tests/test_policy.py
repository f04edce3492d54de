"""Policy files (jaxnav.policy): the round trip, files from before a reward term or an env field, bad files."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.experiment.study import STUDY_REWARDS
from jaxnav.policy import PolicyError, load_policy, save_policy
from jaxnav.rewards import reward_weights
from jaxnav.sac.networks import Actor, deterministic_action
from tests import jitted


def test_policy_file_round_trip(tmp_path):
    """save_policy/load_policy keep env, params and the actor: the loaded act equals tanh(mean) of the original."""
    env, params = jaxnav.make("paper", reward=STUDY_REWARDS["SHAPED"], random_start_prob=0.5, theta_error="wrapped",
                              target_frame=True, path_hint=True)
    actor = Actor(action_size=2, hidden=(16, 8))
    actor_params = actor.init(jax.random.PRNGKey(0), jnp.zeros((env.observation_size,)))
    path = save_policy(tmp_path / "p.npz", env, params, actor_params, (16, 8), {"seed": 3})
    policy = load_policy(path)
    assert policy.env == env and policy.meta == {"seed": 3} and policy.hidden == (16, 8)
    for a, b in zip(jax.tree_util.tree_leaves(policy.params), jax.tree_util.tree_leaves(params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    obs, _ = jitted.batch_reset(env)(jax.random.split(jax.random.PRNGKey(1), 5), params)
    expected = deterministic_action(actor.apply(actor_params, obs)[0])
    np.testing.assert_array_equal(np.asarray(jax.jit(jax.vmap(policy.act))(obs)), np.asarray(expected))
    assert (path.stat().st_mode & 0o777) == 0o644


def test_policy_file_from_before_a_reward_term_loads(tmp_path):
    """A policy file whose weight vector predates a term (terms are only appended) loads with weight 0 on it."""
    env, params = jaxnav.make("paper", reward="RFWAC")
    actor = Actor(action_size=2, hidden=(8,))
    actor_params = actor.init(jax.random.PRNGKey(0), jnp.zeros((env.observation_size,)))
    older = params.replace(reward_weights=params.reward_weights[:-1])
    policy = load_policy(save_policy(tmp_path / "old.npz", env, older, actor_params, (8,), {}))
    np.testing.assert_array_equal(np.asarray(policy.params.reward_weights), reward_weights("RFWAC"))
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(0), policy.params)
    jax.jit(env.step)(jax.random.PRNGKey(1), state, jax.jit(policy.act)(obs), policy.params)


def test_policy_file_from_before_an_env_field_loads_and_bad_values_are_refused(tmp_path):
    """A policy file written before an EnvParams field existed loads it at its default (the value that
    policy trained under); a file whose env scalars are out of range is a PolicyError."""
    env, params = jaxnav.make("paper", reward=STUDY_REWARDS["POTENTIAL"], min_linear_velocity=0.0)
    actor = Actor(action_size=2, hidden=(8,))
    actor_params = actor.init(jax.random.PRNGKey(0), jnp.zeros((env.observation_size,)))
    path = save_policy(tmp_path / "new.npz", env, params, actor_params, (8,), {})
    assert load_policy(path).params.min_linear_velocity == 0.0
    with np.load(path) as arrays:
        kept = {k: arrays[k] for k in arrays.files if k != "env_params/min_linear_velocity"}
    np.savez(tmp_path / "old.npz", **kept)
    assert load_policy(tmp_path / "old.npz").params.min_linear_velocity == -1.0
    np.savez(tmp_path / "nan.npz", **dict(kept, **{"env_params/min_linear_velocity": np.float32("nan")}))
    with pytest.raises(PolicyError, match="out of range"):
        load_policy(tmp_path / "nan.npz")


def test_policy_file_errors(tmp_path):
    """A missing, corrupt or foreign file is a PolicyError naming the file."""
    with pytest.raises(PolicyError, match="no such policy file"):
        load_policy(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(PolicyError, match="corrupt"):
        load_policy(bad)
    other = tmp_path / "other.npz"
    np.savez(other, __header__=np.frombuffer(b'{"format": "x"}', np.uint8))
    with pytest.raises(PolicyError, match="not a jaxnav policy"):
        load_policy(other)
    env, params = jaxnav.make("paper")
    actor = Actor(action_size=2, hidden=(8,))
    path = save_policy(tmp_path / "p.npz", env, params, actor.init(jax.random.PRNGKey(0), jnp.zeros((46,))), (8,))
    with np.load(path) as arrays:
        files = {k: arrays[k] for k in arrays.files}
    header = json.loads(bytes(files["__header__"]).decode())
    header["env"]["wheels"] = 4  # an env option from a newer version
    files["__header__"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    np.savez(tmp_path / "newer.npz", **files)
    with pytest.raises(PolicyError, match="newer jaxnav"):
        load_policy(tmp_path / "newer.npz")
