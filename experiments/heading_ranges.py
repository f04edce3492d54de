"""Every committed policy, the go-to-pose controller and a planner on the same random starts, by heading range.

    python experiments/heading_ranges.py --starts 1000 --planner-starts 200 --headings wrapped,high
    python experiments/heading_ranges.py --starts 1000 --planner-starts 1000 --planner time-to-go --batch 1000

The starts are eval.py's (``jaxnav.rollout.random_starts_for``, ``--seed``, margin 0.25 m), one set per heading
range (``eval.py --starts N --headings H``): ``wrapped`` [-pi, pi), eval.py's default; ``high`` (pi, 2pi);
``legal`` (-2pi, 2pi). The positions are the same in every range. Each committed policy
(``jaxnav.load_policy``) drives deterministic episodes from all ``--starts`` on its own task; the go-to-pose
controller drives them on each task the policies come from (the paper's robot, and the remedy's forward-only
robot with its margins); the planner (``jaxnav.planner``: ``--planner`` SxH for MPPI's samples x horizon, or
``time-to-go`` for the time-to-go planner) drives the first
``--planner-starts`` of them on the tasks of ``--planner-tasks``, which are the first starts of the larger set
(the sampler draws in order). Every episode has its task's own step limit (Table 5: 300 steps).

Failures are split by cause (``jaxnav.planner.failure_cause``): ``collision``, ``off_map``, ``theta_limit``
(the heading wound past +-2 pi), ``heading`` (the step limit came inside the target's position box with the
unwrapped heading not yet wound to 3 pi/2) and ``time`` (it came elsewhere). The planner knows the map (its cost
is computed on the map and it steps the true env); a policy sees only its observation. Prints the markdown
tables and writes the JSON (``--out``).
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
import jaxnav  # noqa: E402
from jaxnav.controller import GoToPose  # noqa: E402
from jaxnav.errors import JaxnavError  # noqa: E402
from jaxnav.experiment.planner_eval import KNOWS_MAP, TIME_TO_GO_KNOWS_MAP, parse_setting, planner_label  # noqa: E402,E501
from jaxnav.experiment.stats import wilson_interval  # noqa: E402
from jaxnav.planner import CAUSES, failure_cause, make_planner  # noqa: E402
from jaxnav.policy import actor_policy  # noqa: E402
from jaxnav.rollout import HEADINGS, controller_policy, episodes_from, random_starts_for  # noqa: E402

POLICIES = ("RFAC-seed0", "RFAC-seed3", "RFWAC-seed0", "RFWAC-seed3", "RFWSR-seed0", "RFWSRAC-seed0", "remedy-seed0")
# The controller runs once on each task the policies come from, named by a policy of that task.
TASKS = {"RFAC-seed0": "paper robot", "remedy-seed0": "remedy's forward-only robot"}


def outcome(name: str, kind: str, task: str, out: dict, params, planner_n: int) -> dict:
    """Reached counts on all starts and on the planner's first ``planner_n``, with failures by cause."""
    ended = list(out["ended"])
    reached = [e == "reached" for e in ended]
    causes = [None if r else failure_cause(e, p, params) for r, e, p in zip(reached, ended, out["final_pose"])]

    def part(k: int) -> dict:
        """The counts over the first ``k`` starts."""
        count = collections.Counter(causes[:k])
        return {"n": k, "reached": int(sum(reached[:k])), "interval": wilson_interval(int(sum(reached[:k])), k),
                "failures": {c: int(count[c]) for c in CAUSES}}

    return {"name": name, "kind": kind, "task": task, "all": part(len(ended)),
            "planner_starts": part(min(planner_n, len(ended))), "reached_per_start": reached}


def rate(part: dict) -> str:
    """'k/n = r % (lo-hi)', or '-' for no starts."""
    if not part["n"]:
        return "-"
    low, high = part["interval"]
    return (f"{part['reached']}/{part['n']} = {100 * part['reached'] / part['n']:.1f} % "
            f"({100 * low:.0f}-{100 * high:.0f})")


def failures(part: dict) -> str:
    """'time 3, heading 2' (or '-')."""
    return ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in part["failures"].items() if v) or "-"


