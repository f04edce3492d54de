"""CleanRL's collection loop on jaxnav's vector env: ``gymnasium.make_vec`` gives N envs stepped in one jitted
call; with the same-step autoreset CleanRL's off-policy scripts expect, each transition that ended an
episode stores ``infos["final_obs"]`` as its next observation, not the reset one.

    python examples/cleanrl_collect.py --envs 64 --steps 1000
"""

import argparse

import gymnasium
import numpy as np

import jaxnav  # noqa: F401 - registers jaxnav/Nav-v0 with gymnasium


def collect(num_envs: int = 64, steps: int = 1000, seed: int = 0, policy=None):
    """Step ``num_envs`` envs ``steps`` times with ``policy(obs) -> actions`` (uniform random if None); returns the
    transitions (obs, actions, rewards, next_obs, terminations) as arrays of (steps * num_envs, ...) and the
    lengths and returns of the episodes that finished."""
    envs = gymnasium.make_vec("jaxnav/Nav-v0", num_envs=num_envs, autoreset_mode="SameStep")
    envs.action_space.seed(seed)
    policy = policy or (lambda obs: envs.action_space.sample())
    obs, _ = envs.reset(seed=seed)
    buffer = {k: [] for k in ("obs", "actions", "rewards", "next_obs", "terminations")}
    length, ret, episodes = np.zeros(num_envs, int), np.zeros(num_envs), []
    for _ in range(steps):
        actions = policy(obs)
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        real_next_obs = next_obs.copy()
        for i in np.flatnonzero(infos.get("_final_obs", [])):
            real_next_obs[i] = infos["final_obs"][i]  # the episode's last observation (next_obs[i] is the reset)
        for key, value in zip(buffer, (obs, actions, rewards, real_next_obs, terminations)):
            buffer[key].append(value)
        length, ret = length + 1, ret + rewards
        for i in np.flatnonzero(terminations | truncations):
            episodes.append((int(length[i]), float(ret[i])))
            length[i], ret[i] = 0, 0.0
        obs = next_obs
    envs.close()
    return {k: np.concatenate(v) for k, v in buffer.items()}, episodes


def main(argv=None):
    """Collect with a random policy and print what was gathered."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=1000, help="vector steps")
    args = parser.parse_args(argv)
    data, episodes = collect(args.envs, args.steps)
    print(f"{len(data['rewards'])} transitions, {len(episodes)} finished episodes, mean length "
          f"{np.mean([e[0] for e in episodes]) if episodes else float('nan'):.0f} steps")


if __name__ == "__main__":
    main()
