"""Adapters: brax Env (with brax's own SAC trainer), gymnasium Env (with gymnasium's checker), LogWrapper."""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.env import COLLISION, RUNNING, TRUNCATED
from jaxnav.rewards import REWARD_COMPONENTS
from jaxnav.wrappers import DONE_METRICS, REWARD_METRICS, BraxNavEnv, LogWrapper, wrap_for_training

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
KEY = jax.random.PRNGKey(0)
STRAIGHT = jnp.array([1.0, 0.0])  # from (15, 15, pi/2) straight at wall A (y = 19): collision at step 35
STILL = jnp.array([0.0, 0.0])  # stands still at the start until the 300-step limit


def load_example(name: str):
    """Import examples/<name>.py as a module (examples/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def rollout(env, state, action, steps):
    """Scan ``env.step`` with a constant action; returns the final state and the per-step states."""

    def body(s, _):
        s = env.step(s, action)
        return s, s

    return jax.jit(lambda s: jax.lax.scan(body, s, None, steps))(state)


# ------------------------------------------------------------------------------------------------
# BraxNavEnv
# ------------------------------------------------------------------------------------------------


def test_brax_env_matches_nav_env_step():
    env, params = jaxnav.make(reward="RFAC")
    benv = BraxNavEnv(env, params)
    assert (benv.observation_size, benv.action_size, benv.backend) == (46, 2, "jaxnav")
    state = jax.jit(benv.reset)(KEY)
    obs0, env_state = env.reset_env(KEY, params)
    np.testing.assert_allclose(state.obs, obs0)
    assert float(state.done) == 0.0 and float(state.info["truncation"]) == 0.0

    action = jnp.array([0.7, -0.4])
    nxt = jax.jit(benv.step)(state, action)
    obs1, _, reward, terminated, truncated, info = env.step_env(KEY, env_state, action, params)
    np.testing.assert_allclose(nxt.obs, obs1, rtol=1e-6)
    np.testing.assert_allclose(nxt.reward, reward, rtol=1e-6)
    assert float(nxt.done) == float(terminated | truncated) == 0.0
    # The weighted reward terms in metrics add up to the reward, and carry the right names.
    assert set(REWARD_METRICS) | set(DONE_METRICS) <= set(nxt.metrics)
    terms = np.array([float(nxt.metrics[m]) for m in REWARD_METRICS])
    np.testing.assert_allclose(terms, np.asarray(params.reward_weights) * np.asarray(info["reward_components"]),
                               rtol=1e-6)
    assert math.isclose(terms.sum(), float(nxt.reward), rel_tol=1e-5, abs_tol=1e-6)
    assert int(nxt.info["done_reason"]) == RUNNING
    # Structure is stable between reset and step (brax's scans need it).
    assert jax.tree_util.tree_structure(state) == jax.tree_util.tree_structure(nxt)


def test_brax_env_collision_is_terminal_and_not_reset():
    benv = BraxNavEnv()
    _, states = rollout(benv, benv.reset(KEY), STRAIGHT, 40)
    done = np.asarray(states.done)
    first = int(np.argmax(done))
    assert first == 34 and done[first] == 1.0  # 35th step: 3.5 m from the start, 0.5 m from the wall
    assert int(states.info["done_reason"][first]) == COLLISION
    assert float(states.info["truncation"][first]) == 0.0
    assert float(states.metrics["collision"][first]) == 1.0
    # No auto-reset: stepping on keeps driving forward instead of jumping back to the start.
    y = np.asarray(states.obs[:, 1])
    assert np.all(np.diff(y) > 0.09)


def test_brax_env_time_limit_is_truncation():
    benv = BraxNavEnv()
    _, states = rollout(benv, benv.reset(KEY), STILL, 300)
    done, trunc = np.asarray(states.done), np.asarray(states.info["truncation"])
    assert done[:299].sum() == 0 and done[299] == 1.0 and trunc[299] == 1.0
    assert int(states.info["done_reason"][299]) == TRUNCATED

    no_limit = BraxNavEnv(time_limit=False)
    _, states = rollout(no_limit, no_limit.reset(KEY), STILL, 301)
    assert np.asarray(states.done).sum() == 0 and np.asarray(states.info["truncation"]).sum() == 0
    assert np.all(np.asarray(states.info["done_reason"]) == RUNNING)


@pytest.mark.parametrize("use_ours", [True, False])
def test_brax_training_wrappers_see_truncation_and_auto_reset(use_ours):
    from brax.envs.wrappers.training import wrap

    if use_ours:  # env keeps its own 300-step limit; brax's limit is longer
        wrapped = wrap_for_training(BraxNavEnv(), episode_length=1000)
    else:  # brax's own wrap enforces the limit; the env must then not truncate itself
        wrapped = wrap(BraxNavEnv(time_limit=False), episode_length=300)
    state = wrapped.reset(jax.random.split(KEY, 2))
    actions = jnp.stack([STILL, STRAIGHT])  # env 0 runs out of time, env 1 crashes into wall A
    _, states = rollout(wrapped, state, actions, 301)
    done, trunc = np.asarray(states.done), np.asarray(states.info["truncation"])
    assert done[299, 0] == 1.0 and trunc[299, 0] == 1.0  # bootstrap, not terminal
    assert done[:299, 0].sum() == 0
    assert done[34, 1] == 1.0 and trunc[34, 1] == 0.0  # collision: terminal
    # After each end, the auto-reset puts the robot back at the start.
    start_obs = np.asarray(jax.jit(BraxNavEnv().reset)(KEY).obs)
    np.testing.assert_allclose(states.obs[34, 1], start_obs, rtol=1e-6)
    np.testing.assert_allclose(states.obs[299, 0], start_obs, rtol=1e-6)
    assert float(states.info["episode_metrics"]["length"][299, 0]) == 300


@pytest.mark.integration
def test_brax_sac_train_runs():
    """examples/brax_sac.py: brax's own SAC trainer with wrap_for_training, on tiny sizes."""
    progress = []
    make_policy, params, metrics = load_example("brax_sac").train(
        num_timesteps=400, num_envs=4, batch_size=16, hidden=(8, 8), min_replay_size=64, max_replay_size=1000,
        num_evals=1, seed=0, progress=lambda steps, m: progress.append(steps))
    assert progress[-1] >= 400
    leaves = jax.tree_util.tree_leaves(params)
    assert leaves and all(np.all(np.isfinite(np.asarray(x))) for x in leaves
                          if np.issubdtype(np.asarray(x).dtype, np.floating))
    for name in ("eval/episode_reward", "training/critic_loss", "training/actor_loss", "training/alpha"):
        assert np.isfinite(float(metrics[name])), name
    # Each evaluation episode ends for exactly one reason within the 300-step limit.
    ends = sum(float(metrics[f"eval/episode_{r}"]) for r in DONE_METRICS)
    assert math.isclose(ends, 1.0, abs_tol=1e-6)
    # The trained policy acts in [-1, 1].
    policy = make_policy(params, deterministic=True)
    action, _ = policy(jnp.zeros((3, 46)), KEY)
    assert action.shape == (3, 2) and float(jnp.max(jnp.abs(action))) <= 1.0


