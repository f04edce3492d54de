"""Where a run directory's training stands, from its metrics alone (it may still be training).

    python experiments/training_status.py runs/faithful     # prints a markdown table
    python experiments/training_status.py docs/results/faithful/parts/RFAC-RFWAC   # a published folder

Reads metrics.csv (and any worker's metrics-w<k>of<n>.csv, each run from the file with most of its
episodes) and prints the env steps of the finished episodes, the range of episodes the runs have finished,
and per run: its episodes, how many training episodes ended on the
target pose (Table 4), the first such episode, how many of its last 100 did, and their mean steps (the
late end of Figure 10: 300 when every one ran to the time limit). Loads no checkpoint,
so it costs nothing beside a training that writes the directory.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from jaxnav.experiment.metrics import read_metrics_csv  # noqa: E402
from jaxnav.experiment.rundir import METRICS_FILE  # noqa: E402
from jaxnav.experiment.table8 import first_target_episodes  # noqa: E402

LAST = 100


def latest_rows(tables: list[list[dict]]) -> list[dict]:
    """Each run's rows from the metrics file that holds the most of its episodes: after --workers, a run
    is in metrics.csv (merged) and in its worker's file, and after a change of layout in older files too."""
    best: dict[tuple[str, int], list[dict]] = {}
    for table in tables:
        by_run: dict[tuple[str, int], list[dict]] = {}
        for r in table:
            by_run.setdefault((r["reward"], int(r["seed"])), []).append(r)
        for key, run_rows in by_run.items():
            if len(run_rows) > len(best.get(key, [])):
                best[key] = run_rows
    return [r for run_rows in best.values() for r in run_rows]


def status_rows(rows: list[dict]) -> list[dict]:
    """Per run (reward, seed), in order of appearance: episodes, target endings, first one, of the last 100,
    the last 100's mean steps, and the env steps."""
    by_run: dict[tuple[str, int], list[dict]] = {}
    for r in rows:
        by_run.setdefault((r["reward"], int(r["seed"])), []).append(r)
    first = first_target_episodes(rows)
    out = []
    for (reward, seed), run_rows in by_run.items():
        run_rows = sorted(run_rows, key=lambda r: r["episode"])
        out.append({"run": f"{reward}/seed{seed}", "episodes": len(run_rows),
                    "reached": sum(r["ended"] == "reached" for r in run_rows), "first": first[(reward, seed)],
                    "reached_last": sum(r["ended"] == "reached" for r in run_rows[-LAST:]),
                    "steps_last": sum(int(r["steps"]) for r in run_rows[-LAST:]) / len(run_rows[-LAST:]),
                    "env_steps": sum(int(r["steps"]) for r in run_rows)})
    return out


def markdown(status: list[dict]) -> str:
    """The header line (env steps, episode range) and the per-run table."""
    episodes = [s["episodes"] for s in status]
    head = (f"{sum(s['env_steps'] for s in status):,} env steps, episodes {min(episodes)}-{max(episodes)}"
            if status else "no episode finished yet")
    lines = [head, "", f"| run | episodes | training episodes ended on the target | first such episode "
             f"| of the last {LAST} | mean steps of the last {LAST} |", "|---|---|---|---|---|---|"]
    for s in status:
        lines.append(f"| {s['run']} | {s['episodes']} | {s['reached']} | {s['first'] or '-'} | {s['reached_last']} "
                     f"| {s['steps_last']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Print each run directory's status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", type=Path, help="run directories written by train.py")
    args = parser.parse_args(argv)
    for run_dir in args.run_dirs:
        files = sorted(run_dir.glob("metrics*.csv"))
        if not files:
            parser.error(f"{run_dir}: no {METRICS_FILE} (not a run directory, or no checkpoint yet)")
        print(f"{run_dir}: {markdown(status_rows(latest_rows([read_metrics_csv(f) for f in files])))}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
