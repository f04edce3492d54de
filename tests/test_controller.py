"""The go-to-pose controller (jaxnav.controller): its actions on any observation layout, along the path hint,
on a forward-only robot, and its episodes from the paper start and from behind a wall."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import maps
from jaxnav.controller import GoToPose
from jaxnav.robot import linear_command, linear_velocity
from jaxnav.rollout import controller_policy, make_episode, sample_start_poses
from jaxnav.experiment import table8
from tests import jitted

PI = math.pi


# One batch of starts for the outcome tests: the paper start, two behind wall A (the direct line blocked), and
# random ones, so the paper robot's episodes compile and run once for all of them.
WALL_STARTS = [[15.0, 21.0, -PI / 2], [3.0, 13.0, -PI / 2]]


def _controller_outcomes(starts, min_linear_velocity=-1.0, controller=None):
    """The controller's 300-step episodes on the paper task from ``starts`` (told the robot's lowest speed
    unless another controller is given), as host arrays."""
    env, params = jitted.made("paper", min_linear_velocity=min_linear_velocity)
    controller = controller or GoToPose(min_linear_velocity=min_linear_velocity)
    episode = make_episode(env, controller_policy(controller), 300, record=False)
    out = jax.jit(jax.vmap(episode, in_axes=(None, None, 0)))(None, params, jnp.asarray(starts, jnp.float32))
    return jax.device_get(out)


@pytest.fixture(scope="module")
def starts():
    """The paper start, the two behind wall A and 19 random starts."""
    return np.concatenate([[[15.0, 15.0, PI / 2]], WALL_STARTS,
                           sample_start_poses(maps.load("paper"), 19, seed=0, avoid=(5.0, 5.0))])


@pytest.fixture(scope="module")
def paper_outcomes(starts):
    """The controller's outcomes on the paper robot from ``starts``."""
    return _controller_outcomes(starts)


@functools.lru_cache(maxsize=None)
def _batch_act(controller: GoToPose):
    """``jax.jit(jax.vmap(controller.act))``, one per controller."""
    return jax.jit(jax.vmap(controller.act))


LAYOUTS = [{"target_frame": True}, {"path_hint": True}, {"target_frame": True, "path_hint": True}]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_controller_reads_the_paper_parts_of_a_longer_observation(layout):
    """Told the layout (``GoToPose.for_env``), the controller acts on a target-frame or path-hint observation
    as on the paper's."""
    paper_env, params = jitted.made("paper", random_start_prob=1.0)
    env, hinted = jitted.made("paper", random_start_prob=1.0, **layout)
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    obs, _ = jitted.batch_reset(env)(keys, hinted)
    paper_obs, _ = jitted.batch_reset(paper_env)(keys, params)
    np.testing.assert_array_equal(_batch_act(GoToPose.for_env(env, hinted))(obs), _batch_act(GoToPose())(paper_obs))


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


def test_controller_drives_a_forward_only_robot_alike(starts, paper_outcomes):
    """Told the robot's lowest speed, the controller sends the commands that give its planned velocities,
    so on a forward-only robot (command -1 stops it) it reaches the same outcomes, here from 22 starts."""
    v = jnp.asarray([0.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(linear_velocity(linear_command(v, 0.0), 0.0), v, atol=1e-7)
    np.testing.assert_array_equal(linear_command(v, -1.0), v)
    paper, forward = paper_outcomes, _controller_outcomes(starts, min_linear_velocity=0.0)
    np.testing.assert_array_equal(forward["done_reason"], paper["done_reason"])
    np.testing.assert_allclose(forward["final_pose"], paper["final_pose"], atol=1e-3)
    # Not told, it would send its planned stop (v = 0) as a command, which drives the robot at 0.5 m/s.
    out = _controller_outcomes(starts, min_linear_velocity=0.0, controller=GoToPose())
    assert not np.allclose(out["final_pose"], paper["final_pose"], atol=1e-3)


def test_controller_reaches_the_target_from_the_paper_start(paper_outcomes):
    """Turn, drive, turn: the go-to-pose controller ends on the Table 4 target condition from (15, 15, pi/2)."""
    out = paper_outcomes
    assert jaxnav.DONE_REASONS[int(out["done_reason"][0])] == "reached"
    assert table8.within_tolerance(table8.PAPER_TARGET, out["final_pose"][0])


def test_controller_avoids_a_wall_between_start_and_target(starts, paper_outcomes):
    """From behind wall A the direct line to the target is blocked; the controller goes around it."""
    np.testing.assert_array_equal(starts[1:3], WALL_STARTS)
    assert [jaxnav.DONE_REASONS[int(r)] for r in paper_outcomes["done_reason"][1:3]] == ["reached", "reached"]


def test_controller_is_pure_and_bounded():
    """act(obs) jits and vmaps, and its actions lie in [-1, 1]^2."""
    env, params = jitted.made("paper", random_start_prob=1.0)
    obs, _ = jitted.batch_reset(env)(jax.random.split(jax.random.PRNGKey(2), 64), params)
    actions = np.asarray(_batch_act(GoToPose())(obs))
    assert actions.shape == (64, 2) and np.abs(actions).max() <= 1.0
    np.testing.assert_array_equal(actions[3], np.asarray(GoToPose().act(obs[3])))
