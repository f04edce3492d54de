"""How far committed policies get from random starts: reached, in the target box, near it, or never near.

    python experiments/approach.py jaxnav/data/policies/RFAC-seed0.npz --starts 50
    python experiments/approach.py jaxnav/data/policies/remedy-seed0.npz --starts 1000
    python experiments/approach.py jaxnav/data/policies/remedy-seed0.npz --starts 200 --max-steps 800 \
        --figure outcomes.png

Each policy file (``jaxnav.load_policy``) drives deterministic episodes from eval.py's random starts (its
sampler, seed and margin, on the policy's own map and task), and the go-to-pose controller drives the
same starts for the first file's robot. Per policy the table counts the episodes that reached the target
pose; that entered Table 4's 0.5 m box but did not reach the pose (the final turn failed); that came
within ``NEAR`` but not into the box; and that never came within ``NEAR`` (the approach failed), with
the median closest approach of those. Two of those counts are split further: the box episodes that
ended in the box facing the target heading wrapped, 2pi away from it unwrapped (Table 4 compares the
unwrapped heading, so a full turn was left), and the never-near episodes that ended before the time ran out (a
collision, off the map or past the theta limit) and those that stalled: ran out of time having driven
less than ``STALL_M`` in all (a crash within ``STALL_M`` is not a stall). A policy file
needs no run directory, so this works on a policy whose run is gone. When the first policy sees the path
hint, the controller following the hint gets a row too. A line counts the starts that at least one row
reached, and at least one policy; a line per policy pairs it with the controller on the same starts: the
starts only one of the two reached, and the exact McNemar p-value of the difference; and a line pairs
each policy after the first with the first, the same way. ``--figure`` draws
each row's starts on the map, coloured by outcome.

With ``--max-steps N`` above the policy's own budget (Table 5: 300 steps) the episodes run on to N steps,
and a last column counts those that reached the target pose only after the budget, with the steps they
took: whether a start failed for want of time or for want of a way. The other columns stay the budget's
(a policy does not see the time, so an episode's first 300 steps are the same either way).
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
from jaxnav.experiment.stats import mcnemar_exact  # noqa: E402
from jaxnav.experiment.table8 import NEAR_M as NEAR, ended_2pi_off  # noqa: E402
from jaxnav.policy import actor_policy  # noqa: E402
from jaxnav.rollout import controller_policy, episodes_from, random_starts_for  # noqa: E402

STALL_M = 3.0  # metres driven in a whole episode below which a never-near truncated episode counts as stalled


def approach_row(name: str, out: dict, target, tol_xy: float, tol_theta: float, budget: int | None = None) -> dict:
    """Counts of the four outcomes, the box episodes that ended 2pi off the target heading, the never-near
    episodes that stalled (truncated, having driven under ``STALL_M``), and each never-near closest approach;
    with a ``budget`` of steps shorter than the episodes ran, the outcomes are those at the budget, and
    ``late`` lists the steps of the episodes that reached the target pose only after it."""
    row = {"policy": name, "n": len(out["ended"]), "reached": 0, "box": 0, "near": 0, "far": 0, "far_closest": [],
           "wrapped": 0, "stalled": 0, "ended_early": 0, "late": [], "kinds": []}
    for poses, steps, ended in zip(out["poses"], out["steps"], out["ended"]):
        if budget is not None and steps > budget:  # the same episode cut at the budget: truncated there
            row["late"] += [int(steps)] if ended == "reached" else []
            steps, ended = budget, "truncated"
        path = poses[: steps + 1]
        dx, dy = path[:, 0] - target[0], path[:, 1] - target[1]
        closest = float(np.hypot(dx, dy).min())
        in_box = np.any((np.abs(dx) < tol_xy) & (np.abs(dy) < tol_xy))
        kind = "reached" if ended == "reached" else "box" if in_box else "near" if closest <= NEAR else "far"
        row[kind] += 1
        row["kinds"].append(kind)
        if kind == "box":
            row["wrapped"] += ended_2pi_off(path[-1], ended, target, tol_xy, tol_theta)
        if kind == "far":
            row["far_closest"].append(closest)
            driven = np.hypot(*np.diff(path[:, :2], axis=0).T).sum()
            row["stalled"] += bool(ended == "truncated" and driven < STALL_M)
            row["ended_early"] += ended != "truncated"
    return row


def markdown(rows: list[dict], budget: int | None = None, max_steps: int | None = None) -> str:
    """The rows as a markdown table; with a ``budget`` and the longer ``max_steps`` the episodes ran, a column
    of those that reached the target pose only after the budget (and the steps they took)."""
    late = budget is not None and max_steps is not None and max_steps > budget
    header = ("| policy | starts | reached | in the 0.5 m box, not reached (of which ended 2pi off the heading) | "
              f"within {NEAR:g} m, not the box | never within {NEAR:g} m (median closest, m) | of which ended "
              "before the time (a collision, off the map, the theta limit) | "
              f"of which stalled (drove < {STALL_M:g} m) |")
    if late:
        header += f" reached after step {budget}, within {max_steps} (their steps) |"
    lines = [header, "|---|---|---|---|---|---|---|---|" + ("---|" if late else "")]
    for r in rows:
        far = f"{r['far']} ({np.median(r['far_closest']):.1f})" if r["far"] else "0"
        steps = f" ({', '.join(map(str, sorted(r['late'])))})" if r["late"] else ""
        lines.append(f"| {r['policy']} | {r['n']} | {r['reached']} | {r['box']} ({r['wrapped']}) | {r['near']} | "
                     f"{far} | {r['ended_early']} | {r['stalled']} |" + (f" {len(r['late'])}{steps} |" if late else ""))
    return "\n".join(lines)


KIND_COLORS = {"reached": "#2ca02c", "box": "#ff7f0e", "near": "#9467bd", "far": "#d62728"}
KIND_LABELS = {"reached": "reached", "box": "in the 0.5 m box, not reached", "near": f"within {NEAR:g} m, not the box",
               "far": f"never within {NEAR:g} m"}


def outcome_figure(panels: list[tuple[dict, dict]], params, starts, path: Path) -> None:
    """One map per row: each start coloured by its outcome at the budget, with the paths of those that did
    not reach the target pose (``panels``: (row, episodes) pairs)."""
    from matplotlib.lines import Line2D

    from jaxnav.render import draw, figure

    cols = min(3, len(panels))
    grid_rows = -(-len(panels) // cols)
    fig = figure((4.6 * cols, 4.8 * grid_rows), 100)
    for n, (row, out) in enumerate(panels):
        ax = fig.add_subplot(grid_rows, cols, n + 1)
        draw(ax, params, show_start=False, legend=False, title=f"{row['policy']}\n{row['reached']}/{row['n']} reached")
        for k, kind in enumerate(row["kinds"]):
            color = KIND_COLORS[kind]
            if kind != "reached":
                trail = out["poses"][k, : int(out["steps"][k]) + 1]
                ax.plot(trail[:, 0], trail[:, 1], "-", color=color, lw=0.7, alpha=0.7, zorder=3)
            ax.plot(starts[k, 0], starts[k, 1], "o", color=color, ms=3, zorder=4)
    handles = [Line2D([], [], color=c, marker="o", ms=4, label=KIND_LABELS[k]) for k, c in KIND_COLORS.items()]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8)
    fig.savefig(path, format="png", dpi=100, bbox_inches="tight")


def main(argv=None) -> int:
    """Print the table for the policy files given, and the controller on the first one's starts."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policies", nargs="+", type=Path,
                        help="policy files (.npz) written by eval.py --export-policies")
    parser.add_argument("--starts", type=int, default=50, help="random start poses (eval.py's sampler)")
    parser.add_argument("--seed", type=int, default=0, help="the sampler's seed (eval.py's --seed)")
    parser.add_argument("--margin", type=float, default=0.25, help="the sampler's margin in metres")
    parser.add_argument("--max-steps", type=int, default=0,
                        help="run the episodes this long and count those that reach the target only after the "
                             "policy's own budget (0: the budget, Table 5's 300 steps)")
    parser.add_argument("--figure", type=Path, default=None,
                        help="also draw each row's starts coloured by outcome, with the failed paths (PNG)")
    args = parser.parse_args(argv)
    if args.starts < 1:
        parser.error(f"--starts must be at least 1, got {args.starts}")
    if args.max_steps < 0:
        parser.error(f"--max-steps must be 0 or positive, got {args.max_steps}")
    rows, panels, first, budget = [], [], None, None

    def row(name, env, act, act_params, params, starts):
        """One table row: ``act``'s episodes from ``starts``, run to --max-steps and judged at the budget."""
        longer = params.replace(max_steps=max(args.max_steps, int(params.max_steps)))
        out = episodes_from(env, act, act_params, longer, starts, record=True)
        judged = approach_row(name, out, np.asarray(params.target, float), float(params.goal_tolerance_xy),
                              float(params.goal_tolerance_theta), budget=int(params.max_steps))
        panels.append((judged, {**out, "steps": np.minimum(out["steps"], int(params.max_steps))}))
        return judged

    for path in args.policies:
        try:
            policy = jaxnav.load_policy(path)
        except (OSError, ValueError) as err:
            parser.error(f"{path}: {err}")
        starts = random_starts_for(policy.params, args.starts, seed=args.seed, margin=args.margin)
        rows.append(row(label(path, args.policies), policy.env, actor_policy(policy.actor), policy.actor_params,
                        policy.params, starts))
        first = first or (policy, starts)
        budget = budget or int(policy.params.max_steps)
    policy, starts = first
    controllers = [("go-to-pose controller", {})]
    if policy.env.path_hint:
        controllers.append(("go-to-pose controller following the path hint", {"follow_path_hint": True}))
    for name, settings in controllers:
        controller = GoToPose.for_env(policy.env, policy.params, **settings)
        rows.append(row(name, policy.env, controller_policy(controller), None, policy.params, starts))
    print(markdown(rows, budget, args.max_steps))
    print(f"\n{together(rows)} of {len(starts)} starts reached by at least one of the rows; "
          f"{together(rows[:len(args.policies)])} by at least one of the policies")
    for policy_row in rows[:len(args.policies)]:
        print(paired(policy_row, rows[len(args.policies)]))
    for policy_row in rows[1:len(args.policies)]:  # e.g. a change against the policy it changes
        print(paired(policy_row, rows[0]))
    if args.figure:
        outcome_figure(panels, policy.params, starts, args.figure)
        print(f"wrote {args.figure}")
    return 0


