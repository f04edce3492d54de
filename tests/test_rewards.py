"""The reward terms (jaxnav.rewards) through the env's step: shaping and potential terms by hand, the failure
term and the bonus, the reward table's rows, path progress along the field and the step cost."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import maps
from jaxnav.rewards import REWARD_COMPONENTS, REWARD_TABLE, reward_weights
from tests import jitted
from tests.jitted import step_from

PI = math.pi
TARGET_THETA = 3 * PI / 2
SHAPING = slice(6, 9)  # progress, heading_progress, failure


def test_shaping_terms_by_hand():
    """Driving 0.1 m straight at the target gains 0.1 m; within 2 m, turning 0.1 rad towards 3pi/2 gains
    0.1 rad x (1 - D_ct / 2 m); beyond 2 m the heading is not shaped."""
    _, _, r, term, _, info = step_from((8.0, 5.0, PI), (1.0, 0.0))
    np.testing.assert_allclose(info["reward_components"][SHAPING], [0.1, 0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(r, 10 * 0.1, atol=1e-4)
    assert not term
    _, _, _, _, _, info = step_from((8.0, 5.0, PI), (0.0, 1.0))
    np.testing.assert_allclose(info["reward_components"][SHAPING], [0.0, 0.0, 0.0], atol=1e-6)
    _, _, r, _, _, info = step_from((5.5, 5.0, PI), (0.0, 1.0))
    np.testing.assert_allclose(info["reward_components"][SHAPING], [0.0, 0.075, 0.0], atol=1e-5)
    np.testing.assert_allclose(r, 10 * 0.075, atol=1e-4)
    # Away from the target heading (unwrapped, as Table 4 compares): a loss.
    _, _, _, _, _, info = step_from((5.5, 5.0, PI), (0.0, -1.0))
    np.testing.assert_allclose(info["reward_components"][7], -0.075, atol=1e-5)
    # Driving into the 2 m circle with the wrong heading costs its potential: from 2.05 m to 1.95 m.
    _, _, _, _, _, info = step_from((7.05, 5.0, PI), (1.0, 0.0))
    np.testing.assert_allclose(info["reward_components"][7], -(TARGET_THETA - PI) * 0.05 / 2.0, atol=1e-5)


APPROACH = 9  # approach_heading


def test_approach_heading_by_hand():
    """The never-negative heading potential closeness x (4pi - |dtheta|): entering the 2 m circle gains at
    any heading, turning towards 3pi/2 gains 0.1 rad x closeness, turning away loses it."""
    assert jaxnav.REWARD_COMPONENTS[APPROACH] == "approach_heading"
    _, _, _, _, _, info = step_from((7.05, 5.0, PI), (1.0, 0.0), reward="HOMING")
    np.testing.assert_allclose(info["reward_components"][APPROACH], (4 * PI - (TARGET_THETA - PI)) * 0.05 / 2.0,
                               atol=1e-5)
    _, _, r_turn, _, _, info = step_from((5.5, 5.0, PI), (0.0, 1.0), reward="HOMING")
    np.testing.assert_allclose(info["reward_components"][APPROACH], 0.075, atol=1e-5)
    _, _, r_away, _, _, info = step_from((5.5, 5.0, PI), (0.0, -1.0), reward="HOMING")
    np.testing.assert_allclose(info["reward_components"][APPROACH], -0.075, atol=1e-5)
    np.testing.assert_allclose(r_turn - r_away, 30 * 0.15, atol=1e-3)  # spin costs the same either way
    _, _, r, _, _, info = step_from((8.0, 5.0, PI), (0.0, 1.0), reward="POTENTIAL")
    np.testing.assert_allclose(info["reward_components"][APPROACH], 0.0, atol=1e-6)  # beyond 2 m: unshaped
    np.testing.assert_allclose(r, 0.0, atol=1e-4)


def test_failure_term_and_bonus():
    """Leaving the map costs the failure weight; reaching the target pays the bonus and no failure."""
    _, _, r, term, _, info = step_from((24.95, 12.0, 0.0), (1.0, 0.0))
    assert term and jaxnav.DONE_REASONS[int(info["done_reason"])] == "off_map"
    assert info["reward_components"][8] == 1.0
    np.testing.assert_allclose(r, 10 * float(info["reward_components"][6]) - 100, atol=1e-4)
    _, _, r, term, _, info = step_from((5.2, 4.8, TARGET_THETA + 0.1), (0.0, 0.0))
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
    env, params = jitted.made("empty", "SHAPED")
    start = np.array([5.8, 5.3, 0.3])
    _, state = jitted.reset_to(env)(jnp.asarray(start, jnp.float32), params)
    total = np.zeros(3)
    # Out along an arc, turn around, back along it, turn back, all within 2 m of the target.
    plan = [(1.0, 0.3)] * 5 + [(0.0, 1.0)] * 31 + [(1.0, -0.3)] * 5 + [(0.0, -1.0)] * 31
    for action in plan:
        _, state, _, term, _, info = jitted.step_env(env)(None, state, jnp.asarray(action, jnp.float32), params)
        assert not term
        total += np.asarray(np.asarray(info["reward_components"])[[6, 7, APPROACH]], np.float64)
    back = np.asarray(state.pose, np.float64)
    assert np.abs(back - start).max() < 0.1
    np.testing.assert_allclose(total, _potentials(back) - _potentials(start), atol=1e-4)  # telescoping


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


def test_path_progress_term_reads_the_field():
    """PATH builds the field in jaxnav.make and pays metres gained along it; rewards without the term keep
    no field and read 0; a PATH reward without a field is refused."""
    env, params = jaxnav.make("paper", reward="PATH")
    assert params.path_distance.shape == params.map.shape
    pose = jnp.asarray([12.0, 12.0, -3 * PI / 4], jnp.float32)
    _, state = jitted.reset_to(env)(pose, params)
    _, after, reward, *_, info = jitted.step_env(env)(None, state, jnp.asarray([1.0, 0.0]), params)
    at = lambda xy: maps.path_distance_at(params.path_distance, params.map, xy)  # noqa: E731
    gained = float(at(pose[:2]) - at(after.pose[:2]))
    path = REWARD_COMPONENTS.index("path_progress")
    assert float(info["reward_components"][path]) == pytest.approx(gained, abs=1e-6) and gained > 0.09
    _, paper = jaxnav.make("paper", reward="RFAC")
    assert paper.path_distance.shape == (0, 0)
    with pytest.raises(ValueError, match="no path_distance field"):
        jaxnav.validate_params(paper.replace(reward_weights=jnp.asarray(reward_weights("PATH"))))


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
            _, _, r, term, _, info = step_from(pose, action, reward=name, map_name="paper")
            assert float(info["reward_components"][step]) == 1.0
            rewards[name].append(float(r))
    np.testing.assert_allclose(np.subtract(rewards["PATHSTEP"], rewards["PATH"]), -1.0, atol=1e-3)
    assert rewards["PATHSTEP"][0] == pytest.approx(-1.0, abs=1e-6)  # standing still far away: the cost alone
    assert rewards["PATH"][2] == pytest.approx(2000.0, abs=1e-3) and rewards["PATH"][3] < -999
