"""What the planners (jaxnav.planner) cost: milliseconds per control step and env steps per second.

One control step of the MPPI planner is ``samples x horizon x iterations`` imagined env steps (``step_env``,
vmapped over the samples) and one real one; one of the time-to-go planner is ``speeds x turn_rates x hold``
imagined steps and the real one, after its value function is solved once (``build s``). Measured here for a
few settings (MPPI's SAMPLESxHORIZON, or ``time-to-go``), on
episodes from the paper start cut at ``--steps`` control steps (so every episode has the same length),
one episode at a time (``Planner.episode``) and ``--slots`` episodes at once (``Planner.episodes``, the
vmapped pool eval-style runs use). Each measurement compiles on a first call (timed apart), then takes
the best of ``--repeats`` timed calls.

    python benchmarks/planner_cost.py                       # prints the table
    python benchmarks/planner_cost.py --record              # ... and writes its section of benchmarks/RESULTS.md
    python benchmarks/planner_cost.py --settings 512x50 --slots 1,1000   # a GPU
    python benchmarks/planner_cost.py --quick               # smoke test of the script: tiny planners, seconds
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (LoadWatch, add_record_flags, command_line, cpu_model, git_state, log,  # noqa: E402
                     positive_int_list, refuse_busy_start, refuse_quick_record, report_section, set_log_role,
                     usable_cores)

SECTION_BEGIN = "<!-- planner_cost:begin -->"
SECTION_END = "<!-- planner_cost:end -->"
QUICK_SETTINGS = "4x2,time-to-go:2.5x1.0"  # --quick: a tiny MPPI and a coarse time-to-go grid


def parse_settings(text: str) -> list[str]:
    """'64x20,time-to-go' -> ['64x20', 'time-to-go'], each checked by ``planner_eval.parse_setting``."""
    from jaxnav.errors import JaxnavError
    from jaxnav.experiment.planner_eval import parse_setting

    out = []
    for part in (p.strip().lower() for p in text.split(",")):
        try:
            parse_setting(part)
        except JaxnavError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
        out.append(part)
    return out


def measure(planner, starts, slots: int, repeats: int) -> dict:
    """Compile time and the best of ``repeats`` timed calls: one episode (slots 1) or a pool of ``slots``."""
    def call():
        """One timed call; returns the control steps it took."""
        if slots == 1:
            return planner.episode(starts[0])["steps"]
        return int(planner.episodes(starts[:slots], batch=slots)["steps"].sum())

    t0 = time.perf_counter()
    call()
    first = time.perf_counter() - t0
    best, steps = float("inf"), 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        steps = call()
        best = min(best, time.perf_counter() - t0)
    o = planner.options
    if o["method"] == "mppi":
        imagined = o["samples"] * o["horizon"] * o["iterations"] + 1
    else:
        imagined = o["speeds"] * o["turn_rates"] * o["hold"] + 1
    return {"slots": slots, "control_steps": steps,
            "first_call_s": first, "best_s": best, "ms_per_control_step": 1000 * best / steps * slots,
            "control_steps_per_s": steps / best, "env_steps_per_s": imagined * steps / best}


def main(argv: list[str] | None = None) -> int:
    """Measure every setting and slot count, print the table and, with --record, write it into RESULTS.md."""
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--settings", type=parse_settings, default=None,
                   help="planners, comma-separated: MPPI's SAMPLESxHORIZON or time-to-go "
                        f"(default 32x20,64x20,128x30,256x40,time-to-go; quick {QUICK_SETTINGS})")
    p.add_argument("--slots", type=positive_int_list("slots"), default=None,
                   help="episodes at once: 1 is Planner.episode, more is Planner.episodes (default 1,16; quick 1,2)")
    p.add_argument("--steps", type=int, default=None, help="control steps per episode (default 30; quick 2)")
    p.add_argument("--repeats", type=int, default=None, help="timed calls after the compiling one (default 3; quick 1)")
    p.add_argument("--quick", action="store_true", help="smoke test of the script: tiny planners, short episodes")
    add_record_flags(p)
    args = p.parse_args(argv)
    refuse_quick_record(p, args)
    q = args.quick
    args.settings = args.settings or parse_settings(QUICK_SETTINGS if q else "32x20,64x20,128x30,256x40,time-to-go")
    args.slots = args.slots or ([1, 2] if q else [1, 16])
    args.steps = args.steps or (2 if q else 30)
    args.repeats = args.repeats or (1 if q else 3)
    if args.steps < 1 or args.repeats < 1:
        p.error("--steps and --repeats must be at least 1")
    set_log_role("planner_cost")

    import jax
    import numpy as np

    import jaxnav
    from jaxnav.experiment.planner_eval import parse_setting, planner_label
    from jaxnav.planner import make_planner
    from jaxnav.rollout import random_starts_for

    watch = LoadWatch()
    refuse_busy_start(args, watch)
    env, params = jaxnav.make("paper")
    params = params.replace(max_steps=args.steps)
    starts = np.concatenate([np.asarray(params.start)[None], random_starts_for(params, max(args.slots) - 1)])
    rows, grids = [], []
    for setting in args.settings:
        log(f"{setting}: building")
        t0 = time.perf_counter()
        planner = make_planner(env, params, **parse_setting(setting))
        built = time.perf_counter() - t0  # the time-to-go planner solves its value function here
        if planner.time_to_go:
            grids.append(" x ".join(map(str, planner.time_to_go.values.shape)))
        for slots in args.slots:
            log(f"{setting}, {slots} slot(s)")
            rows.append({"label": planner_label(setting), "build_s": built if planner.time_to_go else None,
                         **measure(planner, starts, slots, args.repeats)})
    watch.stop()

    device = jax.devices()[0]
    lines = [SECTION_BEGIN, "## Planner cost (jaxnav.planner)", "",
             "| planner | episodes at once | ms per control step | control steps/s | env steps/s "
             "| first call s | build s |", "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        build = "–" if r["build_s"] is None else f"{r['build_s']:.1f}"
        lines.append(f"| {r['label']} | {r['slots']} | {r['ms_per_control_step']:.1f} | "
                     f"{r['control_steps_per_s']:,.0f} | {r['env_steps_per_s']:,.0f} | {r['first_call_s']:.1f} "
                     f"| {build} |")
    lines += ["",
              f"- Command: `{command_line(__file__, argv)}`, from the repository root; code "
              f"{git_state(['jaxnav', 'benchmarks/planner_cost.py'])}",
              f"- Machine: {cpu_model()}, {usable_cores()} usable cores; jax {jax.__version__}, backend "
              f"`{jax.default_backend()}` ({device.device_kind})",
              f"- Load before: `{watch.before}`; after: `{watch.after}`"
              + (f", other work {watch.others:.2f} cores during the run" if watch.others is not None else "")
              + f" (the best of {args.repeats} timed calls is kept)",
              f"- Task: `jaxnav.make(\"paper\")`, episodes from the paper start and eval.py's first random "
              f"starts, cut at {args.steps} control steps. A control step is samples x horizon imagined "
              "`step_env` calls plus the real one (time-to-go: 3 speeds x 5 turn rates x 2 held steps plus the "
              "real one); env steps/s counts both. With several episodes at once, ms per control step is the wall "
              "time of one control step of all of them. Build s: solving the time-to-go value function "
              f"(`jaxnav.time_to_go`, {', '.join(grids) or 'no'} cells), once per planner.",
              SECTION_END]
    return report_section(lines, args, watch)


if __name__ == "__main__":
    sys.exit(main())
