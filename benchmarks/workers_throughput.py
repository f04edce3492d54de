"""Training throughput of one process against one process per core (``--workers``), for the four paper runs.

    python benchmarks/workers_throughput.py                 # 1 and 2 workers, 20 episodes each, prints a table
    python benchmarks/workers_throughput.py --record        # also writes the section into benchmarks/RESULTS.md
    python benchmarks/workers_throughput.py --baseline 249a799 --no-peers --no-one-core   # against a commit
    python benchmarks/workers_throughput.py --quick         # smoke test of the script: smoke-sized runs

``--workers N`` starts the N processes of one local jax.distributed job. ``--baseline COMMIT`` also measures
every layout with that commit's train.py (a temporary ``git worktree``), the two alternating layout by
layout so the load of a shared machine falls on both alike, with their metrics compared byte for byte.

Each configuration is a real ``train.py`` run (paper preset, ``--run-group 2``, so both layouts compute the
same bits) into a temporary directory; its ``summary.json`` gives env steps over the training wall time
with compilation excluded. Each worker count above one is measured twice: plain workers (XLA starts seeing
every core, so they compute one process's bits) and ``--one-core-workers`` (pinned from the start, so XLA
compiles for one core: faster, other bits). Beside it, at the same layout (n processes, each on its own
core with single-threaded XLA, the four runs split over them), the floor (the bare vmapped update, from
train_throughput.py's measuring worker) and stable-baselines3 (one learner per process, one torch thread),
their rates summed over the processes. The metrics of the layouts are compared byte for byte, and the paper preset's
projected wall time on this machine is the measured rate applied to the paper run's env steps
(``PAPER_RUN_STEPS``). Run it on a quiet machine: every core is used (``--record`` refuses a busy one).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import (REPO, LoadWatch, add_record_flags, baseline_checkout, command_line, cpu_model,
                     git_state, peer_env, positive_int_list, refuse_busy_start, refuse_quick_record,
                     report_section)
from _turns import Turns

RUNS = 4  # the four paper runs

# The env steps of the 1000-episode paper run that docs/results/paper publishes (its config.json there; the
# count is its summary.json's env_steps, as the README reported the run when it finished, commit 3130d10).
PAPER_RUN_STEPS = 1_188_338
BEGIN, END = "<!-- workers:begin -->", "<!-- workers:end -->"


QUICK_TRAIN = ["--preset", "smoke"]  # --quick: train.py's smoke-sized runs (the four rewards, tiny networks)


def run(workers: int, one_core: bool, episodes: int, out: Path, root: Path = REPO, quick: bool = False) -> dict:
    """One training run with the train.py of the checkout at ``root``; its summary.json."""
    command = [sys.executable, str(root / "train.py"), *(QUICK_TRAIN if quick else []), "--episodes", str(episodes),
               "--run-group", "2", "--workers", str(workers), "--no-progress", "--no-evaluate", "--out", str(out)]
    if one_core:
        command.append("--one-core-workers")
    env = dict(os.environ, PYTHONPATH=str(root))  # that checkout's jaxnav, in train.py and in its workers
    proc = subprocess.run(command, cwd=root, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"train.py failed ({workers} workers): {proc.stderr.strip()[-500:]}")
    return json.loads((out / "summary.json").read_text())


def slot_use(out: Path, workers: int) -> float:
    """The share of the compiled chunks' step slots that were env steps in the run at ``out``.

    The runs of one process advance in lockstep, chunk by chunk, until the last of them finishes, so a
    run done early and the end of the last chunk are computed and discarded. A short benchmark run pays
    for a partly used last chunk that a 1000-episode run (some 300 chunks a run) does not.
    """
    import csv
    import math

    from jaxnav.experiment.runs import shard_indices

    config = json.loads((out / "config.json").read_text())
    labels = json.loads((out / "summary.json").read_text())["runs"]
    steps = dict.fromkeys(labels, 0)
    with open(out / "metrics.csv", newline="") as f:
        for row in csv.DictReader(f):
            steps[f"{row['reward']}/seed{row['seed']}"] += int(row["steps"])
    chunk, slots = int(config["chunk_steps"]), 0
    for k in range(workers):
        mine = [steps[labels[i]] for i in shard_indices(len(labels), k, workers, int(config["run_group"]))]
        slots += math.ceil(max(mine) / chunk) * chunk * len(mine)
    return sum(steps.values()) / slots


def concurrent_workers(kind: str, workers: int, tmp: Path, extra: list[str], threads: int = 1,
                       one_core: bool = True) -> list[dict]:
    """``workers`` train_throughput.py measuring processes of ``kind`` started together, given RUNS / workers
    runs each and set up as ``train.py --workers`` sets up its processes: one process keeps XLA's default
    threads on every core; several get single-threaded XLA and core k each, from their start
    (``one_core``, as ``--one-core-workers``) or pinning themselves once XLA has started (as plain
    workers). Their JSON results."""
    from jaxnav.experiment.host import usable_cores
    from jaxnav.experiment.workers import CORE_ENV, SINGLE_THREAD_XLA, started_on_core

    cores = usable_cores()
    env = dict(peer_env(), XLA_FLAGS=SINGLE_THREAD_XLA) if workers > 1 else peer_env()
    barrier = Path(tempfile.mkdtemp(prefix=f"{kind}-{workers}-", dir=tmp))
    children = []
    for k in range(workers):
        out = barrier / f"out-{k}.json"
        command = [sys.executable, str(REPO / "benchmarks" / "train_throughput.py"), "--worker", kind,
                   "--worker-runs", str(RUNS // workers if kind == "jax" else RUNS), "--worker-index", str(k),
                   "--worker-threads", str(threads), "--worker-out", str(out), *extra]
        if kind == "sb3":  # its learners warm up, then run one timed window together
            command += ["--turns", str(barrier), "--turn-name", "sb3", "--chunks", "1"]
        child_env = env
        if workers > 1 and one_core:
            command = started_on_core(cores[k % len(cores)], command[1:])
        elif workers > 1:
            child_env = dict(env, **{CORE_ENV: str(cores[k % len(cores)])})
        children.append((subprocess.Popen(command, cwd=REPO, env=child_env, stdout=subprocess.DEVNULL), out))
    if kind == "sb3":  # open the shared timing window once every learner is warm
        turns = Turns(barrier)
        for phase in (0, 1):
            if not turns.grant("sb3", phase, [p for p, _ in children]):
                break
    results = []
    for proc, out in children:
        if proc.wait() != 0 or not out.exists():
            raise SystemExit(f"train_throughput.py --worker {kind} failed with exit status {proc.returncode}")
        results.append(json.loads(out.read_text()))
    return results


def main(argv=None) -> int:
    """Measure, compare, print, and optionally record."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=None, help="episodes per run (default 20; quick 1)")
    parser.add_argument("--workers", type=positive_int_list("--workers"), default=[1, 2],
                        help="worker counts to measure, comma list (default 1,2)")
    parser.add_argument("--peers", action=argparse.BooleanOptionalAction, default=True,
                        help="also measure the floor and SB3 at each layout (default: yes)")
    parser.add_argument("--sb3-seconds", type=float, default=None,
                        help="SB3's timed window in seconds (default 20; quick 0.5)")
    parser.add_argument("--one-core", action=argparse.BooleanOptionalAction, default=True,
                        help="also measure each worker count above 1 with --one-core-workers (default: yes)")
    parser.add_argument("--baseline", default=None, metavar="COMMIT",
                        help="also measure each layout with this commit's train.py (a temporary git worktree)")
    parser.add_argument("--quick", action="store_true",
                        help="smoke test of the script: one-episode smoke-preset runs, the peers a tiny SAC")
    add_record_flags(parser)
    args = parser.parse_args(argv)
    refuse_quick_record(parser, args)
    args.episodes = args.episodes or (1 if args.quick else 20)
    args.sb3_seconds = args.sb3_seconds or (0.5 if args.quick else 20.0)
    from jaxnav.experiment.host import usable_cores

    watch = LoadWatch()
    refuse_busy_start(args, watch)
    quick = ["--quick"] if args.quick else []
    sb3_missing = (None if importlib.util.find_spec("stable_baselines3") and importlib.util.find_spec("torch") else
                   "stable_baselines3 or torch is not importable by this interpreter; pip install -e '.[bench]'")
    layouts = [(n, False) for n in args.workers] + [(n, True) for n in args.workers if n > 1 and args.one_core]
    results, peers, sb3_of, baseline = {}, {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="jaxnav-workers-") as tmp:
        with baseline_checkout(args.baseline, Path(tmp) / "baseline") as old:
            for n, one_core in layouts:
                if old:  # first, so neither side always runs on the warmer machine
                    out = Path(tmp) / f"old-w{n}{'-one-core' if one_core else ''}"
                    baseline[n, one_core] = run(n, one_core, args.episodes, out, root=old, quick=args.quick)
                    baseline[n, one_core]["metrics"] = (out / "metrics.csv").read_bytes()
                out = Path(tmp) / f"w{n}{'-one-core' if one_core else ''}"
                results[n, one_core] = run(n, one_core, args.episodes, out, quick=args.quick)
                results[n, one_core]["metrics"] = (out / "metrics.csv").read_bytes()
                results[n, one_core]["slot_use"] = slot_use(out, n)
        for n, one_core in layouts:
            if args.peers:
                floor = concurrent_workers("jax", n, Path(tmp), ["--skip-pieces", "--steps", "8" if quick else "64",
                                                                 "--chunks", "1" if quick else "3", *quick],
                                           one_core=one_core)
                # SB3 (torch: no XLA, so once per worker count) in one process: the faster of one torch
                # thread and one per core (its thread pool can lose to a single thread here), as
                # train_throughput.py does (--quick: one thread); several processes: one thread each.
                if n not in sb3_of and sb3_missing:
                    sb3_of[n] = None
                elif n not in sb3_of:
                    sb3 = max((concurrent_workers("sb3", n, Path(tmp), ["--sb3-seconds", str(args.sb3_seconds), *quick],
                                                  t)
                               for t in sorted({1, len(usable_cores()) if n == 1 and not args.quick else 1})),
                              key=lambda group: sum(r["per_s"] for r in group))
                    sb3_of[n] = sum(r["per_s"] for r in sb3)
                peers[n, one_core] = {"floor": sum(r["floor"]["per_s"] for r in floor),
                                      "chunk": sum(r["ours"]["per_s"] for r in floor), "sb3": sb3_of[n]}
    watch.stop()
    base = results[layouts[0]]
    load = os.getloadavg()[0]

    def name(layout):
        """A layout's row label: '2' or '2 one-core'."""
        n, one_core = layout
        return f"{n}{' one-core' if one_core else ''}"

    lines = [BEGIN, "## Training throughput: one process per core (`--workers`, a local jax.distributed job)", "",
             f"`{command_line(__file__, argv if argv is not None else sys.argv[1:])}` on {cpu_model()}, "
             f"{os.cpu_count()} cores, load {load:.1f} when done, jaxnav {git_state(['jaxnav'])}. Four paper runs "
             f"(RFAC, RFWAC, RFWSR, RFWSRAC x seed 0), {args.episodes} episodes each, `--run-group 2`; rates over "
             "the training wall time, compilation excluded (`summary.json`). 'one-core': `--one-core-workers`, "
             "each worker pinned to its core from its start, so XLA compiles it for one core."
             + (f" Rows marked ({args.baseline}): that commit's train.py, measured just before the row above it."
                if args.baseline else ""), "",
             "| workers | env steps | wall (s) | compile (s) | env steps/s | vs first "
             "| metrics.csv identical to first | "
             "paper preset projected |", "|---|---|---|---|---|---|---|---|"]
    rows = [(name(layout), s) for layout, s in results.items()]
    if baseline:  # each baseline row after the current one of its layout
        rows = [row for layout, s in results.items()
                for row in ((name(layout), s), (f"{name(layout)} ({args.baseline})", baseline[layout]))]
    for label, s in rows:
        rate = s["env_steps_per_second"]
        compile_s = s["compile_seconds"]
        compile_text = f"{max(compile_s):.1f}" if isinstance(compile_s, list) else f"{compile_s:.1f}"
        same = "yes" if s["metrics"] == base["metrics"] else "no"
        lines.append(f"| {label} | {s['env_steps']:,} | {s['wall_seconds']:.1f} | {compile_text} "
                     f"| {rate:,.1f} | "
                     f"{rate / base['env_steps_per_second']:.2f}x | {same} | "
                     f"{PAPER_RUN_STEPS / rate / 3600:.2f} h |")
    lines += ["", f"Projected: the paper run's {PAPER_RUN_STEPS:,} env steps at the measured rate (the rate early "
              "in training, when episodes are short and the buffer small, is close to the late rate, since every "
              "env step costs one SAC update; the partly used last chunk of this short run makes it pessimistic "
              "by up to the slots unused below)."]
    if peers:
        lines += ["", "At the same layouts (total over the processes; ours' compiled chunk and the floor alternate in "
                      "each jax process, `python benchmarks/train_throughput.py --worker jax`, its processes set up "
                      "as train.py's; SB3 runs one learner per process over a shared "
                      f"{args.sb3_seconds:g} s window, with one torch thread, or in one process the faster of one "
                      "thread and one per core; at one process the floor is one vmap of the four runs, train.py two "
                      "groups of two):", "",
                  "| workers | ours train.py env steps/s | ours chunk steps/s | chunk slots used by train.py | "
                  "chunk x slots used | train.py / that | floor updates/s | SB3 steps/s | train.py / floor | "
                  "train.py / SB3 |", "|---|---|---|---|---|---|---|---|---|---|"]
        for layout, p in peers.items():
            rate, use = results[layout]["env_steps_per_second"], results[layout]["slot_use"]
            lines.append(f"| {name(layout)} | {rate:,.1f} | {p['chunk']:,.1f} | {use:.1%} | {p['chunk'] * use:,.1f} | "
                         f"{rate / (p['chunk'] * use):.2f}x | {p['floor']:,.1f} | "
                         + (f"{p['sb3']:,.1f} | " if p["sb3"] else "— | ")
                         + f"{rate / p['floor']:.2f}x | " + (f"{rate / p['sb3']:.2f}x |" if p["sb3"] else "— |"))
        if sb3_missing:
            lines += ["", f"SB3: skipped ({sb3_missing})."]
        lines += ["", "Chunk slots used: env steps over the step slots of the compiled chunks train.py ran (each "
                      "process's runs go chunk by chunk in lockstep until its last run is done), so `chunk x "
                      "slots used` is what train.py would reach if nothing but its chunks took time."]
    lines += ["", f"Load before: `{watch.before}`; after: `{watch.after}`"
              + (f"; other work {watch.others:.2f} cores during the run." if watch.others is not None else ".")]
    return report_section([*lines, END], args, watch)


if __name__ == "__main__":
    sys.exit(main())
