"""Stable-Baselines3's SAC on jaxnav's Gymnasium env (``pip install jaxnav[bench]`` brings SB3 and torch).

    python examples/sb3_sac.py --steps 20000
"""

import argparse

import gymnasium
from stable_baselines3 import SAC

import jaxnav  # noqa: F401 - registers jaxnav/Nav-v0 with gymnasium


def train(total_timesteps: int = 20_000, seed: int = 0, **sac_options):
    """SB3 SAC with its MlpPolicy on ``gymnasium.make("jaxnav/Nav-v0")``; returns the trained model."""
    env = gymnasium.make("jaxnav/Nav-v0", reward="RFAC")
    model = SAC("MlpPolicy", env, seed=seed, verbose=0, **sac_options)
    return model.learn(total_timesteps)


def main(argv=None):
    """Train, then drive one episode with the learned policy and print how it ended."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="environment steps")
    args = parser.parse_args(argv)
    model = train(args.steps)
    env = model.get_env()
    obs, done = env.reset(), [False]
    while not done[0]:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, done, infos = env.step(action)
    print(f"episode ended: {infos[0]['done_reason']}")


if __name__ == "__main__":
    main()
