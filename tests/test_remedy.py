"""The remedy's pieces: shaping terms, random starts, the go-to-pose controller, policy files, statistics."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import maps
from jaxnav.controller import GoToPose
from jaxnav.experiment.study import STUDY_REWARDS, named_weights
from jaxnav.env import NavEnv, split_obs, target_frame_features
from jaxnav.experiment import table8
from jaxnav.rollout import controller_policy, make_episode
from jaxnav.policy import PolicyError, load_policy, save_policy
from jaxnav.rewards import REWARD_COMPONENTS, REWARD_TABLE, reward_weights
from jaxnav.sac.networks import Actor, deterministic_action
from tests.shared_files import EXPERIMENTS, load_experiment

PI = math.pi
TARGET_THETA = 3 * PI / 2
SHAPING = slice(6, 9)  # progress, heading_progress, failure


def _step(pose, action, reward="SHAPED", map_name="empty"):
    env, params = jaxnav.make(map_name, reward=STUDY_REWARDS.get(reward, reward))
    _, state = env.reset_to(jnp.asarray(pose, jnp.float32), params)
    return jax.tree_util.tree_map(np.asarray, env.step_env(None, state, jnp.asarray(action, jnp.float32), params))


def test_shaping_terms_by_hand():
    """Driving 0.1 m straight at the target gains 0.1 m; within 2 m, turning 0.1 rad towards 3pi/2 gains
    0.1 rad x (1 - D_ct / 2 m); beyond 2 m the heading is not shaped."""
    _, _, r, term, _, info = _step((8.0, 5.0, PI), (1.0, 0.0))
    np.testing.assert_allclose(info["reward_components"][SHAPING], [0.1, 0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(r, 10 * 0.1, atol=1e-4)
    assert not term
    _, _, _, _, _, info = _step((8.0, 5.0, PI), (0.0, 1.0))
    np.testing.assert_allclose(info["reward_components"][SHAPING], [0.0, 0.0, 0.0], atol=1e-6)
    _, _, r, _, _, info = _step((5.5, 5.0, PI), (0.0, 1.0))
    np.testing.assert_allclose(info["reward_components"][SHAPING], [0.0, 0.075, 0.0], atol=1e-5)
    np.testing.assert_allclose(r, 10 * 0.075, atol=1e-4)
    # Away from the target heading (unwrapped, as Table 4 compares): a loss.
    _, _, _, _, _, info = _step((5.5, 5.0, PI), (0.0, -1.0))
    np.testing.assert_allclose(info["reward_components"][7], -0.075, atol=1e-5)
    # Driving into the 2 m circle with the wrong heading costs its potential: from 2.05 m to 1.95 m.
    _, _, _, _, _, info = _step((7.05, 5.0, PI), (1.0, 0.0))
    np.testing.assert_allclose(info["reward_components"][7], -(TARGET_THETA - PI) * 0.05 / 2.0, atol=1e-5)


APPROACH = 9  # approach_heading


def test_approach_heading_by_hand():
    """The never-negative heading potential closeness x (4pi - |dtheta|): entering the 2 m circle gains at
    any heading, turning towards 3pi/2 gains 0.1 rad x closeness, turning away loses it."""
    assert jaxnav.REWARD_COMPONENTS[APPROACH] == "approach_heading"
    _, _, _, _, _, info = _step((7.05, 5.0, PI), (1.0, 0.0), reward="HOMING")
    np.testing.assert_allclose(info["reward_components"][APPROACH], (4 * PI - (TARGET_THETA - PI)) * 0.05 / 2.0,
                               atol=1e-5)
    _, _, r_turn, _, _, info = _step((5.5, 5.0, PI), (0.0, 1.0), reward="HOMING")
    np.testing.assert_allclose(info["reward_components"][APPROACH], 0.075, atol=1e-5)
    _, _, r_away, _, _, info = _step((5.5, 5.0, PI), (0.0, -1.0), reward="HOMING")
    np.testing.assert_allclose(info["reward_components"][APPROACH], -0.075, atol=1e-5)
    np.testing.assert_allclose(r_turn - r_away, 30 * 0.15, atol=1e-3)  # spin costs the same either way
    _, _, r, _, _, info = _step((8.0, 5.0, PI), (0.0, 1.0), reward="POTENTIAL")
    np.testing.assert_allclose(info["reward_components"][APPROACH], 0.0, atol=1e-6)  # beyond 2 m: unshaped
    np.testing.assert_allclose(r, 0.0, atol=1e-4)


def test_forward_only_robot_maps_the_action_onto_forward_speeds():
    """``min_linear_velocity=0``: the action's v in [-1, 1] maps linearly onto [0, 1] m/s (-1 stops the
    robot, 0 drives at 0.5 m/s); the default -1 applies the action as Eq. 8 gives it, reversing included."""
    env, params = jaxnav.make("empty", reward=STUDY_REWARDS["POTENTIAL"], min_linear_velocity=0.0)
    pose = jnp.asarray((8.0, 5.0, PI), jnp.float32)
    _, state = env.reset_to(pose, params)
    for command, applied in ((-1.0, 0.0), (-0.7, 0.15), (0.0, 0.5), (0.4, 0.7), (1.0, 1.0), (-3.0, 0.0)):
        _, _, _, _, _, info = env.step_env(None, state, jnp.asarray((command, 0.5)), params)
        np.testing.assert_allclose(np.asarray(info["applied_action"]), [applied, 0.5], atol=1e-7)
    _, stopped, _, _, _, _ = env.step_env(None, state, jnp.asarray((-1.0, 0.5)), params)
    np.testing.assert_allclose(np.asarray(stopped.pose), [8.0, 5.0, PI + 0.05], atol=1e-6)
    _, moved, _, _, _, _ = env.step_env(None, state, jnp.asarray((-0.2, 0.0)), params)
    np.testing.assert_allclose(np.asarray(moved.pose)[:2], [7.96, 5.0], atol=1e-5)  # 0.4 m/s for 0.1 s
    for command in (-0.7, 0.3):
        _, _, _, _, _, info = _step((8.0, 5.0, PI), (command, 0.5), reward="POTENTIAL")
        assert info["applied_action"][0] == np.float32(command)  # the default: exactly the action
    with pytest.raises(ValueError, match="min_linear_velocity"):
        jaxnav.make("empty", min_linear_velocity=-2.0)


def test_failure_term_and_bonus():
    """Leaving the map costs the failure weight; reaching the target pays the bonus and no failure."""
    _, _, r, term, _, info = _step((24.95, 12.0, 0.0), (1.0, 0.0))
    assert term and jaxnav.DONE_REASONS[int(info["done_reason"])] == "off_map"
    assert info["reward_components"][8] == 1.0
    np.testing.assert_allclose(r, 10 * float(info["reward_components"][6]) - 100, atol=1e-4)
    _, _, r, term, _, info = _step((5.2, 4.8, TARGET_THETA + 0.1), (0.0, 0.0))
    assert term and jaxnav.DONE_REASONS[int(info["done_reason"])] == "reached"
    assert info["reward_components"][8] == 0.0 and info["reward_components"][4] == 1.0
    np.testing.assert_allclose(r, 2000.0, atol=1e-3)


def _potentials(pose):
    """The potentials of progress, heading_progress and approach_heading, written from docs/SPEC.md section 9."""
    d = math.hypot(pose[0] - 5.0, pose[1] - 5.0)
    closeness, error = max(0.0, 1.0 - d / 2.0), abs(pose[2] - TARGET_THETA)
    return np.array([-d, -error * closeness, (4 * PI - error) * closeness])


def test_potential_terms_cancel_on_a_closed_path():
    """Potential-based shaping: a path that comes back to its pose earns nothing from the three potential terms."""
    env, params = jaxnav.make("empty", reward=STUDY_REWARDS["SHAPED"])
    start = np.array([5.8, 5.3, 0.3])
    _, state = env.reset_to(jnp.asarray(start), params)
    total = np.zeros(3)
    # Out along an arc, turn around, back along it, turn back, all within 2 m of the target.
    plan = [(1.0, 0.3)] * 5 + [(0.0, 1.0)] * 31 + [(1.0, -0.3)] * 5 + [(0.0, -1.0)] * 31
    for action in plan:
        _, state, _, term, _, info = env.step_env(None, state, jnp.asarray(action), params)
        assert not term
        total += np.asarray(np.asarray(info["reward_components"])[[6, 7, APPROACH]], np.float64)
    back = np.asarray(state.pose, np.float64)
    assert np.abs(back - start).max() < 0.1
    np.testing.assert_allclose(total, _potentials(back) - _potentials(start), atol=1e-4)  # telescoping


def test_core_tables_hold_the_papers_and_the_remedys_and_the_screens_still_resolve():
    """jaxnav.REWARDS is the paper's four and PATH; the screened rewards resolve by name in the experiment
    (their recorded configs rerun) to the vectors of the independent NumPy reference."""
    from jaxnav.experiment.config import CORE_PRESETS, PRESETS, parse_args
    from tests.numpy_reference import REFERENCE_REWARDS

    assert tuple(jaxnav.REWARDS) == ("RFAC", "RFWAC", "RFWSR", "RFWSRAC", "PATH")
    assert tuple(CORE_PRESETS) == ("paper", "paper-stats", "remedy", "smoke")
    for name in STUDY_REWARDS:
        assert name not in jaxnav.REWARDS
        np.testing.assert_array_equal(named_weights(name), np.asarray(REFERENCE_REWARDS[name], np.float32))
    with pytest.raises(jaxnav.JaxnavError, match="unknown reward"):
        jaxnav.make("paper", reward="POTENTIAL")  # the world knows only its core table
    assert parse_args(["--rewards", "POTENTIAL,PATH"]).rewards == ("POTENTIAL", "PATH")
    remedy = parse_args(["--preset", "remedy"])
    assert (remedy.rewards, remedy.episodes, remedy.path_margin) == (("PATH",), 3000, 0.5)
    assert PRESETS["shaped-path-hint-long-margin-3000"] == CORE_PRESETS["remedy"]


def test_reward_table_rows_are_weight_vectors():
    """A reward variant is one table row; a dict of terms gives the same vector, unknown terms are refused."""
    for name, row in REWARD_TABLE.items():
        vec = reward_weights(name)
        assert vec.shape == (len(REWARD_COMPONENTS),)
        assert {REWARD_COMPONENTS[i]: float(v) for i, v in enumerate(vec) if v} == pytest.approx(
            {k: float(v) for k, v in row.items()})
        np.testing.assert_array_equal(reward_weights(dict(row)), vec)
    with pytest.raises(ValueError, match="unknown reward term"):
        reward_weights({"speed": 1.0})


def test_random_starts_are_clear_and_prob_zero_is_the_start():
    """Random starts keep the clearance, the map margin and 1 m from the target; probability 0 is the start."""
    env, params = jaxnav.make("paper", reward=STUDY_REWARDS["SHAPED"], random_start_prob=1.0)
    assert env.random_starts
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    poses = np.asarray(states.pose, np.float64)
    assert len(np.unique(poses[:, 0])) == 256
    clear = [maps.clearance(params.map, p[:2]) for p in poses]
    assert min(clear) > 0.75
    assert poses[:, :2].min() >= 0.25 and poses[:, :2].max() <= 24.75
    assert np.hypot(poses[:, 0] - 5, poses[:, 1] - 5).min() >= 1.0
    assert np.abs(poses[:, 2]).max() <= PI
    np.testing.assert_array_equal(np.asarray(states.start), poses)  # D_ti is measured from the episode's start
    never = params.replace(random_start_prob=0.0)
    _, states = jax.vmap(env.reset, in_axes=(0, None))(keys[:8], never)
    np.testing.assert_array_equal(np.asarray(states.pose), np.broadcast_to(np.asarray(params.start), (8, 3)))
    half = params.replace(random_start_prob=0.5)
    _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, half)
    at_start = np.all(np.asarray(states.pose) == np.asarray(params.start), axis=1).mean()
    assert 0.35 < at_start < 0.65


def test_fixed_start_env_has_no_sampler():
    """Without a random-start probability the env compiles no sampler (the paper's fixed start)."""
    env, params = jaxnav.make("paper")
    assert not env.random_starts
    _, a = env.reset(jax.random.PRNGKey(0), params)
    _, b = env.reset(jax.random.PRNGKey(1), params)
    np.testing.assert_array_equal(a.pose, b.pose)


def _controller_outcomes(starts, min_linear_velocity=-1.0):
    env, params = jaxnav.make("paper", min_linear_velocity=min_linear_velocity)
    controller = GoToPose(min_linear_velocity=min_linear_velocity)
    episode = make_episode(env, controller_policy(controller), 300, record=False)
    out = jax.jit(jax.vmap(episode, in_axes=(None, None, 0)))(None, params, jnp.asarray(starts, jnp.float32))
    return jax.device_get(out)


def test_target_frame_features_by_hand():
    """``target_frame=True`` appends [D_ct, cos b, sin b, dtheta, cos dtheta, sin dtheta] after the paper's
    46 values, which stay as they were, at the reset and after a step."""
    paper_env, params = jaxnav.make("paper")
    env, _ = jaxnav.make("paper", target_frame=True)
    assert (paper_env.observation_size, env.observation_size) == (46, 52) and env != paper_env
    pose = jnp.asarray([12.0, 12.0, 0.0])
    obs, state = env.reset_to(pose, params)
    paper_obs, paper_state = paper_env.reset_to(pose, params)
    np.testing.assert_array_equal(obs[:46], paper_obs)
    # Target (5, 5) from (12, 12) facing +x: 7 sqrt 2 m away at bearing -3pi/4; heading to gain 3pi/2.
    expected = [7 * math.sqrt(2), -math.sqrt(0.5), -math.sqrt(0.5), TARGET_THETA, 0.0, -1.0]
    np.testing.assert_allclose(obs[46:], expected, atol=1e-5)
    parts = env.split_obs(obs)
    np.testing.assert_array_equal(parts.target_frame, obs[46:])
    np.testing.assert_array_equal(parts.pose, pose)
    assert parts.ranges.shape == (36,) and split_obs(paper_obs).target_frame.shape == (0,)
    action = jnp.asarray([0.5, 0.3])
    after = env.step_env(None, state, action, params)
    paper_after = paper_env.step_env(None, paper_state, action, params)
    np.testing.assert_array_equal(after[0][:46], paper_after[0])
    np.testing.assert_array_equal(after[2], paper_after[2])
    np.testing.assert_allclose(after[0][46:], target_frame_features(after[1].pose, params.target), atol=1e-6)
    with pytest.raises(ValueError, match="no lidar beams"):
        split_obs(jnp.zeros(15), target_frame=True)


LAYOUTS = [{"target_frame": True}, {"path_hint": True}, {"target_frame": True, "path_hint": True}]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_controller_reads_the_paper_parts_of_a_longer_observation(layout):
    """Told the layout (``GoToPose.for_env``), the controller acts on a target-frame or path-hint observation
    as on the paper's."""
    paper_env, params = jaxnav.make("paper", random_start_prob=1.0)
    env, hinted = jaxnav.make("paper", random_start_prob=1.0, **layout)
    keys = jax.random.split(jax.random.PRNGKey(3), 16)
    obs, _ = jax.vmap(env.reset, in_axes=(0, None))(keys, hinted)
    paper_obs, _ = jax.vmap(paper_env.reset, in_axes=(0, None))(keys, params)
    np.testing.assert_array_equal(jax.vmap(GoToPose.for_env(env, hinted).act)(obs),
                                  jax.vmap(GoToPose().act)(paper_obs))


def test_controller_can_steer_along_the_path_hint():
    """GoToPose(follow_path_hint=True) steers towards the hint's direction instead of the target's bearing,
    and refuses observations without a hint; it still reaches the target pose from the paper start."""
    env, params = jaxnav.make("empty", path_hint=True)
    obs, _ = env.reset_to(jnp.asarray([10.0, 5.0, PI]), params)  # facing the target (5, 5)
    told = obs.at[-2:].set(jnp.asarray([0.0, 1.0]))  # a hint 90 degrees to the left
    plain, hinted = GoToPose.for_env(env, params), GoToPose.for_env(env, params, follow_path_hint=True)
    assert abs(float(plain.act(told)[1])) < 1e-5 and float(hinted.act(told)[1]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="path_hint"):
        GoToPose(follow_path_hint=True)
    env, params = jaxnav.make("paper", path_hint=True)
    out = make_episode(env, controller_policy(GoToPose.for_env(env, params, follow_path_hint=True)), 300, record=False)
    assert jaxnav.DONE_REASONS[int(jax.jit(out)(None, params, params.start)["done_reason"])] == "reached"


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
        obs, _ = env.reset_to(jnp.asarray(pose), hinted)
        np.testing.assert_array_equal(obs[:46], paper_env.reset_to(jnp.asarray(pose), empty)[0])
        np.testing.assert_allclose(float(np.hypot(obs[-2], obs[-1])), 1.0, atol=1e-5)
        towards = np.array([5.0 - pose[0], 5.0 - pose[1]])
        distance = float(np.hypot(*towards))
        assert np.dot(_hint_direction(obs, pose), towards / distance) > math.cos(math.radians(22.5))
        assert distance - 0.75 <= float(obs[-3]) <= distance * 1.083 + 0.75  # within a cell of the octile length
        parts = env.split_obs(obs)
        assert parts.path_hint.shape == (3,) and parts.target_frame.shape == (0,) and parts.ranges.shape == (36,)
    env, params = jaxnav.make("paper", target_frame=True, path_hint=True)
    pose = (21.0, 9.0, PI)  # east of the wall from (19, 5) to (19, 14); the target (5, 5) lies west
    obs, _ = env.reset_to(jnp.asarray(pose), params)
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


def test_controller_drives_a_forward_only_robot_alike():
    """Told the robot's lowest speed, the controller sends the commands that give its planned velocities,
    so on a forward-only robot (command -1 stops it) it reaches the same outcomes, here from 20 starts."""
    from jaxnav.rollout import sample_start_poses
    from jaxnav.robot import linear_command, linear_velocity

    v = jnp.asarray([0.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(linear_velocity(linear_command(v, 0.0), 0.0), v, atol=1e-7)
    np.testing.assert_array_equal(linear_command(v, -1.0), v)
    starts = np.concatenate([[[15.0, 15.0, PI / 2]], sample_start_poses(maps.load("paper"), 19, seed=0,
                                                                         avoid=(5.0, 5.0))])
    paper, forward = _controller_outcomes(starts), _controller_outcomes(starts, min_linear_velocity=0.0)
    np.testing.assert_array_equal(forward["done_reason"], paper["done_reason"])
    np.testing.assert_allclose(forward["final_pose"], paper["final_pose"], atol=1e-3)
    # Not told, it would send its planned stop (v = 0) as a command, which drives the robot at 0.5 m/s.
    env, params = jaxnav.make("paper", min_linear_velocity=0.0)
    blind = make_episode(env, controller_policy(GoToPose()), 300, record=False)
    out = jax.device_get(jax.jit(jax.vmap(blind, in_axes=(None, None, 0)))(None, params,
                                                                           jnp.asarray(starts, jnp.float32)))
    assert not np.allclose(out["final_pose"], paper["final_pose"], atol=1e-3)


def test_controller_reaches_the_target_from_the_paper_start():
    """Turn, drive, turn: the go-to-pose controller ends on the Table 4 target condition from (15, 15, pi/2)."""
    out = _controller_outcomes([[15.0, 15.0, PI / 2]])
    assert jaxnav.DONE_REASONS[int(out["done_reason"][0])] == "reached"
    assert table8.within_tolerance(table8.PAPER_TARGET, out["final_pose"][0])


def test_controller_avoids_a_wall_between_start_and_target():
    """From behind wall A the direct line to the target is blocked; the controller goes around it."""
    out = _controller_outcomes([[15.0, 21.0, -PI / 2], [3.0, 13.0, -PI / 2]])
    assert [jaxnav.DONE_REASONS[int(r)] for r in out["done_reason"]] == ["reached", "reached"]


def test_controller_is_pure_and_bounded():
    """act(obs) jits and vmaps, and its actions lie in [-1, 1]^2."""
    env, params = jaxnav.make("paper", random_start_prob=1.0)
    obs, _ = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(2), 64), params)
    actions = np.asarray(jax.jit(jax.vmap(GoToPose().act))(obs))
    assert actions.shape == (64, 2) and np.abs(actions).max() <= 1.0
    np.testing.assert_array_equal(actions[3], np.asarray(GoToPose().act(obs[3])))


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
    obs, _ = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(1), 5), params)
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
    obs, state = env.reset(jax.random.PRNGKey(0), policy.params)
    env.step(jax.random.PRNGKey(1), state, policy.act(obs), policy.params)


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


