"""Training throughput of one process against one worker process per core, for the four paper runs.

    python benchmarks/workers_throughput.py                 # 1 and 2 workers, 20 episodes each, prints a table
    python benchmarks/workers_throughput.py --record        # also writes the section into benchmarks/RESULTS.md

Each configuration is a real ``train.py`` run (paper preset, ``--run-group 2``, so both layouts compute the
same bits) into a temporary directory; its ``summary.json`` gives env steps over the training wall time
with compilation excluded. Beside it, at the same layout (n processes, each pinned to its own core with
single-threaded XLA, the four runs split over them), the floor (the bare vmapped update, from
train_throughput.py's measuring worker) and stable-baselines3 (one learner per process, one torch thread),
their rates summed over the processes. The metrics of the layouts are compared byte for byte, and the paper preset's
projected wall time on this machine is the measured rate applied to the paper run's 1,188,338 env steps
(docs/paper_run). Run it on a quiet machine: every core is used.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import REPO, command_line, cpu_model, git_state, positive_int_list, write_section

RUNS = 4  # the four paper runs

PAPER_RUN_STEPS = 1_188_338  # the 1000-episode paper run's env steps (README, docs/paper_run)
BEGIN, END = "<!-- workers:begin -->", "<!-- workers:end -->"


def run(workers: int, episodes: int, out: Path) -> dict:
    """One training run; its summary.json."""
    command = [sys.executable, str(REPO / "train.py"), "--episodes", str(episodes), "--run-group", "2",
               "--workers", str(workers), "--no-progress", "--out", str(out)]
    proc = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"train.py failed ({workers} workers): {proc.stderr.strip()[-500:]}")
    return json.loads((out / "summary.json").read_text())


def concurrent_workers(kind: str, workers: int, tmp: Path, extra: list[str], threads: int = 1) -> list[dict]:
    """``workers`` train_throughput.py measuring processes of ``kind`` started together, given RUNS / workers
    runs each and set up as ``train.py --workers`` sets up its processes: one process keeps XLA's default
    threads on every core; several are pinned, process k to core k, with single-threaded XLA. Their JSON
    results."""
    from jaxnav.experiment.workers import SINGLE_THREAD_XLA, usable_cores

    cores = usable_cores()
    env = dict(os.environ, XLA_FLAGS=SINGLE_THREAD_XLA) if workers > 1 else dict(os.environ)
    barrier = Path(tempfile.mkdtemp(prefix=f"{kind}-{workers}-", dir=tmp))
    children = []
    for k in range(workers):
        out = barrier / f"out-{k}.json"
        command = [sys.executable, str(REPO / "benchmarks" / "train_throughput.py"), "--worker", kind,
                   "--worker-runs", str(RUNS // workers if kind == "jax" else RUNS), "--worker-index", str(k),
                   "--worker-threads", str(threads), "--worker-out", str(out), *extra]
        if kind == "sb3":
            command += ["--barrier", str(barrier)]
        pin = {cores[k % len(cores)]} if workers > 1 else set(cores)
        children.append((subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                                          preexec_fn=lambda pin=pin: os.sched_setaffinity(0, pin)), out))
    if kind == "sb3":  # open the shared timing window once every learner is warm
        while len(list(barrier.glob("ready-*"))) < workers and all(p.poll() is None for p, _ in children):
            time.sleep(0.05)
        (barrier / "go").touch()
    results = []
    for proc, out in children:
        if proc.wait() != 0 or not out.exists():
            raise SystemExit(f"train_throughput.py --worker {kind} failed with exit status {proc.returncode}")
        results.append(json.loads(out.read_text()))
    return results


def main(argv=None) -> int:
    """Measure, compare, print, and optionally record."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="episodes per run (default 20)")
    parser.add_argument("--workers", type=positive_int_list("--workers"), default=[1, 2],
                        help="worker counts to measure, comma list (default 1,2)")
    parser.add_argument("--peers", action=argparse.BooleanOptionalAction, default=True,
                        help="also measure the floor and SB3 at each layout (default: yes)")
    parser.add_argument("--sb3-seconds", type=float, default=20.0, help="SB3's timed window in seconds (default 20)")
    parser.add_argument("--record", action="store_true", help="write the table into benchmarks/RESULTS.md")
    args = parser.parse_args(argv)
    results, peers = {}, {}
    with tempfile.TemporaryDirectory(prefix="jaxnav-workers-") as tmp:
        for n in args.workers:
            results[n] = run(n, args.episodes, Path(tmp) / f"w{n}")
            results[n]["metrics"] = (Path(tmp) / f"w{n}" / "metrics.csv").read_bytes()
            if args.peers:
                floor = concurrent_workers("jax", n, Path(tmp), ["--skip-pieces", "--steps", "64", "--chunks", "3"])
                # SB3 in one process: the faster of one torch thread and one per core (its thread pool can
                # lose to a single thread here), as train_throughput.py does; several processes: one each.
                from jaxnav.experiment.workers import usable_cores

                sb3 = max((concurrent_workers("sb3", n, Path(tmp), ["--sb3-seconds", str(args.sb3_seconds)], t)
                           for t in sorted({1, len(usable_cores()) if n == 1 else 1})),
                          key=lambda group: sum(r["per_s"] for r in group))
                peers[n] = {"floor": sum(r["floor"]["per_s"] for r in floor),
                            "chunk": sum(r["ours"]["per_s"] for r in floor),
                            "sb3": sum(r["per_s"] for r in sb3)}
    base = results[args.workers[0]]
    load = os.getloadavg()[0]
    lines = [BEGIN, "## Training throughput: one process per core (`--workers`)", "",
             f"`{command_line(__file__, argv if argv is not None else sys.argv[1:])}` on {cpu_model()}, "
             f"{os.cpu_count()} cores, load {load:.1f} when done, jaxnav {git_state(['jaxnav'])}. Four paper runs "
             f"(RFAC, RFWAC, RFWSR, RFWSRAC x seed 0), {args.episodes} episodes each, `--run-group 2`; rates over "
             "the training wall time, compilation excluded (`summary.json`).", "",
             "| workers | env steps | wall (s) | compile (s) | env steps/s | vs first | metrics.csv identical | "
             "paper preset projected |", "|---|---|---|---|---|---|---|---|"]
    for n, s in results.items():
        rate = s["env_steps_per_second"]
        compile_s = s["compile_seconds"]
        compile_text = f"{max(compile_s):.1f}" if isinstance(compile_s, list) else f"{compile_s:.1f}"
        same = "yes" if s["metrics"] == base["metrics"] else "NO"
        lines.append(f"| {n} | {s['env_steps']:,} | {s['wall_seconds']:.1f} | {compile_text} | {rate:,.1f} | "
                     f"{rate / base['env_steps_per_second']:.2f}x | {same} | "
                     f"{PAPER_RUN_STEPS / rate / 3600:.2f} h |")
    lines += ["", f"Projected: the paper run's {PAPER_RUN_STEPS:,} env steps at the measured rate (the rate early "
              "in training, when episodes are short and the buffer small, is close to the late rate, since every "
              "env step costs one SAC update)."]
    if peers:
        lines += ["", "At the same layouts (total over the processes; ours' compiled chunk and the floor alternate in "
                      "each jax process, `python benchmarks/train_throughput.py --worker jax`; SB3 runs one learner "
                      f"per process over a shared {args.sb3_seconds:g} s window, with one torch thread, or in one "
                      "process the faster of one thread and one per core; at one process the floor is one vmap of "
                      "the four runs, train.py two groups of two):", "",
                  "| workers | ours train.py env steps/s | ours chunk steps/s | floor updates/s | SB3 steps/s | "
                  "train.py / floor | train.py / SB3 |", "|---|---|---|---|---|---|---|"]
        for n, p in peers.items():
            rate = results[n]["env_steps_per_second"]
            lines.append(f"| {n} | {rate:,.1f} | {p['chunk']:,.1f} | {p['floor']:,.1f} | {p['sb3']:,.1f} | "
                         f"{rate / p['floor']:.2f}x | {rate / p['sb3']:.2f}x |")
    lines.append(END)
    table = "\n".join(lines)
    print(table)
    if args.record:
        write_section(REPO / "benchmarks" / "RESULTS.md", table + "\n", BEGIN, END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
