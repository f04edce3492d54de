"""Table 8 over the runs of several published folders, derived runs included, when the run directories are gone.

    python experiments/combine_published.py docs/results/faithful/parts/RFAC-RFWAC --derive RFWSR,RFWSRAC \\
        --with docs/results/faithful/parts/RFWSR-RFWSRAC-seed3 --with docs/results/faithful/parts/RFWSR-RFWSRAC-seed4 \\
        --out docs/results/faithful
    python experiments/combine_published.py docs/results/choice-wrapped/parts/seed0 \\
        --with docs/results/choice-wrapped/parts/seed1 --out docs/results/choice-wrapped

``eval.py RUN_DIR --derive`` needs RUN_DIR's checkpoint. This script works from what
``experiments/publish_run.py`` keeps: ``results.json``, ``metrics.csv`` and ``config.json``. Every
folder must hold the same task (config.json, apart from which runs it trained and how they were
scheduled) evaluated from the same random starts, and each contributes its runs: more seeds, or runs of
a ``--derive`` variant. A derived run is bit-identical to its bonus twin (``jaxnav.experiment.derive``),
so its evaluation is the twin's, copied and relabelled. The rule is the same as ``eval.py --derive``'s:
derive only where the twin's bonus never fired in training.

Writes to ``--out``:
- ``results.json`` and ``table8.md``, with the derived rows marked;
- Figures 9 and 10 and ``training_success.png`` over every run.

The trajectory figures stay in the source folders; docs/results/README.md gives each joined folder's command.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from jaxnav.experiment import pipeline, table8  # noqa: E402
from jaxnav.experiment.config import ExperimentConfig, training_command  # noqa: E402
from jaxnav.experiment.derive import BONUS, _same_task, bonus_twin  # noqa: E402
from jaxnav.experiment.metrics import read_metrics_csv  # noqa: E402
from jaxnav.experiment.report import markdown_report  # noqa: E402
from jaxnav.experiment.results import starts_variants  # noqa: E402
from jaxnav.experiment.rundir import CONFIG_FILE, METRICS_FILE, RunDirError, read_config  # noqa: E402
from jaxnav.experiment.runs import RunSpec  # noqa: E402
from jaxnav.rewards import REWARDS, reward_weights  # noqa: E402

# What two published evaluations must share besides their config (the task): the poses they were scored on.
SAME_EVAL = ("start", "target", "tolerance")


@dataclass(frozen=True)
class Published:
    """What publish_run keeps of a run and its evaluation: results.json, metrics.csv rows, config.json."""

    results: dict
    rows: list
    config: ExperimentConfig


def load_published(folder: Path) -> Published:
    """A published folder's evaluation, metrics and config; RunDirError naming what is missing."""
    folder = Path(folder)
    missing = [n for n in (pipeline.RESULTS_FILE, METRICS_FILE, CONFIG_FILE) if not (folder / n).is_file()]
    if missing:
        raise RunDirError(f"{folder}: no {' or '.join(missing)} (publish the run with experiments/publish_run.py "
                          f"and --eval)")
    try:
        return Published(json.loads((folder / pipeline.RESULTS_FILE).read_text()),
                         read_metrics_csv(folder / METRICS_FILE), read_config(folder))
    except ValueError as err:  # bad JSON, a corrupt metrics.csv or config.json
        raise RunDirError(f"{folder}: {err}") from None


def _check_same(base: Published, other: Published, where: str) -> None:
    differ = _same_task(base.config, other.config)
    differ += [k for k in SAME_EVAL if base.results.get(k) != other.results.get(k)]
    if (base.results.get("starts") or {}).get("poses") != (other.results.get("starts") or {}).get("poses"):
        differ.append("random start poses (evaluate both with the same --starts, --seed and --margin)")
    if differ:
        raise RunDirError(f"{where}: not the same task and evaluation as the base folder "
                          f"(differs in {', '.join(differ)})")


