"""The task's minimum-time value function (jaxnav.time_to_go): hand-computed times on the empty map, parity with
a float64 NumPy value iteration on the paper map, failing poses, refusals by name; and the time-to-go planner
(jaxnav.planner, method="time-to-go") that drives the env by it."""

from __future__ import annotations

import math

import numpy as np
import pytest

import jaxnav
from jaxnav import JaxnavError, maps, robot
from jaxnav.planner import make_planner
from jaxnav.time_to_go import UNREACHABLE, lattice_actions, time_to_go
from tests.numpy_reference import time_to_go_reference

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