def test_wilson_interval_by_hand():
    """95 % Wilson intervals: 0/10 -> [0, 0.2775], 5/10 -> [0.2366, 0.7634], 10/10 -> [0.7225, 1]."""
    np.testing.assert_allclose(table8.wilson_interval(0, 10), [0.0, 0.27753], atol=1e-5)
    np.testing.assert_allclose(table8.wilson_interval(5, 10), [0.23659, 0.76341], atol=1e-5)
    np.testing.assert_allclose(table8.wilson_interval(10, 10), [0.72247, 1.0], atol=1e-5)
    assert table8.wilson_interval(0, 0) == [0.0, 1.0]


def test_mcnemar_exact_by_hand():
    """Exact two-sided McNemar p-values: 0 against 5 discordant starts 2/32, 1 against 4 2 x 6/32, and 1 when
    the discordant starts split evenly or there are none."""
    assert table8.mcnemar_exact(0, 5) == pytest.approx(0.0625)
    assert table8.mcnemar_exact(4, 1) == pytest.approx(0.375)
    assert table8.mcnemar_exact(3, 3) == 1.0 and table8.mcnemar_exact(0, 0) == 1.0


def test_first_target_episodes():
    """The first training episode per run that ended on the target, None when it never did."""
    rows = [{"reward": "A", "seed": 0, "episode": e, "ended": end}
            for e, end in [(1, "collision"), (2, "reached"), (3, "reached")]]
    rows += [{"reward": "A", "seed": 1, "episode": 1, "ended": "truncated"}]
    assert table8.first_target_episodes(rows) == {("A", 0): 2, ("A", 1): None}