# ------------------------------------------------------------------------------------------------
# LogWrapper
# ------------------------------------------------------------------------------------------------


def test_log_wrapper_records_finished_episodes():
    env, params = jaxnav.make()
    log = LogWrapper(env)
    assert log.observation_size == 46
    obs, state = log.reset(KEY, params)

    def body(s, _):
        _, s, r, te, tr, info = log.step(KEY, s, STRAIGHT, params)
        return s, (r, info["returned_episode"], info["returned_episode_return"], info["returned_episode_length"],
                   info["returned_done_reason"])

    _, (rewards, ended, ret, length, reason) = jax.jit(lambda s: jax.lax.scan(body, s, None, 71))(state)
    ended = np.asarray(ended)
    assert np.flatnonzero(ended).tolist() == [34, 69]  # collides every 35 steps after auto-reset
    np.testing.assert_allclose(ret[34], np.asarray(rewards[:35]).sum(), rtol=1e-5)
    np.testing.assert_allclose(ret[69], np.asarray(rewards[35:70]).sum(), rtol=1e-5)
    assert int(length[34]) == 35 and int(length[70]) == 35 and int(reason[70]) == COLLISION
    assert int(reason[0]) == RUNNING  # nothing finished yet


# ------------------------------------------------------------------------------------------------
# GymnasiumNavEnv
# ------------------------------------------------------------------------------------------------


