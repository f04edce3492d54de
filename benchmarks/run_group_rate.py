"""Training rate of one core by run group: the same runs vmapped all together or in groups (``--run-group``).

    python benchmarks/run_group_rate.py                  # RFAC, RFWAC x 5 seeds, groups 0, 2, 5, core 1
    python benchmarks/run_group_rate.py --record         # also writes the table into benchmarks/RESULTS.md
    python benchmarks/run_group_rate.py --quick          # smoke test of the script: a tiny SAC, seconds

Each group size is measured in its own process started on one core alone with single-threaded XLA (the
layout of ``taskset -c k python train.py``, or a ``--one-core-workers`` worker), one after another: the
Trainer's compiled chunk of the paper task, timed after a few chunks so every buffer holds a minibatch.
A run's float results depend on its group's size, so the group is chosen when a run starts, never
changed on resume; this measures what the choice costs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from _common import (QUICK_SAC, REPO, LoadWatch, add_record_flags, command_line, cpu_model, git_state,
                     positive_int_list, refuse_busy_start, refuse_quick_record, report_section)

BEGIN, END = "<!-- run-group:begin -->", "<!-- run-group:end -->"


def measure(seeds: int, group: int, steps: int, warm: int, chunks: int, quick: bool = False) -> dict:
    """In this process: compile, warm up, and time the chunk for RFAC, RFWAC x ``seeds`` at ``group``."""
    import jax

    import jaxnav
    from jaxnav.experiment.runs import build_runs
    from jaxnav.sac import SACConfig, Trainer

    env, params = jaxnav.make("paper")
    batched, keys, _ = build_runs(params, ["RFAC", "RFWAC"], list(range(seeds)))
    trainer = Trainer(SACConfig(chunk_steps=steps, run_group=group, **(QUICK_SAC if quick else {})), env, batched)
    states = trainer.init(keys)
    compile_s = trainer.compile(states)
    for _ in range(warm):
        states = jax.block_until_ready(trainer.chunk(states))
    seconds = []
    for _ in range(chunks):
        tic = time.perf_counter()
        states = jax.block_until_ready(trainer.chunk(states))
        seconds.append(time.perf_counter() - tic)
    runs = 2 * seeds
    return {"group": group, "runs": runs, "compile_s": compile_s, "seconds": seconds,
            "best": runs * steps / min(seconds), "median": runs * steps / sorted(seconds)[len(seconds) // 2]}


def main(argv=None) -> int:
    """Measure every group size in a fresh one-core process, print the table, optionally record it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=None,
                        help="seeds of RFAC and RFWAC (default 5: 10 runs; quick 1: 2 runs)")
    parser.add_argument("--groups", type=positive_int_list("--groups", allow_zero=True), default=None,
                        help="run groups to measure, comma list; 0 = all runs in one vmap (default 0,2,5; quick 0,1)")
    parser.add_argument("--steps", type=int, default=None, help="env steps per compiled chunk (default 200; quick 8)")
    parser.add_argument("--warm", type=int, default=None, help="untimed chunks first (default 3; quick 1)")
    parser.add_argument("--chunks", type=int, default=None, help="timed chunks (default 3; quick 1)")
    parser.add_argument("--quick", action="store_true",
                        help="smoke test of the script: 2 runs of a tiny SAC (_common.QUICK_SAC), short chunks")
    parser.add_argument("--core", type=int, default=None, help="the core to use (default: the last usable one)")
    add_record_flags(parser)
    parser.add_argument("--measure-group", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    q = args.quick
    args.seeds = args.seeds or (1 if q else 5)
    args.groups = args.groups or ([0, 1] if q else [0, 2, 5])
    args.steps, args.warm = args.steps or (8 if q else 200), args.warm if args.warm is not None else (1 if q else 3)
    args.chunks = args.chunks or (1 if q else 3)
    if args.measure_group is not None:  # the measuring child
        print(json.dumps(measure(args.seeds, args.measure_group, args.steps, args.warm, args.chunks, q)))
        return 0
    refuse_quick_record(parser, args)
    runs = 2 * args.seeds
    bad = [g for g in args.groups if g and runs % g]
    if bad:
        parser.error(f"--groups {bad} do not divide the {runs} runs")
    from jaxnav.experiment.workers import SINGLE_THREAD_XLA, started_on_core

    usable = sorted(os.sched_getaffinity(0))
    core = usable[-1] if args.core is None else args.core
    if core not in usable:
        parser.error(f"--core {core} is not one of the usable cores {usable}")
    watch = LoadWatch()
    refuse_busy_start(args, watch)
    results = []
    for group in args.groups:
        command = started_on_core(core, [__file__, "--seeds", str(args.seeds), "--steps", str(args.steps), "--warm",
                                         str(args.warm), "--chunks", str(args.chunks), "--measure-group", str(group),
                                         *(["--quick"] if q else [])])
        proc = subprocess.run(command, cwd=REPO, capture_output=True, text=True,
                              env=dict(os.environ, XLA_FLAGS=SINGLE_THREAD_XLA))
        if proc.returncode != 0:
            raise SystemExit(f"group {group} failed: {proc.stderr.strip()[-500:]}")
        results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        r = results[-1]
        print(f"group {group}: {r['best']:.1f} env steps/s (median {r['median']:.1f}), compile {r['compile_s']:.1f} s",
              flush=True)
    watch.stop()
    base = results[0]["best"]
    lines = [BEGIN, "## One core's rate by run group", "",
             f"`{command_line(__file__, argv if argv is not None else sys.argv[1:])}` on {cpu_model()}, core {core} "
             f"alone with single-threaded XLA, load {os.getloadavg()[0]:.1f} when done, jaxnav "
             f"{git_state(['jaxnav'])}. RFAC, RFWAC x {args.seeds} seeds ({runs} runs), the Trainer's chunk of "
             f"{args.steps} steps after {args.warm} untimed chunks, best of {args.chunks}. Load before: "
             f"`{watch.before}`; after: `{watch.after}`"
             + (f"; other work {watch.others:.2f} cores during the run." if watch.others is not None else "."), "",
             "| run group | groups | env steps/s (median) | vs first | compile (s) |", "|---|---|---|---|---|"]
    for r in results:
        groups = runs // r["group"] if r["group"] else 1
        lines.append(f"| {r['group']} | {groups} | {r['best']:.1f} ({r['median']:.1f}) | {r['best'] / base:.2f}x | "
                     f"{r['compile_s']:.1f} |")
    return report_section([*lines, END], args, watch)


if __name__ == "__main__":
    raise SystemExit(main())
