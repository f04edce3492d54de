"""Which way the learned policies drive: forwards or in reverse, and the turn left when they arrive.

    python eval.py runs/faithful --out runs/faithful-eval            # writes trajectories.npz (paper start)
    python experiments/driving_direction.py runs/faithful-eval       # prints a markdown table
    python experiments/driving_direction.py docs/results/faithful/parts/RFAC-RFWAC   # a published folder

For each policy of an eval.py output directory (its deterministic episode from the paper start): the
mean applied linear velocity over the first 100 steps (negative: reversing), the heading when the robot
first comes within 2 m of the target position, the unwrapped turn it still needs there to reach the
target heading of Table 4, the final heading, and how the episode ended. A unicycle that drives forwards
arrives facing its bearing; one that reverses arrives facing away from it, pi further from 3pi/2 on the
paper's route.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import jaxnav

NEAR = 2.0  # metres: the shaping radius, where the heading potentials begin (docs/SPEC.md section 9)
EARLY_STEPS = 100


def direction_rows(trajectories: dict, target) -> list[dict]:
    """One row per policy of an eval.py ``trajectories.npz``: driving direction and the turn left on arrival."""
    tx, ty, ttheta = (float(t) for t in target)
    rows = []
    for i, label in enumerate(trajectories["labels"]):
        steps = int(trajectories["steps"][i])
        poses = np.asarray(trajectories["poses"][i, : steps + 1], np.float64)
        v = np.asarray(trajectories["actions"][i, :steps, 0], np.float64)
        near = np.flatnonzero(np.hypot(poses[:, 0] - tx, poses[:, 1] - ty) < NEAR)
        arrival = float(poses[near[0], 2]) if len(near) else float("nan")
        rows.append({"policy": str(label), "mean_v_early": float(v[:EARLY_STEPS].mean()) if steps else float("nan"),
                     "heading_at_2m": arrival, "turn_left_at_2m": ttheta - arrival,
                     "final_heading": float(poses[-1, 2]),
                     "ended": jaxnav.DONE_REASONS[int(trajectories["done_reason"][i])]})
    return rows


def markdown(rows: list[dict]) -> str:
    """The rows as a markdown table."""
    lines = [f"| policy | mean v, first {EARLY_STEPS} steps (m/s) | heading within {NEAR:g} m (rad) | "
             "turn left there (rad) | final heading (rad) | ended |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['policy']} | {r['mean_v_early']:+.2f} | {r['heading_at_2m']:.2f} | "
                     f"{r['turn_left_at_2m']:+.2f} | {r['final_heading']:.2f} | {r['ended']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Print the table for each eval.py output directory given."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("eval_dirs", nargs="+", type=Path, help="eval.py output directories (trajectories.npz)")
    args = parser.parse_args(argv)
    for d in args.eval_dirs:
        path, results = d / "trajectories.npz", d / "results.json"
        if not (path.is_file() and results.is_file()):
            parser.error(f"{d}: no trajectories.npz and results.json (run eval.py with --out {d} first)")
        target = json.loads(results.read_text())["target"]  # the task the run was trained on
        with np.load(path, allow_pickle=False) as data:
            print(f"{d}:\n\n{markdown(direction_rows(dict(data), target))}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
