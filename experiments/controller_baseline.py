"""The classical floor: the go-to-pose controller from the paper start and from random start poses.

    python experiments/controller_baseline.py --starts 50
    python experiments/controller_baseline.py --starts 50 --follow-path-hint   # steering along the path hint

The same episodes as ``eval.py --starts N`` runs for the learned policies (the seeded start poses of
``jaxnav.rollout.random_starts_for``, paper map, 300 steps), without a run directory.
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

import jaxnav
from jaxnav.controller import GoToPose
from jaxnav.experiment.stats import wilson_interval
from jaxnav.rollout import controller_policy, episodes_from, random_starts_for


def main(argv=None) -> int:
    """Run the controller and print its outcomes."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=50, help="random start poses (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the start poses (default 0, as eval.py)")
    parser.add_argument("--follow-path-hint", action="store_true",
                        help="steer along the obstacle-free path's direction (the path hint) instead of the "
                             "straight bearing")
    args = parser.parse_args(argv)
    env, params = jaxnav.make("paper", path_hint=args.follow_path_hint)
    starts = np.concatenate([np.asarray(params.start, np.float64)[None],
                             random_starts_for(params, args.starts, args.seed)])
    controller = GoToPose.for_env(env, params, follow_path_hint=args.follow_path_hint)
    out = episodes_from(env, controller_policy(controller), None, params, starts)
    endings = out["ended"]
    print(f"paper start (15, 15, pi/2): {endings[0]} after {int(out['steps'][0])} steps at "
          f"({', '.join(f'{v:.2f}' for v in out['final_pose'][0])})")
    reached = sum(e == "reached" for e in endings[1:])
    low, high = wilson_interval(reached, args.starts)
    print(f"{args.starts} random starts (seed {args.seed}): reached {reached}/{args.starts} = "
          f"{100 * reached / args.starts:.0f} % (95 % Wilson interval {100 * low:.0f}-{100 * high:.0f} %); endings "
          + ", ".join(f"{k} {v}" for k, v in collections.Counter(endings[1:]).most_common()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
