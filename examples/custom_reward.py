"""Train SAC on a reward of your own, given as one dict of terms, over several seeds in one program.

    python examples/custom_reward.py --episodes 20 --seeds 0,1

The reward below is not the paper's: metres gained towards the target, a spin penalty, the paper's
accomplishment bonus and a failure cost. Any term of ``jaxnav.rewards.REWARD_TERMS`` can carry a weight.
"""

import argparse
from collections import Counter

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav.sac import SACConfig, make_train

MY_REWARD = {"progress": 100, "spin": -1, "accomplish": 2000, "failure": -1000}


def main(argv=None) -> dict:
    """Train one run per seed on ``MY_REWARD`` and print each run's returns and endings."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="training episodes per run")
    parser.add_argument("--seeds", default="0,1", help="comma-separated seeds, one run each")
    parser.add_argument("--max-steps", type=int, default=300, help="episode length limit (Table 5: 300)")
    parser.add_argument("--hidden", type=int, default=64, help="width of the two hidden layers")
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]

    env, params = jaxnav.make("paper", reward=MY_REWARD, max_steps=args.max_steps)
    # The runs axis is a leading axis of the params and the keys: here one copy of the params per seed.
    runs = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (len(seeds),) + jnp.shape(x)), params)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    config = SACConfig(episodes=args.episodes, max_episode_steps=args.max_steps,
                       hidden=(args.hidden, args.hidden), batch_size=64)
    train = jax.jit(make_train(config, env, runs))
    states = jax.block_until_ready(train(keys))

    metrics = jax.device_get(states.metrics)
    summary = {}
    for i, seed in enumerate(seeds):
        returns = np.asarray(metrics.episode_return[i])
        endings = [jaxnav.DONE_REASONS[int(r)] for r in metrics.done_reason[i]]
        summary[seed] = {"returns": returns.tolist(), "endings": endings}
        print(f"seed {seed}: first return {returns[0]:.1f}, last {returns[-1]:.1f}; "
              f"endings {dict(Counter(endings))}")
    return summary


if __name__ == "__main__":
    main()
