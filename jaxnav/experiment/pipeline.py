"""The ``eval.py`` pipeline: a run directory in; Table 8, results.json, Figures 9-13, the GIF and policy files out.

``evaluate_run_dir`` checks its output folders and validates the run directory completely before anything
is computed, builds every output (the policy files too) in a temporary folder and only then moves the
files into place, all or none (``jaxnav.experiment.outputs``), so a refused or failed evaluation leaves
no new file behind.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxnav.experiment import table8
from jaxnav.experiment.derive import derive_runs
from jaxnav.experiment.evaluation import baseline_controller, evaluate, evaluate_controller, evaluate_starts
from jaxnav.errors import JaxnavError
from jaxnav.experiment.export import check_export_free, export_with_card, read_policy_records
from jaxnav.experiment.planner_eval import parse_setting, planner_record
from jaxnav.experiment.report import markdown_report
from jaxnav.experiment.restore import load_run_dir
from jaxnav.experiment.results import baseline_record, jsonable, run_record, starts_summary
from jaxnav.experiment.outputs import StagedFiles
from jaxnav.experiment.rundir import check_writable_dir
from jaxnav.rollout import check_headings, random_starts_for
from jaxnav.sac.train import available_device_bytes

# Output files written by ``evaluate_run_dir`` (the starts figure only with ``starts > 0``).
TABLE_FILE = "table8.md"
RESULTS_FILE = "results.json"
TRAJECTORIES_FILE = "trajectories.npz"
FIGURE_FILES = {
    "fig9": "fig9_average_reward.png",
    "fig10": "fig10_average_steps.png",
    "fig11": "fig11_xy_over_time.png",
    "fig12": "fig12_theta_over_time.png",
    "fig13": "fig13_paths.png",
    "success": "training_success.png",  # not the paper's: target endings per seed over training
}
GIF_FILE = "evaluation.gif"
STARTS_FIGURE_FILE = "starts_paths.png"


def display_path(path) -> str:
    """A run directory as results record it: relative to the working directory when it lies below it, else
    its name, so no machine-local absolute path lands in a result file."""
    path = Path(path)
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path) if not path.is_absolute() else path.name


def evaluate_run_dir(run_dir, out=None, starts: int = 0, seed: int = 0, margin: float = 0.25,
                     export_policies=None, export_runs=None, derive=(), supplies=(), export_name=None,
                     headings: str = "wrapped", planner: str | None = None, figures: bool = True) -> dict:
    """The whole of ``eval.py``: validate, evaluate, write Table 8, results.json, Figures 9-13 and the GIF.

    Both output folders are checked and everything is validated and built before the first file is
    written; the outputs are produced in a temporary folder and moved into ``out`` (default: ``run_dir``)
    and ``export_policies`` at the end, all or none. Returns the results dict.
    ``headings`` names the random starts' heading range (``jaxnav.rollout.HEADINGS``); ``planner``, a
    setting (SAMPLESxHORIZON for MPPI, or 'time-to-go'), also drives that planner from the random starts
    (``planner_eval``).
    ``figures=False`` writes the numbers alone (Table 8, results.json, the trajectories): no figure, no GIF,
    and matplotlib need not be installed.
    """
    run_dir = Path(run_dir)
    out = run_dir if out is None else Path(out)
    if starts < 0:
        raise ValueError(f"--starts must be >= 0, got {starts}")
    check_headings(headings)
    if planner is not None:
        parse_setting(planner)
        if starts == 0:
            raise ValueError("--planner needs --starts N: it is evaluated on the random starts")
    check_writable_dir(out, "--out")
    if export_policies is not None:
        check_writable_dir(export_policies, "--export-policies")
    exp, states, rows = load_run_dir(run_dir)
    others = [load_run_dir(d) for d in supplies]
    exp, states, rows, derived = derive_runs(exp, states, rows, derive, others)

    if export_policies is not None:
        read_policy_records(export_policies)  # a bad records file is refused before anything is written
    if export_runs is not None:
        unknown = [f"{r}/seed{k}" for r, k in export_runs if (r, k) not in exp.spec.labels]
        if unknown:
            raise ValueError(f"--export-runs: {', '.join(unknown)} not in {run_dir} (its runs: "
                             f"{', '.join(f'{r}/seed{k}' for r, k in exp.spec.labels)})")
    if export_policies is not None:
        check_export_free(exp, export_policies, export_runs, export_name)
    check_starts_fit(len(exp.spec), starts, exp.config.max_steps)
    rollouts = evaluate(exp, states)
    first_target = table8.first_target_episodes(rows)
    episodes_done = np.asarray(states.episode)
    failed = np.asarray(states.failed)
    runs = [run_record(exp, rollouts, i, episodes_done[i], failed[i]) for i in range(len(exp.spec))]
    for r in runs:
        r["first_target_episode"] = first_target.get((r["reward"], r["seed"]))
        r["derived_from"] = derived.get((r["reward"], r["seed"]))
    per_variant = {v: table8.variant_statistics([r for r in runs if r["reward"] == v]) for v in exp.spec.rewards}
    cfg = exp.config
    results = {
        "run_dir": display_path(run_dir),
        "config": {"preset": cfg.preset, "episodes": cfg.episodes, "rewards": exp.spec.rewards,
                   "seeds": list(exp.spec.seeds), "map": cfg.map, "max_steps": cfg.max_steps, "dt": cfg.dt},
        "start": np.asarray(exp.params.start, float).tolist(),
        "target": np.asarray(exp.params.target, float).tolist(),
        "tolerance": {"xy_m": float(exp.params.goal_tolerance_xy), "theta_rad": float(exp.params.goal_tolerance_theta)},
        "equations": {"error_percent": "Eq. 17: |tv - av| / |tv| x 100", "average_error_percent":
                      "Eq. 18: (Ex% + Ey% + Etheta%) / 3"},
        "runs": runs,
        "variants": per_variant,
        "paper_table8": table8.PAPER_TABLE8,
        "training": table8.training_outcomes(rows, exp.params.target, float(exp.params.goal_tolerance_xy),
                                             float(exp.params.goal_tolerance_theta)),
    }
    start_poses = start_out = None
    if starts > 0:
        start_poses = random_starts_for(exp.params, starts, seed=seed, margin=margin, headings=headings)
        start_out = evaluate_starts(exp, states, start_poses)
        results["starts"] = {**starts_summary(exp, start_poses, start_out, seed, margin), "headings": headings}
    baseline_rollout, baseline_starts = evaluate_controller(exp, baseline_controller(exp), start_poses)
    results["baseline"] = baseline_record(exp, baseline_rollout, baseline_starts)
    if planner is not None:
        results["planner"] = planner_record(exp, start_poses, planner, seed=seed)

    with StagedFiles() as staged:
        tmp = staged.folder(out)
        (tmp / RESULTS_FILE).write_text(json.dumps(jsonable(results), indent=2, allow_nan=True))
        (tmp / TABLE_FILE).write_text(markdown_report(results, rollouts.dt))
        np.savez_compressed(tmp / TRAJECTORIES_FILE, poses=rollouts.poses, ranges=rollouts.ranges,
                            actions=rollouts.actions, rewards=rollouts.rewards, steps=rollouts.steps,
                            done_reason=rollouts.done_reason,
                            labels=np.asarray([f"{r}/seed{s}" for r, s in rollouts.labels]))
        if figures:
            write_figures(tmp, exp, rows, rollouts, start_poses, start_out)
        if export_policies is not None:
            export_with_card(exp, states, results, export_policies, export_runs, export_name,
                             stage=staged.folder(export_policies))
        written = [str(p) for p in staged.commit()]
    results["out"] = str(out)
    results["written"] = written
    return results


def check_starts_fit(runs: int, starts: int, max_steps: int) -> None:
    """Refuse, before a start is drawn, a ``--starts`` whose episodes' paths would not fit in memory: every run
    and the controller drive from every start, and each path keeps ``max_steps + 1`` (x, y) positions on the
    device and again on the host."""
    per_start = (runs + 1) * (max_steps + 1) * 2 * 4 * 2
    free = available_device_bytes()
    if free is None or starts * per_start <= free:
        return
    raise JaxnavError(f"--starts {starts:,} needs about {starts * per_start / 2**30:,.1f} GiB for the paths of {runs} "
                      f"run{'s' if runs > 1 else ''} and the controller from every start ({max_steps + 1} poses each), "
                      f"and {free / 2**30:.1f} GiB is free; use --starts {max(free // per_start, 1):,} or fewer")


def write_figures(folder: Path, exp, rows, rollouts, start_poses, start_out) -> None:
    """Figures 9-13, the training-success figure, the evaluation GIF and, with random starts, their paths."""
    # matplotlib (an optional extra) loads here only: train.py imports this module through the CLI, and an
    # evaluation without figures needs none
    from jaxnav.experiment import figures

    figures.fig9_average_reward(rows, exp.spec, folder / FIGURE_FILES["fig9"])
    figures.fig10_average_steps(rows, exp.spec, folder / FIGURE_FILES["fig10"], max_steps=exp.config.max_steps)
    figures.fig11_xy_over_time(rollouts, exp.params.target, folder / FIGURE_FILES["fig11"])
    figures.fig12_theta_over_time(rollouts, exp.params, folder / FIGURE_FILES["fig12"])
    figures.fig13_paths(rollouts, exp.params, folder / FIGURE_FILES["fig13"])
    figures.training_success(rows, exp.spec, folder / FIGURE_FILES["success"])
    figures.evaluation_gif(rollouts, exp.params, folder / GIF_FILE)
    if start_out is not None:
        figures.starts_paths(exp.spec, start_poses, start_out, exp.params, folder / STARTS_FIGURE_FILE)


__all__ = ["evaluate_run_dir", "check_starts_fit", "write_figures", "FIGURE_FILES", "GIF_FILE", "TABLE_FILE",
           "RESULTS_FILE", "TRAJECTORIES_FILE", "STARTS_FIGURE_FILE", "display_path"]
