"""brax's own SAC trainer on jaxnav's brax ``Env`` (``pip install jaxnav[brax]``): ``wrap_for_training`` keeps the
env's 300-step time limit a truncation (bootstrapped), where brax's own wrapper would call it an end.

    python examples/brax_sac.py --steps 100000
"""

import argparse
import functools

from brax.training.agents.sac import networks as sac_networks
from brax.training.agents.sac import train as sac

from jaxnav.wrappers import BraxNavEnv, wrap_for_training


def train(num_timesteps: int = 100_000, num_envs: int = 16, batch_size: int = 256, hidden=(256, 256),
          min_replay_size: int = 1000, max_replay_size: int = 300_000, num_evals: int = 5, seed: int = 0,
          progress=None):
    """brax.training.agents.sac.train on the paper task; returns brax's (make_policy, params, metrics)."""
    return sac.train(
        BraxNavEnv(reward="RFAC"), num_timesteps=num_timesteps, episode_length=300, wrap_env_fn=wrap_for_training,
        num_envs=num_envs, num_eval_envs=min(num_envs, 16), batch_size=batch_size, min_replay_size=min_replay_size,
        max_replay_size=max_replay_size, num_evals=num_evals, seed=seed,
        network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=tuple(hidden)),
        progress_fn=progress or (lambda steps, metrics: print(
            f"{steps} steps: eval return {float(metrics.get('eval/episode_reward', float('nan'))):.1f}")))


def main(argv=None):
    """Train with brax's SAC, printing brax's evaluations."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000, help="environment steps")
    args = parser.parse_args(argv)
    train(args.steps)


if __name__ == "__main__":
    main()