def label(path: Path, paths: list[Path]) -> str:
    """A policy's row name: its file name, with its folder's name when another file given has the same name
    (eval.py exports each run's policies under the same names)."""
    return f"{path.parent.name}/{path.name}" if [p.name for p in paths].count(path.name) > 1 else path.name


def together(rows: list[dict]) -> int:
    """How many starts at least one of the rows reached within the budget (the rows share their starts)."""
    return int(np.any([np.asarray(r["kinds"]) == "reached" for r in rows], axis=0).sum())


def paired(a: dict, b: dict) -> str:
    """Row ``a`` against row ``b`` on their shared starts: the starts only one of them reached within the
    budget, and the exact McNemar p-value of the difference."""
    reached_a, reached_b = (np.asarray(r["kinds"]) == "reached" for r in (a, b))
    only_a, only_b = int((reached_a & ~reached_b).sum()), int((reached_b & ~reached_a).sum())
    return (f"{a['policy']} against the {b['policy']}: {int(reached_a.sum())} against {int(reached_b.sum())} of "
            f"{len(reached_a)}; {only_a} reached by the first alone, {only_b} by the second alone "
            f"(exact McNemar p = {mcnemar_exact(only_a, only_b):.3g})")


if __name__ == "__main__":
    sys.exit(main())
