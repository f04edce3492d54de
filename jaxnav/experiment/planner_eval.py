"""A planner (``jaxnav.planner``: MPPI, or the time-to-go planner) in eval.py: its episodes from the random starts
the policies and the go-to-pose controller drive, with its failures split by cause, and its table in ``table8.md``.

A planner knows the map (its cost is computed on the map and its rollouts step the true env); a learned
policy sees only its observation. Its row is a reference for what the task allows, not a rival method, and
every table that shows it says so.
"""

from __future__ import annotations

import collections
import time

import jax
import numpy as np

from jaxnav import time_to_go
from jaxnav.env import DONE_REASONS
from jaxnav.errors import JaxnavError
from jaxnav.experiment.build import Experiment
from jaxnav.experiment.evaluation import batched_env_params
from jaxnav.experiment.results import starts_runs
from jaxnav.experiment.table8 import NEAR_M
from jaxnav.planner import CAUSES, failure_cause, make_planner

PLANNER_NAME = "MPPI planner"
TIME_TO_GO = "time-to-go"  # the setting that names the time-to-go planner
TIME_TO_GO_NAME = "time-to-go planner"
# eval.py's planner: the time-to-go planner, the task's ceiling (docs/planner.md: 995 of 1000 starts within 300
# steps, where MPPI at 128x30 reached 83 % of 500), in about 40 s for 1000 starts where MPPI takes minutes.
DEFAULT_SETTING = TIME_TO_GO
BATCH = 25  # MPPI episodes run at once (vmapped slots)
TIME_TO_GO_BATCH = 1000  # the time-to-go planner's episodes are cheap: 15 lattice actions x 2 steps a step
KNOWS_MAP = ("it knows the map (its cost is the map's obstacle-free path field, and its rollouts step the true "
             "env); a policy sees only its observation")
TIME_TO_GO_KNOWS_MAP = ("it knows the map (its value function is solved on the map, and its rollouts step the true "
                        "env); a policy sees only its observation")


def parse_setting(text: str) -> dict:
    """A planner setting as ``make_planner`` options: 'SxH' (e.g. '128x30') -> MPPI with S samples x H steps;
    'time-to-go' -> the time-to-go planner at its defaults, 'time-to-go:CxT' (e.g. 'time-to-go:0.5x0.2') with
    cells of C m and T rad. JaxnavError for anything else."""
    text = str(text).lower()
    if text == TIME_TO_GO or text.startswith(TIME_TO_GO + ":"):
        grid = text[len(TIME_TO_GO) + 1:]
        if not grid:
            return {"method": "time-to-go"}
        try:
            cell, heading_cell = (float(v) for v in grid.split("x"))
        except ValueError:
            raise JaxnavError(f"a time-to-go setting is {TIME_TO_GO} or {TIME_TO_GO}:CELLxHEADING_CELL (m x rad), "
                              f"e.g. {TIME_TO_GO}:0.5x0.2, got {text!r}") from None
        options = {"method": "time-to-go", "cell": cell, "heading_cell": heading_cell}
        time_to_go.check_options({k: v for k, v in options.items() if k != "method"})
        return options
    try:
        samples, horizon = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise JaxnavError(f"a planner setting is SAMPLESxHORIZON (MPPI), e.g. 128x30, or {TIME_TO_GO}, "
                          f"got {text!r}") from None
    if samples < 2 or horizon < 1:
        raise JaxnavError(f"a planner setting needs at least 2 samples and a horizon of 1, got {text!r}")
    return {"method": "mppi", "samples": samples, "horizon": horizon}


def planner_label(setting: str) -> str:
    """How tables name the planner of ``setting``: 'MPPI planner 128x30' or 'time-to-go planner'."""
    options = parse_setting(setting)
    if options["method"] == "time-to-go":
        grid = f" on {options['cell']:g} m x {options['heading_cell']:g} rad cells" if "cell" in options else ""
        return TIME_TO_GO_NAME + grid
    return f"{PLANNER_NAME} {options['samples']}x{options['horizon']}"


