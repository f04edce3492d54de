"""Table 8 over derived and trained runs from published folders, for when the run directories are gone.

    python experiments/combine_published.py docs/study/faithful --derive RFWSR,RFWSRAC \\
        --with docs/study/faithful-s3 --with docs/study/faithful-s4 --out docs/study/all-variants

``eval.py RUN_DIR --derive`` needs RUN_DIR's checkpoint. This script does the same from what
``experiments/publish_run.py`` keeps (``results.json`` and ``metrics.csv``). A derived run is
bit-identical to its bonus twin (``jaxnav.experiment.derive``). So its evaluation is the twin's, copied
and relabelled, under the same rule as ``eval.py --derive``: derive only where the twin's bonus never
fired in training. Every other run must come from a ``--with`` folder of the same task, evaluated from
the same random starts.

Writes to ``--out``:
- ``results.json`` and ``table8.md``, with the derived rows marked;
- Figures 9 and 10 and ``training_success.png`` over every run.

The trajectory figures stay in the source folders.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from jaxnav.experiment import evaluate, table8  # noqa: E402
from jaxnav.experiment.derive import BONUS, bonus_twin  # noqa: E402
from jaxnav.experiment.run import METRICS_FILE, RunDirError, read_metrics_csv  # noqa: E402
from jaxnav.experiment.runs import RunSpec  # noqa: E402
from jaxnav.rewards import REWARDS, reward_weights  # noqa: E402

# What two published evaluations must share to be one table: the task, and the random starts.
SAME_TASK = ("map", "max_steps", "dt", "episodes")
SAME_EVAL = ("start", "target", "tolerance")


def load_published(folder: Path) -> tuple[dict, list[dict]]:
    """(results.json, metrics.csv rows) of a published folder; RunDirError naming what is missing."""
    folder = Path(folder)
    missing = [n for n in (evaluate.RESULTS_FILE, METRICS_FILE) if not (folder / n).is_file()]
    if missing:
        raise RunDirError(f"{folder}: no {' or '.join(missing)} (publish the run with experiments/publish_run.py "
                          f"and --eval)")
    return json.loads((folder / evaluate.RESULTS_FILE).read_text()), read_metrics_csv(folder / METRICS_FILE)


def _check_same(base: dict, other: dict, where: str) -> None:
    differ = [k for k in SAME_TASK if base["config"].get(k) != other["config"].get(k)]
    differ += [k for k in SAME_EVAL if base.get(k) != other.get(k)]
    starts_a, starts_b = base.get("starts") or {}, other.get("starts") or {}
    if starts_a.get("poses") != starts_b.get("poses"):
        differ.append("random start poses (evaluate both with the same --starts, --seed and --margin)")
    if differ:
        raise RunDirError(f"{where}: not the same task and evaluation as the base folder (differs in {', '.join(differ)})")


def combine(base: tuple[dict, list[dict]], derive, supplies=(), supply_names=()) -> tuple[dict, list[dict]]:
    """Merged (results, metrics rows): the base runs, then each variant of ``derive``.

    A variant's run for a seed is its bonus twin's, relabelled, where that twin never ended a training
    episode on the target; otherwise it is taken from ``supplies``. RunDirError when a variant has no
    twin, or a run is in no supply (naming the command that trains it).
    """
    results, rows = base
    trained = list(results["config"]["rewards"])
    seeds = [int(s) for s in results["config"]["seeds"]]
    supplied = {}
    for (other, other_rows), name in zip(supplies, supply_names):
        _check_same(results, other, str(name))
        starts = {(r["reward"], r["seed"]): r for r in (other.get("starts") or {}).get("runs", [])}
        for run in other["runs"]:
            label = (run["reward"], int(run["seed"]))
            supplied.setdefault(label, (run, [r for r in other_rows if (r["reward"], r["seed"]) == label],
                                        starts.get(label)))
    first = table8.first_target_episodes(rows)
    base_runs = {(r["reward"], int(r["seed"])): r for r in results["runs"]}
    base_starts = {(r["reward"], r["seed"]): r for r in (results.get("starts") or {}).get("runs", [])}
    new_runs, new_rows, new_starts, missing = [], [], [], []
    for variant in (v for v in derive if v not in trained):
        twin = bonus_twin(variant, trained)
        if twin is None:
            raise RunDirError(f"cannot derive {variant}: no variant in {trained} differs from it only in the "
                              "accomplishment weight; train it")
        for s in seeds:
            if first.get((twin, s)) is None:
                run = dict(base_runs[(twin, s)], reward=variant, derived_from=twin)
                if run["reached"]:  # the evaluation episode earns the variant's bonus, not the twin's
                    run["return"] += float(reward_weights(variant)[BONUS] - reward_weights(twin)[BONUS])
                run_rows = [dict(r, reward=variant) for r in rows if (r["reward"], r["seed"]) == (twin, s)]
                start = base_starts.get((twin, s))
                start = None if start is None else dict(start, reward=variant)
            elif (variant, s) in supplied:
                run, run_rows, start = supplied[(variant, s)]
                run = dict(run, derived_from=None)
            else:
                missing.append((variant, s, f"{twin}/seed{s} reached the target in episode {first[(twin, s)]}"))
                continue
            new_runs.append(run)
            new_rows += run_rows
            if start is not None:
                new_starts.append(start)
    if missing:
        raise RunDirError("cannot derive " + "; ".join(f"{v}/seed{s} ({why})" for v, s, why in missing)
                          + ". Train them, evaluate them from the same random starts, publish them and pass each "
                          "folder with --with: " + "; ".join(f"python train.py --rewards {v} --seeds {s}," for v, s, _ in missing))
    rewards = trained + [v for v in derive if v not in trained]
    runs = results["runs"] + new_runs
    merged = dict(results, runs=runs, config=dict(results["config"], rewards=rewards),
                  variants={v: table8.variant_statistics([r for r in runs if r["reward"] == v]) for v in rewards})
    all_rows = rows + new_rows
    tol = results["tolerance"]
    merged["training"] = table8.training_outcomes(all_rows, results["target"], tol["xy_m"], tol["theta_rad"])
    if results.get("starts"):
        start_runs = results["starts"]["runs"] + new_starts
        merged["starts"] = dict(results["starts"], runs=start_runs,
                                variants=evaluate.starts_variants(start_runs, rewards))
    merged["run_dir"] = " + ".join([results["run_dir"]] + [o["run_dir"] for o, _ in supplies])
    return merged, all_rows


def write(results: dict, rows: list[dict], out: Path) -> list[Path]:
    """results.json, table8.md, Figures 9 and 10 and the training-success figure into ``out``."""
    from jaxnav.experiment import figures

    spec = RunSpec.product(results["config"]["rewards"], results["config"]["seeds"])
    tmp = Path(tempfile.mkdtemp(prefix="jaxnav-combine-"))
    try:
        (tmp / evaluate.RESULTS_FILE).write_text(json.dumps(results, indent=2, allow_nan=True))
        (tmp / evaluate.TABLE_FILE).write_text(evaluate.markdown_report(results, results["config"]["dt"]))
        figures.fig9_average_reward(rows, spec, tmp / evaluate.FIGURE_FILES["fig9"])
        figures.fig10_average_steps(rows, spec, tmp / evaluate.FIGURE_FILES["fig10"],
                                    max_steps=results["config"]["max_steps"])
        figures.training_success(rows, spec, tmp / evaluate.FIGURE_FILES["success"])
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for path in sorted(tmp.iterdir()):
            shutil.move(str(path), str(out / path.name))
            written.append(out / path.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return written


def main(argv=None) -> int:
    """Combine the folders and write the merged evaluation."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="published folder of the trained variants (results.json, metrics.csv)")
    parser.add_argument("--derive", required=True, metavar="V1,V2", help="reward variants to derive or take from --with")
    parser.add_argument("--with", dest="supplies", action="append", default=[], type=Path, metavar="FOLDER",
                        help="published folder whose runs stand in where a variant cannot be derived (repeatable)")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    args = parser.parse_args(argv)
    derive = [v.strip() for v in args.derive.split(",") if v.strip()]
    unknown = [v for v in derive if v not in REWARDS]
    if unknown:
        parser.error(f"--derive: unknown reward variant(s) {unknown}; choose from {', '.join(REWARDS)}")
    try:
        base = load_published(args.base)
        supplies = [load_published(folder) for folder in args.supplies]
        results, rows = combine(base, derive, supplies, args.supplies)
    except RunDirError as err:
        print(f"combine_published: {err}", file=sys.stderr)
        return 2
    for path in write(results, rows, args.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
