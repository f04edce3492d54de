"""The MPPI planner (``jaxnav.planner``) in eval.py: its episodes from the random starts the policies and the
go-to-pose controller drive, with its failures split by cause, and its table in ``table8.md``.

The planner knows the map (its cost is the map's obstacle-free path field and its rollouts step the true
env); a learned policy sees only its observation. Its row is a reference for what the task allows, not a
rival method, and every table that shows it says so.
"""

from __future__ import annotations

import collections
import time

import jax
import numpy as np

from jaxnav.env import DONE_REASONS
from jaxnav.errors import JaxnavError
from jaxnav.experiment.build import Experiment
from jaxnav.experiment.evaluation import batched_env_params
from jaxnav.experiment.results import starts_runs
from jaxnav.experiment.table8 import NEAR_M
from jaxnav.planner import CAUSES, failure_cause, make_planner

PLANNER_NAME = "MPPI planner"
# eval.py's planner: the smallest size in docs/planner.md that reaches its ceiling within 300 steps (88 % of
# 100 starts, level with 256 samples); 64 samples x 20 steps reached 57 %.
DEFAULT_SETTING = "128x30"
BATCH = 25  # episodes run at once (vmapped slots)
KNOWS_MAP = ("it knows the map (its cost is the map's obstacle-free path field, and its rollouts step the true "
             "env); a policy sees only its observation")


def parse_setting(text: str) -> tuple[int, int]:
    """'128x30' -> (128, 30): the planner's samples x horizon, or JaxnavError."""
    try:
        samples, horizon = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise JaxnavError(f"a planner setting is SAMPLESxHORIZON, e.g. {DEFAULT_SETTING}, got {text!r}") from None
    if samples < 2 or horizon < 1:
        raise JaxnavError(f"a planner setting needs at least 2 samples and a horizon of 1, got {text!r}")
    return samples, horizon


def planner_episodes(env, params, start_poses: np.ndarray, setting: str = DEFAULT_SETTING, seed: int = 0,
                     batch: int = BATCH) -> dict:
    """The planner's episodes from ``start_poses`` on ``params``' task, in ``jaxnav.rollout.episodes_per_run``'s
    layout for one run (``final_pose``, ``steps``, ``done_reason``, ``closest``, each with a leading axis of 1),
    and the wall-clock seconds they took."""
    samples, horizon = parse_setting(setting)
    planner = make_planner(env, params, samples=samples, horizon=horizon, seed=seed)
    t0 = time.perf_counter()
    out = planner.episodes(start_poses, batch=batch)
    seconds = time.perf_counter() - t0
    reasons = np.asarray([DONE_REASONS.index(e) for e in out["ended"]], np.int64)
    return {"final_pose": np.asarray(out["final_pose"])[None], "steps": np.asarray(out["steps"])[None],
            "done_reason": reasons[None], "closest": np.asarray(out["closest"])[None], "seconds": seconds}


def failure_split(record: dict, params) -> dict:
    """The failures of a starts record (``starts_runs``' layout) counted by cause (``jaxnav.planner.CAUSES``)."""
    counts = collections.Counter(failure_cause(e, p, params) for e, p in
                                 zip(record["ended_per_start"], record["final_per_start"]) if e != "reached")
    return {c: int(counts[c]) for c in CAUSES}


def planner_record(exp: Experiment, start_poses: np.ndarray, setting: str = DEFAULT_SETTING, seed: int = 0) -> dict:
    """The planner's results from ``start_poses`` under the first run's task (the controller's), for
    ``results.json``: its setting, the starts record the policies have, failures by cause, and the note."""
    params = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], batched_env_params(exp))
    out = planner_episodes(exp.env, params, start_poses, setting, seed=seed)
    record = starts_runs([(PLANNER_NAME, 0)], out)[0]
    samples, horizon = parse_setting(setting)
    return {"reward": PLANNER_NAME, "samples": samples, "horizon": horizon, "seed": int(seed),
            "note": KNOWS_MAP, "seconds": round(float(out["seconds"]), 1), "starts": record,
            "failures": failure_split(record, params)}


def markdown_planner(planner: dict, starts: dict) -> str:
    """``table8.md``'s planner section: its row beside the policies' pooled rates on the same starts, with the
    note that it knows the map."""
    r = planner["starts"]
    low, high = r["success_interval"]
    failures = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in planner["failures"].items() if v) or "none"
    far = sum(c > NEAR_M for c in r["closest_per_start"])
    lines = [f"Beside them, the MPPI planner (`jaxnav.planner`, {planner['samples']} samples x {planner['horizon']} "
             f"steps, seed {planner['seed']}) on the same {r['n']} starts. It is not a policy: {KNOWS_MAP}. "
             "Its rate is a reference for what the task allows within the step limit.", "",
             f"| Driven by | Reached from the same starts | Success rate, 95 % Wilson interval | Failures by cause "
             f"| Never within {NEAR_M:g} m of the target | Wall clock |", "|---|---|---|---|---|---|",
             f"| {PLANNER_NAME} (knows the map) | {r['reached']}/{r['n']} | {100 * r['success_rate']:.0f} % "
             f"({100 * low:.0f}-{100 * high:.0f} %) | {failures} | {far}/{r['n']} | {planner['seconds']:.0f} s |"]
    for variant, v in starts.get("variants", {}).items():
        pooled = v["pooled"]
        lines.append(f"| {variant} (policy, pooled over seeds) | {pooled['reached']}/{pooled['n']} "
                     f"| {100 * pooled['reached'] / max(pooled['n'], 1):.0f} % "
                     f"({100 * pooled['interval'][0]:.0f}-{100 * pooled['interval'][1]:.0f} %) | – | – | – |")
    lines += ["", "Failures by cause: *time* (the step limit came away from the target position), *heading* (it came "
              "inside the position box with the unwrapped heading not yet wound to the target's), *collision*, "
              "*off map*, *theta limit* (the heading wound past ±2π)."]
    return "\n".join(lines)


__all__ = ["PLANNER_NAME", "DEFAULT_SETTING", "KNOWS_MAP", "parse_setting", "planner_episodes", "failure_split",
           "planner_record", "markdown_planner"]
