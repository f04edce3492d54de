"""rejax's SAC or PPO, unmodified, on jaxnav through its gymnax interface (``pip install jaxnav[gymnax]``).

    python examples/rejax_train.py --algo sac --steps 100000
"""

import argparse

import jax
import numpy as np
import rejax

import jaxnav.gymnax

# Small networks and batches: a quick run on a CPU. rejax's defaults apply to everything not named here.
OPTIONS = {
    "sac": {"hidden_layer_sizes": (64, 64), "batch_size": 64, "fill_buffer": 256, "num_envs": 1},
    "ppo": {"agent_kwargs": {"hidden_layer_sizes": (64, 64)}, "num_envs": 4, "num_steps": 64,
            "num_minibatches": 4, "num_epochs": 2},
}


def train(algo: str = "sac", total_timesteps: int = 100_000, seed: int = 0):
    """Train rejax's ``algo`` on the paper task; returns (algorithm, train state, (lengths, returns)) of rejax's
    evaluation after every ``total_timesteps / 4`` steps (128 episodes each, at most max_steps_in_episode long)."""
    env, params = jaxnav.gymnax.make("paper", reward="RFAC")
    options = dict(OPTIONS[algo], buffer_size=total_timesteps) if algo == "sac" else OPTIONS[algo]
    agent = rejax.get_algo(algo).create(env=env, env_params=params, total_timesteps=total_timesteps,
                                        eval_freq=max(total_timesteps // 4, 1), skip_initial_evaluation=True,
                                        **options)
    state, evaluation = jax.jit(agent.train)(jax.random.PRNGKey(seed))
    return agent, state, evaluation


def main(argv=None):
    """Train, then print the mean evaluation return after each quarter of the run."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", choices=sorted(OPTIONS), default="sac")
    parser.add_argument("--steps", type=int, default=100_000, help="environment steps")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    _, _, (lengths, returns) = train(args.algo, args.steps, args.seed)
    for i, (length, ret) in enumerate(zip(np.asarray(lengths), np.asarray(returns))):
        print(f"evaluation {i + 1}: mean return {ret.mean():.1f}, mean length {length.mean():.0f} steps")


if __name__ == "__main__":
    main()