def combine(base: Published, derive=(), supplies=(), supply_names=()) -> tuple[dict, list[dict]]:
    """Merged (results, metrics rows) of the base folder's runs, every ``supplies`` folder's runs (more seeds,
    or runs of a ``derive`` variant that had to be trained), and the runs of ``derive`` derived from them.

    A ``derive`` variant's run for a seed is taken from a folder that trained it; else it is its bonus
    twin's, relabelled, where that twin never ended a training episode on the target. RunDirError when two
    folders hold the same run, a variant has no twin, or a run can be neither taken nor derived (naming
    the command that trains it).
    """
    results = base.results
    pool, origin = {}, {}  # (reward, seed) -> (run, metrics rows, random-start record)
    for folder, name in [(base, "the base folder"), *zip(supplies, map(str, supply_names))]:
        if folder is not base:
            _check_same(base, folder, name)
        res, res_rows = folder.results, folder.rows
        starts = {(r["reward"], r["seed"]): r for r in (res.get("starts") or {}).get("runs", [])}
        for run in res["runs"]:
            label = (run["reward"], int(run["seed"]))
            if label in pool:
                raise RunDirError(f"{name} and {origin[label]} both hold {label[0]}/seed{label[1]}")
            # A run eval.py --derive derived has no rows of its own in metrics.csv: its twin's are its rows.
            source = (run.get("derived_from") or label[0], label[1])
            pool[label] = (run, [dict(r, reward=label[0]) for r in res_rows if (r["reward"], r["seed"]) == source],
                           starts.get(label))
            origin[label] = name
    trained = list(dict.fromkeys(r for r, _ in pool))
    seeds = sorted({s for _, s in pool})
    missing = []
    for variant in derive:
        need = [s for s in seeds if (variant, s) not in pool]
        if not need:
            continue
        twin = bonus_twin(variant, [v for v in trained if v != variant])
        if twin is None:
            raise RunDirError(f"cannot derive {variant}: no variant in {trained} differs from it only in the "
                              "accomplishment weight; train it")
        for s in need:
            if (twin, s) not in pool:
                continue
            twin_run, twin_rows, twin_start = pool[(twin, s)]
            fired = twin_run.get("first_target_episode") or table8.first_target_episodes(twin_rows).get((twin, s))
            if fired is not None or len(twin_rows) != twin_run["episodes_trained"]:
                why = (f"{twin}/seed{s} reached the target in episode {fired}" if fired is not None else
                       f"{twin}/seed{s} has {len(twin_rows)} metrics rows for {twin_run['episodes_trained']} episodes, "
                       "so whether its bonus fired is unknown")
                missing.append((variant, s, why))
                continue
            run = dict(twin_run, reward=variant, derived_from=twin)
            if run["reached"]:  # the evaluation episode earns the variant's bonus, not the twin's
                run["return"] += float(reward_weights(variant)[BONUS] - reward_weights(twin)[BONUS])
            pool[(variant, s)] = (run, [dict(r, reward=variant) for r in twin_rows],
                                  None if twin_start is None else dict(twin_start, reward=variant))
    if missing:
        raise RunDirError("cannot derive " + "; ".join(f"{v}/seed{s} ({why})" for v, s, why in missing)
                          + ". Train them, evaluate them from the same random starts, publish them and pass each "
                          "folder with --with: " + "; ".join(
                              training_command(dataclasses.replace(base.config, rewards=(v,), seeds=(s,)))
                              for v, s, _ in missing))
    rewards = list(dict.fromkeys(r for r, _ in pool))
    labels = [(v, s) for v in rewards for s in seeds if (v, s) in pool]
    runs = [pool[label][0] for label in labels]
    all_rows = [r for label in labels for r in pool[label][1]]
    tol = results["tolerance"]
    merged = dict(results, runs=runs, config=dict(results["config"], rewards=rewards, seeds=seeds),
                  variants={v: table8.variant_statistics([r for r in runs if r["reward"] == v]) for v in rewards},
                  training=table8.training_outcomes(all_rows, results["target"], tol["xy_m"], tol["theta_rad"]),
                  run_dir=" + ".join([results["run_dir"]] + [o.results["run_dir"] for o in supplies]))
    if results.get("starts"):
        start_runs = [pool[label][2] for label in labels if pool[label][2] is not None]
        merged["starts"] = dict(results["starts"], runs=start_runs, variants=starts_variants(start_runs, rewards))
    return merged, all_rows


def write(results: dict, rows: list[dict], out: Path) -> list[Path]:
    """results.json, table8.md, Figures 9 and 10 and the training-success figure into ``out``."""
    from jaxnav.experiment import figures

    spec = RunSpec.product(results["config"]["rewards"], results["config"]["seeds"])
    tmp = Path(tempfile.mkdtemp(prefix="jaxnav-combine-"))
    try:
        (tmp / pipeline.RESULTS_FILE).write_text(json.dumps(results, indent=2, allow_nan=True))
        (tmp / pipeline.TABLE_FILE).write_text(markdown_report(results, results["config"]["dt"]))
        figures.fig9_average_reward(rows, spec, tmp / pipeline.FIGURE_FILES["fig9"])
        figures.fig10_average_steps(rows, spec, tmp / pipeline.FIGURE_FILES["fig10"],
                                    max_steps=results["config"]["max_steps"])
        figures.training_success(rows, spec, tmp / pipeline.FIGURE_FILES["success"])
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
    parser.add_argument("--derive", default="", metavar="V1,V2",
                        help="reward variants to derive where --with holds no trained run")
    parser.add_argument("--with", dest="supplies", action="append", default=[], type=Path, metavar="FOLDER",
                        help="published folder of the same task whose runs join the table: more seeds, or runs that "
                             "cannot be derived (repeatable)")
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
