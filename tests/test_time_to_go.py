"""The task's minimum-time value function (jaxnav.time_to_go): hand-computed times on the empty map, parity with
a float64 NumPy value iteration on the paper map, failing poses, refusals by name; and the time-to-go planner
(jaxnav.planner, method="time-to-go") that drives the env by it."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import JaxnavError, maps, robot
from jaxnav.planner import make_planner
from jaxnav.time_to_go import UNREACHABLE, lattice_actions, time_to_go
from jaxnav.rewards import REWARD_COMPONENTS
from tests import jitted
from tests.numpy_reference import time_to_go_reference

REWARD_INDEX = {name: i for i, name in enumerate(REWARD_COMPONENTS)}

# Facing the target heading 3pi/2 (the grid's nearest heading centre) 3.75 m straight above the target box's
# centre line: the box is entered once y < 5.5, so at 1 m/s and dt 0.1 the fewest steps are 38.
ABOVE = (5.25, 9.25, -2 * math.pi + 110.5 * (4 * math.pi / 126))


@pytest.fixture(scope="module")
def empty():
    """A 12 m empty map with a forward-only robot, and its value function on 0.5 m cells."""
    env, params = jaxnav.make(maps.empty_map(12.0), min_linear_velocity=0.0, start=(10.0, 10.0, 0.0))
    return env, params, time_to_go(env, params, cell=0.5)


def test_times_on_the_empty_map_match_the_hand_computed_ones(empty):
    env, params, ttg = empty
    assert ttg.converged and ttg.values.shape == (24, 24, 126)
    assert float(ttg.at(params.target)) == pytest.approx(1.0)  # on the target: one step of standing still
    above = float(ttg.at(np.asarray(ABOVE)))
    assert 38 - 1 <= above <= 38 * 1.1  # interpolating the heading's neighbours over-estimates a little
    # Turning in place from the target's heading one turn lower: 2pi - 0.25 - 0.025 rad at 1 rad/s -> 61 steps.
    wound = float(ttg.at(np.array([5.25, 5.25, ABOVE[2] - 2 * math.pi])))
    assert 61 - 2 <= wound <= 61 + 2
    # Farther is slower: a start 8.5 m away takes at least 85 steps at 1 m/s.
    assert 85 < float(ttg.at(np.array([11.0, 11.0, 0.0]))) < UNREACHABLE


def test_the_time_to_go_planner_drives_the_fewest_steps_on_the_empty_map(empty):
    env, params, _ = empty
    planner = make_planner(env, params, method="time-to-go", cell=0.5)
    out = planner.episode(np.asarray(ABOVE, np.float32))
    assert out["ended"] == "reached" and out["steps"] == 38  # straight down at full speed
    np.testing.assert_allclose(out["actions"][:, 0], 1.0)
    assert planner.traces == {"episode": 1}


def test_values_match_a_numpy_value_iteration_on_the_paper_map():
    env, params = jaxnav.make("paper", min_linear_velocity=0.0)
    options = {"cell": 1.0, "heading_cell": 4 * math.pi / 32, "speeds": 3, "turn_rates": 3, "hold": 3}
    ttg = time_to_go(env, params, **options, max_sweeps=12)
    commands = np.asarray(lattice_actions(3, 3))
    lattice = [(float(robot.linear_velocity(c[0], 0.0)), float(c[1])) for c in commands]
    boxes = np.asarray(params.map.boxes, np.float64)
    reference = time_to_go_reference(boxes, 25.0, np.asarray(params.target, np.float64), 0.5, 0.25, 0.5,
                                     2 * math.pi, 0.1, (25, 25, 32), lattice, 3, 12)
    assert ttg.sweeps == 12 and not ttg.converged
    np.testing.assert_allclose(np.asarray(ttg.values), reference, rtol=1e-4, atol=1e-3)
    assert (reference < UNREACHABLE).any() and (reference == UNREACHABLE).any()


def test_poses_inside_an_obstacle_are_unreachable():
    env, params = jaxnav.make("paper", min_linear_velocity=0.0)
    ttg = time_to_go(env, params, cell=1.0, heading_cell=0.5)
    inside_a_box = np.array([11.0, 3.0, 0.0])  # the box [10, 2, 12, 4]
    assert float(ttg.at(inside_a_box)) == UNREACHABLE
    assert float(ttg.at(params.start)) < 300  # the paper start is reachable within an episode


@pytest.mark.parametrize("options, message", [
    ({"cell": 0}, "cell must be a finite number > 0"),
    ({"heading_cell": float("nan")}, "heading_cell must be a finite number > 0"),
    ({"speeds": 1}, "speeds"),
    ({"hold": 0}, "hold"),
    ({"sweeps": 3}, "unknown time-to-go option 'sweeps'"),
])
def test_bad_options_are_refused_by_name(empty, options, message):
    env, params, _ = empty
    with pytest.raises(JaxnavError, match=message):
        time_to_go(env, params, **options)


def test_the_planner_refuses_options_of_the_other_method(empty):
    env, params, _ = empty
    with pytest.raises(JaxnavError, match="method must be one of 'mppi', 'time-to-go'"):
        make_planner(env, params, method="dp")
    with pytest.raises(JaxnavError, match="method='time-to-go'.*unknown option 'samples'"):
        make_planner(env, params, method="time-to-go", samples=8)
    with pytest.raises(JaxnavError, match="unknown option 'cell'"):
        make_planner(env, params, cell=0.5)


def test_demonstrations_replay_to_the_planners_own_episodes(empty):
    """``Planner.demonstrations`` gives the commands of the planner's episodes; ``rollout.replay`` of them
    follows the same path with the same rewards, the transitions chained (next_obs is the next obs) and
    valid exactly for the episode's steps; under another reward the path is the same and the rewards that
    reward's."""
    import jax

    from jaxnav.rollout import replay

    env, params, _ = empty
    planner = make_planner(env, params, method="time-to-go", cell=0.5)
    starts = np.asarray([ABOVE, (10.0, 10.0, 0.0)], np.float32)
    demo = planner.demonstrations(starts)
    assert demo["commands"].shape == (2, int(params.max_steps), 2) and demo["ended"] == ["reached", "reached"]
    own = planner.episode(starts[1])
    assert demo["steps"][1] == own["steps"] and planner.traces["commands"] == 1
    out = jax.device_get(replay(env, params, starts[1], demo["commands"][1]))
    steps = own["steps"]
    assert out["valid"].sum() == steps and out["valid"][:steps].all()
    np.testing.assert_allclose(out["reward"][:steps], own["rewards"], rtol=1e-6)
    np.testing.assert_array_equal(out["next_obs"][:steps - 1], out["obs"][1:steps])
    assert out["terminal"][steps - 1] == 1.0 and out["terminal"][:steps - 1].sum() == 0
    other = params.replace(reward_weights=jaxnav.rewards.reward_weights("RFWSR"))
    replayed = jax.device_get(replay(env, other, starts[1], demo["commands"][1]))
    np.testing.assert_array_equal(replayed["obs"], out["obs"])
    assert not np.allclose(replayed["reward"][:steps], out["reward"][:steps])
    assert planner.demonstrations(starts[::-1])["steps"].tolist() == demo["steps"][::-1].tolist()
    assert planner.traces["commands"] == 1  # the same start count: no new trace


