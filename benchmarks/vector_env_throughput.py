"""Gymnasium vector env throughput: jaxnav's jitted vector env vs Gymnasium's SyncVectorEnv of the single env.

What is measured: environment steps per second (num_envs x vector steps / s) through Gymnasium's public API,
numpy actions in and numpy observations, rewards, flags and info out, as a torch or numpy trainer sees them:

* vector: ``gymnasium.make_vec("jaxnav/Nav-v0", num_envs=N)``, ``jaxnav.gymnasium_env.GymnasiumNavVectorEnv``:
  one jitted, vmapped call of every env per ``step`` (next-step autoreset);
* sync: ``gymnasium.make_vec("jaxnav/Nav-v0", num_envs=N, vectorization_mode="sync")``, Gymnasium's
  ``SyncVectorEnv`` of N ``GymnasiumNavEnv`` (one jitted call per env per step, Gymnasium's passive checker
  and order enforcing around each, next-step autoreset).

Both run the paper task (``jaxnav.make("paper")``) with the same uniformly random actions (drawn before
timing). Each measurement resets with seed 0, steps once (compile, untimed), then takes ``--repeats`` timed
samples of at least ``--seconds`` seconds and ``--min-steps`` vector steps each; the table reports the best
sample (least disturbed by other processes on a shared machine) and the median.

Usage (from the repository root)::

    python benchmarks/vector_env_throughput.py                # 1, 64 and 1024 envs
    python benchmarks/vector_env_throughput.py --record       # ... and writes its section of benchmarks/RESULTS.md
    python benchmarks/vector_env_throughput.py --quick        # smoke test: seconds, not minutes
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (LoadWatch, add_record_flags, command_line, cpu_model, git_state,  # noqa: E402
                     positive_int_list, refuse_busy_start, report_section, usable_cores)

SECTION_BEGIN, SECTION_END = "<!-- vector_env:begin -->", "<!-- vector_env:end -->"
KINDS = ("vector", "sync")
ACTION_POOL = 64  # distinct random action batches, cycled through


def log(message: str) -> None:
    """Progress on stderr (the table goes to stdout)."""
    print(f"[vector_env_throughput] {message}", file=sys.stderr, flush=True)


def make(kind: str, num_envs: int):
    """The vector env of ``kind`` ("vector" or "sync") of ``num_envs`` paper-task envs."""
    import gymnasium

    import jaxnav  # noqa: F401 - registers jaxnav/Nav-v0

    mode = "vector_entry_point" if kind == "vector" else "sync"
    return gymnasium.make_vec("jaxnav/Nav-v0", num_envs=num_envs, vectorization_mode=mode)


def measure(kind: str, num_envs: int, seconds: float, min_steps: int, repeats: int) -> dict:
    """Env steps/s of one vector env: best and median of ``repeats`` samples, plus the first (compiling) step."""
    t0 = time.perf_counter()
    envs = make(kind, num_envs)
    envs.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (ACTION_POOL, num_envs, 2)).astype(np.float32)
    first = time.perf_counter()
    envs.step(actions[0])
    first = time.perf_counter() - first
    setup = time.perf_counter() - t0
    rates = []
    for _ in range(repeats):
        steps, start = 0, time.perf_counter()
        while steps < min_steps or time.perf_counter() - start < seconds:
            envs.step(actions[steps % ACTION_POOL])
            steps += 1
        rates.append(num_envs * steps / (time.perf_counter() - start))
    envs.close()
    return {"kind": kind, "num_envs": num_envs, "best": max(rates), "median": statistics.median(rates),
            "first_step_s": first, "setup_s": setup}


def main(argv: list[str] | None = None) -> int:
    """Measure both kinds at every size, print the ratio table and, with --record, write it into RESULTS.md."""
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=positive_int_list("--envs"), default=None,
                   help="comma-separated env counts (default 1,64,1024; quick 1,64,1024 too)")
    p.add_argument("--seconds", type=float, default=None, help="least seconds per timed sample (default 3; quick 0.3)")
    p.add_argument("--min-steps", type=int, default=None, help="least vector steps per sample (default 20; quick 2)")
    p.add_argument("--repeats", type=int, default=None, help="timed samples per measurement (default 3; quick 1)")
    p.add_argument("--quick", action="store_true", help="smoke test: one short sample per measurement")
    add_record_flags(p)
    args = p.parse_args(argv)
    quick = args.quick
    envs = args.envs or [1, 64, 1024]
    seconds = args.seconds if args.seconds is not None else (0.3 if quick else 3.0)
    min_steps = args.min_steps if args.min_steps is not None else (2 if quick else 20)
    repeats = args.repeats if args.repeats is not None else (1 if quick else 3)

    import jax

    watch = LoadWatch()
    refuse_busy_start(args, watch)
    rows = []
    for n in envs:
        row = {}
        for kind in KINDS:
            log(f"{kind}, {n} envs")
            row[kind] = measure(kind, n, seconds, min_steps, repeats)
        rows.append((n, row))
    watch.stop()

    lines = [SECTION_BEGIN, "## Gymnasium vector env (env steps/s through Gymnasium's API)", "",
             "| envs | jaxnav vector env | SyncVectorEnv of the single env | vector / sync | first step s vector "
             "/ sync |", "|---:|---:|---:|---:|---:|"]
    for n, row in rows:
        v, s = row["vector"], row["sync"]
        lines.append(f"| {n} | {v['best']:,.0f} ({v['median']:,.0f}) | {s['best']:,.0f} ({s['median']:,.0f}) | "
                     f"{v['best'] / s['best']:,.1f}x | {v['first_step_s']:.2f} / {s['first_step_s']:.2f} |")
    lines += ["",
              f"- Command: `{command_line(__file__, argv)}`, from the repository root; code "
              f"{git_state(['jaxnav', 'benchmarks/vector_env_throughput.py'])}",
              f"- Machine: {cpu_model()}, {usable_cores()} usable cores; jax {jax.__version__}, backend "
              f"`{jax.default_backend()}`",
              f"- Load before: `{watch.before}`; after: `{watch.after}`; best (median) of {repeats} "
              f"sample(s) of at least {seconds:g} s and {min_steps} vector steps",
              "- Task: `jaxnav.make(\"paper\")`, uniformly random actions, next-step autoreset in both; vector: "
              "`gymnasium.make_vec(\"jaxnav/Nav-v0\", num_envs=N)` (one jitted vmapped call per step); sync: the "
              "same with `vectorization_mode=\"sync\"` (one jitted call per env per step). First step s: the step "
              "after reset, which compiles.",
              SECTION_END]
    return report_section(lines, args, watch)


if __name__ == "__main__":
    raise SystemExit(main())
