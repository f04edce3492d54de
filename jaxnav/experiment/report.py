"""``table8.md``: the evaluation's report, Table 8 (Eq. 17, 18) beside the paper's, the outcomes, the
success rates, the training episodes' endings and the random starts, from ``results.json``'s records."""

from __future__ import annotations

from jaxnav.experiment import table8
from jaxnav.experiment.planner_eval import markdown_planner
from jaxnav.rollout import HEADINGS


def derived_note(runs) -> str:
    """The sentence naming the rows derived rather than trained (empty when there are none)."""
    derived = sorted({(r["reward"], r["derived_from"]) for r in runs if r.get("derived_from")})
    if not derived:
        return ""
    pairs = ", ".join(f"{v} from {twin}" for v, twin in derived)
    return (f" Rows marked (derived) were not trained: {pairs}, seed by seed; the two differ only in the "
            "accomplishment weight and the trained run's bonus never fired, so the runs are bit-identical "
            "(jaxnav.experiment.derive).")


def undertrained_note(results: dict) -> str:
    """The runs that trained fewer episodes than their config.json asks (a run still training, or stopped)
    or diverged, in one phrase ('' when none): the report's footnote and eval's console notice."""
    total = results["config"]["episodes"]
    return "; ".join(f"{r['reward']}/seed{r['seed']} trained {r['episodes_trained']} of {total} episodes"
                     + (" (training diverged)" if r["training_diverged"] else "") for r in results["runs"]
                     if r["episodes_trained"] < total or r["training_diverged"])


def episodes_text(results: dict) -> str:
    """'300 training episodes', or what the runs trained of them: '135 of 300 training episodes' ('130-135 of
    300' over runs), as the footnote counts them."""
    total = results["config"]["episodes"]
    done = [r["episodes_trained"] for r in results["runs"]]
    low, high = min(done, default=total), max(done, default=total)
    if low >= total:
        return f"{total} training episodes"
    return f"{low if low == high else f'{low}-{high}'} of {total} training episodes"


def training_counted(results: dict) -> str:
    """Which training episodes the report's training table counts: the last ``last`` of each run, or, where no
    run trained more, every one."""
    last = max(o["last"] for o in results["training"].values())
    trained = max((r.get("episodes_trained", 0) for r in results["runs"]), default=0)
    return f"Every training episode of each run ({last})" if last >= trained else \
        f"The last {last} training episodes of each run"


def markdown_report(results: dict, dt: float) -> str:
    """The ``table8.md`` report: Table 8 beside the paper's, outcomes, success rates and random starts."""
    cfg = results["config"]
    seeds = cfg["seeds"]
    target = results["target"]
    tol = results["tolerance"]
    lines = [
        "# Table 8: result of the simulation (deterministic evaluation)",
        "",
        f"Run directory `{results['run_dir']}`: preset `{cfg['preset']}`, {episodes_text(results)}, "
        f"map `{cfg['map']}`, seed(s) {', '.join(map(str, seeds))}. One deterministic episode (action tanh(mean)) "
        f"per run from the start pose ({', '.join(f'{v:.2f}' for v in results['start'])}) to the target "
        f"({', '.join(f'{v:.2f}' for v in target)}), at most {cfg['max_steps']} steps of {dt:g} s.",
        "",
        "Distance error = |tv - av| per axis; error % = |tv - av| / |tv| x 100 (Eq. 17); "
        "AE % = (Ex % + Ey % + Eθ %) / 3 (Eq. 18). The paper's values are its Table 8 (one run per variant).",
    ]
    if len(seeds) > 1:
        lines += ["", f"With {len(seeds)} seeds each cell reads mean ± std [min, max] over seeds."]
    lines += ["", table8.markdown_table8(results["variants"]), "",
              "## Each run: Table 8 per seed, and how its evaluation episode ended", "",
              table8.markdown_outcomes(results["runs"], dt, results.get("baseline")), "",
              f"Target reached = the episode ended on the target-pose condition of Table 4 "
              f"(|dx| < {tol['xy_m']} m, |dy| < {tol['xy_m']} m, |dθ| < {tol['theta_rad']} rad)."
              + derived_note(results["runs"]), "",
              "## Success rate per reward variant", "",
              table8.markdown_success(results["variants"])]
    if undertrained_note(results):
        lines += ["", f"Note: {undertrained_note(results)}."]
    if results.get("training"):
        lines += ["", "## Training episodes: where they ended", "",
                  f"{training_counted(results)} (metrics.csv), with the two halves of the Table 4 "
                  "target condition counted separately: a policy that parks on the target position but never "
                  "turns to the target heading is in the box and not within the heading.", "",
                  table8.markdown_training(results["training"], tol["xy_m"], tol["theta_rad"])]
    if "starts" in results:
        s = results["starts"]
        lines += ["", "## Generalisation: random start poses", "",
                  f"{s['n']} start poses drawn uniformly on the map (seed {s['seed']}), theta uniform in "
                  f"{HEADINGS[s.get('headings', 'wrapped')][1]}, "
                  f"rejecting poses within the collision distance + {s['margin']} m of an obstacle, within "
                  f"{s['margin']} m of the map edge, or within 1 m of the target; same target as above.", "",
                  table8.markdown_starts(s, results.get("baseline"))]
        if "planner" in results:
            lines += ["", markdown_planner(results["planner"], s)]
    return "\n".join(lines) + "\n"


__all__ = ["markdown_report", "training_counted", "derived_note", "undertrained_note", "episodes_text"]