# -- The time-to-go as a reward potential (time_progress, the PATHTIME reward; docs/SPEC.md section 9) --------

TIME_ONLY = {"time_progress": 1.0}


@pytest.fixture(scope="module")
def timed():
    """A 12 m empty map with a forward-only robot whose reward is the time_progress term alone: ``make`` solves
    the values at the default grid."""
    return jaxnav.make(maps.empty_map(12.0), reward=TIME_ONLY, min_linear_velocity=0.0, start=(10.0, 10.0, 0.0))


def test_make_solves_the_values_the_planner_solves_and_the_step_reads_them_at_grid_points(timed):
    from jaxnav import min_time
    from jaxnav.rewards import TIME_CAP

    env, params = timed
    held = params.time_to_go
    traces = min_time._build._cache_size()
    ttg = time_to_go(env, params)  # the public solve of the same configuration: not traced again
    assert min_time._build._cache_size() == traces
    np.testing.assert_array_equal(np.asarray(held.values), np.asarray(ttg.values))
    np.testing.assert_array_equal(np.asarray(held.low), np.asarray(ttg.low))
    values = np.asarray(ttg.values)
    term = REWARD_INDEX["time_progress"]
    for cell in [(30, 30, 40), (20, 11, 90), (40, 41, 100), (9, 9, 110)]:
        pose = np.asarray(ttg.low) + np.asarray(cell) * np.asarray(ttg.cell)
        assert float(held.at(pose)) == pytest.approx(float(values[cell]), rel=1e-5)
        # One step standing still at a grid point: the term is the potential's change, -min(T, cap) after
        # minus before (the heading's and position's change is nil, so nearly 0; exactly the values read).
        _, state = jitted.reset_to(env)(jnp.asarray(pose, jnp.float32), params)
        _, after, _, _, _, info = jitted.step_env(env)(None, state, jnp.asarray([-1.0, 0.0]), params)
        before_v, after_v = (min(float(held.at(p)), TIME_CAP) for p in (pose, np.asarray(after.pose)))
        assert float(info["reward_components"][term]) == pytest.approx(before_v - after_v, abs=1e-3)