def markdown(rows: list[dict], ranges, n: int, m: int, setting: str) -> str:
    """One table per heading range: every row on all starts and, with a planner (``m`` > 0), on its starts."""
    lines = []
    for h in ranges:
        planner = f", the first {m} of them for the planner ({setting})" if m else ""
        subset = f" | reached, the first {m} (95 % CI) | failures" if m else ""
        lines += [f"Headings {h} {HEADINGS[h][1]}: {n} starts for the policies and controllers{planner}", "",
                  f"| | task | reached, {n} starts (95 % CI) | failures{subset} |",
                  "|---|---|---|---|" + ("---|---|" if m else "")]
        for r in (r for r in rows if r["headings"] == h):
            name = r["name"] + (" (knows the map)" if r["kind"] == "planner" else "")
            whole = r["all"] if r["kind"] != "planner" else None
            cells = [name, r["task"], rate(whole) if whole else "-", failures(whole) if whole else "-"]
            if m:
                cells += [rate(r["planner_starts"]), failures(r["planner_starts"])]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run every row on every heading range; print the tables, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=1000, help="random starts for policies and controllers (1000)")
    parser.add_argument("--planner-starts", type=int, default=100,
                        help="the first M of them for the planner (default 100; 0: no planner)")
    parser.add_argument("--planner", default="128x30",
                        help="the planner: MPPI's SAMPLESxHORIZON (default 128x30) or time-to-go")
    parser.add_argument("--planner-tasks", default="remedy-seed0",
                        help="policies whose tasks the planner runs on, comma-separated (default remedy-seed0)")
    parser.add_argument("--batch", type=int, default=25, help="planner episodes run at once (default 25)")
    parser.add_argument("--headings", default="wrapped,high", help="heading ranges, comma-separated (wrapped,high)")
    parser.add_argument("--policies", default=",".join(POLICIES), help="committed policies (default: every one)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the starts and of the planner (eval.py's --seed)")
    parser.add_argument("--out", type=Path, default=Path("heading_ranges.json"), help="the JSON written")
    args = parser.parse_args(argv)
    ranges = [h.strip() for h in args.headings.split(",") if h.strip()]
    if not ranges or any(h not in HEADINGS for h in ranges):
        parser.error(f"--headings takes {', '.join(HEADINGS)}, got {args.headings!r}")
    if args.starts < 1 or not 0 <= args.planner_starts <= args.starts:
        parser.error("--starts must be >= 1 and --planner-starts in [0, --starts]")
    try:
        options = parse_setting(args.planner)
    except JaxnavError as err:
        parser.error(f"--planner: {err}")
    if options["method"] == "mppi":
        options["seed"] = args.seed
    planner_name = planner_label(args.planner)
    note = KNOWS_MAP if options["method"] == "mppi" else TIME_TO_GO_KNOWS_MAP
    planners = {}  # per task: the time-to-go planner's value function is solved once for every heading range
    policies = {name: jaxnav.load_policy(name) for name in args.policies.split(",") if name}
    planner_tasks = [t for t in args.planner_tasks.split(",") if t] if args.planner_starts else []
    tasks = {t: jaxnav.load_policy(t) for t in {*TASKS, *planner_tasks}}
    results = {"command": " ".join(["python", "experiments/heading_ranges.py", *(sys.argv[1:] if argv is None
                                                                                  else argv)]),
               "starts": args.starts, "planner_starts": args.planner_starts, "planner": args.planner,
               "seed": args.seed, "note": f"the planner: {note}", "rows": []}
    for h in ranges:
        for name, policy in policies.items():
            starts = random_starts_for(policy.params, args.starts, seed=args.seed, headings=h)
            out = episodes_from(policy.env, actor_policy(policy.actor), policy.actor_params, policy.params, starts)
            row = outcome(name, "policy", name, out, policy.params, args.planner_starts)
            results["rows"].append({"headings": h, **row})
            print(f"{h} {name}: {rate(row['all'])}", file=sys.stderr, flush=True)
        for task, label in TASKS.items():
            policy = tasks[task]
            starts = random_starts_for(policy.params, args.starts, seed=args.seed, headings=h)
            act = controller_policy(GoToPose.for_env(policy.env, policy.params))
            out = episodes_from(policy.env, act, None, policy.params, starts)
            row = outcome("go-to-pose controller", "controller", f"{task}'s ({label})", out, policy.params,
                          args.planner_starts)
            results["rows"].append({"headings": h, **row})
            print(f"{h} controller on {task}: {rate(row['all'])}", file=sys.stderr, flush=True)
        for task in planner_tasks:
            policy = tasks[task]
            starts = random_starts_for(policy.params, args.planner_starts, seed=args.seed, headings=h)
            t0 = time.perf_counter()
            if task not in planners:
                planners[task] = make_planner(policy.env, policy.params, **options)
            out = planners[task].episodes(starts, batch=args.batch)
            seconds = time.perf_counter() - t0
            row = outcome(planner_name, "planner", task, out, policy.params, args.planner_starts)
            results["rows"].append({"headings": h, "seconds": round(seconds, 1), **row})
            print(f"{h} planner on {task}: {rate(row['all'])} ({seconds:.0f} s)", file=sys.stderr, flush=True)
            args.out.write_text(json.dumps(results, indent=1))  # after each planner run, so a cut run keeps it
    args.out.write_text(json.dumps(results, indent=1))
    print(f"Every committed policy, the go-to-pose controller and the {planner_name} (which knows the map; a policy "
          f"does not) on eval.py's random starts (seed {args.seed}); `{results['command']}`\n")
    print(markdown(results["rows"], ranges, args.starts, args.planner_starts, args.planner))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
