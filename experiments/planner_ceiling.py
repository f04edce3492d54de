"""The ceiling: the planners' success on eval.py's random starts, by planner and start heading.

    python experiments/planner_ceiling.py --starts 1000 --settings time-to-go --headings wrapped,high,legal --batch 1000
    python experiments/planner_ceiling.py --starts 100 --settings 64x20,128x30 --max-steps 800
    python experiments/planner_ceiling.py --starts 1000 --settings 128x30,256x40,512x50 --batch 1000   # a GPU

The starts are eval.py's (``jaxnav.rollout.random_starts_for``, seed 0: the same poses as
``eval.py --starts N --headings H``) for each heading range H of ``--headings``: ``wrapped``, [-pi, pi)
(eval.py's default), ``high``, (pi, 2pi), and ``legal``, (-2pi, 2pi); the positions are the same in every
range. Each episode runs up to ``--max-steps`` steps; its outcome within 300 steps is read off the same
episode (neither planner looks at the step count, so its first 300 steps do not depend on the limit). For the
time-to-go planner the JSON also holds its value function's own estimate at each start (``predicted_steps``)
and how many of them it puts within 300 steps.

Failures are split by cause: ``collision``, ``off_map``, ``theta_limit`` (the heading wound past
+-2 pi), ``heading`` (the step limit came with the robot within the position tolerance of the target
and its unwrapped heading not: it had not finished winding) and ``time`` (the step limit came
elsewhere). Within 300 steps, an episode still running at step 300 is ``time`` or ``heading`` by where
it stopped had the limit been 300, which is not recorded: it is counted as ``still running``, split by
how it ended later (``jaxnav.planner.failure_cause``).

The task is a policy's (``--task``, default ``remedy-seed0``: its robot, map, margins and endings), or
``paper`` for ``jaxnav.make("paper")``. A planner knows the map (its cost is computed on the map and it
steps the true env); a policy does not. Prints a table and writes the JSON (``--out``).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

import jaxnav
from jaxnav.errors import JaxnavError
from jaxnav.experiment.planner_eval import parse_setting, planner_label
from jaxnav.experiment.stats import wilson_interval
from jaxnav.planner import CAUSES, failure_cause, make_planner
from jaxnav.rollout import HEADINGS, random_starts_for
from jaxnav.time_to_go import UNREACHABLE

LIMIT = 300  # Table 5's episode length: the step limit eval.py's success rate is measured under


def cpu_model() -> str:
    """The CPU's model name (Linux), else 'unknown'."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return "unknown"
    return next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "unknown")


def parse_settings(text: str) -> list[str]:
    """'128x30,time-to-go' -> ['128x30', 'time-to-go']: planner settings (``planner_eval.parse_setting``)."""
    out = []
    for part in (p.strip() for p in text.split(",")):
        try:
            parse_setting(part)
        except JaxnavError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
        out.append(part.lower())
    return out


def load_task(task: str):
    """(env, params, name) of a policy (``jaxnav.load_policy``: a committed one's name or a file), or of
    ``jaxnav.make("paper")`` for 'paper'."""
    if task == "paper":
        env, params = jaxnav.make("paper")
        return env, params, "paper"
    policy = jaxnav.load_policy(task)
    return policy.env, policy.params, task


def heading_starts(params, n: int, ranges) -> dict[str, np.ndarray]:
    """eval.py's n starts (seed 0) for each heading range named in ``ranges``."""
    return {h: random_starts_for(params, n, seed=0, headings=h) for h in ranges}


def summarize(out: dict, params) -> dict:
    """Success within 300 steps and within the episodes' step limit, with failures split by cause."""
    ended, steps, final = out["ended"], np.asarray(out["steps"]), np.asarray(out["final_pose"])
    n = len(ended)
    causes = [None if e == "reached" else failure_cause(e, p, params) for e, p in zip(ended, final)]
    steps = [int(s) for s in steps]
    reached_by_limit = sum(e == "reached" and s <= LIMIT for e, s in zip(ended, steps))
    within = {"reached": int(reached_by_limit)}
    running = [i for i in range(n) if steps[i] > LIMIT]
    for c in CAUSES:
        within[c] = int(sum(causes[i] == c and steps[i] <= LIMIT for i in range(n)))
    later = collections.Counter("reached" if ended[i] == "reached" else causes[i] for i in running)
    within["still running"] = {"total": len(running), **{k: later[k] for k in ("reached", *CAUSES) if later[k]}}
    unlimited = {"reached": sum(e == "reached" for e in ended), **{c: causes.count(c) for c in CAUSES}}
    reached_steps = [s for e, s in zip(ended, steps) if e == "reached"]
    return {"starts": n, "within_300": within, "within_max_steps": unlimited,
            "success_300": within["reached"] / n, "success_max_steps": unlimited["reached"] / n,
            "wilson_300": wilson_interval(within["reached"], n),
            "median_steps_reached": float(np.median(reached_steps)) if len(reached_steps) else None}