def test_gymnasium_check_env_and_registration():
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("jaxnav/Nav-v0", reward="RFWSR", render_mode="rgb_array")
    assert env.observation_space.shape == (46,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (2,) and np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    np.testing.assert_allclose(env.unwrapped.params.reward_weights, jaxnav.REWARDS["RFWSR"])
    check_env(env.unwrapped)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


def test_gymnasium_episode_matches_nav_env():
    pytest.importorskip("gymnasium")
    from jaxnav.wrappers import GymnasiumNavEnv

    env, params = jaxnav.make()
    genv = GymnasiumNavEnv(env, params)
    obs, info = genv.reset(seed=3)
    assert obs.dtype == np.float32 and genv.observation_space.contains(obs)
    ref_obs, ref_state = env.reset_env(KEY, params)
    np.testing.assert_allclose(obs, ref_obs)
    for t in range(40):
        obs, reward, terminated, truncated, info = genv.step(np.array([1.0, 0.0], np.float32))
        ref_obs, ref_state, ref_r, ref_te, ref_tr, _ = env.step_env(KEY, ref_state, STRAIGHT, params)
        np.testing.assert_allclose(obs, ref_obs, rtol=1e-6)
        assert math.isclose(reward, float(ref_r), rel_tol=1e-6)
        assert genv.observation_space.contains(obs)
        if terminated or truncated:
            break
    assert t == 34 and terminated and not truncated and info["done_reason"] == "collision"
    assert set(info["reward_components"]) == set(REWARD_COMPONENTS)
    assert genv.trajectory.shape == (36, 3)

    # A start pose through options starts the episode there, as NavEnv.reset_to does (D_T = 0, D_ti from
    # the pose); a pose off the map, or an unknown option, is refused.
    obs, _ = genv.reset(options={"pose": [5.0, 20.0, 0.0]})
    np.testing.assert_allclose(obs[:3], [5.0, 20.0, 0.0])
    moved = params.replace(start=jnp.asarray([5.0, 20.0, 0.0], jnp.float32))
    np.testing.assert_array_equal(obs, np.asarray(env.reset_env(KEY, moved)[0]))
    assert obs[45] == 0.0
    obs, *_ = genv.step(np.array([1.0, 0.0], np.float32))
    np.testing.assert_array_equal(obs, np.asarray(env.step_env(KEY, env.reset_env(KEY, moved)[1], STRAIGHT, moved)[0]))
    with pytest.raises(jaxnav.MapError, match="outside"):
        genv.reset(options={"pose": [-3.0, 20.0, 0.0]})
    with pytest.raises(jaxnav.JaxnavError, match="unknown reset option"):
        genv.reset(options={"start": [5.0, 20.0, 0.0]})
    # Non-finite actions are neutralised and flagged.
    _, _, _, _, info = genv.step(np.array([np.nan, 0.5], np.float32))
    assert info["action_nonfinite"]


@pytest.mark.parametrize("path_hint", [False, True])
def test_gymnasium_longer_observation_space(path_hint):
    """With ``target_frame`` the space is 52 values long (55 with ``path_hint``), and random-start episodes
    driving in circles stay inside it."""
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("jaxnav/Nav-v0", target_frame=True, path_hint=path_hint, min_linear_velocity=0.0)
    assert env.observation_space.shape == (55 if path_hint else 52,)
    check_env(env.unwrapped)
    rng = np.random.default_rng(0)
    for episode in range(3):
        pose = [rng.uniform(6, 9), rng.uniform(6, 9), rng.uniform(-np.pi, np.pi)]
        obs, _ = env.reset(options={"pose": pose})
        for _ in range(60):
            assert env.observation_space.contains(obs)
            obs, _, terminated, truncated, _ = env.step(np.array([1.0, 1.0], np.float32))
            if terminated or truncated:
                break


def test_gymnasium_reset_honours_random_starts():
    """Without a pose option, reset is NavEnv.reset: with ``random_start_prob=1`` every episode begins at a
    random collision-free pose (D_T = 0 there), and the observation space holds episodes from any start."""
    pytest.importorskip("gymnasium")
    from jaxnav.wrappers import GymnasiumNavEnv

    genv = GymnasiumNavEnv(random_start_prob=1.0)
    starts = []
    for seed in range(4):
        obs, _ = genv.reset(seed=seed)
        starts.append(obs[:3].copy())
        jaxnav.maps.check_pose(genv.params.map, obs[:3], "start", float(genv.params.collision_distance))
        assert obs[45] == 0.0 and genv.observation_space.contains(obs)
        for _ in range(40):
            obs, _, terminated, truncated, _ = genv.step(np.array([1.0, 0.2], np.float32))
            assert genv.observation_space.contains(obs)
            if terminated or truncated:
                break
    assert len({tuple(np.round(s, 4)) for s in starts}) == 4
    assert not any(np.allclose(s, np.asarray(genv.params.start)) for s in starts)


def test_gymnasium_observation_space_holds_far_starts():
    """D_T is bounded for a start anywhere on the map: from the corner farthest from the target, D_T = D_ti
    reaches the map's diagonal-scale distance, which the space holds."""
    pytest.importorskip("gymnasium")
    from jaxnav.wrappers import GymnasiumNavEnv

    genv = GymnasiumNavEnv(map="empty")
    obs, _ = genv.reset(options={"pose": [24.0, 24.0, -3 * math.pi / 4]})  # facing the target (5, 5)
    for _ in range(160):
        assert genv.observation_space.contains(obs)
        obs, _, terminated, truncated, _ = genv.step(np.array([1.0, 0.0], np.float32))
        if terminated or truncated:
            break
    assert obs[45] > 14.2  # beyond D_ti of the paper start (the old upper bound)
    assert genv.observation_space.contains(obs)


def test_gymnasium_time_limit_truncates():
    pytest.importorskip("gymnasium")
    from jaxnav.wrappers import GymnasiumNavEnv

    genv = GymnasiumNavEnv(max_steps=12)
    genv.reset(seed=0)
    for t in range(12):
        _, _, terminated, truncated, info = genv.step(np.zeros(2, np.float32))
    assert truncated and not terminated and info["done_reason"] == "truncated"


@pytest.mark.integration
def test_core_import_does_not_need_gymnasium():
    code = "import sys, jaxnav, jaxnav.render; assert 'gymnasium' not in sys.modules; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_gymnasium_refused_step_leaves_env_as_it_was():
    """A refused action (wrong length) changes nothing: the next valid step, through gymnasium.make's passive
    checker, is the step a fresh env takes."""
    gymnasium = pytest.importorskip("gymnasium")
    env, fresh = gymnasium.make("jaxnav/Nav-v0"), gymnasium.make("jaxnav/Nav-v0")
    env.reset(seed=0)
    fresh.reset(seed=0)
    with pytest.raises(jaxnav.JaxnavError, match="2 values"):
        env.step(np.zeros(3))
    np.testing.assert_array_equal(env.unwrapped.pose, fresh.unwrapped.pose)
    got, want = env.step(np.array([1.0, 0.0], np.float32)), fresh.step(np.array([1.0, 0.0], np.float32))
    np.testing.assert_array_equal(got[0], want[0])
    assert got[1:4] == want[1:4] and env.unwrapped.trajectory.shape == (2, 3)


@pytest.mark.integration  # SB3 imports torch
def test_sb3_check_env_passes():
    pytest.importorskip("gymnasium")
    env_checker = pytest.importorskip("stable_baselines3.common.env_checker",
                                      reason="stable-baselines3 (and torch) are in the bench extra")
    from jaxnav.wrappers import GymnasiumNavEnv

    env_checker.check_env(GymnasiumNavEnv(target_frame=True), warn=True)


# ------------------------------------------------------------------------------------------------
# GymnasiumNavVectorEnv
# ------------------------------------------------------------------------------------------------

VECTOR_ACTIONS = np.array([[1.0, 0.0], [0.0, 0.0], [0.6, 0.8]], np.float32)  # collides at 35, truncates at 40, turns


def assert_same(got, want, path="out"):
    """Equal nested vector-env outputs: arrays (object arrays of arrays included) close, masks and names equal."""
    if isinstance(want, tuple):  # (obs, info) or (obs, rewards, terminations, truncations, info)
        assert isinstance(got, tuple) and len(got) == len(want), path
        for i, (g, w) in enumerate(zip(got, want)):
            assert_same(g, w, f"{path}[{i}]")
    elif isinstance(want, dict):
        assert sorted(got) == sorted(want), path
        for key in want:
            assert_same(got[key], want[key], f"{path}[{key!r}]")
    elif isinstance(want, np.ndarray) and want.dtype == object:
        assert got.dtype == object and got.shape == want.shape, path
        for g, w in zip(got, want):
            if isinstance(w, np.ndarray):
                np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-5, err_msg=path)
            else:
                assert g == w, path
    else:
        want = np.asarray(want)
        assert np.asarray(got).dtype == want.dtype and np.asarray(got).shape == want.shape, path
        if want.dtype.kind in "fc":
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5, err_msg=path)
        else:
            np.testing.assert_array_equal(got, want, err_msg=path)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep", "Disabled"])
