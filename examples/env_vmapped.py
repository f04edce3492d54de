"""The environment alone: many copies stepped under jit(vmap), with a random policy, in one lax.scan.

    python examples/env_vmapped.py --envs 4096 --steps 300
"""

import argparse
import time

import jax
import jax.numpy as jnp

import jaxnav


def rollout(env, params, key, num_envs: int, num_steps: int):
    """Step ``num_envs`` envs ``num_steps`` times with uniform random actions; returns per-step rewards and ends."""
    reset_keys = jax.random.split(key, num_envs)
    _, states = jax.vmap(env.reset, in_axes=(0, None))(reset_keys, params)

    def one_step(states, key):
        act_key, step_key = jax.random.split(key)
        actions = jax.random.uniform(act_key, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
        step_keys = jax.random.split(step_key, num_envs)
        _, states, reward, terminated, truncated, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            step_keys, states, actions, params)
        return states, (reward, terminated | truncated, info["done_reason"])

    _, (rewards, done, reasons) = jax.lax.scan(one_step, states, jax.random.split(key, num_steps))
    return rewards, done, reasons


def main(argv=None) -> dict:
    """Run the rollout, print the rate and how the finished episodes ended; return the counts."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=4096, help="number of envs stepped in parallel")
    parser.add_argument("--steps", type=int, default=300, help="steps per env")
    args = parser.parse_args(argv)

    env, params = jaxnav.make("paper", reward="RFAC")
    run = jax.jit(rollout, static_argnums=(0, 3, 4))
    key = jax.random.PRNGKey(0)
    jax.block_until_ready(run(env, params, key, args.envs, args.steps))  # compile
    start = time.perf_counter()
    rewards, done, reasons = jax.block_until_ready(run(env, params, key, args.envs, args.steps))
    seconds = time.perf_counter() - start

    ended = jnp.where(done, reasons, -1)
    counts = {name: int(jnp.sum(ended == i)) for i, name in enumerate(jaxnav.DONE_REASONS) if int(jnp.sum(ended == i))}
    print(f"{args.envs * args.steps:,} env steps in {seconds:.3f} s: {args.envs * args.steps / seconds:,.0f} steps/s")
    print(f"mean reward per step {float(rewards.mean()):.3f}; episodes ended: {counts}")
    return counts


if __name__ == "__main__":
    main()
