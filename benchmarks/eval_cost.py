"""CPU cost of one evaluation (eval.py's evaluate_run_dir), for this checkout and a baseline commit.

The first evaluation in a process, a repeated one, and the evaluation GIF's share, for this checkout and,
with ``--baseline COMMIT``, that commit's code.

    python benchmarks/eval_cost.py --baseline d75295a            # ours against a commit, printed
    python benchmarks/eval_cost.py --baseline d75295a --record   # and written into benchmarks/RESULTS.md
    python benchmarks/eval_cost.py --quick                       # smoke test of the script (no warm cache)

Both sides evaluate the same smoke run (``train.py --preset smoke``, trained once here with this checkout) in
processes of their own, with one compilation cache warmed beforehand by each side, so the figures are the
evaluation's own work: tracing, loading the compiled programs, the episodes, the figures and the GIF. Each
side's processes run one after another, alternating, and each figure is the median over ``--processes``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (REPO, LoadWatch, add_record_flags, baseline_checkout, command_line, cpu_model,  # noqa: E402
                     git_state, refuse_busy_start, refuse_quick_record, report_section)

BEGIN, END = "<!-- eval_cost:begin -->", "<!-- eval_cost:end -->"

# Run in a fresh interpreter with the side's checkout first on sys.path: CPU seconds of each evaluation and
# of the GIF inside it, as JSON on the last line.
MEASURE = r"""
import json, shutil, sys, time
root, run, out, calls, starts = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
sys.path.insert(0, root)
from jaxnav.experiment import figures, pipeline
gif = []
animate = figures.animate
def timed(*args, **kwargs):
    start = time.process_time()
    try:
        return animate(*args, **kwargs)
    finally:
        gif.append(time.process_time() - start)
figures.animate = timed
assert pipeline.__file__.startswith(root), pipeline.__file__
seconds = []
for _ in range(calls):
    shutil.rmtree(out, ignore_errors=True)
    start = time.process_time()
    pipeline.evaluate_run_dir(run, out=out, starts=starts)
    seconds.append(time.process_time() - start)
print(json.dumps({"evaluations": seconds, "gif": gif}))
"""


def measure(root: Path, run: Path, out: Path, calls: int, starts: int, env: dict) -> dict:
    """One process evaluating ``run`` ``calls`` times with ``root``'s code."""
    proc = subprocess.run([sys.executable, "-c", MEASURE, str(root), str(run), str(out), str(calls), str(starts)],
                          cwd=root, env=env, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise SystemExit(f"eval_cost: the measurement with {root} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    """Train the smoke run, measure each side, print (and with --record write) the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default=None, metavar="COMMIT", help="also measure this commit's code")
    parser.add_argument("--processes", type=int, default=None,
                        help="measuring processes per side (median; default 3, quick 1)")
    parser.add_argument("--starts", type=int, default=None,
                        help="random starts of each evaluation (default 3; quick 0)")
    parser.add_argument("--quick", action="store_true",
                        help="smoke test of the script: a one-episode smoke run, one process a side, no cache warm-up")
    add_record_flags(parser)
    args = parser.parse_args(argv)
    refuse_quick_record(parser, args)
    args.processes = args.processes if args.processes is not None else (1 if args.quick else 3)
    args.starts = args.starts if args.starts is not None else (0 if args.quick else 3)
    if args.processes < 1 or args.starts < 0:
        parser.error("--processes must be >= 1 and --starts >= 0")
    watch = LoadWatch()
    refuse_busy_start(args, watch)
    with tempfile.TemporaryDirectory(prefix="jaxnav-eval-cost-") as tmp:
        tmp = Path(tmp)
        env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(tmp / "cache"),
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
        run = tmp / "smoke"
        subprocess.run([sys.executable, str(REPO / "train.py"), "--preset", "smoke", "--no-evaluate", "--no-progress",
                        *(["--episodes", "1"] if args.quick else []), "--out", str(run)],
                       cwd=REPO, env=env, check=True, capture_output=True, timeout=1800)
        with baseline_checkout(args.baseline, tmp / "baseline") as old:
            sides = {"this checkout": REPO} | ({args.baseline: old} if old else {})
            for root in [] if args.quick else sides.values():  # warm the cache: a side's first call then loads
                measure(root, run, tmp / "out", 1, args.starts, env)
            samples = {name: [] for name in sides}
            for _ in range(args.processes):
                for name, root in sides.items():
                    samples[name].append(measure(root, run, tmp / "out", 2, args.starts, env))

    watch.stop()

    def median(name: str, key: str, index: int) -> float:
        return statistics.median(s[key][index] for s in samples[name])

    ours = "this checkout"
    lines = [BEGIN, "## Evaluation cost (CPU seconds of one `evaluate_run_dir` on the smoke run)", "",
             f"{cpu_model()}; load before `{watch.before}`, after `{watch.after}`"
             + (f", other work {watch.others:.2f} cores during the run" if watch.others is not None else "")
             + f"; this checkout: {git_state(['jaxnav'])}. Median of "
             f"{args.processes} processes per side, each evaluating twice with {args.starts} random starts; one "
             "compilation cache, " + ("not warmed (--quick)." if args.quick else "warmed by each side first."), "",
             "| code | first evaluation in a process (s) | a repeated one (s) | its GIF (s) | first, ratio | "
             "repeated, ratio |", "|---|---:|---:|---:|---:|---:|"]
    for name in samples:
        first, again, gif = median(name, "evaluations", 0), median(name, "evaluations", 1), median(name, "gif", 1)
        ratio = ("" if name == ours else
                 f" {first / median(ours, 'evaluations', 0):.2f}x | {again / median(ours, 'evaluations', 1):.2f}x |")
        lines.append(f"| {name} | {first:.2f} | {again:.2f} | {gif:.2f} |" + (ratio or " 1.00x | 1.00x |"))
    lines += ["", "A ratio above 1 is the other code's cost over this checkout's. Command: "
              f"`{command_line(__file__, sys.argv[1:] if argv is None else argv)}`", END]
    return report_section(lines, args, watch)


if __name__ == "__main__":
    raise SystemExit(main())