def test_vector_env_matches_sync_vector_env(mode):
    """make_vec's jitted vector env returns what Gymnasium's own SyncVectorEnv of the single env returns, step by
    step through collisions, time limits and autoresets, in each of Gymnasium's autoreset modes."""
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.vector import AutoresetMode

    from jaxnav.gymnasium_env import GymnasiumNavVectorEnv

    vec = gymnasium.make_vec("jaxnav/Nav-v0", num_envs=3, max_steps=40, autoreset_mode=mode)
    sync = gymnasium.make_vec("jaxnav/Nav-v0", num_envs=3, max_steps=40, vectorization_mode="sync",
                              vector_kwargs={"autoreset_mode": AutoresetMode(mode)})
    assert isinstance(vec, GymnasiumNavVectorEnv) and isinstance(vec, gymnasium.vector.VectorEnv)
    assert vec.metadata["autoreset_mode"] == AutoresetMode(mode) == sync.metadata["autoreset_mode"]
    assert vec.observation_space == sync.observation_space and vec.action_space == sync.action_space
    assert_same(vec.reset(seed=0), sync.reset(seed=0))
    ends = 0
    for _ in range(45):
        got, want = vec.step(VECTOR_ACTIONS), sync.step(VECTOR_ACTIONS)
        assert_same(got, want)
        done = want[2] | want[3]
        ends += int(done.sum())
        if mode == "Disabled" and done.any():
            assert_same(vec.reset(options={"reset_mask": done}), sync.reset(options={"reset_mask": done.copy()}))
    assert ends >= 2  # the collision and the time limit, at least
    assert vec.observation_space.contains(got[0])


