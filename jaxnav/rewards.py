"""Observation terms and the four reward functions of the paper (Eq. 3-13, Tables 1-2; SPEC sections 3-4)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# Order of the reward components; a reward variant is a weight vector over them (SPEC section 4).
REWARD_COMPONENTS = ("avoid", "straight", "spin", "distance", "accomplish", "angle")

# Table 2 / Eq. 9-12: weights on (R^2, v^2, omega^2, D_T, P, AC).
REWARDS: dict[str, np.ndarray] = {
    "RFAC": np.array([0.01, 1.0, -1.0, 1.0, 2000.0, 1.0], dtype=np.float32),  # Eq. 9
    "RFWAC": np.array([0.01, 1.0, -1.0, 1.0, 2000.0, 0.0], dtype=np.float32),  # Eq. 10
    "RFWSR": np.array([0.01, 1.0, -1.0, 1.0, 0.0, 1.0], dtype=np.float32),  # Eq. 11
    "RFWSRAC": np.array([0.01, 1.0, -1.0, 1.0, 0.0, 0.0], dtype=np.float32),  # Eq. 12
}


def reward_weights(reward) -> np.ndarray:
    """Weight vector for a reward name (see ``REWARDS``) or a 6-vector of weights."""
    if isinstance(reward, str):
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}; choose one of {', '.join(REWARDS)} "
                             f"or pass {len(REWARD_COMPONENTS)} weights")
        return REWARDS[reward]
    weights = np.asarray(reward, dtype=np.float32).reshape(-1)
    if weights.shape != (len(REWARD_COMPONENTS),) or not np.all(np.isfinite(weights)):
        raise ValueError(f"reward weights must be {len(REWARD_COMPONENTS)} finite numbers for "
                         f"{REWARD_COMPONENTS}, got {weights.tolist()}")
    return weights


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


def reward_components(min_range, v, omega, total_distance, reached, theta_error, distance_to_target,
                      angle_radius=1.0) -> jax.Array:
    """Reward terms (R^2, v^2, omega^2, D_T, P, AC) of Eq. 9-13 on the post-step state."""
    angle_correction = jnp.where(distance_to_target < angle_radius, jnp.pi - jnp.abs(theta_error), 0.0)  # Eq. 13
    return jnp.stack([
        min_range ** 2,
        v ** 2,
        omega ** 2,
        total_distance,  # D_T, Eq. 7
        reached.astype(jnp.float32),  # P
        angle_correction,
    ]).astype(jnp.float32)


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