def test_time_progress_pays_the_steps_gained_and_cancels_on_a_closed_path(timed):
    """Potential-based: driving towards the target pose gains about one step per step; out and back to where
    it began sums to the potential's change between the two ends, about 0."""
    env, params = timed
    term = REWARD_INDEX["time_progress"]
    start = np.array([8.0, 5.25, math.pi])  # west-facing, 2.75 m east of the target: drive straight on, then turn
    _, state = jitted.reset_to(env)(jnp.asarray(start, jnp.float32), params)
    gained = []
    for _ in range(10):
        _, state, _, term_, _, info = jitted.step_env(env)(None, state, jnp.asarray([1.0, 0.0]), params)
        gained.append(float(info["reward_components"][term]))
    assert 0.8 < np.mean(gained) <= 1.2  # about one step of the task's time per step on the way
    total, start = 0.0, np.array([8.0, 5.25, 0.5])
    _, state = jitted.reset_to(env)(jnp.asarray(start, jnp.float32), params)
    plan = [(1.0, 0.3)] * 8 + [(-1.0, 1.0)] * 31 + [(1.0, -0.3)] * 8 + [(-1.0, -1.0)] * 31
    for action in plan:
        _, state, _, term_, _, info = jitted.step_env(env)(None, state, jnp.asarray(action, jnp.float32), params)
        assert not term_
        total += float(info["reward_components"][term])
    back = np.asarray(state.pose, np.float64)
    assert np.abs(back - start).max() < 0.15
    held = params.time_to_go
    np.testing.assert_allclose(total, float(held.at(start)) - float(held.at(back)), atol=1e-3)  # telescoping
    assert abs(total) < 2.0


def test_the_values_are_re_derived_bit_for_bit_and_left_out_of_policy_files(timed, tmp_path):
    """A second solve of the same task gives the same bits (what a resumed or extended run relies on);
    a policy file keeps what the policy sees, not the training-time values."""
    from jaxnav.env import with_time_to_go, without_time_to_go
    from jaxnav.policy import load_policy, save_policy
    from jaxnav.sac.networks import Actor

    env, params = timed
    again = with_time_to_go(env, without_time_to_go(params))
    np.testing.assert_array_equal(np.asarray(again.time_to_go.values), np.asarray(params.time_to_go.values))
    actor = Actor(action_size=2, hidden=(4, 4))
    actor_params = actor.init(jax.random.PRNGKey(0), jnp.zeros((env.observation_size,)))
    path = save_policy(tmp_path / "p.npz", env, params, actor_params, (4, 4))
    with np.load(path) as arrays:
        assert not [k for k in arrays.files if "time_to_go" in k]
    loaded = load_policy(path)
    assert loaded.params.time_to_go.values.size == 0
    ep = loaded.episode(np.array([8.0, 8.0, 0.0]))  # its reward's time_progress term then reads 0
    assert ep["steps"] >= 1


@pytest.mark.integration
def test_a_resumed_pathtime_run_is_bit_identical(timed, tmp_path):
    """Train a tiny PATHTIME run straight through, and again stopped after two chunks and resumed from disk by a
    trainer whose values were solved anew: every field of the final state equal, bit for bit."""
    from jaxnav.env import with_time_to_go, without_time_to_go
    from jaxnav.experiment.runs import build_runs
    from jaxnav.sac.driver import fit, load_state
    from jaxnav.sac.train import SACConfig, Trainer

    config = SACConfig(episodes=3, max_episode_steps=20, hidden=(16, 16), batch_size=8, chunk_steps=10)
    env, params = jaxnav.make(maps.empty_map(12.0), reward="PATHTIME", min_linear_velocity=0.0,
                              start=(10.0, 10.0, 0.0), max_steps=20)

    def trainer(p):
        batched, keys, _ = build_runs(p, ("PATHTIME",), (0,))
        return Trainer(config, env, batched), keys

    first, keys = trainer(params)
    straight = fit(first, first.init(keys), progress=False).states
    path = tmp_path / "ckpt.npz"
    fit(first, first.init(keys), progress=False, checkpoint_path=path, max_chunks=2)
    second, keys = trainer(with_time_to_go(env, without_time_to_go(params)))
    states, meta = load_state(second, keys, path)
    resumed = fit(second, states, progress=False, chunks_done=meta["chunks"]).states
    for x, y in zip(jax.tree_util.tree_leaves(straight), jax.tree_util.tree_leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
