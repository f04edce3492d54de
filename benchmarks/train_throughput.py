"""SAC training throughput: jaxnav's on-device loop vs the bare update (the floor), SB3 and rejax, in one run.

Everything is measured on the paper task (``jaxnav.make("paper")``: 25 m x 25 m map, 36 beams) with the
paper's SAC (SPEC section 6): 256x256 actor and twin critics, minibatch 256, one gradient step per
environment step once the buffer holds a minibatch, replay capacity as ``SACConfig().capacity``
computes it (min(1e6, 1000 episodes x 300 steps) = 300,000), Adam 1e-3, gamma 0.99, tau 1e-3.
"runs" are independent learners (reward variant x seed; 4 rewards x N/4 seeds when N is a multiple of
4, else RFAC x N seeds). The figure of merit is total environment steps per second over all runs,
each step carrying one SAC update.

* ours: ``jaxnav.sac.Trainer`` (vmapped runs, ``lax.scan`` over ``--steps`` steps per compiled chunk),
  timed over ``--chunks`` chunks after compile and after every run's buffer holds a minibatch.
* floor: the bare ``Trainer.update`` (same networks and optimisers), ``vmap``-ed over the same number
  of runs inside a ``lax.scan`` of ``--steps`` updates on random minibatches (a pool of 4 per run
  held on the device), so no env, no buffer and no bookkeeping. It runs in the same process as ours,
  its timed calls alternating with ours, so both see the same machine load.
* SB3: stable-baselines3 ``SAC("MlpPolicy")`` (torch CPU) on ``jaxnav.gymnasium_env.GymnasiumNavEnv``
  with the same sizes, batch, lr, gamma, tau, buffer, ``train_freq=1``, ``gradient_steps=1``,
  ``learning_starts=256``, ``ent_coef="auto_1.0"``, ``target_entropy=-2``. N runs are N independent
  learners: ``min(N, --sb3-procs)`` concurrent processes (default: one per usable core), each with
  ``cores // processes`` torch threads, timed over ``--chunks`` windows of ``--sb3-seconds`` that
  they run together; a window's total is the sum of their rates. More processes than cores cannot add
  throughput on a CPU, so for N > cores this is an upper bound of N concurrent SB3 learners.
* rejax: ``rejax.SAC`` 0.1.3 (pure JAX) on ``jaxnav.gymnax.GymnaxNavEnv`` (the package's gymnax adapter), with
  hidden (256, 256), batch 256, lr 1e-3 (one rate for actor, critics and temperature, rejax's only
  choice), gamma 0.99, polyak 0.999, target update every step, buffer 300,000, fill 256,
  ``num_envs=1``, ``num_epochs=1``; its ``train_iteration`` ``vmap``-ed over the runs (each with its
  own reward weights) in a ``lax.scan`` like ours; rejax's periodic evaluation is not run.
  rejax's collect step unpacks gymnax's pre-1.0 five-tuple ``step``, which the ``gymnax`` extra pins
  (``pip install -e .[gymnax]``, in ``dev``). It may instead live in its own venv that reuses the main
  environment's jax/jaxlib/flax/optax (so both JAX measurements use the same XLA) and never changes them,
  made by ``python benchmarks/make_peer_venvs.py``. It runs in a subprocess of the interpreter
  ``benchmarks/_peers.py`` finds (``--rejax-python``, ``$REJAX_PYTHON``, that venv, or this interpreter if it
  has rejax) with this checkout's jaxnav first on its path; without one it is skipped, saying why.

Ours, rejax and SB3 run in processes of their own, started together, and take turns (``_turns.py``): each
part's set-up (compile, buffer fill, SB3's warm-up) in turn, then ``--chunks`` rounds in which each part runs
one timed chunk (ours: one floor call and one chunk; SB3: one window) while the others sleep. Every ratio so
comes from one run with ours and its peer alternated.

Also reported: FLOPs per update (counted analytically from the layer sizes, cross-checked with XLA's
``cost_analysis()``), achieved GFLOP/s against this machine's fp32 matmul rate measured here (one
large ``jnp.dot``, and a chain of 256x256x256 products, the update's own shape), compile time
(``jit(...).lower(...).compile()``, timed), peak RSS of each measuring process
(``resource.getrusage``), XLA's temporary allocation of each compiled program, and a breakdown of
ours into pieces timed alone (update = the floor, policy + env step, buffer add + sample).

SB3 needs the ``bench`` extra (``pip install -e .[bench]``; it pins ``torch==2.13.0``, the CPU wheel);
without it SB3 is skipped, saying why. ``--record`` refuses a busy machine (``_common.LoadWatch``).

Usage (from the repository root)::

    python benchmarks/train_throughput.py                # 1, 4 and 16 runs, all four implementations
    python benchmarks/train_throughput.py --record       # ... and update the train section of RESULTS.md
    python benchmarks/train_throughput.py --quick        # smoke test of the script: a tiny SAC, seconds
    python benchmarks/train_throughput.py --runs 4 --skip-sb3 --skip-rejax
    python benchmarks/train_throughput.py --json out.json   # ... later: --report-from out.json --record
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib.util
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (REFUSED, REPO, LoadWatch, add_record_flags, command_line, cpu_model,  # noqa: E402
                     finish_record, git_state, log, peer_env, positive_int_list, refuse_busy_start,
                     refuse_quick_record, set_log_role, usable_cores, write_section)
from _peers import peer_python  # noqa: E402
from _train_report import (SECTION_BEGIN, SECTION_END, diagnosis, flops_lines, format_record,  # noqa: E402
                           format_tables, rows, verdicts)
from _train_workers import (RESULT_PREFIX, worker_jax, worker_peak, worker_rejax,  # noqa: E402
                            worker_sb3)
from _turns import Turn, Turns  # noqa: E402
RESULTS_PATH = REPO / "benchmarks" / "RESULTS.md"


# -- command line -----------------------------------------------------------------------------------

parse_runs = positive_int_list("--runs")


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface (the worker flags are internal)."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=parse_runs, default=None, help="parallel runs to measure (default 1,4,16; quick 4)")
    p.add_argument("--steps", type=int, default=None,
                   help="env steps per compiled chunk for ours and rejax, updates per call for the floor "
                        "(default 64; quick 8)")
    p.add_argument("--chunks", type=int, default=None,
                   help="rounds of turns: timed chunks (SB3: windows) per part (default 3; quick 2)")
    p.add_argument("--skip-sb3", action="store_true", help="do not measure stable-baselines3")
    p.add_argument("--skip-rejax", action="store_true", help="do not measure rejax")
    p.add_argument("--skip-pieces", action="store_true", help="do not time ours' pieces (policy + env, buffer)")
    p.add_argument("--rejax-python", default=None,
                   help="interpreter with rejax installed (default $REJAX_PYTHON; rejax is skipped without one)")
    p.add_argument("--sb3-seconds", type=float, default=None,
                   help="length of each of SB3's timed windows (default 10; quick 0.5)")
    p.add_argument("--sb3-procs", type=int, default=None,
                   help="most concurrent SB3 processes (default: the usable cores)")
    p.add_argument("--sb3-threads", type=int, default=None,
                   help="torch threads per SB3 process (default cores // processes; with one process the "
                        "faster of all cores and 1)")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds before a measuring subprocess is abandoned")
    p.add_argument("--quick", action="store_true",
                   help="smoke test of the script: 4 runs of a tiny SAC (_common.QUICK_SAC), short chunks and windows")
    add_record_flags(p, f"the train section of {RESULTS_PATH.relative_to(REPO)}")
    p.add_argument("--results", type=Path, default=RESULTS_PATH, help="the file that --record updates")
    p.add_argument("--json", type=Path, default=None, help="also write every raw measurement to this JSON file")
    p.add_argument("--report-from", type=Path, default=None,
                   help="measure nothing: print (and with --record, record) the report of a saved --json file")
    # Internal: one measurement in a subprocess.
    p.add_argument("--worker", choices=["peak", "jax", "sb3", "rejax"], default=None, help=argparse.SUPPRESS)
    p.add_argument("--worker-runs", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--worker-index", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--worker-threads", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--worker-out", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--turns", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--turn-name", default=None, help=argparse.SUPPRESS)
    return p


def resolve_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """Fill in the --quick-dependent defaults and check the numbers."""
    q = args.quick
    if args.runs is None:
        args.runs = [4] if q else [1, 4, 16]
    if args.steps is None:
        args.steps = 8 if q else 64
    if args.chunks is None:
        args.chunks = 2 if q else 3
    if args.sb3_seconds is None:
        args.sb3_seconds = 0.5 if q else 10.0
    if args.sb3_procs is None:
        args.sb3_procs = usable_cores()
    if args.steps < 1 or args.chunks < 1 or args.sb3_seconds <= 0 or args.sb3_procs < 1:
        raise SystemExit("--steps, --chunks, --sb3-procs must be >= 1 and --sb3-seconds > 0")
    return args


# -- orchestration ----------------------------------------------------------------------------------

def worker_command(python: str, kind: str, args: argparse.Namespace, out: Path, **extra) -> list[str]:
    """The command line of one measuring subprocess."""
    cmd = [python, str(Path(__file__).resolve()), "--worker", kind, "--worker-out", str(out),
           "--steps", str(args.steps), "--chunks", str(args.chunks), "--sb3-seconds", str(args.sb3_seconds),
           "--timeout", str(args.timeout)]
    if args.quick:
        cmd.append("--quick")
    if args.skip_pieces:
        cmd.append("--skip-pieces")
    for name, value in extra.items():
        cmd += [f"--{name.replace('_', '-')}", str(value)]
    return cmd


def run_worker(python: str, kind: str, args: argparse.Namespace, tmp: Path, **extra) -> dict:
    """Run one measurement in a subprocess on its own; its JSON result, or {"error": ...}."""
    out = tmp / f"{kind}-{extra.get('worker_runs', 0)}-{extra.get('worker_index', 0)}.json"
    cmd = worker_command(python, kind, args, out, **extra)
    log(f"running {kind} {extra or ''}")
    try:
        proc = subprocess.run(cmd, cwd=REPO, env=peer_env(), timeout=args.timeout, stdout=sys.stderr)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {args.timeout:g} s"}
    if proc.returncode != 0 or not out.exists():
        return {"error": f"exit status {proc.returncode}"}
    return json.loads(out.read_text())


def sb3_candidates(args: argparse.Namespace, runs: int) -> tuple[int, list[int]]:
    """SB3's processes for ``runs`` learners, ``min(runs, --sb3-procs)``, and the torch threads to try: one process
    tries all cores and one thread (torch's thread pool can collapse on a loaded machine)."""
    cores = usable_cores()
    procs = min(runs, args.sb3_procs)
    if args.sb3_threads:
        return procs, [args.sb3_threads]
    if procs == 1 and cores > 1:
        return procs, [cores, 1]
    return procs, [max(1, cores // procs)]


def measure_runs(args: argparse.Namespace, runs: int, py_rejax: str | None, sb3: bool, tmp: Path) -> dict:
    """Ours and the floor, rejax and SB3 at ``runs`` runs, each in its processes, taking turns: every part's
    set-up in turn (under ``--quick`` all at once), then ``--chunks`` rounds of one timed chunk (SB3: window)
    each, then ours' pieces."""
    folder = Path(tempfile.mkdtemp(prefix=f"turns-{runs}-", dir=tmp))
    turns = Turns(folder, args.timeout)
    parts: dict[str, list[tuple[subprocess.Popen, Path]]] = {}

    def start(name: str, python: str, kind: str, count: int = 1, **extra) -> None:
        """Start ``count`` processes of participant ``name``."""
        procs = []
        for i in range(count):
            out = folder / f"{name}-{i}.json"
            cmd = worker_command(python, kind, args, out, worker_runs=runs, worker_index=i, turns=folder,
                                 turn_name=name, **extra)
            procs.append((subprocess.Popen(cmd, cwd=REPO, env=peer_env(), stdout=sys.stderr), out))
        parts[name] = procs

    start("jax", sys.executable, "jax")
    if py_rejax:
        start("rejax", py_rejax, "rejax")
    procs, threads = sb3_candidates(args, runs)
    if sb3:
        for t in threads:
            start(f"sb3-{t}", sys.executable, "sb3", procs, worker_threads=t)
    failed: dict[str, str] = {}
    last = {name: args.chunks for name in parts} | ({} if args.skip_pieces else {"jax": args.chunks + 1})
    phases = range(max(last.values()) + 1)
    if args.quick:  # a smoke test: the set-ups (which it does not compare) all at once, to be quick
        for name, ok in turns.grant_together({n: [p for p, _ in g] for n, g in parts.items()}, 0).items():
            if not ok:
                failed[name] = "stopped in its set-up"
                for p, _ in parts[name]:
                    p.kill()
        phases = phases[1:]
    for phase in phases:
        for name, group in parts.items():
            if name in failed or phase > last[name]:
                continue
            log(f"{runs} runs: {name}, {'set-up' if phase == 0 else f'turn {phase}'}")
            if not turns.grant(name, phase, [p for p, _ in group]):
                failed[name] = f"stopped in its {'set-up' if phase == 0 else f'turn {phase}'}"
                for p, _ in group:
                    p.kill()
    results = {}
    for name, group in parts.items():
        outs = []
        for p, out in group:
            try:
                code = p.wait(timeout=args.timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                code = "timeout"
            if code != 0 or not out.exists():
                failed.setdefault(name, f"exit status {code}")
            else:
                outs.append(json.loads(out.read_text()))
        results[name] = {"error": failed[name]} if name in failed else outs
    measured = {"jax": results["jax"] if "error" in results["jax"] else results["jax"][0]}
    if py_rejax:
        measured["rejax"] = results["rejax"] if "error" in results["rejax"] else results["rejax"][0]
    if sb3:
        measured["sb3"] = sb3_summary(runs, procs, {t: results[f"sb3-{t}"] for t in threads})
    return measured


def sb3_summary(runs: int, procs: int, trials: dict[int, list[dict] | dict]) -> dict:
    """SB3's rate at ``runs``: per thread count, the total over its processes of each window; the best window of
    the best thread count."""
    good = {t: r for t, r in trials.items() if "error" not in r}
    if not good:
        return next(iter(trials.values()))
    totals = {t: [sum(w) for w in zip(*(q["rates"] for q in r))] for t, r in good.items()}
    best = max(good, key=lambda t: max(totals[t]))
    per_process = good[best]
    rate = max(totals[best])
    log(f"SB3, {runs} runs, {procs} x {best}: {rate:.1f} steps/s")
    return {"runs": runs, "processes_run": procs, "threads": best, "per_s": rate,
            "per_s_median": statistics.median(totals[best]), "per_process": per_process,
            "thread_trials": {str(t): max(v) for t, v in totals.items()},
            "peak_rss_mb_max": max(q["peak_rss_mb"] for q in per_process), "versions": per_process[0]["versions"]}


def measure(args: argparse.Namespace, argv: list[str], watch: LoadWatch) -> dict:
    """Run every part in its subprocesses, taking turns; the raw results."""
    results = {"command": command_line(__file__, argv),
               "commit": git_state(["jaxnav", "benchmarks/train_throughput.py"]),
               "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
               "machine": {"cpu": cpu_model(), "logical_cores": os.cpu_count(), "usable_cores": usable_cores(),
                           "python": platform.python_version(), "platform": platform.platform()},
               "load_before": watch.before,
               "args": {k: getattr(args, k) for k in ("runs", "steps", "chunks", "sb3_seconds", "sb3_procs", "quick")},
               "jax": {}, "rejax": {}, "sb3": {}, "skipped": {}}
    log(f"load before: {results['load_before']}")
    py_rejax = None
    if args.skip_rejax:
        results["skipped"]["rejax"] = "--skip-rejax"
    else:
        py_rejax, how = peer_python("rejax", args.rejax_python)
        if py_rejax is None:
            results["skipped"]["rejax"] = how
        else:
            log(f"rejax: {py_rejax} ({how})")
    results["rejax_python"] = py_rejax
    sb3 = not args.skip_sb3
    if args.skip_sb3:
        results["skipped"]["SB3"] = "--skip-sb3"
    elif importlib.util.find_spec("stable_baselines3") is None or importlib.util.find_spec("torch") is None:
        sb3 = False
        results["skipped"]["SB3"] = ("stable_baselines3 or torch is not importable by this interpreter; "
                                     "pip install -e '.[bench]'")
    with tempfile.TemporaryDirectory(prefix="train_throughput-") as tmp_name:
        tmp = Path(tmp_name)
        results["peak"] = run_worker(sys.executable, "peak", args, tmp)
        for runs in args.runs:
            measured = measure_runs(args, runs, py_rejax, sb3, tmp)
            for part, value in measured.items():
                results[part][str(runs)] = value
    watch.stop()
    results["load_after"] = watch.after
    results["load_watch"] = watch.as_dict()
    log(f"load after: {results['load_after']}")
    return results


# -- report -----------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Dispatch a worker, or run every measurement, print the tables and optionally record them."""
    argv = sys.argv[1:] if argv is None else list(argv)
    set_log_role("train_throughput")
    parser = build_parser()
    args = resolve_defaults(parser.parse_args(argv))
    if args.worker:
        set_log_role("train_throughput", f"{args.worker}{args.worker_runs if args.worker != 'peak' else ''}")
        # Under turns, all of a worker's set-up (imports included) is its turn 0: the others' compile times stay
        # their own.
        Turn(args.turns, args.turn_name or args.worker, args.worker_index, args.timeout).begin(0)
        from jaxnav.experiment.workers import pin_to_assigned_core

        pin_to_assigned_core()  # as a train.py worker does, when workers_throughput.py gives it a core
        work = {"peak": worker_peak, "jax": worker_jax, "sb3": worker_sb3, "rejax": worker_rejax}[args.worker]
        result = work(args)
        if args.worker_out:
            args.worker_out.write_text(json.dumps(result))
        else:
            print(RESULT_PREFIX + json.dumps(result))
        return 0

    refuse_quick_record(parser, args)
    if args.report_from:
        results = json.loads(args.report_from.read_text())
        watch = LoadWatch(results.get("load_watch") or {"before": results["load_before"],
                                                         "after": results["load_after"], "others": None})
        refuse_quick_record(parser, argparse.Namespace(quick=results["args"].get("quick"), record=args.record,
                                                        record_anyway=args.record_anyway))
    else:
        watch = LoadWatch()
        refuse_busy_start(args, watch)
        results = measure(args, argv, watch)
    table = rows(results)
    print("\nSAC training throughput (total env steps/s, one update per env step)\n")
    print(format_tables(results))
    print()
    for line in verdicts(table) + flops_lines(results) + diagnosis(table):
        print(line)
    for r in table:
        for part, err in r["errors"].items():
            print(f"{r['runs']} runs, {part}: not measured ({err})")
    for part, why in results.get("skipped", {}).items():
        print(f"{part}: skipped ({why})")
    print(watch.summary())
    if args.json and not args.report_from:
        args.json.write_text(json.dumps(results, indent=2))
    marks = finish_record(args, watch)
    if marks is None:
        return REFUSED
    if args.record:
        write_section(args.results, format_record(results, marks), SECTION_BEGIN, SECTION_END)
        log(f"recorded in {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
