"""Where the random starts of an evaluation fail: behind an obstacle, or on the target facing 2pi off.

    python eval.py runs/x --out runs/x-eval --starts 50          # results.json with the random starts
    python experiments/start_failures.py runs/x-eval              # prints a markdown table
    python experiments/start_failures.py docs/results/remedy      # a published folder

Each random start of an eval.py output directory is *blocked* when the straight line from it to the target
passes within the collision distance of an obstacle (Table 4: 0.5 m), else *clear*. Per variant (seeds
pooled) and for the go-to-pose controller, the table counts the episodes that reached the target pose, and
those that did not but ended within Table 4's tolerances had headings been compared wrapped (Table 4
compares them unwrapped, so -pi/2 is not 3pi/2: a full turn is left), and those that never came within
``NEAR`` of the target (the approach failed, not the final turn; '-' for a results.json written before
eval recorded the closest approach). The map is the one results.json names, loaded at its default
resolution.

A second table splits the same starts by the length of the obstacle-free path from each to the target
(``maps.path_distance_field``, the PATH reward's field): *far* when it is at least ``FAR_PATH_M``. At the
robot's top speed of 1 m/s (Eq. 8) 20 m take 200 of Table 5's 300 steps, which leaves 10 s for the turns
(a full turn at 1 rad/s takes 6.3 s) and any detour; the field's 8-connected lengths run up to 8 % over
the shortest path.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import maps
from jaxnav.env import EnvParams
from jaxnav.experiment.table8 import NEAR_M as NEAR, ended_2pi_off

COLLISION_DISTANCE = EnvParams.__dataclass_fields__["collision_distance"].default
LINE_STEP = 0.05  # metres between the points tested along a start's line to the target
FAR_PATH_M = 20.0  # obstacle-free path length from which a start counts as far (200 of the 300 steps at 1 m/s)


def blocked_starts(occupancy_map, poses, target, clearance: float = COLLISION_DISTANCE) -> np.ndarray:
    """Per start pose, whether the straight line to the target passes within ``clearance`` of an obstacle."""
    boxes = np.asarray(occupancy_map.boxes, np.float64)
    boxes = boxes[boxes[:, 0] < boxes[:, 2]]
    if not len(boxes):
        return np.zeros(len(poses), bool)
    out = []
    for x, y, _ in np.asarray(poses, float):
        n = max(2, int(np.ceil(np.hypot(target[0] - x, target[1] - y) / LINE_STEP)) + 1)
        line = np.linspace([x, y], [target[0], target[1]], n)
        out.append(maps.box_distance(boxes, line, xp=np).min() < clearance)
    return np.asarray(out, bool)


def path_lengths(occupancy_map, poses, target, clearance: float = COLLISION_DISTANCE) -> np.ndarray:
    """Per start pose, the obstacle-free path length to the target (metres) read from the path field."""
    field = jnp.asarray(maps.path_distance_field(occupancy_map, np.asarray(target, float)[:2], clearance=clearance))
    points = jnp.asarray(np.asarray(poses, float).reshape(-1, 3)[:, :2], jnp.float32)
    return np.asarray(jax.vmap(lambda xy: maps.path_distance_at(field, occupancy_map, xy))(points), float)


def outcome(final, ended: str, target, tol_xy: float = 0.5, tol_theta: float = 0.25) -> str:
    """'reached'; 'wrapped': not reached, but within Table 4's tolerances of the target pose had headings
    been compared wrapped (``table8.ended_2pi_off``); or 'other'."""
    if ended == "reached":
        return "reached"
    return "wrapped" if ended_2pi_off(final, ended, target, tol_xy, tol_theta) else "other"


def failure_rows(results: dict, split: dict[str, np.ndarray]) -> list[dict]:
    """Per variant (seeds pooled) and for the controller: counts of outcomes on each group of starts that
    ``split`` names (a boolean mask over the starts per group)."""
    target = results["target"]
    groups: dict[str, list] = {}
    for run in results["starts"]["runs"]:
        groups.setdefault(run["reward"], []).append(run)
    baseline = results.get("baseline", {}).get("starts")
    if baseline is not None and "final_per_start" in baseline:
        groups["go-to-pose (controller)"] = [baseline]
    rows = []
    for name, runs in groups.items():
        row = {"policy": name, "runs": len(runs)}
        for where, mask in split.items():
            kinds = [outcome(run["final_per_start"][k], run["ended_per_start"][k], target)
                     for run in runs for k in np.flatnonzero(mask)]
            far = (sum(int(run["closest_per_start"][k] > NEAR) for run in runs for k in np.flatnonzero(mask))
                   if all("closest_per_start" in run for run in runs) else None)
            row[where] = {"n": len(kinds), "reached": kinds.count("reached"), "wrapped": kinds.count("wrapped"),
                          "far": far}
        rows.append(row)
    return rows


def by_line(blocked: np.ndarray) -> dict[str, np.ndarray]:
    """The starts whose straight line to the target is blocked, and the clear ones."""
    return {"line to the target blocked": blocked, "line clear": ~blocked}


def by_path(lengths: np.ndarray) -> dict[str, np.ndarray]:
    """The starts whose obstacle-free path to the target is at least ``FAR_PATH_M`` long, and the others."""
    far = np.asarray(lengths) >= FAR_PATH_M
    return {f"path to the target >= {FAR_PATH_M:g} m": far, "shorter": ~far}


def markdown(rows: list[dict], split: dict[str, np.ndarray]) -> str:
    """The rows as a markdown table, three columns per group of starts."""
    head = "".join(f" {where} ({int(mask.sum())} starts): reached | ... within tolerance but 2pi off | ... never "
                   f"within {NEAR:g} m |" for where, mask in split.items())
    lines = [f"| policy | runs |{head}", "|---|---|" + "---|---|---|" * len(split)]
    for r in rows:
        cells = []
        for where in split:
            g = r[where]
            cells += [f"{g['reached']}/{g['n']}", str(g["wrapped"]), "-" if g["far"] is None else str(g["far"])]
        lines.append(f"| {r['policy']} | {r['runs']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Print the table for each eval.py output directory given."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("eval_dirs", nargs="+", type=Path, help="eval.py output directories (results.json "
                                                                "written with --starts N)")
    args = parser.parse_args(argv)
    for d in args.eval_dirs:
        path = d / "results.json"
        if not path.is_file():
            parser.error(f"{d}: no results.json (run eval.py with --out {d} --starts N first)")
        results = json.loads(path.read_text())
        if not results.get("starts"):
            parser.error(f"{d}: evaluated without random starts (run eval.py with --starts N)")
        occupancy_map = maps.load(results["config"]["map"])  # the map the runs trained on
        poses, target = results["starts"]["poses"], results["target"]
        lengths = path_lengths(occupancy_map, poses, target)
        far_split = by_path(lengths)
        print(f"{d}:\n")
        for split in (by_line(blocked_starts(occupancy_map, poses, target)), far_split):
            print(f"{markdown(failure_rows(results, split), split)}\n")
        for where, mask in far_split.items():
            if mask.any():
                print(f"{where}: paths {lengths[mask].min():.1f}-{lengths[mask].max():.1f} m")
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
