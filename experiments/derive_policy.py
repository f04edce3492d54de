"""A derived variant's policy file from its bonus twin's, when the twin's run directory is gone.

    python experiments/derive_policy.py jaxnav/data/policies/RFAC-seed0.npz RFWSR \
        --run docs/results/faithful/parts/RFAC-RFWAC
    python experiments/derive_policy.py jaxnav/data/policies/RFWAC-seed0.npz RFWSRAC \
        --run docs/results/faithful/parts/RFAC-RFWAC

RFWSR differs from RFAC, and RFWSRAC from RFWAC, only in the accomplishment bonus, so where the bonus
never fired in training the two runs are bit-identical (``jaxnav.experiment.derive``) and the variant's
policy is its twin's actor under the variant's reward. The evidence is the twin's run: a run directory
or its published folder (``config.json``, which must be the run that trained the twin, and
``metrics.csv``, which must hold every training episode of the twin, none on the target). The derived
file is written beside the twin's, with a row in that folder's card (README.md, policies.json) whose
outcomes are measured here: the episode from the paper start and the twin's recorded random starts,
run with the derived file. They must agree with the twin's record (within what another CPU may change,
as tests/test_committed_policies.py allows), which checks that the record and the file belong together.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
import jaxnav  # noqa: E402
from jaxnav.experiment.derive import derive_policy  # noqa: E402
from jaxnav.experiment.export import policy_file_name, read_policy_records, write_policy_card  # noqa: E402
from jaxnav.experiment.metrics import read_metrics_csv  # noqa: E402
from jaxnav.experiment.rundir import METRICS_FILE, RunDirError, read_config  # noqa: E402
from jaxnav.experiment.stats import wilson_interval  # noqa: E402
from jaxnav.policy import actor_policy, save_policy  # noqa: E402
from jaxnav.rollout import episodes_from, random_starts_for  # noqa: E402

STEPS_SLACK, STARTS_SLACK = 3, 2  # what another CPU's floating point may move (tests/test_committed_policies.py)


def starts_reached(policy, seed: int, n: int, margin: float) -> int:
    """How many of eval.py's ``n`` random starts (its sampler, ``seed`` and ``margin``) the policy reaches."""
    starts = random_starts_for(policy.params, n, seed=seed, margin=margin)
    out = episodes_from(policy.env, actor_policy(policy.actor), policy.actor_params, policy.params, starts)
    return out["ended"].count("reached")


def derived_record(record: dict, policy, name: str) -> dict:
    """The card record of the derived file: the twin's, with the outcomes measured on the derived file."""
    ep = policy.episode()
    paper = {"reached": ep["ended"] == "reached", "ended": ep["ended"], "steps": ep["steps"]}
    was = record["paper_start"]
    if paper["ended"] != was["ended"] or abs(paper["steps"] - was["steps"]) > STEPS_SLACK:
        raise RunDirError(f"the derived policy's episode from the paper start ({paper}) is not its twin's "
                          f"({was}): the twin's record is not this policy's")
    out = dict(record, file=name, reward=policy.meta["reward"], twin_file=record["file"], paper_start=paper)
    if record.get("starts"):
        st = record["starts"]
        got = starts_reached(policy, st["seed"], st["n"], st["margin"])
        if abs(got - st["reached"]) > STARTS_SLACK:
            raise RunDirError(f"the derived policy reaches {got} of the twin's {st['n']} random starts, its "
                              f"record says {st['reached']}: the twin's record is not this policy's")
        out["starts"] = dict(st, reached=got, interval=list(wilson_interval(got, st["n"])))
    return out


def main(argv=None) -> int:
    """Write the derived policy file and its card row."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("twin", type=Path, help="the bonus twin's policy file (eval.py --export-policies)")
    parser.add_argument("variant", help="the variant to derive, e.g. RFWSR from RFAC")
    parser.add_argument("--run", type=Path, required=True,
                        help="the twin's run directory or published folder (its config.json and metrics.csv)")
    parser.add_argument("--force", action="store_true", help="replace a policy file of that name")
    args = parser.parse_args(argv)
    try:
        twin = jaxnav.load_policy(args.twin)
        records = read_policy_records(args.twin.parent)
        if args.twin.name not in records:
            raise RunDirError(f"{args.twin.parent}/policies.json has no record of {args.twin.name}")
        config = read_config(args.run)
        policy = derive_policy(twin, args.variant, read_metrics_csv(args.run / METRICS_FILE), config)
        seed = twin.meta["seed"]
        if args.twin.name != policy_file_name(config.preset, twin.meta["reward"], seed):
            raise RunDirError(f"{args.twin.name}: not the name eval.py --export-policies gives that run "
                              f"({policy_file_name(config.preset, twin.meta['reward'], seed)})")
        name = policy_file_name(config.preset, args.variant, seed)
        if (args.twin.parent / name).exists() and not args.force:
            raise RunDirError(f"{args.twin.parent / name} exists; pass --force to replace it")
        record = derived_record(records[args.twin.name], policy, name)
    except KeyError as err:
        parser.error(f"the policy record or the metrics lack the field {err}")
    except (OSError, ValueError, RunDirError) as err:
        parser.error(str(err))
    path = save_policy(args.twin.parent / name, policy.env, policy.params, policy.actor_params, policy.hidden,
                       policy.meta)
    write_policy_card(args.twin.parent, [record])
    print(f"wrote {path} ({args.variant} = {twin.meta['reward']}/seed{twin.meta['seed']}'s actor) and its card row")
    return 0


if __name__ == "__main__":
    sys.exit(main())