def test_vector_env_seeds_as_gymnasium_defines():
    """reset(seed=s) starts env i as a single env reset with seed s + i (random starts); a list gives each env its
    seed; reset_mask resets only the envs it names; refusals name the argument and change nothing."""
    gymnasium = pytest.importorskip("gymnasium")
    vec = gymnasium.make_vec("jaxnav/Nav-v0", num_envs=3, random_start_prob=1.0)
    single = gymnasium.make("jaxnav/Nav-v0", random_start_prob=1.0)
    obs, _ = vec.reset(seed=7)
    for i in range(3):
        np.testing.assert_allclose(obs[i], single.reset(seed=7 + i)[0], rtol=1e-6)
    listed, _ = vec.reset(seed=[9, 7, 8])
    np.testing.assert_allclose(listed[[1, 2]], obs[[0, 1]], rtol=1e-6)
    again, _ = vec.reset()  # unseeded: each env's own key moves on
    assert not np.allclose(again[:, :3], listed[:, :3])
    mask = np.array([False, True, False])
    masked, info = vec.reset(seed=7, options={"reset_mask": mask})
    np.testing.assert_allclose(masked[[0, 2]], again[[0, 2]], rtol=1e-6)
    np.testing.assert_allclose(masked[1], single.reset(seed=8)[0], rtol=1e-6)
    assert info["_done_reason"].tolist() == [False, True, False]

    for call, message in [(lambda: vec.step(np.zeros((3, 3))), r"shape \(3, 2\)"),
                          (lambda: vec.step("x"), "actions must be numbers"),
                          (lambda: vec.reset(seed="x"), "seed must be"),
                          (lambda: vec.reset(options={"pose": [1, 2, 0]}), "unknown vector reset option"),
                          (lambda: vec.reset(options={"reset_mask": np.zeros(3, bool)}), "resets no env")]:
        with pytest.raises(jaxnav.JaxnavError, match=message):
            call()
    after, *_ = vec.step(np.zeros((3, 2), np.float32))
    np.testing.assert_allclose(after[:, :3], masked[:, :3], atol=1e-6)  # standing still from where they were
    for kwargs, message in [({"num_envs": 0}, "num_envs"), ({"autoreset_mode": "Later"}, "autoreset_mode"),
                            ({"render_mode": "rgb_array"}, "does not render")]:
        with pytest.raises(jaxnav.JaxnavError, match=message):
            gymnasium.make_vec("jaxnav/Nav-v0", **{"num_envs": 2, **kwargs})


