"""SAC networks (paper Figures 3 and 4; SPEC section 6): a tanh-squashed Gaussian actor and twin critics.

Weights use Glorot-uniform initialisation with zero biases, MATLAB's defaults for ``fullyConnectedLayer``.
"""

from __future__ import annotations

import math
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

_KERNEL_INIT = nn.initializers.glorot_uniform()
# A Python float (weakly typed: f32 in the f32 losses, the bits of jnp.log's f32 result), so that importing the
# learner starts no JAX backend (jax.distributed.initialize must come first).
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


class MLP(nn.Module):
    """Fully connected ReLU trunk."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width, kernel_init=_KERNEL_INIT)(x))
        return x


class Actor(nn.Module):
    """Figure 3: obs -> FC -> ReLU -> FC -> ReLU -> (mean head, softplus std head)."""

    action_size: int = 2
    hidden: Sequence[int] = (256, 256)
    min_std: float = 1e-6  # keeps log N finite when softplus underflows

    @nn.compact
    def __call__(self, obs):
        h = MLP(self.hidden)(obs)
        mean = nn.Dense(self.action_size, kernel_init=_KERNEL_INIT, name="mean")(h)
        std = nn.softplus(nn.Dense(self.action_size, kernel_init=_KERNEL_INIT, name="std")(h)) + self.min_std
        return mean, std


class Critic(nn.Module):
    """Figure 4: concat(obs, action) -> FC -> ReLU -> FC -> ReLU -> FC 1."""

    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs, action):
        h = MLP(self.hidden)(jnp.concatenate([obs, action], axis=-1))
        return nn.Dense(1, kernel_init=_KERNEL_INIT)(h)[..., 0]


class TwinCritic(nn.Module):
    """Two independent critics evaluated as one batched network; returns (2, ...) Q values."""

    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs, action):
        ensemble = nn.vmap(Critic, variable_axes={"params": 0}, split_rngs={"params": True},
                           in_axes=None, out_axes=0, axis_size=2)
        return ensemble(self.hidden, name="critics")(obs, action)


def log_prob_tanh_gaussian(u, mean, std):
    """log density of a = tanh(u), u ~ N(mean, std): log N(u) - sum log(1 - tanh(u)^2), computed on u.

    Uses log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), finite for any u (no tanh saturation).
    """
    z = (u - mean) / std
    log_normal = -0.5 * z * z - jnp.log(std) - _LOG_SQRT_2PI
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.sum(log_normal - log_det, axis=-1)


def sample_action(mean, std, key):
    """Reparameterised sample a = tanh(mean + std * eps) and its log-probability."""
    u = mean + std * jax.random.normal(key, mean.shape, mean.dtype)
    return jnp.tanh(u), log_prob_tanh_gaussian(u, mean, std)


def deterministic_action(mean):
    """Evaluation action tanh(mean) (SPEC section 6)."""
    return jnp.tanh(mean)