@pytest.mark.integration
def test_remedy_screen_trains_resumes_and_reports(tmp_path):
    """experiments/remedy_screen.py: one episode of one run, then --resume on the finished screen only
    reports, with the same deterministic outcomes."""
    import subprocess
    import sys

    script = EXPERIMENTS / "remedy_screen.py"
    command = [sys.executable, str(script), "--out", str(tmp_path / "s"), "--episodes", "1", "--rewards", "POTENTIAL",
               "--probs", "0.5", "--seeds", "0", "--starts", "2"]
    first = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    assert (tmp_path / "s" / "metrics.csv").read_text().count("\n") == 2  # header + one episode
    report = [line for line in first.stdout.splitlines() if "deterministic: paper start ->" in line]
    assert len(report) == 1 and "2 random starts" in report[0]
    again = subprocess.run(command + ["--resume"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert [line for line in again.stdout.splitlines() if "deterministic" in line] == report
    other = subprocess.run(command + ["--resume", "--variants", "POTENTIAL:0.5:0"], capture_output=True, text=True,
                           timeout=600)
    assert other.returncode == 2 and "was trained with the runs" in other.stderr, other.stderr[-2000:]
    refused = subprocess.run(command[:-10] + ["--out", str(tmp_path / "t"), "--rewards", "NOPE"],
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "unknown reward variant" in refused.stderr
    assert not (tmp_path / "t").exists()


def test_driving_direction_rows_by_hand():
    """experiments/driving_direction.py: the mean early v, the heading on first entering 2 m of the
    target and the unwrapped turn left there, from an eval.py trajectories record."""
    module = load_experiment("driving_direction")
    poses = np.zeros((1, 4, 3))
    poses[0, :, 0] = [9.0, 7.5, 6.5, 5.2]  # 4 m, 2.5 m, 1.5 m, 0.2 m from the target along x
    poses[0, :, 1] = 5.0
    poses[0, :, 2] = [1.0, 0.9, 0.8, 4.6]
    record = {"labels": np.array(["RFAC/seed0"]), "steps": np.array([3]), "poses": poses,
              "actions": np.array([[[-1.0, 0.0], [-0.5, 0.0], [0.0, 3.8]]]), "done_reason": np.array([1])}
    (row,) = module.direction_rows(record, (5.0, 5.0, TARGET_THETA))
    assert row["policy"] == "RFAC/seed0" and row["ended"] == "reached"
    np.testing.assert_allclose(row["mean_v_early"], -0.5)
    np.testing.assert_allclose([row["heading_at_2m"], row["turn_left_at_2m"], row["final_heading"]],
                               [0.8, TARGET_THETA - 0.8, 4.6])
    assert "| RFAC/seed0 | -0.50 | 0.80 | +3.91 | 4.60 | reached |" in module.markdown([row])


def test_training_status_counts_target_endings_by_hand():
    """experiments/training_status.py: per run its episodes, target endings, the first one and those of
    the last 100 and their mean steps, and the env steps, from metrics rows alone."""
    module = load_experiment("training_status")
    ended = ["truncated"] * 3 + ["reached"] + ["collision"] * 100 + ["reached"]
    rows = [{"reward": "RFAC", "seed": 3, "episode": i + 1, "ended": e, "steps": 10 + (i == 104)}
            for i, e in enumerate(ended)]
    rows += [{"reward": "RFWAC", "seed": 0, "episode": 1, "ended": "truncated", "steps": 300}]
    status = module.status_rows(rows)
    assert status == [
        {"run": "RFAC/seed3", "episodes": 105, "reached": 2, "first": 4, "reached_last": 1, "steps_last": 10.01,
         "env_steps": 1051},
        {"run": "RFWAC/seed0", "episodes": 1, "reached": 0, "first": None, "reached_last": 0, "steps_last": 300.0,
         "env_steps": 300}]
    text = module.markdown(status)
    assert text.startswith("1,351 env steps, episodes 1-105")
    # After --workers a run is in metrics.csv and in its worker's file: counted once, from the fuller one.
    assert module.status_rows(module.latest_rows([rows, rows[:50], rows[-1:]])) == status
    assert "| RFAC/seed3 | 105 | 2 | 4 | 1 | 10.0 |" in text and "| RFWAC/seed0 | 1 | 0 | - | 0 | 300.0 |" in text


def test_start_failures_classifies_by_hand():
    """experiments/start_failures.py: a start behind wall A is blocked, one in the open is clear; an
    episode inside Table 4's tolerances but facing -pi/2 counts as 2pi off, one whose closest approach is
    over 2 m as never near; the controller gets its own row ('-' near-counts where it has no closest approach)."""
    script = load_experiment("start_failures")
    target = [5.0, 5.0, TARGET_THETA]
    poses = [[15.0, 21.0, -PI / 2], [8.0, 8.0, 0.0]]
    blocked = script.blocked_starts(maps.load("paper"), poses, target)
    assert blocked.tolist() == [True, False]
    assert script.outcome([5.1, 4.9, -PI / 2], "truncated", target) == "wrapped"
    assert script.outcome([5.1, 4.9, 1.0], "truncated", target) == "other"
    assert script.outcome([5.1, 4.9, TARGET_THETA], "reached", target) == "reached"
    assert script.outcome([5.1, 4.9, TARGET_THETA + 0.1], "truncated", target) == "other"  # not 2pi off
    assert script.outcome([8.0, 8.0, -PI / 2], "truncated", target) == "other"  # far from the target
    assert script.outcome([5.1, 5.6, -PI / 2], "truncated", target) == "other"  # outside the 0.5 m box
    assert script.outcome([5.1, 4.9, -PI / 2], "collision", target) == "other"
    run = {"reward": "RFAC", "final_per_start": [[5.0, 5.0, -PI / 2], [5.0, 5.0, TARGET_THETA]],
           "ended_per_start": ["truncated", "reached"], "closest_per_start": [0.1, 0.0]}
    far_run = dict(run, final_per_start=[[9, 9, 0], [9, 9, 0]], ended_per_start=["collision", "truncated"],
                   closest_per_start=[2.01, 1.99])
    baseline = {k: v for k, v in run.items() if k != "closest_per_start"}
    results = {"target": target, "starts": {"runs": [run, far_run]},
               "baseline": {"starts": dict(baseline, reward="go-to-pose")}}
    split = script.by_line(blocked)
    rows = script.failure_rows(results, split)
    assert [r["policy"] for r in rows] == ["RFAC", "go-to-pose (controller)"]
    assert rows[0]["line to the target blocked"] == {"n": 2, "reached": 0, "wrapped": 1, "far": 1}
    assert rows[0]["line clear"] == {"n": 2, "reached": 1, "wrapped": 0, "far": 0}
    assert rows[1]["line to the target blocked"]["far"] is None
    table = script.markdown(rows, split)
    assert "line to the target blocked (1 starts)" in table and "line clear (1 starts)" in table
    assert "| RFAC | 2 | 0/2 | 1 | 1 | 1/2 | 0 | 0 |" in table
    assert "| go-to-pose (controller) | 1 | 0/1 | 1 | - | 1/1 | 0 | - |" in table


def test_start_failures_splits_by_path_length():
    """experiments/start_failures.py: a start's path length is the field's obstacle-free length to the
    target: along an open line it is the distance, east of wall B it is longer than the straight line
    (round the wall's end); starts from 20 m on count as far."""
    script = load_experiment("start_failures")
    target = [5.0, 5.0, TARGET_THETA]
    poses = [[15.0, 5.0, 0.0], [21.0, 9.0, PI], [5.0, 24.5, 0.0]]
    lengths = script.path_lengths(maps.load("paper"), poses, target)
    assert lengths[0] == pytest.approx(10.0, abs=0.1)
    assert lengths[1] > math.hypot(16.0, 4.0) + 2.0  # wall B from (19, 5) to (19, 14) lies across the line
    assert lengths[2] == pytest.approx(19.5, abs=0.1)
    split = script.by_path(np.append(lengths, 20.0))
    assert list(split) == ["path to the target >= 20 m", "shorter"]
    assert split["path to the target >= 20 m"].tolist() == [False, True, False, True]


def test_path_distance_field_by_hand():
    """On an open 5 x 5 grid of 1 m cells the field is the 8-connected (octile) distance to the goal cell;
    a wall makes the path around it longer; the lookup is the field at cell centres, bilinear between."""
    from jaxnav.env import EnvParams

    open_map = maps.from_grid(np.zeros((5, 5), bool), 1.0)
    field = maps.path_distance_field(open_map, (0.5, 0.5), clearance=0.0)
    rows, cols = np.mgrid[0:5, 0:5]
    octile = np.maximum(rows, cols) + (math.sqrt(2) - 1) * np.minimum(rows, cols)
    np.testing.assert_allclose(field, octile, rtol=1e-6)
    look = lambda f, m, xy: float(maps.path_distance_at(jnp.asarray(f), m, jnp.asarray(xy, jnp.float32)))  # noqa: E731
    assert look(field, open_map, (2.5, 0.5)) == pytest.approx(2.0)
    assert look(field, open_map, (3.0, 0.5)) == pytest.approx(2.5)  # halfway between the centres 2 and 3
    walled = np.zeros((5, 5), bool)
    walled[2, 0:4] = True  # a wall across row 2, open at the right-hand end
    wall_map = maps.from_grid(walled, 1.0)
    around = maps.path_distance_field(wall_map, (0.5, 0.5), clearance=0.1)
    # From the top-left cell straight down is 4 m; around the wall's open end (row 2, column 4) it is
    # 2 diagonal + 2 straight steps there and as many back: 2 (2 sqrt 2 + 2).
    assert around[4, 0] == pytest.approx(2 * (2 * math.sqrt(2) + 2), rel=1e-6)
    assert around[2, 0] == pytest.approx(10 * 1.0 + around[1, 0], rel=1e-6)  # leaving a wall cell costs 10x
    assert np.all(np.isfinite(around)) and around[0, 0] == 0.0
    assert EnvParams(map=wall_map).path_distance.shape == (0, 0)


def test_path_progress_term_reads_the_field():
    """PATH builds the field in jaxnav.make and pays metres gained along it; rewards without the term keep
    no field and read 0; a PATH reward without a field is refused."""
    env, params = jaxnav.make("paper", reward="PATH")
    assert params.path_distance.shape == params.map.shape
    pose = jnp.asarray([12.0, 12.0, -3 * PI / 4], jnp.float32)
    _, state = env.reset_to(pose, params)
    _, after, reward, *_, info = env.step_env(None, state, jnp.asarray([1.0, 0.0]), params)
    at = lambda xy: maps.path_distance_at(params.path_distance, params.map, xy)  # noqa: E731
    gained = float(at(pose[:2]) - at(after.pose[:2]))
    path = REWARD_COMPONENTS.index("path_progress")
    assert float(info["reward_components"][path]) == pytest.approx(gained, abs=1e-6) and gained > 0.09
    _, paper = jaxnav.make("paper", reward="RFAC")
    assert paper.path_distance.shape == (0, 0)
    with pytest.raises(ValueError, match="no path_distance field"):
        jaxnav.validate_params(paper.replace(reward_weights=jnp.asarray(reward_weights("PATH"))))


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


def test_step_cost_is_paid_every_step_and_only_under_pathstep():
    """PATHSTEP is PATH minus 1 on every step: standing still, driving, reaching and failing alike; the step
    term is 1 on every step and weighs nothing under PATH."""
    step = REWARD_COMPONENTS.index("step")
    cases = [((12.0, 12.0, -3 * PI / 4), (0.0, 0.0)), ((12.0, 12.0, -3 * PI / 4), (1.0, 0.3)),
             ((5.2, 4.8, TARGET_THETA + 0.1), (0.0, 0.0)), ((24.95, 12.0, 0.0), (1.0, 0.0))]
    rewards = {}
    for name in ("PATH", "PATHSTEP"):
        rewards[name] = []
        for pose, action in cases:
            _, _, r, term, _, info = _step(pose, action, reward=name, map_name="paper")
            assert float(info["reward_components"][step]) == 1.0
            rewards[name].append(float(r))
    np.testing.assert_allclose(np.subtract(rewards["PATHSTEP"], rewards["PATH"]), -1.0, atol=1e-3)
    assert rewards["PATHSTEP"][0] == pytest.approx(-1.0, abs=1e-6)  # standing still far away: the cost alone
    assert rewards["PATH"][2] == pytest.approx(2000.0, abs=1e-3) and rewards["PATH"][3] < -999


def test_experiment_builds_the_field_when_any_reward_or_the_observation_reads_it():
    """The shaped-path preset, a run set whose later reward is PATH, and --path-hint carry the field; others
    do not."""
    from jaxnav.experiment.config import parse_args
    from jaxnav.experiment.build import make_env

    for argv in (["--preset", "shaped-path"], ["--rewards", "POTENTIAL,PATH"],
                 ["--preset", "shaped-frame", "--path-hint"]):
        env, params = make_env(parse_args(argv))
        assert params.path_distance.shape == params.map.shape, argv
        assert env.path_hint == ("--path-hint" in argv)
    assert make_env(parse_args(["--preset", "shaped-frame"]))[1].path_distance.shape == (0, 0)
    assert make_env(parse_args(["--preset", "shaped-path"]))[0].target_frame


def test_approach_sorts_episodes_by_how_near_they_came_by_hand():
    """experiments/approach.py: reached, entered the 0.5 m box without reaching (ending there 2pi off the
    unwrapped target heading counted apart), within 2 m but not the box, never within 2 m (with the
    median closest approach, those that crashed and those that drove under 3 m counted apart); poses after
    an episode's end are ignored."""
    script = load_experiment("approach")
    target = np.array([5.0, 5.0, TARGET_THETA])
    def path(*poses):
        return np.array([list(p) for p in poses] + [[5.0, 5.0, 0.0]])  # the last pose lies past the end
    far = (9, 9, 0.0)
    out = {"poses": np.stack([path(far, (5.1, 5.0, 0)), path(far, (5.3, 5.4, TARGET_THETA - 2 * np.pi)),
                              path(far, (5.3, 5.4, 0.0)), path(far, (6.5, 5.0, 0)), path(far, (8.0, 5.0, 0)),
                              path((12, 5, 0), (10.0, 5.0, 0)), path((12, 5, 0), (10.0, 5.0, 0))]),
           "steps": np.array([1, 1, 1, 1, 1, 1, 0]),
           "ended": ["reached", "truncated", "truncated", "collision", "truncated", "off_map", "truncated"]}
    row = script.approach_row("p", out, target, tol_xy=0.5, tol_theta=0.25)
    assert (row["reached"], row["box"], row["near"], row["far"]) == (1, 2, 1, 3)
    # Stalled: truncated after 0 m; not the one that drove 4.1 m, nor the off-map crash after 2 m.
    assert (row["wrapped"], row["stalled"]) == (1, 1)
    assert sorted(row["far_closest"]) == pytest.approx([3.0, 5.0, 7.0])
    assert row["ended_early"] == 1  # the off-map crash; the truncated ones ran out of time
    assert "| p | 7 | 1 | 2 (1) | 1 | 3 (5.0) | 1 | 1 |" in script.markdown([row])
    # Through the box facing the heading wrapped, but ending outside it: in the box, not ended 2pi off.
    wrapped = TARGET_THETA - 2 * np.pi
    through = {"poses": path(far, (5.1, 5.1, wrapped), (6.0, 6.0, wrapped))[None], "steps": np.array([2]),
               "ended": ["truncated"]}
    row = script.approach_row("q", through, target, tol_xy=0.5, tol_theta=0.25)
    assert (row["box"], row["wrapped"]) == (1, 0)


def test_approach_judges_longer_episodes_at_the_budget_by_hand():
    """approach.py with episodes run past the budget: one that reached the pose at step 4 of a 3-step budget
    counts as truncated where it stood at step 3 (in the box here, not reached) and is listed as late with
    its 4 steps; one that ended within the budget keeps its outcome; the late column appears only when the
    episodes ran longer than the budget."""
    script = load_experiment("approach")
    target = np.array([5.0, 5.0, TARGET_THETA])
    far = (9, 9, 0.0)
    box = (5.2, 5.2, 0.0)
    poses = np.stack([[far, far, box, box, (5.0, 5.0, TARGET_THETA)], [far, (5.0, 5.0, TARGET_THETA)] + [far] * 3])
    out = {"poses": poses, "steps": np.array([4, 1]), "ended": ["reached", "reached"]}
    row = script.approach_row("p", out, target, tol_xy=0.5, tol_theta=0.25, budget=3)
    assert (row["reached"], row["box"], row["late"]) == (1, 1, [4])
    assert script.approach_row("p", out, target, tol_xy=0.5, tol_theta=0.25)["reached"] == 2
    assert script.markdown([row], budget=3, max_steps=10).splitlines()[2].endswith("| 1 (4) |")
    other = script.approach_row("q", {**out, "ended": ["truncated", "collision"]}, target, 0.5, 0.25, budget=3)
    assert script.together([row, other]) == 1 and script.together([other]) == 0
    assert script.paired(row, other) == ("p against the q: 1 against 0 of 2; 1 reached by the first alone, "
                                         "0 by the second alone (exact McNemar p = 1)")
    assert "after step" not in script.markdown([row], budget=3, max_steps=3)
    files = [Path("a/p.npz"), Path("b/p.npz"), Path("b/q.npz")]
    assert [script.label(f, files) for f in files] == ["a/p.npz", "b/p.npz", "q.npz"]


@pytest.mark.integration
def test_approach_main_on_a_committed_policy(capsys, tmp_path):
    """approach.py's command line on a committed policy file: one row per file and the controller's, whose
    four counts add up to the starts, and the same counts with longer episodes (and a figure) for the file
    and a copy, the copy paired with the first; a bad file is a one-line usage error."""
    from tests.shared_files import POLICIES

    script = load_experiment("approach")
    assert script.main([str(POLICIES / "RFAC-seed3.npz"), "--starts", "3"]) == 0
    rows = [line.split("|")[1:-1] for line in capsys.readouterr().out.splitlines()[2:4]]
    assert [r[0].strip() for r in rows] == ["RFAC-seed3.npz", "go-to-pose controller"]
    for r in rows:
        assert r[1].strip() == "3" and sum(int(c.split()[0]) for c in r[2:6]) == 3  # the four outcomes
    figure = tmp_path / "outcomes.png"
    shutil.copy(POLICIES / "RFAC-seed3.npz", tmp_path)
    assert script.main([str(POLICIES / "RFAC-seed3.npz"), str(tmp_path / "RFAC-seed3.npz"), "--starts", "3",
                        "--max-steps", "400", "--figure", str(figure)]) == 0
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = capsys.readouterr().out.splitlines()
    assert "reached after step 300, within 400" in lines[0]
    # Judged at the same budget.
    assert [line.split("|")[3] for line in lines[2:5]] == [rows[0][2], rows[0][2], rows[1][2]]
    assert lines[-1] == f"wrote {figure}"
    reached = rows[0][2].strip()
    assert lines[-2] == (f"{tmp_path.name}/RFAC-seed3.npz against the policies/RFAC-seed3.npz: {reached} against "
                         f"{reached} "
                         f"of 3; 0 reached by the first alone, 0 by the second alone (exact McNemar p = 1)")
    assert lines[-4].startswith(f"policies/RFAC-seed3.npz against the go-to-pose controller: {reached} against "
                                f"{rows[1][2].strip()} of 3; ")
    assert lines[-5].endswith("starts reached by at least one of the rows; "
                              f"{rows[0][2].strip()} by at least one of the policies")
    with pytest.raises(SystemExit):
        script.main([str(POLICIES / "README.md")])
    assert "README.md" in capsys.readouterr().err


@pytest.mark.integration
def test_loiter_vs_reach_scores_path_progress_too():
    """experiments/loiter_vs_reach.py gives its scripted episodes the path-distance field, so PATH is scored
    on its own term: from the paper start, where the line to the target is clear, the path progress of the
    controller's episode equals its straight-line progress (a params without the field would score 0)."""
    from jaxnav.controller import GoToPose

    script = load_experiment("loiter_vs_reach")
    comps, reason = script.components(GoToPose())
    total = dict(zip(jaxnav.REWARD_COMPONENTS, comps.sum(axis=0)))
    assert reason == "reached"
    assert total["path_progress"] == pytest.approx(total["progress"], abs=0.1) and total["progress"] > 13


def test_start_split_tells_the_paper_start_from_random_starts_by_the_return(tmp_path):
    """experiments/start_split.py: under POTENTIAL an episode's return is fixed by its start and end, so of
    three simulated episodes (the controller from the paper start, reaching the target; it from a random
    start, truncated; a collision from another) only the first is counted as from the paper start; the
    paper's rewards, whose terms depend on the whole path, are refused."""
    from jaxnav.controller import GoToPose
    from jaxnav.experiment.config import PRESETS, ExperimentConfig

    script = load_experiment("start_split")
    cfg = ExperimentConfig(**dict(PRESETS["shaped-frame"], seeds=(0,), out=str(tmp_path)))
    env, params = jaxnav.make("paper", reward=STUDY_REWARDS["POTENTIAL"], target_frame=True, min_linear_velocity=0.0)
    controller = GoToPose(min_linear_velocity=0.0, target_frame=True)

    step = jax.jit(env.step_env)

    def episode(start, steps, act=jax.jit(controller.act)):
        p = params.replace(start=jnp.asarray(start, jnp.float32))
        obs, state = env.reset_to(p.start, p)
        total, reason = 0.0, "truncated"
        for _ in range(steps):
            obs, state, reward, terminated, truncated, info = step(None, state, act(obs), p)
            total += float(reward)
            if terminated:
                reason = jaxnav.DONE_REASONS[int(info["done_reason"])]
                break
        return total, reason, np.asarray(state.pose)

    runs = [episode(params.start, 300), episode([20.0, 8.0, 0.5], 40), episode([12.0, 17.0, PI / 2], 40,
                                                                             lambda obs: jnp.array([1.0, 0.0]))]
    assert [r[1] for r in runs] == ["reached", "truncated", "collision"]
    header = ("reward,seed,episode,return,steps,ended,final_x,final_y,final_theta,critic_loss,actor_loss,alpha_loss,"
              "alpha")
    lines = [header] + [f"POTENTIAL,0,{i + 1},{ret:.4f},1,{ended},{x:.6f},{y:.6f},{t:.6f},nan,nan,nan,1"
                        for i, (ret, ended, (x, y, t)) in enumerate(runs)]
    (tmp_path / "metrics.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "config.json").write_text(cfg.to_json())
    rows = script.split(tmp_path, window=2)
    assert [(r["episodes"], r["paper"], r["random"]) for r in rows] == [((1, 2), (1, 1), (1, 0)),
                                                                        ((3, 3), (0, 0), (1, 0))]
    assert "| POTENTIAL/seed0 | 1-2 | 1/1 | 0/1 (0-79 %) |" in script.markdown(rows)
    with pytest.raises(ValueError, match="RFAC weighs avoid"):
        script.check_reward("RFAC")