FIGURE_HEADINGS = (3 * np.pi / 2, np.pi / 2, -np.pi / 2)  # the target's, and a half and a whole turn short of it
HEADING_NAMES = ("3\u03c0/2 (the target's)", "\u03c0/2", "-\u03c0/2")


def time_to_go_figure(planner, params, episodes: dict, path: Path) -> None:
    """The value function over the map at three headings (the target's and one and two half turns short of it),
    with the planner's path from the paper start on the first and, on each, the starts it did not reach
    within 300 steps (``episodes``: heading range -> (starts, outcome))."""
    from matplotlib.lines import Line2D

    from jaxnav.render import draw, figure

    ttg = planner.time_to_go
    paper = planner.episode()  # from the paper start
    values = np.asarray(ttg.values)
    low, cell = np.asarray(ttg.low), np.asarray(ttg.cell)
    edges = [low[d] - cell[d] / 2 for d in range(2)]
    extent = (edges[0], edges[0] + cell[0] * values.shape[0], edges[1], edges[1] + cell[1] * values.shape[1])
    fig = figure((4.8 * len(FIGURE_HEADINGS), 4.6), 100)
    for n, heading in enumerate(FIGURE_HEADINGS):
        ax = fig.add_subplot(1, len(FIGURE_HEADINGS), n + 1)
        k = int(np.clip(round((heading - low[2]) / cell[2]), 0, values.shape[2] - 1))
        shown = np.ma.masked_greater_equal(values[:, :, k].T, 0.5 * UNREACHABLE)  # failing cells: the map shows
        trail = {"trajectory": [paper["poses"]], "labels": [f"the paper start: {paper['ended']}, {paper['steps']} "
                                                            "steps"]} if n == 0 else {}
        draw(ax, params, show_start=False, legend=n == 0, title=f"heading {HEADING_NAMES[n]}", **trail)
        image = ax.imshow(shown, origin="lower", extent=extent, cmap="viridis", vmin=0, vmax=300, zorder=0.5)
        missed = [s[i] for s, out in episodes.values() for i, e in enumerate(out["ended"])
                  if not (e == "reached" and out["steps"][i] <= LIMIT)]
        if missed:
            xy = np.asarray(missed)
            ax.plot(xy[:, 0], xy[:, 1], "x", color="#d62728", ms=5, zorder=6)
    fig.colorbar(image, ax=fig.axes, shrink=0.8, label="fewest env steps to the target pose")
    handles = [Line2D([], [], color="#d62728", marker="x", ls="",
                      label="a start not reached within 300 steps, from any heading range run")]
    fig.legend(handles=handles, loc="lower center", fontsize=8)
    fig.savefig(path, format="png", dpi=100, bbox_inches="tight")


