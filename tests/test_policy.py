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
    with pytest.raises(PolicyError, match="not a jaxnav policy file"):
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


def _small_policy(tmp_path, reward="RFAC"):
    """A policy file on a 12 m empty map with an (8,)-wide actor, and its arrays as written."""
    env, params = jaxnav.make(jaxnav.maps.empty_map(12.0), reward=reward, start=(3.0, 3.0, 0.0),
                              target=(8.0, 8.0, 0.0))
    actor = Actor(action_size=2, hidden=(8,))
    path = save_policy(tmp_path / "small.npz", env, params, actor.init(jax.random.PRNGKey(0),
                       jnp.zeros((env.observation_size,))), (8,), {"seed": 0})
    with np.load(path) as arrays:
        return path, {k: arrays[k] for k in arrays.files}


def _edited(tmp_path, files, name, header=None, **arrays):
    """A copy of a policy file's arrays with ``arrays`` replaced (None: removed) and the header edited."""
    files = dict(files)
    if header is not None:
        files["__header__"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    for key, value in arrays.items():
        key = key.replace("__", "/")
        if value is None:
            files.pop(key)
        else:
            files[key] = value
    np.savez(tmp_path / name, **files)
    return tmp_path / name


def test_an_edited_policy_file_is_refused_before_it_drives(tmp_path):
    """Everything load_policy reads is checked: NaN map boxes, a header whose network or beams differ from the
    weights, a wrongly shaped or non-finite weight, a header or array left out, poses off the map."""
    path, files = _small_policy(tmp_path)
    header = json.loads(bytes(files["__header__"]).decode())
    boxes = files["env_params/map/boxes"].copy()
    boxes[0, 0] = np.nan
    kernel = "actor/params/MLP_0/Dense_0/kernel"
    cases = [
        ("nan-boxes", {"env_params__map__boxes": boxes}, None, "OccupancyMap.boxes must be finite"),
        ("hidden", {}, dict(header, hidden=[7, 7]), "not those of the actor of its header (hidden [7, 7]"),
        ("beams", {}, dict(header, env=dict(header["env"], num_beams=12)), "22 observation values"),
        ("kernel", {kernel.replace("/", "__"): np.zeros((5, 8), np.float32)}, None,
         "MLP_0/Dense_0/kernel is float32 of shape (5, 8)"),
        ("nan-weight", {kernel.replace("/", "__"): np.full_like(files[kernel], np.nan)}, None, "non-finite"),
        ("no-meta", {}, {k: v for k, v in header.items() if k != "meta"}, "its header lacks meta"),
        ("hidden-text", {}, dict(header, hidden=["8"]), "hidden widths ['8'] are not positive integers"),
        ("no-dt", {"env_params__dt": None}, None, "its arrays lack env_params/dt"),
        ("no-bias", {"actor__params__mean__bias": None}, None, "missing params/mean/bias"),
        ("start-off-map", {"env_params__start": np.array([30.0, 3.0, 0.0], np.float32)}, None,
         "its environment is not valid"),
        ("start-shape", {"env_params__start": np.zeros((2,), np.float32)}, None, "start pose must be three finite"),
        ("weights-2d", {"env_params__reward_weights": np.ones((2, 12), np.float32)}, None,
         f"reward_weights must be at most {len(jaxnav.REWARD_COMPONENTS)} floats"),
        ("unknown-field", {"env_params__wheels": np.float32(4)}, None, "field(s) this jaxnav lacks (wheels)"),
    ]
    for name, arrays, edited_header, expected in cases:
        with pytest.raises(PolicyError) as excinfo:
            load_policy(_edited(tmp_path, files, f"{name}.npz", edited_header, **arrays))
        assert expected in str(excinfo.value), (name, str(excinfo.value))
        assert "\n" not in str(excinfo.value)
    assert load_policy(path).hidden == (8,)  # the file as written loads


def test_a_policy_file_without_time_to_go_loads(tmp_path):
    """save_policy leaves the time-to-go values out (a training-time signal), and such a file is valid: its
    reward's time_progress weight is kept and the values load empty."""
    env, params = jaxnav.make(jaxnav.maps.empty_map(12.0), reward="PATH", start=(3.0, 3.0, 0.0),
                              target=(8.0, 8.0, 0.0))
    grid = jaxnav.min_time.ValueGrid(values=jnp.ones((2, 2, 2)), low=jnp.zeros(3), cell=jnp.ones(3))
    params = params.replace(reward_weights=jnp.asarray(reward_weights("PATHTIME")), time_to_go=grid)
    actor = Actor(action_size=2, hidden=(8,))
    path = save_policy(tmp_path / "t.npz", env, params, actor.init(jax.random.PRNGKey(0),
                       jnp.zeros((env.observation_size,))), (8,))
    with np.load(path) as arrays:
        assert not any("time_to_go" in k for k in arrays.files)
    policy = load_policy(path)
    assert policy.params.time_to_go.values.size == 0
    np.testing.assert_array_equal(np.asarray(policy.params.reward_weights), reward_weights("PATHTIME"))


def test_what_is_not_a_policy_file_is_named(tmp_path):
    """A file that is no policy file is "not a jaxnav policy file" (never an invitation to unpickle it), a
    directory is a directory, a misspelt committed name gets the closest one, a number is refused by type."""
    text = tmp_path / "notes.npz"
    text.write_text("hello")
    pickled = tmp_path / "objects.npz"
    np.savez(pickled, __header__=np.array([{"format": "jaxnav-policy/1"}], dtype=object))
    for path in (text, pickled):
        with pytest.raises(PolicyError) as excinfo:
            load_policy(path)
        assert "not a jaxnav policy file" in str(excinfo.value) and "unsafe" not in str(excinfo.value)
    with pytest.raises(PolicyError, match="a directory, not a policy file"):
        load_policy(tmp_path)
    with pytest.raises(PolicyError, match="did you mean 'remedy'"):
        load_policy("remedyy")
    for value in (123, None, b"remedy"):
        with pytest.raises(PolicyError, match="a policy is a file path or a committed policy's name"):
            load_policy(value)
