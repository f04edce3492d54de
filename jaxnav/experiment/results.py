"""The records of ``results.json``: each run's Table 8 row (Eq. 17, 18) and outcome, the random starts'
success rates per run and per variant, and the classical baseline's."""

from __future__ import annotations

import collections

import numpy as np

from jaxnav.env import DONE_REASONS, REACHED
from jaxnav.experiment import table8
from jaxnav.experiment.build import Experiment
from jaxnav.experiment.evaluation import BASELINE_NAME, Rollouts, baseline_controller
from jaxnav.experiment.stats import spread, wilson_interval


def run_record(exp: Experiment, rollouts: Rollouts, i: int, episodes_done: int, failed: bool) -> dict:
    """Results of run ``i``: Table 8 measures, how the episode ended, and whether the target was reached."""
    reward, seed = rollouts.labels[i]
    target = np.asarray(exp.params.target, float)
    final = rollouts.final_pose[i]
    row = table8.table8_row(target, final)
    reason = int(rollouts.done_reason[i])
    row.update(reward=reward, seed=int(seed), ended=DONE_REASONS[reason], steps=int(rollouts.steps[i]),
               time_s=float(rollouts.steps[i] * rollouts.dt), **{"return": float(rollouts.episode_return[i])},
               reached=reason == REACHED,
               final_within_tolerance=table8.within_tolerance(
                   target, final, float(exp.params.goal_tolerance_xy), float(exp.params.goal_tolerance_theta)),
               episodes_trained=int(episodes_done), training_diverged=bool(failed))
    return row


def starts_runs(labels, out: dict) -> list[dict]:
    """Per-run outcomes from random start poses (``out`` in ``evaluate_starts``' layout, runs first)."""
    runs = []
    for i, (reward, s) in enumerate(labels):
        reasons = out["done_reason"][i]
        reached = reasons == REACHED
        counts = collections.Counter(DONE_REASONS[int(r)] for r in reasons)
        runs.append({"reward": reward, "seed": int(s), "n": int(len(reasons)), "reached": int(reached.sum()),
                     "success_rate": float(reached.mean()) if len(reasons) else float("nan"),
                     "success_interval": wilson_interval(int(reached.sum()), int(len(reasons))),
                     "endings": dict(counts), "most_common_ending": counts.most_common(1)[0][0] if counts else "–",
                     "reached_per_start": reached.tolist(),
                     "ended_per_start": [DONE_REASONS[int(r)] for r in reasons],
                     "steps_per_start": out["steps"][i].tolist(),
                     "final_per_start": np.round(out["final_pose"][i].astype(float), 6).tolist(),
                     "closest_per_start": np.round(out["closest"][i].astype(float), 4).tolist()})
    return runs


def starts_summary(exp: Experiment, poses: np.ndarray, out: dict, seed: int, margin: float) -> dict:
    """Success rate from random start poses per run and per variant (mean and spread over seeds, and the
    pooled rate over seeds x starts with its 95 % Wilson interval)."""
    runs = starts_runs(exp.spec.labels, out)
    return {"n": int(len(poses)), "seed": int(seed), "margin": float(margin),
            "poses": poses.tolist(), "runs": runs, "variants": starts_variants(runs, exp.spec.rewards)}


def starts_variants(runs: list[dict], rewards) -> dict:
    """Per variant, from per-run random-start records: the success rate's spread over seeds, and the pooled
    rate over seeds x starts with its 95 % Wilson interval."""
    variants = {}
    for variant in rewards:
        mine = [r for r in runs if r["reward"] == variant]
        k, n = sum(r["reached"] for r in mine), sum(r["n"] for r in mine)
        variants[variant] = {"success_rate": spread([r["success_rate"] for r in mine]),
                             "pooled": {"reached": k, "n": n, "interval": wilson_interval(k, n)}}
    return variants


def baseline_record(exp: Experiment, rollout: Rollouts, start_out: dict | None) -> dict:
    """The classical controller's results: its episode from the start pose, and from the random starts."""
    record = run_record(exp, rollout, 0, 0, False)
    record.pop("episodes_trained")
    record.pop("training_diverged")
    record.update(reward=BASELINE_NAME, controller=repr(baseline_controller(exp)))
    if start_out is not None:
        record["starts"] = starts_runs([(BASELINE_NAME, 0)], start_out)[0]
    return record


def jsonable(tree):
    """Tuples to lists and NaN kept as JSON NaN; numpy scalars to Python."""
    if isinstance(tree, dict):
        return {str(k): jsonable(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [jsonable(v) for v in tree]
    if isinstance(tree, np.generic):
        return tree.item()
    return tree


__all__ = ["run_record", "starts_runs", "starts_summary", "starts_variants", "baseline_record", "jsonable"]