def main(argv=None) -> int:
    """Run the planner on the starts for every setting and heading range; print the table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=100, help="random start poses (default 100; eval.py's are 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the planner's sampling noise (default 0)")
    parser.add_argument("--settings", type=parse_settings, default=parse_settings("64x20,128x30"),
                        help="planners, comma-separated: MPPI's SAMPLESxHORIZON or time-to-go (default 64x20,128x30)")
    parser.add_argument("--headings", default="wrapped,high",
                        help="heading ranges, comma-separated: wrapped ([-pi, pi), eval.py's default), high "
                             "((pi, 2pi)), legal ((-2pi, 2pi)) (default wrapped,high)")
    parser.add_argument("--max-steps", type=int, default=800, help="step limit of each episode (default 800)")
    parser.add_argument("--task", default="remedy-seed0",
                        help="a policy (a committed one's name or a file) whose task the planner runs on, or "
                             "'paper' (default remedy-seed0)")
    parser.add_argument("--batch", type=int, default=25, help="episodes run at once (vmapped slots; default 25)")
    parser.add_argument("--out", type=Path, default=Path("planner_ceiling.json"), help="the JSON written")
    parser.add_argument("--figure", type=Path, default=None,
                        help="with a time-to-go setting: draw its value function and the starts it missed (PNG)")
    args = parser.parse_args(argv)
    if args.max_steps < LIMIT:
        parser.error(f"--max-steps must be at least {LIMIT}")
    ranges = [h.strip() for h in args.headings.split(",") if h.strip()]
    if not ranges or any(h not in HEADINGS for h in ranges):
        parser.error(f"--headings takes {', '.join(HEADINGS)}, got {args.headings!r}")
    env, params, task = load_task(args.task)
    params = params.replace(max_steps=args.max_steps)
    starts = heading_starts(params, args.starts, ranges)
    results = {"command": " ".join(["python", "experiments/planner_ceiling.py", *(sys.argv[1:] if argv is None
                                                                                  else argv)]),
               "task": task, "max_steps": args.max_steps, "starts": args.starts, "seed": args.seed,
               "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "jax": jax.__version__,
                           "backend": jax.default_backend()},
               "runs": []}
    if args.figure and not any(parse_setting(s)["method"] == "time-to-go" for s in args.settings):
        parser.error("--figure draws a time-to-go planner's value function: add a time-to-go setting")
    rows = []
    drawn = None  # the first time-to-go planner, with its episodes by heading range
    for setting in args.settings:
        options = parse_setting(setting)
        if options["method"] == "mppi":
            options["seed"] = args.seed
        t0 = time.perf_counter()
        planner = make_planner(env, params, **options)
        built = time.perf_counter() - t0  # the time-to-go planner's value function; MPPI builds nothing
        for heading in ranges:
            t0 = time.perf_counter()
            out = planner.episodes(starts[heading], batch=args.batch)
            seconds = time.perf_counter() - t0
            summary = summarize(out, params)
            run = {"setting": setting, "label": planner_label(setting), "headings": heading,
                   "seconds": round(seconds, 1), "build_seconds": round(built, 1), **summary,
                   "episodes": {"ended": out["ended"], "steps": np.asarray(out["steps"]).tolist()}}
            if planner.time_to_go is not None and (drawn is None or drawn[0] is planner):
                drawn = (planner, {**(drawn[1] if drawn else {}), heading: (starts[heading], out)})
            if planner.time_to_go is not None:  # the value function's own estimate at each start
                predicted = np.asarray(planner.time_to_go.at(starts[heading]))
                run["predicted_within_300"] = int((predicted <= LIMIT).sum())
                run["predicted_steps"] = [round(float(v), 1) for v in predicted]
                run["sweeps"], run["converged"] = planner.time_to_go.sweeps, planner.time_to_go.converged
            results["runs"].append(run)
            rows.append(run)
            print(f"{setting} {heading}: {100 * summary['success_300']:.1f} % within 300, "
                  f"{100 * summary['success_max_steps']:.1f} % within {args.max_steps} ({seconds:.0f} s)",
                  file=sys.stderr, flush=True)
            # After every run, so a run cut off keeps what it measured.
            args.out.write_text(json.dumps(results, indent=1, default=int))

    if args.figure:
        time_to_go_figure(drawn[0], params, drawn[1], args.figure)
    lim = args.max_steps
    print(f"Planners (they know the map) on {task}: {args.starts} of eval.py's starts, episodes up to {lim} steps")
    print(f"| planner | headings | reached <= 300 (95 % CI) | failures <= 300 | reached <= {lim} | "
          f"failures <= {lim} | median steps | s |")
    print("|---|---|---|---|---|---|---:|---:|")
    for r in rows:
        low, high = r["wilson_300"]
        w = r["within_300"]
        fails = ", ".join(f"{k} {w[k]}" for k in CAUSES if w[k])
        running = w["still running"]
        if running["total"]:
            later = ", ".join(f"{k} {v}" for k, v in running.items() if k != "total")
            fails = (fails + "; " if fails else "") + f"still running {running['total']} (then {later})"
        u = r["within_max_steps"]
        ufails = ", ".join(f"{k} {u[k]}" for k in CAUSES if u[k]) or "-"
        print(f"| {r['label']} | {r['headings']} | {w['reached']}/{r['starts']} = "
              f"{100 * r['success_300']:.1f} % ({100 * low:.0f}-{100 * high:.0f}) | {fails or '-'} | "
              f"{u['reached']}/{r['starts']} | {ufails} | {r['median_steps_reached']} | {r['seconds']:.0f} |")
    print(f"wrote {args.out}" + (f" and {args.figure}" if args.figure else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
