"""How far committed policies get from random starts: reached, in the target box, near it, or never near.

    python experiments/approach.py policies/shaped-frame-POTENTIAL-seed1.npz --starts 50

Each policy file (``jaxnav.load_policy``) drives deterministic episodes from eval.py's random starts (its
sampler, seed and margin, on the policy's own map and task), and the go-to-pose controller drives the
same starts for the first file's robot. Per policy the table counts the episodes that reached the target
pose; that entered Table 4's 0.5 m box but did not reach the pose (the final turn failed); that came
within ``NEAR`` but not into the box; and that never came within ``NEAR`` (the approach failed), with
the median closest approach of those. Two of those counts are split further: the box episodes that
ended in the box facing the target heading wrapped, 2pi away from it unwrapped (Table 4 compares the
unwrapped heading, so a full turn was left), and the never-near episodes that stalled: ran out of time
having driven less than ``STALL_M`` in all (a crash within ``STALL_M`` is not a stall). A policy file
needs no run directory, so this works on a policy whose run is gone.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
import jaxnav  # noqa: E402
from jaxnav.controller import GoToPose  # noqa: E402
from jaxnav.experiment.table8 import NEAR_M as NEAR, ended_2pi_off  # noqa: E402
from jaxnav.experiment.evaluate import actor_policy, controller_policy, episodes_from, random_starts_for  # noqa: E402

STALL_M = 3.0  # metres driven in a whole episode below which a never-near truncated episode counts as stalled


def approach_row(name: str, out: dict, target, tol_xy: float, tol_theta: float) -> dict:
    """Counts of the four outcomes, the box episodes that ended 2pi off the target heading, the never-near
    episodes that stalled (truncated, having driven under ``STALL_M``), and each never-near closest approach."""
    row = {"policy": name, "n": len(out["ended"]), "reached": 0, "box": 0, "near": 0, "far": 0, "far_closest": [],
           "wrapped": 0, "stalled": 0}
    for poses, steps, ended in zip(out["poses"], out["steps"], out["ended"]):
        path = poses[: steps + 1]
        dx, dy = path[:, 0] - target[0], path[:, 1] - target[1]
        closest = float(np.hypot(dx, dy).min())
        in_box = np.any((np.abs(dx) < tol_xy) & (np.abs(dy) < tol_xy))
        kind = "reached" if ended == "reached" else "box" if in_box else "near" if closest <= NEAR else "far"
        row[kind] += 1
        if kind == "box":
            row["wrapped"] += ended_2pi_off(path[-1], ended, target, tol_xy, tol_theta)
        if kind == "far":
            row["far_closest"].append(closest)
            driven = np.hypot(*np.diff(path[:, :2], axis=0).T).sum()
            row["stalled"] += bool(ended == "truncated" and driven < STALL_M)
    return row


def markdown(rows: list[dict]) -> str:
    """The rows as a markdown table."""
    lines = ["| policy | starts | reached | in the 0.5 m box, not reached (of which ended 2pi off the heading) | "
             f"within {NEAR:g} m, not the box | never within {NEAR:g} m (median closest, m) | of which stalled "
             f"(drove < {STALL_M:g} m) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        far = f"{r['far']} ({np.median(r['far_closest']):.1f})" if r["far"] else "0"
        lines.append(f"| {r['policy']} | {r['n']} | {r['reached']} | {r['box']} ({r['wrapped']}) | {r['near']} | {far} | "
                     f"{r['stalled']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Print the table for the policy files given, and the controller on the first one's starts."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policies", nargs="+", type=Path, help="policy files (.npz) written by eval.py --export-policies")
    parser.add_argument("--starts", type=int, default=50, help="random start poses (eval.py's sampler)")
    parser.add_argument("--seed", type=int, default=0, help="the sampler's seed (eval.py's --seed)")
    parser.add_argument("--margin", type=float, default=0.25, help="the sampler's margin in metres")
    args = parser.parse_args(argv)
    if args.starts < 1:
        parser.error(f"--starts must be at least 1, got {args.starts}")
    rows, first = [], None
    for path in args.policies:
        try:
            policy = jaxnav.load_policy(path)
        except (OSError, ValueError) as err:
            parser.error(f"{path}: {err}")
        params = policy.params
        starts = random_starts_for(params, args.starts, seed=args.seed, margin=args.margin)
        out = episodes_from(policy.env, actor_policy(policy.actor), policy.actor_params, params, starts, record=True)
        rows.append(approach_row(path.name, out, np.asarray(params.target, float), float(params.goal_tolerance_xy),
                                 float(params.goal_tolerance_theta)))
        first = first or (policy, starts)
    policy, starts = first
    controller = GoToPose.for_env(policy.env, policy.params)
    out = episodes_from(policy.env, controller_policy(controller), None, policy.params, starts, record=True)
    rows.append(approach_row("go-to-pose controller", out, np.asarray(policy.params.target, float),
                             float(policy.params.goal_tolerance_xy), float(policy.params.goal_tolerance_theta)))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