def planner_episodes(env, params, start_poses: np.ndarray, setting: str = DEFAULT_SETTING, seed: int = 0,
                     batch: int = BATCH) -> dict:
    """The planner's episodes from ``start_poses`` on ``params``' task, in ``jaxnav.rollout.episodes_per_run``'s
    layout for one run (``final_pose``, ``steps``, ``done_reason``, ``closest``, each with a leading axis of 1),
    the planner's ``options``, and the wall-clock seconds they took (the time-to-go planner's value function
    included). ``seed`` is MPPI's noise; the time-to-go planner draws none."""
    options = parse_setting(setting)
    t0 = time.perf_counter()  # the time-to-go planner solves its value function here: part of its cost
    if options["method"] == "mppi":
        planner = make_planner(env, params, **options, seed=seed)
    else:
        planner = make_planner(env, params, **options)
        batch = max(batch, TIME_TO_GO_BATCH)
    out = planner.episodes(start_poses, batch=batch)
    seconds = time.perf_counter() - t0
    reasons = np.asarray([DONE_REASONS.index(e) for e in out["ended"]], np.int64)
    return {"final_pose": np.asarray(out["final_pose"])[None], "steps": np.asarray(out["steps"])[None],
            "done_reason": reasons[None], "closest": np.asarray(out["closest"])[None], "seconds": seconds,
            "options": dict(planner.options)}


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
    options = parse_setting(setting)
    mppi = options["method"] == "mppi"
    name = PLANNER_NAME if mppi else TIME_TO_GO_NAME
    record = starts_runs([(name, 0)], out)[0]
    if mppi:
        sizes = {"samples": options["samples"], "horizon": options["horizon"], "seed": int(seed)}
    else:  # the grid and lattice the value function was solved on
        sizes = {k: out["options"][k] for k in ("cell", "heading_cell", "speeds", "turn_rates", "hold")}
    return {"reward": name, "method": options["method"], "label": planner_label(setting), **sizes,
            "note": KNOWS_MAP if mppi else TIME_TO_GO_KNOWS_MAP, "seconds": round(float(out["seconds"]), 1),
            "starts": record, "failures": failure_split(record, params)}


def markdown_planner(planner: dict, starts: dict) -> str:
    """``table8.md``'s planner section: its row beside the policies' pooled rates on the same starts, with the
    note that it knows the map."""
    r = planner["starts"]
    low, high = r["success_interval"]
    failures = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in planner["failures"].items() if v) or "none"
    far = sum(c > NEAR_M for c in r["closest_per_start"])
    if planner.get("method", "mppi") == "mppi":
        which = (f"the MPPI planner (`jaxnav.planner`, {planner['samples']} samples x {planner['horizon']} steps, "
                 f"seed {planner['seed']})")
    else:
        which = ("the time-to-go planner (`jaxnav.planner`, `method=\"time-to-go\"`: the task's minimum time to the "
                 "target pose by value iteration, and the cheapest held lattice action by it)")
    lines = [f"Beside them, {which} on the same {r['n']} starts. It is not a policy: {planner['note']}. "
             "Its rate is a reference for what the task allows within the step limit.", "",
             f"| Driven by | Reached from the same starts | Success rate, 95 % Wilson interval | Failures by cause "
             f"| Never within {NEAR_M:g} m of the target | Wall clock |", "|---|---|---|---|---|---|",
             f"| {planner['reward']} (knows the map) | {r['reached']}/{r['n']} | {100 * r['success_rate']:.0f} % "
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


__all__ = ["PLANNER_NAME", "TIME_TO_GO", "TIME_TO_GO_NAME", "DEFAULT_SETTING", "KNOWS_MAP", "TIME_TO_GO_KNOWS_MAP",
           "parse_setting", "planner_label", "planner_episodes", "failure_split", "planner_record", "markdown_planner"]
