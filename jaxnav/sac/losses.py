"""SAC losses as pure functions (Haarnoja et al. 2018, SPEC section 6; MATLAB ``rlSACAgent`` semantics).

Each loss takes parameters first, so ``jax.value_and_grad`` differentiates with respect to them.
Critic losses are MATLAB's half mean squared error, summed over the two critics (each critic has its
own parameters, so one Adam over both equals MATLAB's two optimisers).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.sac.networks import sample_action


def soft_target(reward, terminal, next_q_min, next_log_prob, alpha, gamma):
    """Soft Bellman target y = r + gamma (1 - terminal) (min_i Q'_i(s', a') - alpha log pi(a'|s'))."""
    return reward + gamma * (1.0 - terminal) * (next_q_min - alpha * next_log_prob)


def critic_loss(critic_params, target_critic_params, actor_params, log_alpha, batch, key, gamma, *,
                actor, critic):
    """Twin-critic loss sum_i 0.5 mean (Q_i(s, a) - y)^2 with y from ``soft_target`` (no gradient through y)."""
    mean, std = actor.apply(actor_params, batch.next_obs)
    next_action, next_log_prob = sample_action(mean, std, key)
    next_q = critic.apply(target_critic_params, batch.next_obs, next_action)
    alpha = jnp.exp(log_alpha)
    y = jax.lax.stop_gradient(
        soft_target(batch.reward, batch.terminal, jnp.min(next_q, axis=0), next_log_prob, alpha, gamma))
    q = critic.apply(critic_params, batch.obs, batch.action)
    loss = jnp.sum(0.5 * jnp.mean((q - y[None]) ** 2, axis=-1))
    return loss, {"q_mean": jnp.mean(q), "target_mean": jnp.mean(y)}


def actor_loss(actor_params, critic_params, log_alpha, obs, key, *, actor, critic):
    """Policy loss mean(alpha log pi(a|s) - min_i Q_i(s, a)), a reparameterised from pi(.|s)."""
    mean, std = actor.apply(actor_params, obs)
    action, log_prob = sample_action(mean, std, key)
    q = critic.apply(critic_params, obs, action)
    alpha = jax.lax.stop_gradient(jnp.exp(log_alpha))
    loss = jnp.mean(alpha * log_prob - jnp.min(q, axis=0))
    return loss, {"log_prob": log_prob, "entropy": -jnp.mean(log_prob)}


def alpha_loss(log_alpha, log_prob, target_entropy):
    """Temperature loss mean(alpha (-log pi - H_target)), alpha = exp(log_alpha) learned in log space."""
    return jnp.mean(jnp.exp(log_alpha) * (-jax.lax.stop_gradient(log_prob) - target_entropy))


def polyak(target, online, tau):
    """Target smoothing target <- tau online + (1 - tau) target (Table 5, factor 1e-3)."""
    return jax.tree_util.tree_map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)
