"""PureJaxRL's recipe on jaxnav: a PPO ``make_train(config)`` whose whole run, env included, is one jitted
function; the env comes from ``jaxnav.gymnax.make`` and is wrapped in gymnax's own ``LogWrapper`` and
``FlattenObservationWrapper`` (``pip install jaxnav[gymnax]``; distrax comes with rejax).

    python examples/purejaxrl_ppo.py --steps 1000000
"""

import argparse
from typing import NamedTuple

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState
from gymnax.wrappers.purerl import FlattenObservationWrapper, LogWrapper

import jaxnav.gymnax

CONFIG = {"LR": 3e-4, "NUM_ENVS": 16, "NUM_STEPS": 128, "TOTAL_TIMESTEPS": 1_000_000, "UPDATE_EPOCHS": 4,
          "NUM_MINIBATCHES": 4, "GAMMA": 0.99, "GAE_LAMBDA": 0.95, "CLIP_EPS": 0.2, "ENT_COEF": 0.0, "VF_COEF": 0.5,
          "MAX_GRAD_NORM": 0.5, "HIDDEN": 64}


class ActorCritic(nn.Module):
    """Gaussian policy and value function, two tanh layers each."""

    action_dim: int
    hidden: int

    @nn.compact
    def __call__(self, x):
        """(policy distribution, value) at observations ``x``."""
        a = nn.tanh(nn.Dense(self.hidden)(x))
        mean = nn.Dense(self.action_dim)(nn.tanh(nn.Dense(self.hidden)(a)))
        log_std = self.param("log_std", nn.initializers.zeros, (self.action_dim,))
        v = nn.tanh(nn.Dense(self.hidden)(nn.tanh(nn.Dense(self.hidden)(x))))
        return distrax.MultivariateNormalDiag(mean, jnp.exp(log_std)), jnp.squeeze(nn.Dense(1)(v), -1)


class Transition(NamedTuple):
    """One vectorised env step as PPO stores it."""

    done: jax.Array
    action: jax.Array
    value: jax.Array
    reward: jax.Array
    log_prob: jax.Array
    obs: jax.Array
    info: dict