def test_gymnasium_vector_wrappers_run_on_vector_env():
    """Gymnasium's own vector RecordEpisodeStatistics reads the episodes off the next-step autoreset."""
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    vec = RecordEpisodeStatistics(gymnasium.make_vec("jaxnav/Nav-v0", num_envs=3, max_steps=40))
    vec.reset(seed=0)
    lengths = {}
    for _ in range(41):
        *_, info = vec.step(VECTOR_ACTIONS)
        if "episode" in info:
            lengths.update({int(i): int(info["episode"]["l"][i]) for i in np.flatnonzero(info["_episode"])})
    assert lengths == {0: 35, 1: 40, 2: lengths.get(2, 0)} and lengths[2] > 0


def test_vector_env_benchmark_quick_mode(capsys):
    """benchmarks/vector_env_throughput.py --quick measures both vector envs at each size and prints their ratio
    (at 3 envs, whose programs the tests above compiled)."""
    pytest.importorskip("gymnasium")
    path = EXAMPLES.parent / "benchmarks" / "vector_env_throughput.py"
    spec = importlib.util.spec_from_file_location("vector_env_throughput", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--quick", "--envs", "3"]) == 0
    rows = [line.split("|")[1:-1] for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    assert [r[0].strip() for r in rows[1:]] == ["3"]  # after the header row
    for row in rows[1:]:
        vector, sync = (float(cell.split()[0].replace(",", "")) for cell in row[1:3])
        assert vector > 0 and sync > 0
        assert float(row[3].strip().rstrip("x")) == pytest.approx(vector / sync, rel=0.06)


@pytest.mark.integration  # SB3 imports torch and trains
def test_sb3_sac_trains_on_gymnasium_env():
    """examples/sb3_sac.py: Stable-Baselines3's SAC learns on gymnasium.make('jaxnav/Nav-v0'), on tiny sizes."""
    pytest.importorskip("gymnasium")
    pytest.importorskip("stable_baselines3", reason="stable-baselines3 (and torch) are in the bench extra")
    model = load_example("sb3_sac").train(200, learning_starts=64, batch_size=32, buffer_size=200,
                                          policy_kwargs={"net_arch": [16, 16]})
    assert model.num_timesteps == 200 and model.replay_buffer.size() == 200 and model._n_updates > 0
    params = [p.detach().numpy() for p in model.policy.parameters()]
    assert all(np.all(np.isfinite(p)) for p in params)
    action, _ = model.predict(np.zeros(46, np.float32), deterministic=True)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)


def test_cleanrl_collection_loop_on_vector_env():
    """examples/cleanrl_collect.py: with same-step autoreset, a transition that ended an episode stores that
    episode's last observation; every other one the observation the next step starts from."""
    pytest.importorskip("gymnasium")
    straight = np.tile(np.array([[1.0, 0.0]], np.float32), (3, 1))  # every env collides at step 35
    data, episodes = load_example("cleanrl_collect").collect(num_envs=3, steps=40, policy=lambda obs: straight)
    assert data["obs"].shape == data["next_obs"].shape == (120, 46) and data["rewards"].shape == (120,)
    assert episodes == [(35, episodes[0][1])] * 3 and np.isfinite(episodes[0][1])
    ended = np.flatnonzero(data["terminations"])
    assert ended.tolist() == [102, 103, 104]  # step 35 of each of the 3 envs
    start = data["obs"][0]
    for i in ended:
        assert not np.allclose(data["next_obs"][i], start)  # the collision, not the reset
        np.testing.assert_allclose(data["obs"][i + 3], start, rtol=1e-6)  # the next step starts from the reset
    np.testing.assert_allclose(data["next_obs"][:99], data["obs"][3:102], rtol=1e-6)
