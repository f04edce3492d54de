"""A derived variant's policy file from its bonus twin's, when the twin's run directory is gone.

    python experiments/derive_policy.py policies/RFAC-seed0.npz RFWSR --metrics docs/study/faithful/metrics.csv
    python experiments/derive_policy.py policies/RFWAC-seed0.npz RFWSRAC --metrics docs/study/faithful/metrics.csv

RFWSR differs from RFAC, and RFWSRAC from RFWAC, only in the accomplishment bonus, so where the bonus
never fired in training the two runs are bit-identical (``jaxnav.experiment.derive``) and the variant's
policy is its twin's actor under the variant's reward. The twin's published ``metrics.csv`` is the
evidence: it must hold every training episode of the twin's run, none on the target. The derived file
is written beside the twin's, and its row in that folder's card (README.md, policies.json) is the twin's
with the file and reward replaced and ``derived_from`` added; the episodes from the paper start and from
the twin's random starts are run again with the derived file, and must end as the twin's record says.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
import jaxnav  # noqa: E402
from jaxnav.env import DONE_REASONS  # noqa: E402
from jaxnav.experiment.derive import derive_policy  # noqa: E402
from jaxnav.experiment.evaluate import actor_policy, make_episode, sample_start_poses  # noqa: E402
from jaxnav.experiment.policy import read_policy_records, save_policy, write_policy_card  # noqa: E402
from jaxnav.experiment.run import RunDirError, read_metrics_csv  # noqa: E402


def starts_reached(policy, seed: int, n: int, margin: float) -> int:
    """How many of eval.py's ``n`` random starts (its sampler, ``seed`` and ``margin``) the policy reaches."""
    params = policy.params
    starts = sample_start_poses(params.map, n, seed=seed, clearance=float(params.collision_distance), margin=margin,
                                avoid=np.asarray(params.target, float)[:2])
    episode = make_episode(policy.env, actor_policy(policy.actor), int(params.max_steps), record=False)
    out = jax.jit(jax.vmap(episode, in_axes=(None, None, 0)))(policy.actor_params, params, jnp.asarray(starts, jnp.float32))
    return int(sum(DONE_REASONS[int(r)] == "reached" for r in np.asarray(out["done_reason"])))


def derived_record(record: dict, policy, name: str) -> dict:
    """The twin's card record for the derived file, after checking that its episodes end as recorded."""
    ep = policy.episode()
    ran = {"reached": ep["ended"] == "reached", "ended": ep["ended"], "steps": ep["steps"]}
    if ran != record["paper_start"]:
        raise RunDirError(f"the derived policy's episode from the paper start ({ran}) is not its twin's "
                          f"({record['paper_start']}): the twin's record is not this policy's")
    if record.get("starts"):
        st = record["starts"]
        got = starts_reached(policy, st["seed"], st["n"], st["margin"])
        if got != st["reached"]:
            raise RunDirError(f"the derived policy reaches {got} of the twin's {st['n']} random starts, its "
                              f"record says {st['reached']}: the twin's record is not this policy's")
    return dict(record, file=name, reward=policy.meta["reward"], derived_from=record["file"])


def main(argv=None) -> int:
    """Write the derived policy file and its card row."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("twin", type=Path, help="the bonus twin's policy file (eval.py --export-policies)")
    parser.add_argument("variant", help="the variant to derive, e.g. RFWSR from RFAC")
    parser.add_argument("--metrics", type=Path, required=True,
                        help="the metrics.csv of the twin's run (e.g. its published folder's)")
    args = parser.parse_args(argv)
    try:
        twin = jaxnav.load_policy(args.twin)
        records = read_policy_records(args.twin.parent)
        if args.twin.name not in records:
            raise RunDirError(f"{args.twin.parent}/policies.json has no record of {args.twin.name}")
        policy = derive_policy(twin, args.variant, read_metrics_csv(args.metrics))
        suffix = f"{twin.meta['reward']}-seed{twin.meta['seed']}.npz"
        if not args.twin.name.endswith(suffix):
            raise RunDirError(f"{args.twin.name}: not a policy_file_name (expected it to end in {suffix})")
        name = args.twin.name[: -len(suffix)] + f"{args.variant}-seed{twin.meta['seed']}.npz"
        record = derived_record(records[args.twin.name], policy, name)
    except (OSError, ValueError, RunDirError) as err:
        parser.error(str(err))
    path = save_policy(args.twin.parent / name, policy.env, policy.params, policy.actor_params, policy.hidden,
                       policy.meta)
    write_policy_card(args.twin.parent, [record])
    print(f"wrote {path} ({args.variant} = {twin.meta['reward']}/seed{twin.meta['seed']}'s actor) and its card row")
    return 0


if __name__ == "__main__":
    sys.exit(main())