def make_train(config):
    """PureJaxRL's ``make_train``: returns ``train(rng)``, the whole run as one function to ``jax.jit``."""
    num_updates = config["TOTAL_TIMESTEPS"] // config["NUM_STEPS"] // config["NUM_ENVS"]
    minibatch_size = config["NUM_ENVS"] * config["NUM_STEPS"] // config["NUM_MINIBATCHES"]
    env, env_params = jaxnav.gymnax.make("paper", reward="RFAC")
    env = LogWrapper(FlattenObservationWrapper(env))
    low, high = env.action_space(env_params).low, env.action_space(env_params).high

    def train(rng):
        """Initialise, then ``num_updates`` rounds of (collect ``NUM_STEPS`` steps of every env, PPO epochs)."""
        network = ActorCritic(env.action_space(env_params).shape[0], config["HIDDEN"])
        rng, init_rng, reset_rng = jax.random.split(rng, 3)
        tx = optax.chain(optax.clip_by_global_norm(config["MAX_GRAD_NORM"]), optax.adam(config["LR"], eps=1e-5))
        params = network.init(init_rng, jnp.zeros(env.observation_space(env_params).shape))
        train_state = TrainState.create(apply_fn=network.apply, params=params, tx=tx)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(reset_rng, config["NUM_ENVS"]), env_params)

        def update_step(runner_state, _):
            """Collect a rollout, compute GAE, run the PPO epochs."""

            def env_step(runner_state, _):
                """Sample actions for every env and step them all (gymnax's step auto-resets)."""
                train_state, env_state, last_obs, rng = runner_state
                rng, act_rng, step_rng = jax.random.split(rng, 3)
                pi, value = network.apply(train_state.params, last_obs)
                action = pi.sample(seed=act_rng)
                obs, env_state, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                    jax.random.split(step_rng, config["NUM_ENVS"]), env_state, jnp.clip(action, low, high),
                    env_params)
                return (train_state, env_state, obs, rng), Transition(done, action, value, reward,
                                                                      pi.log_prob(action), last_obs, info)

            runner_state, traj = jax.lax.scan(env_step, runner_state, None, config["NUM_STEPS"])
            train_state, env_state, last_obs, rng = runner_state
            _, last_value = network.apply(train_state.params, last_obs)

            def gae_step(carry, t):
                """One step of generalised advantage estimation, backwards in time."""
                gae, next_value = carry
                delta = t.reward + config["GAMMA"] * next_value * (1 - t.done) - t.value
                gae = delta + config["GAMMA"] * config["GAE_LAMBDA"] * (1 - t.done) * gae
                return (gae, t.value), gae

            _, advantages = jax.lax.scan(gae_step, (jnp.zeros_like(last_value), last_value), traj, reverse=True)
            targets = advantages + traj.value

            def update_epoch(state, _):
                """Shuffle the rollout into minibatches and take one clipped-PPO step on each."""
                train_state, rng = state
                rng, perm_rng = jax.random.split(rng)
                batch = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), (traj, advantages, targets))
                perm = jax.random.permutation(perm_rng, minibatch_size * config["NUM_MINIBATCHES"])
                minibatches = jax.tree_util.tree_map(
                    lambda x: x[perm].reshape((config["NUM_MINIBATCHES"], minibatch_size) + x.shape[1:]), batch)

                def loss_fn(params, t, gae, target):
                    """Clipped surrogate + value loss - entropy bonus."""
                    pi, value = network.apply(params, t.obs)
                    ratio = jnp.exp(pi.log_prob(t.action) - t.log_prob)
                    gae = (gae - gae.mean()) / (gae.std() + 1e-8)
                    actor = -jnp.minimum(ratio * gae, jnp.clip(ratio, 1 - config["CLIP_EPS"],
                                                               1 + config["CLIP_EPS"]) * gae).mean()
                    critic = 0.5 * jnp.square(value - target).mean()
                    entropy = pi.entropy().mean()
                    return actor + config["VF_COEF"] * critic - config["ENT_COEF"] * entropy, (actor, critic, entropy)

                def minibatch_step(train_state, mb):
                    """One gradient step on one minibatch."""
                    (loss, parts), grads = jax.value_and_grad(loss_fn, has_aux=True)(train_state.params, *mb)
                    return train_state.apply_gradients(grads=grads), (loss, *parts)

                train_state, losses = jax.lax.scan(minibatch_step, train_state, minibatches)
                return (train_state, rng), losses

            (train_state, rng), losses = jax.lax.scan(update_epoch, (train_state, rng), None, config["UPDATE_EPOCHS"])
            return (train_state, env_state, last_obs, rng), (traj.info, losses)

        runner_state, (metrics, losses) = jax.lax.scan(update_step, (train_state, env_state, obs, rng), None,
                                                       num_updates)
        return {"runner_state": runner_state, "metrics": metrics, "losses": losses}

    return train


def main(argv=None):
    """Train, then print the mean return of the episodes that finished in each tenth of the run."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=CONFIG["TOTAL_TIMESTEPS"], help="environment steps")
    args = parser.parse_args(argv)
    out = jax.jit(make_train(dict(CONFIG, TOTAL_TIMESTEPS=args.steps)))(jax.random.PRNGKey(0))
    ended = np.asarray(out["metrics"]["returned_episode"])
    returns = np.asarray(out["metrics"]["returned_episode_returns"])
    for part, (e, r) in enumerate(zip(np.array_split(ended, 10), np.array_split(returns, 10))):
        if e.any():
            print(f"tenth {part + 1}: {int(e.sum())} episodes, mean return {r[e].mean():.1f}")


if __name__ == "__main__":
    main()
