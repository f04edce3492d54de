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
  ``cores // processes`` torch threads, timed over the same ``--sb3-seconds`` window (a file barrier
  starts them together); the total is the sum of their rates. More processes than cores cannot add
  throughput on a CPU, so for N > cores this is an upper bound of N concurrent SB3 learners.
* rejax: ``rejax.SAC`` 0.1.3 (pure JAX) on ``jaxnav.gymnax.GymnaxNavEnv`` (the package's gymnax adapter), with
  hidden (256, 256), batch 256, lr 1e-3 (one rate for actor, critics and temperature, rejax's only
  choice), gamma 0.99, polyak 0.999, target update every step, buffer 300,000, fill 256,
  ``num_envs=1``, ``num_epochs=1``; its ``train_iteration`` ``vmap``-ed over the runs (each with its
  own reward weights) in a ``lax.scan`` like ours; rejax's periodic evaluation is not run.
  rejax's collect step unpacks gymnax's pre-1.0 five-tuple ``step``, which the ``gymnax`` extra pins
  (``pip install -e .[gymnax]``, in ``dev``). It may also live in its own venv that reuses the main
  environment's jax/jaxlib/flax/optax (so both JAX measurements use the same XLA) and never changes them::

      python -m venv --system-site-packages ~/venvs/rejax
      ~/venvs/rejax/bin/pip install rejax==0.1.3 "gymnax<1.0"
      ~/venvs/rejax/bin/pip install -e . --no-deps    # jaxnav, from the repository root

  The rejax part runs in a subprocess of ``--rejax-python`` (default ``$REJAX_PYTHON``; skipped without one).

Also reported: FLOPs per update (counted analytically from the layer sizes, cross-checked with XLA's
``cost_analysis()``), achieved GFLOP/s against this machine's fp32 matmul rate measured here (one
large ``jnp.dot``, and a chain of 256x256x256 products, the update's own shape), compile time
(``jit(...).lower(...).compile()``, timed), peak RSS of each measuring process
(``resource.getrusage``), XLA's temporary allocation of each compiled program, and a breakdown of
ours into pieces timed alone (update = the floor, policy + env step, buffer add + sample).

Each part runs in its own subprocess. SB3 needs the ``bench`` extra (``pip install -e .[bench]``;
it pins ``torch==2.13.0``, the CPU wheel).

Usage (from the repository root)::

    python benchmarks/train_throughput.py                # 1, 4 and 16 runs, all four implementations
    python benchmarks/train_throughput.py --record       # ... and update the train section of RESULTS.md
    python benchmarks/train_throughput.py --quick        # smoke test: 1 and 4 runs, short timings
    python benchmarks/train_throughput.py --runs 4 --skip-sb3 --skip-rejax
    python benchmarks/train_throughput.py --json out.json   # ... later: --report-from out.json --record
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (REPO, command_line, cpu_model, git_state, load_average, log, positive_int_list,  # noqa: E402
                     set_log_role, usable_cores, write_section)
from _train_report import (SECTION_BEGIN, SECTION_END, diagnosis, flops_lines, format_record,  # noqa: E402
                           format_tables, rows, verdicts)
from _train_workers import (RESULT_PREFIX, worker_jax, worker_peak, worker_rejax,  # noqa: E402
                            worker_sb3)
RESULTS_PATH = REPO / "benchmarks" / "RESULTS.md"


# -- command line -----------------------------------------------------------------------------------

parse_runs = positive_int_list("--runs")


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface (the worker flags are internal)."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=parse_runs, default=None, help="parallel runs to measure (default 1,4,16; quick 1,4)")
    p.add_argument("--steps", type=int, default=None,
                   help="env steps per compiled chunk for ours and rejax, updates per call for the floor "
                        "(default 64; quick 16)")
    p.add_argument("--chunks", type=int, default=None, help="timed chunks per measurement (default 3; quick 2)")
    p.add_argument("--skip-sb3", action="store_true", help="do not measure stable-baselines3")
    p.add_argument("--skip-rejax", action="store_true", help="do not measure rejax")
    p.add_argument("--skip-pieces", action="store_true", help="do not time ours' pieces (policy + env, buffer)")
    p.add_argument("--rejax-python", default=None,
                   help="interpreter with rejax installed (default $REJAX_PYTHON; rejax is skipped without one)")
    p.add_argument("--sb3-seconds", type=float, default=None,
                   help="length of SB3's timed window (default 20; quick 4)")
    p.add_argument("--sb3-procs", type=int, default=None,
                   help="most concurrent SB3 processes (default: the usable cores)")
    p.add_argument("--sb3-threads", type=int, default=None,
                   help="torch threads per SB3 process (default cores // processes; with one process the "
                        "faster of all cores and 1)")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds before a measuring subprocess is abandoned")
    p.add_argument("--quick", action="store_true", help="smoke test: runs 1,4, short chunks and windows")
    p.add_argument("--record", action="store_true",
                   help=f"write/update the train section of {RESULTS_PATH.relative_to(REPO)}")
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
    p.add_argument("--barrier", type=Path, default=None, help=argparse.SUPPRESS)
    return p


def resolve_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """Fill in the --quick-dependent defaults and check the numbers."""
    q = args.quick
    if args.runs is None:
        args.runs = [1, 4] if q else [1, 4, 16]
    if args.steps is None:
        args.steps = 16 if q else 64
    if args.chunks is None:
        args.chunks = 2 if q else 3
    if args.sb3_seconds is None:
        args.sb3_seconds = 4.0 if q else 20.0
    if args.sb3_procs is None:
        args.sb3_procs = usable_cores()
    if args.steps < 1 or args.chunks < 1 or args.sb3_seconds <= 0 or args.sb3_procs < 1:
        raise SystemExit("--steps, --chunks, --sb3-procs must be >= 1 and --sb3-seconds > 0")
    return args


# -- orchestration ----------------------------------------------------------------------------------

def worker_command(python: str, kind: str, args: argparse.Namespace, out: Path, **extra) -> list[str]:
    """The command line of one measuring subprocess."""
    cmd = [python, str(Path(__file__).resolve()), "--worker", kind, "--worker-out", str(out),
           "--steps", str(args.steps), "--chunks", str(args.chunks), "--sb3-seconds", str(args.sb3_seconds)]
    if args.quick:
        cmd.append("--quick")
    if args.skip_pieces:
        cmd.append("--skip-pieces")
    for name, value in extra.items():
        cmd += [f"--{name.replace('_', '-')}", str(value)]
    return cmd


def run_worker(python: str, kind: str, args: argparse.Namespace, tmp: Path, **extra) -> dict:
    """Run one measurement in a subprocess; its JSON result, or {"error": ...}."""
    out = tmp / f"{kind}-{extra.get('worker_runs', 0)}-{extra.get('worker_index', 0)}.json"
    cmd = worker_command(python, kind, args, out, **extra)
    log(f"running {kind} {extra or ''}")
    try:
        proc = subprocess.run(cmd, cwd=REPO, timeout=args.timeout, stdout=sys.stderr)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {args.timeout:g} s"}
    if proc.returncode != 0 or not out.exists():
        return {"error": f"exit status {proc.returncode}"}
    return json.loads(out.read_text())


def run_sb3_group(args: argparse.Namespace, runs: int, procs: int, threads: int, tmp: Path) -> dict:
    """``procs`` concurrent SB3 learners with ``threads`` torch threads each, started together; summed rate."""
    barrier = Path(tempfile.mkdtemp(prefix=f"sb3-{runs}-{threads}-", dir=tmp))
    children = []
    for i in range(procs):
        out = barrier / f"out-{i}.json"
        cmd = worker_command(sys.executable, "sb3", args, out, worker_runs=runs, worker_index=i,
                             worker_threads=threads, barrier=barrier)
        children.append((subprocess.Popen(cmd, cwd=REPO, stdout=sys.stderr), out))
    log(f"SB3, {runs} runs: {procs} processes x {threads} torch threads; waiting for the warm-up")
    deadline = time.time() + args.timeout
    while len(list(barrier.glob("ready-*"))) < procs:
        if any(p.poll() is not None for p, _ in children) or time.time() > deadline:
            break
        time.sleep(0.05)
    (barrier / "go").touch()
    results, errors = [], []
    for p, out in children:
        try:
            code = p.wait(timeout=max(1.0, deadline - time.time()))
        except subprocess.TimeoutExpired:
            p.kill()
            code = "timeout"
        if code == 0 and out.exists():
            results.append(json.loads(out.read_text()))
        else:
            errors.append(f"process exit {code}")
    if errors or not results or any(r.get("per_s") is None for r in results):
        return {"error": "; ".join(errors) or "no timed window", "processes": results}
    rate = sum(r["per_s"] for r in results)
    log(f"SB3, {runs} runs, {procs} x {threads}: {rate:.1f} steps/s")
    return {"runs": runs, "processes_run": procs, "threads": threads, "per_s": rate, "per_process": results,
            "peak_rss_mb_max": max(r["peak_rss_mb"] for r in results), "versions": results[0]["versions"]}


def run_sb3(args: argparse.Namespace, runs: int, tmp: Path) -> dict:
    """SB3 with ``runs`` learners: ``min(runs, --sb3-procs)`` processes; with one process, the faster of
    all-cores and one torch thread (torch's thread pool can collapse on a loaded machine)."""
    cores = usable_cores()
    procs = min(runs, args.sb3_procs)
    if args.sb3_threads:
        candidates = [args.sb3_threads]
    elif procs == 1 and cores > 1:
        candidates = [cores, 1]
    else:
        candidates = [max(1, cores // procs)]
    trials = [run_sb3_group(args, runs, procs, t, tmp) for t in candidates]
    good = [t for t in trials if "error" not in t]
    if not good:
        return trials[0]
    best = dict(max(good, key=lambda t: t["per_s"]))
    best["thread_trials"] = {str(t["threads"]): t["per_s"] for t in good}
    return best


def rejax_python(args: argparse.Namespace) -> str | None:
    """The interpreter that has rejax: --rejax-python, then $REJAX_PYTHON (None if neither)."""
    for candidate in (args.rejax_python, os.environ.get("REJAX_PYTHON")):
        if candidate and Path(candidate).exists():
            return candidate
    return None


def measure(args: argparse.Namespace, argv: list[str]) -> dict:
    """Run every part in its subprocess; the raw results."""
    results = {"command": command_line(__file__, argv),
               "commit": git_state(["jaxnav", "benchmarks/train_throughput.py"]),
               "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
               "machine": {"cpu": cpu_model(), "logical_cores": os.cpu_count(), "usable_cores": usable_cores(),
                           "python": platform.python_version(), "platform": platform.platform()},
               "load_before": load_average(),
               "args": {k: getattr(args, k) for k in ("runs", "steps", "chunks", "sb3_seconds", "sb3_procs", "quick")},
               "jax": {}, "rejax": {}, "sb3": {}}
    log(f"load before: {results['load_before']}")
    py_rejax = None if args.skip_rejax else rejax_python(args)
    if not args.skip_rejax and py_rejax is None:
        results["rejax_missing"] = ("no rejax interpreter (tried --rejax-python, $REJAX_PYTHON); see the module "
                                    "docstring for its venv")
        log(results["rejax_missing"])
    results["rejax_python"] = py_rejax
    with tempfile.TemporaryDirectory(prefix="train_throughput-") as tmp_name:
        tmp = Path(tmp_name)
        results["peak"] = run_worker(sys.executable, "peak", args, tmp)
        for runs in args.runs:
            results["jax"][str(runs)] = run_worker(sys.executable, "jax", args, tmp, worker_runs=runs)
            if py_rejax:
                results["rejax"][str(runs)] = run_worker(py_rejax, "rejax", args, tmp, worker_runs=runs)
        if not args.skip_sb3:
            for runs in args.runs:
                results["sb3"][str(runs)] = run_sb3(args, runs, tmp)
    results["load_after"] = load_average()
    log(f"load after: {results['load_after']}")
    return results


# -- report -----------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Dispatch a worker, or run every measurement, print the tables and optionally record them."""
    argv = sys.argv[1:] if argv is None else list(argv)
    set_log_role("train_throughput")
    args = resolve_defaults(build_parser().parse_args(argv))
    if args.worker:
        set_log_role("train_throughput", f"{args.worker}{args.worker_runs if args.worker != 'peak' else ''}")
        from jaxnav.experiment.workers import pin_to_assigned_core

        pin_to_assigned_core()  # as a train.py worker does, when workers_throughput.py gives it a core
        work = {"peak": worker_peak, "jax": worker_jax, "sb3": worker_sb3, "rejax": worker_rejax}[args.worker]
        result = work(args)
        if args.worker_out:
            args.worker_out.write_text(json.dumps(result))
        else:
            print(RESULT_PREFIX + json.dumps(result))
        return 0

    if args.report_from:
        results = json.loads(args.report_from.read_text())
    else:
        results = measure(args, argv)
    table = rows(results)
    print("\nSAC training throughput (total env steps/s, one update per env step)\n")
    print(format_tables(results))
    print()
    for line in verdicts(table) + flops_lines(results) + diagnosis(table):
        print(line)
    for r in table:
        for part, err in r["errors"].items():
            print(f"{r['runs']} runs, {part}: not measured ({err})")
    print(f"load before: {results['load_before']}\nload after:  {results['load_after']}")
    if args.json and not args.report_from:
        args.json.write_text(json.dumps(results, indent=2))
    if args.record:
        write_section(args.results, format_record(results), SECTION_BEGIN, SECTION_END)
        log(f"recorded in {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
