"""Observation terms and reward functions (paper Eq. 3-13, Tables 1-2; docs/SPEC.md sections 3-4).

A reward is a weight vector over named terms. Every term is a function of one step's ``StepTerms``
(the quantities before and after the step), listed once in ``REWARD_TERMS``; a new term is one entry
there. A reward variant is one row of ``REWARDS`` naming its non-zero weights.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.errors import JaxnavError, did_you_mean


@struct.dataclass
class ObsTerms:
    """The Eq. 3-7 terms of the observation for one pose."""

    ex: jax.Array  # Eq. 3: cx - tx
    ey: jax.Array  # Eq. 4: cy - ty
    etheta: jax.Array  # Table 1 (or the wrapped option)
    d_ct: jax.Array  # Eq. 5: |c_xy - t_xy|
    d_ti: jax.Array  # Eq. 6: |t_xy - i_xy|, i = the episode's initial position
    d_t: jax.Array  # Eq. 7: D_ti - D_ct

    def vector(self) -> jax.Array:
        """The observation tail [Ex, Ey, Etheta, D_T]."""
        return jnp.stack([self.ex, self.ey, self.etheta, self.d_t])


def observation_terms(pose, start, target, theta_error: Callable) -> ObsTerms:
    """Eq. 3-7 at ``pose`` for an episode that began at ``start``."""
    ex, ey = pose[0] - target[0], pose[1] - target[1]  # Eq. 3, 4
    d_ct = jnp.hypot(ex, ey)  # Eq. 5
    d_ti = jnp.hypot(target[0] - start[0], target[1] - start[1])  # Eq. 6
    return ObsTerms(ex=ex, ey=ey, etheta=theta_error(pose[2], target[2]), d_ct=d_ct, d_ti=d_ti, d_t=d_ti - d_ct)


@struct.dataclass
class StepTerms:
    """Everything a reward term may read about one step: before and after, action, outcome."""

    before: ObsTerms
    after: ObsTerms  # the post-step state, which the paper's terms are computed on (Eq. 9-13)
    heading_before: jax.Array  # |theta - ttheta| unwrapped, the difference Table 4's target test uses
    heading_after: jax.Array
    shaping_radius: jax.Array  # the heading potential grows from 0 at this distance to full at the target
    min_range: jax.Array  # R: minimum lidar reading after the step
    v: jax.Array  # applied linear velocity
    omega: jax.Array  # applied angular velocity
    reached: jax.Array  # the step reached the target pose (Table 4, first row)
    failed: jax.Array  # the step ended the episode otherwise: collision, theta limit or off the map
    angle_radius: jax.Array  # Eq. 13: AC is paid within this distance of the target
    path_before: jax.Array  # obstacle-free path distance to the target (0 where the params hold no field)
    path_after: jax.Array
    time_before: jax.Array  # the task's minimum steps to the target pose (0 where the params hold no values)
    time_after: jax.Array


def _closeness(obs: ObsTerms, radius):
    # 1 at the target, falling linearly to 0 at ``radius`` and beyond: the weight of both heading potentials.
    return jnp.clip(1.0 - obs.d_ct / radius, 0.0, 1.0)


def _heading_potential(obs: ObsTerms, heading_error, radius):
    # -|dtheta| weighted by closeness: zero beyond ``radius``, so far from the target only the distance
    # shapes the route (the robot must face the bearing to drive), and fully at the target.
    return -heading_error * _closeness(obs, radius)


# No unwrapped difference inside the theta limits (-2pi, 2pi) of Table 4 exceeds 2pi + |ttheta| <= 4pi.
HEADING_SPAN = 4 * np.pi


def _approach_potential(obs: ObsTerms, heading_error, radius):
    # closeness x (4pi - |dtheta|): never negative, so driving towards the target gains at any heading
    # (the negative potential above charges for it, and a screen parked at the 2 m edge), and turning
    # towards the target heading gains more the closer the robot is.
    return (HEADING_SPAN - heading_error) * _closeness(obs, radius)


def _angle_correction(t: StepTerms):
    # Eq. 13. Negative wherever Table 1 gives |Etheta| > pi; kept as the paper writes it.
    return jnp.where(t.after.d_ct < t.angle_radius, jnp.pi - jnp.abs(t.after.etheta), 0.0)


# Steps: the time-to-go potential counts at most this. Beside obstacles the solved values blend with the solver's
# UNREACHABLE (1e4), and a pose that cannot reach the target has it; capped, one step's time_progress stays
# within +-TIME_CAP, while no cell of the paper's task that can reach the target needs more than 355 steps.
TIME_CAP = 500.0


def _time_potential(steps):
    # Phi_t = -min(T, TIME_CAP): minus the steps the task needs from here, capped (above).
    return -jnp.minimum(steps, TIME_CAP)


# The terms, in the order of a weight vector. The first six are the paper's (Eq. 9-13); the others are
# shaping terms beyond the paper (docs/SPEC.md section 9): differences of a potential
# (Ng, Harada and Russell 1999), so any path that returns to where it began earns nothing from them.
REWARD_TERMS: dict[str, Callable[[StepTerms], jax.Array]] = {
    "avoid": lambda t: t.min_range ** 2,  # R^2
    "straight": lambda t: t.v ** 2,  # v^2
    "spin": lambda t: t.omega ** 2,  # omega^2
    "distance": lambda t: t.after.d_t,  # D_T, Eq. 7
    "accomplish": lambda t: t.reached.astype(jnp.float32),  # P
    "angle": _angle_correction,  # AC, Eq. 13
    "progress": lambda t: t.before.d_ct - t.after.d_ct,  # metres gained towards the target position
    "heading_progress": lambda t: _heading_potential(t.after, t.heading_after, t.shaping_radius)
    - _heading_potential(t.before, t.heading_before, t.shaping_radius),  # radians gained towards the target heading
    "failure": lambda t: t.failed.astype(jnp.float32),  # 1 on a collision, theta-limit or off-map ending
    "approach_heading": lambda t: _approach_potential(t.after, t.heading_after, t.shaping_radius)
    - _approach_potential(t.before, t.heading_before, t.shaping_radius),  # gain of the never-negative heading potential
    "path_progress": lambda t: t.path_before - t.path_after,  # metres gained along the obstacle-free path
    "step": lambda t: jnp.ones_like(t.v),  # 1 on every step: with a negative weight, the cost of time
    "time_progress": lambda t: _time_potential(t.time_after) - _time_potential(t.time_before),  # steps gained
}
REWARD_COMPONENTS = tuple(REWARD_TERMS)

# Table 2 / Eq. 9-12, and the remedy's: each variant names its non-zero weights.
REWARD_TABLE: dict[str, dict[str, float]] = {
    "RFAC": {"avoid": 0.01, "straight": 1, "spin": -1, "distance": 1, "accomplish": 2000, "angle": 1},  # Eq. 9
    "RFWAC": {"avoid": 0.01, "straight": 1, "spin": -1, "distance": 1, "accomplish": 2000},  # Eq. 10
    "RFWSR": {"avoid": 0.01, "straight": 1, "spin": -1, "distance": 1, "angle": 1},  # Eq. 11
    "RFWSRAC": {"avoid": 0.01, "straight": 1, "spin": -1, "distance": 1},  # Eq. 12
    # The remedy's reward (not the paper's; docs/SPEC.md section 9): metres gained along the obstacle-free
    # path, the gain of a never-negative heading potential within 2 m of the target, the paper's bonus on
    # the target pose and a failure cost. The rewards screened on the way to it are jaxnav.experiment.study's.
    "PATH": {"path_progress": 100, "approach_heading": 30, "accomplish": 2000, "failure": -1000},
    # PATH with the task's minimum time to the target pose as a potential (docs/SPEC.md section 9): 10 per step
    # gained, what a step at 1 m/s gains along the path, so choosing the winding at the start is paid at once.
    "PATHTIME": {"path_progress": 100, "approach_heading": 30, "accomplish": 2000, "failure": -1000,
                 "time_progress": 10},
}
PAPER_REWARDS = ("RFAC", "RFWAC", "RFWSR", "RFWSRAC")


def _weight_vector(row: dict[str, float]) -> np.ndarray:
    return np.array([float(row.get(name, 0.0)) for name in REWARD_COMPONENTS], dtype=np.float32)


REWARDS: dict[str, np.ndarray] = {name: _weight_vector(row) for name, row in REWARD_TABLE.items()}


def reward_weights(reward) -> np.ndarray:
    """Weight vector for a reward name (see ``REWARDS``), a {term: weight} dict, or a full weight vector;
    JaxnavError naming what is wrong otherwise."""
    if isinstance(reward, str):
        if reward not in REWARDS:
            raise JaxnavError(f"unknown reward {reward!r}{did_you_mean(reward, REWARDS)} (choose one of "
                              f"{', '.join(REWARDS)}, or pass {len(REWARD_COMPONENTS)} weights)")
        return REWARDS[reward]
    if isinstance(reward, dict):
        unknown = sorted(set(reward) - set(REWARD_COMPONENTS), key=str)
        if unknown:
            raise JaxnavError(f"unknown reward term(s) {unknown}{did_you_mean(unknown[0], REWARD_COMPONENTS)} "
                              f"(terms are {', '.join(REWARD_COMPONENTS)})")
        for name, value in reward.items():
            if not _is_real(value):
                raise JaxnavError(f"reward term {name!r} must have a finite number as its weight, got {value!r}")
        reward = _weight_vector(reward)
    if reward is None or isinstance(reward, (bytes, bool)) or not _is_real_array(reward):
        raise JaxnavError(f"reward must be a reward name ({', '.join(REWARDS)}), a {{term: weight}} dict or "
                          f"{len(REWARD_COMPONENTS)} weights, got {reward!r}")
    weights = np.asarray(reward, dtype=np.float32).reshape(-1)
    if weights.shape != (len(REWARD_COMPONENTS),) or not np.all(np.isfinite(weights)):
        raise JaxnavError(f"reward weights must be {len(REWARD_COMPONENTS)} finite numbers for "
                          f"{REWARD_COMPONENTS}, got {weights.tolist()}")
    if not np.any(weights != 0):  # every step would score 0: SAC would learn nothing, silently
        raise JaxnavError("reward weights are all 0, so every step would score 0 and nothing is learnt; give at least "
                          f"one term a weight (terms: {', '.join(REWARD_COMPONENTS)}), or name a reward "
                          f"({', '.join(REWARDS)})")
    return weights


def _is_real(value) -> bool:
    """Whether ``value`` is one real number (a bool or a string is not)."""
    return not isinstance(value, (bool, np.bool_, str, bytes)) and _is_real_array(value) and np.ndim(value) == 0


def _is_real_array(value) -> bool:
    """Whether ``value`` converts to an array of integers or floats (not bools, strings or objects)."""
    try:
        return np.asarray(value).dtype.kind in "iuf"
    except (TypeError, ValueError):  # ragged nested sequences
        return False


def theta_error_paper(current, target):
    """Theta error of Table 1, evaluated in the SPEC's order, quirks included."""
    pi = jnp.pi
    return jnp.where(
        current == 0, target,
        jnp.where(
            current > 0,
            jnp.where(target < 0, -target + (pi - current), target - current),
            jnp.where(target > 0, target + (pi - current), target - current),
        ),
    )


def theta_error_wrapped(current, target):
    """Theta error as the wrapped difference atan2(sin(t - c), cos(t - c)) in (-pi, pi]."""
    diff = target - current
    return jnp.arctan2(jnp.sin(diff), jnp.cos(diff))


THETA_ERRORS = {"paper": theta_error_paper, "wrapped": theta_error_wrapped}


def reward_components(terms: StepTerms) -> jax.Array:
    """Every reward term of one step, in ``REWARD_COMPONENTS`` order (Eq. 9-13 and the shaping terms)."""
    return jnp.stack([jnp.asarray(term(terms), jnp.float32) for term in REWARD_TERMS.values()])


def weighted_sum(weights, components):
    """w . c summed left to right in component order (Eq. 9-12).

    A fixed order, unlike ``jnp.dot`` whose reduction order XLA may pick per shape, so variants that
    differ only in weights on zero terms (RFWSR vs RFWSRAC away from the target) give bit-identical
    rewards, and with a shared seed identical runs until those terms matter.
    """
    terms = weights * components
    total = terms[..., 0]
    for i in range(1, components.shape[-1]):
        total = total + terms[..., i]
    return total
