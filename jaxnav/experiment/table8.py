"""Table 8 of the paper: final pose, distance error, error % (Eq. 17) and average error % (Eq. 18).

Eq. 17: ``Error % = |tv - av| / |tv| x 100`` per axis, with ``tv`` the target value and ``av`` the arrived
(final) value; Eq. 18: ``AE% = (Ex% + Ey% + Etheta%) / 3``. The paper's own Table 8 is kept here verbatim
(``PAPER_TABLE8``) so that our numbers can be printed beside it; a test recomputes its percentages from its
final positions with the functions below.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from jaxnav.env import TABLE6_TARGET, EnvParams
from jaxnav.experiment.stats import mcnemar_exact, spread, wilson_interval  # noqa: F401 (mcnemar_exact: re-exported)

# Metres: a random-start episode that never came this near the target failed its approach, not its final
# turn. The radius within which the remedy's heading potentials pay (SPEC section 9).
NEAR_M = EnvParams.__dataclass_fields__["shaping_radius"].default


def ended_2pi_off(final, ended: str, target, tol_xy: float = 0.5, tol_theta: float = 0.25) -> bool:
    """Whether an episode that did not reach the target ended within Table 4's tolerances of the target
    pose had headings been compared wrapped: in the box, its unwrapped heading 2pi off (a full turn left).
    A collision does not count."""
    if ended in ("reached", "collision"):
        return False
    inside = abs(final[0] - target[0]) < tol_xy and abs(final[1] - target[1]) < tol_xy
    wrapped = math.atan2(math.sin(final[2] - target[2]), math.cos(final[2] - target[2]))
    return bool(inside and abs(wrapped) < tol_theta <= abs(final[2] - target[2]))

AXES = ("x", "y", "theta")

# The paper's target pose (Table 6): (5, 5, 3 pi / 2).
PAPER_TARGET = TABLE6_TARGET

# Table 8 of the paper, as printed: final position, distance error |tv - av|, error % (Eq. 17) per axis
# (x, y, theta) and the average error % (Eq. 18). One run per variant.
PAPER_TABLE8: dict[str, dict] = {
    "RFAC": {"final": (5.20, 5.48, 4.64), "distance_error": (0.20, 0.48, 0.07),
             "error_percent": (3.90, 9.54, 1.53), "average_error_percent": 4.99},
    "RFWAC": {"final": (5.22, 5.49, 4.57), "distance_error": (0.22, 0.49, 0.15),
              "error_percent": (4.42, 9.80, 3.08), "average_error_percent": 5.77},
    "RFWSR": {"final": (1.50, 0.10, 3.69), "distance_error": (3.50, 4.90, 1.03),
              "error_percent": (70.00, 98.04, 21.75), "average_error_percent": 63.26},
    "RFWSRAC": {"final": (4.11, 2.73, -6.35), "distance_error": (0.89, 2.27, 11.06),
                "error_percent": (17.74, 45.34, 234.68), "average_error_percent": 99.25},
}

def distance_error(target, final) -> np.ndarray:
    """Per-axis distance error |tv - av| (Table 8, "Distance error (m / radians)")."""
    return np.abs(np.asarray(target, float) - np.asarray(final, float))


def error_percent(target, final) -> np.ndarray:
    """Eq. 17: per-axis error % = |tv - av| / |tv| x 100 (NaN where the target value is 0)."""
    tv = np.asarray(target, float)
    av = np.asarray(final, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.abs(tv - av) / np.abs(tv) * 100.0
    return np.where(tv == 0.0, np.nan, out)


def average_error_percent(percents) -> np.ndarray:
    """Eq. 18: AE% = (s1% + s2% + s3%) / n, the mean of the x, y and theta error % (last axis)."""
    p = np.asarray(percents, float)
    return p.sum(axis=-1) / p.shape[-1]


def rounding_tolerance(target, decimals: int = 2) -> np.ndarray:
    """Largest change in Eq. 17's error % that rounding a final value to ``decimals`` places can cause."""
    return 0.5 * 10.0 ** (-decimals) / np.abs(np.asarray(target, float)) * 100.0


def within_tolerance(target, final, tol_xy: float = 0.5, tol_theta: float = 0.25) -> bool:
    """Whether ``final`` is within the SPEC/Table 4 goal tolerance of ``target`` (|dx|, |dy| < 0.5, |dtheta| < 0.25)."""
    d = distance_error(target, final)
    return bool(d[0] < tol_xy and d[1] < tol_xy and d[2] < tol_theta)


def table8_row(target, final) -> dict:
    """One Table 8 block: final pose, distance error, Eq. 17 error % per axis and Eq. 18 AE%."""
    final = np.asarray(final, float)
    pct = error_percent(target, final)
    return {"final": final.tolist(), "distance_error": distance_error(target, final).tolist(),
            "error_percent": pct.tolist(), "average_error_percent": float(average_error_percent(pct))}


# ----------------------------------------------------------------------------------------------
# Statistics over seeds (the formulas: jaxnav.experiment.stats)
# ----------------------------------------------------------------------------------------------


def first_target_episodes(rows: Sequence[Mapping]) -> dict[tuple[str, int], int | None]:
    """Per run (reward, seed), the first training episode that ended on the target pose, or None."""
    first: dict[tuple[str, int], int | None] = {}
    for r in rows:
        key = (r["reward"], int(r["seed"]))
        first.setdefault(key, None)
        if r["ended"] == "reached" and (first[key] is None or r["episode"] < first[key]):
            first[key] = int(r["episode"])
    return first


def variant_statistics(rows: Sequence[Mapping]) -> dict:
    """Per-variant aggregate of per-run Table 8 rows (one per seed): spread of every measure and success rate."""
    stats: dict = {"seeds": [int(r["seed"]) for r in rows]}
    for key in ("final", "distance_error", "error_percent"):
        stats[key] = [spread([r[key][a] for r in rows]) for a in range(len(AXES))]
    for key in ("average_error_percent", "steps", "return"):
        stats[key] = spread([r[key] for r in rows])
    reached = [bool(r["reached"]) for r in rows]
    stats["reached"] = int(sum(reached))
    stats["success_rate"] = float(np.mean(reached))
    stats["success_interval"] = wilson_interval(int(sum(reached)), len(reached))
    return stats


def training_outcomes(rows: Sequence[Mapping], target, tol_xy: float = 0.5, tol_theta: float = 0.25,
                      last: int = 100) -> dict[str, dict]:
    """Per variant, how its last ``last`` training episodes of each seed ended (metrics.csv rows); the record's
    ``last`` is the most any seed had of them (a short run's every episode).

    Besides the endings it separates the two halves of the Table 4 target condition: the position box
    (|dx|, |dy| < ``tol_xy``) and the heading (|dtheta| < ``tol_theta``), so a policy that parks on the
    target but never turns to its heading shows as such.
    """
    by_run: dict[tuple[str, int], list[Mapping]] = {}
    for r in rows:
        by_run.setdefault((r["reward"], int(r["seed"])), []).append(r)
    out: dict[str, dict] = {}
    distances: dict[str, list[float]] = {}
    headings: dict[str, list[float]] = {}
    for (variant, _), run_rows in by_run.items():
        tail = sorted(run_rows, key=lambda r: r["episode"])[-last:]
        acc = out.setdefault(variant, {"episodes": 0, "seeds": 0, "ended": {}, "in_box": 0, "heading_ok": 0,
                                       "last": 0})
        acc["seeds"] += 1
        acc["last"] = max(acc["last"], len(tail))  # what a run had, where it had fewer than ``last``
        for r in tail:
            dx, dy, dtheta = distance_error(target, (r["final_x"], r["final_y"], r["final_theta"]))
            acc["episodes"] += 1
            acc["ended"][r["ended"]] = acc["ended"].get(r["ended"], 0) + 1
            acc["in_box"] += int(dx < tol_xy and dy < tol_xy)
            acc["reached"] = acc.get("reached", 0) + int(r["ended"] == "reached")
            acc["heading_ok"] += int(dtheta < tol_theta)
            distances.setdefault(variant, []).append(math.hypot(dx, dy))
            headings.setdefault(variant, []).append(dtheta)
    for variant, acc in out.items():
        acc.setdefault("reached", 0)
        acc["reached_interval"] = wilson_interval(acc["reached"], acc["episodes"])
        acc["median_distance_m"] = float(np.median(distances[variant]))
        acc["median_heading_error_rad"] = float(np.median(headings[variant]))
    return out


# ----------------------------------------------------------------------------------------------
# Markdown
# ----------------------------------------------------------------------------------------------


def _f(value, digits: int = 2) -> str:
    """A number to ``digits`` decimals, 'n/a' for NaN/None."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}f}"


def _spread_text(s: Mapping, digits: int = 2) -> str:
    """'mean ± std [min, max]' or just the value for a single seed."""
    if s["n"] == 1:
        return _f(s["mean"], digits)
    return f"{_f(s['mean'], digits)} ± {_f(s['std'], digits)} [{_f(s['min'], digits)}, {_f(s['max'], digits)}]"


def _paper_cells(variant: str, axis: int) -> tuple[str, str, str]:
    """The paper's printed final / distance error / error % for one axis, or dashes for a variant it lacks."""
    row = PAPER_TABLE8.get(variant)
    if row is None:
        return "–", "–", "–"
    return _f(row["final"][axis]), _f(row["distance_error"][axis]), _f(row["error_percent"][axis])


def markdown_table8(per_variant: Mapping[str, Mapping]) -> str:
    """Table 8 in markdown, ours beside the paper's, one block of three axis rows per reward variant.

    ``per_variant`` maps a variant to ``variant_statistics`` output; with one seed the cells are plain
    values, with several they read ``mean ± std [min, max]`` over seeds.
    """
    lines = ["| Variant | Axis | Final position (ours) | (paper) | Distance error, m / rad (ours) | (paper) "
             "| Error % Eq. 17 (ours) | (paper) | AE % Eq. 18 (ours) | (paper) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for variant, st in per_variant.items():
        paper = PAPER_TABLE8.get(variant)
        for a, axis in enumerate(AXES):
            pf, pd, pe = _paper_cells(variant, a)
            first = a == 0
            ae = _spread_text(st["average_error_percent"]) if first else ""
            pae = (_f(paper["average_error_percent"]) if paper else "–") if first else ""
            lines.append(f"| {variant if first else ''} | {axis} | {_spread_text(st['final'][a])} | {pf} "
                         f"| {_spread_text(st['distance_error'][a])} | {pd} | {_spread_text(st['error_percent'][a])} "
                         f"| {pe} | {ae} | {pae} |")
    return "\n".join(lines)


def _interval_text(interval) -> str:
    return f"[{100 * interval[0]:.0f}, {100 * interval[1]:.0f}] %"


def _pose_cells(r: Mapping) -> str:
    x, y, theta = r["final"]
    return f"({x:.2f}, {y:.2f}, {theta:.2f}) | {r['average_error_percent']:.2f}"


def markdown_outcomes(runs: Sequence[Mapping], dt: float, baseline: Mapping | None = None) -> str:
    """Per-run outcome table, Table 8 per seed: the evaluation episode's final pose and AE % (Eq. 18), how
    it ended, steps, time, return, target reached, and the first training episode that ended on the
    target; the classical baseline's row last."""
    lines = ["| Variant | Seed | Final pose (x, y, θ) | AE % (Eq. 18) | Ended | Steps | Time (s) | Return "
             "| Target reached (dx, dy within 0.5 m, dθ within 0.25 rad) | First training episode on the target |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        first = r.get("first_target_episode")
        lines.append(f"| {r['reward']}{' (derived)' if r.get('derived_from') else ''} | {r['seed']} | {_pose_cells(r)} "
                     f"| {r['ended']} | {r['steps']} | {r['steps'] * dt:.1f} | {r['return']:.1f} "
                     f"| {'yes' if r['reached'] else 'no'} | {'never' if first is None else first} |")
    if baseline is not None:
        b = baseline
        lines.append(f"| {b['reward']} (classical baseline) | – | {_pose_cells(b)} | {b['ended']} | {b['steps']} "
                     f"| {b['steps'] * dt:.1f} | {b['return']:.1f} | {'yes' if b['reached'] else 'no'} "
                     f"| (not trained) |")
    return "\n".join(lines)


def markdown_success(per_variant: Mapping[str, Mapping]) -> str:
    """Per-variant success rate of the evaluation episode over seeds, beside the paper's one-run outcome."""
    lines = ["| Variant | Seeds | Reached target | Success rate | 95 % Wilson interval | Paper's final pose within "
             "tolerance |", "|---|---|---|---|---|---|"]
    for variant, st in per_variant.items():
        paper = PAPER_TABLE8.get(variant)
        paper_ok = "–" if paper is None else ("yes" if within_tolerance(PAPER_TARGET, paper["final"]) else "no")
        n = len(st["seeds"])
        lines.append(f"| {variant} | {n} | {st['reached']}/{n} | {100 * st['success_rate']:.0f} % "
                     f"| {_interval_text(wilson_interval(st['reached'], n))} | {paper_ok} |")
    return "\n".join(lines)


def markdown_starts(starts: Mapping, baseline: Mapping | None = None) -> str:
    """Success rate from random start poses, per run and per variant; the classical baseline's row last."""
    lines = ["| Variant | Seed | Reached from random starts | Success rate | Most common ending "
             f"| Never within {NEAR_M:g} m of the target |", "|---|---|---|---|---|---|"]
    rows = list(starts["runs"])
    if baseline is not None and "starts" in baseline:
        rows.append(dict(baseline["starts"], reward=f"{baseline['reward']} (classical baseline)", seed="–"))
    for r in rows:
        closest = r.get("closest_per_start")  # absent in results written before eval recorded it
        far = "–" if closest is None else f"{sum(c > NEAR_M for c in closest)}/{r['n']}"
        lines.append(f"| {r['reward']} | {r['seed']} | {r['reached']}/{r['n']} | {100 * r['success_rate']:.0f} % "
                     f"| {r['most_common_ending']} | {far} |")
    lines += ["", "| Variant | Runs x starts | Success rate (mean over seeds) | Spread over seeds (std, min-max) "
              "| Pooled, 95 % Wilson interval |", "|---|---|---|---|---|"]
    for variant, v in starts["variants"].items():
        s, pooled = v["success_rate"], v["pooled"]
        lines.append(f"| {variant} | {s['n']} x {starts['n']} | {100 * s['mean']:.0f} % "
                     f"| {100 * s['std']:.0f} %, {100 * s['min']:.0f}-{100 * s['max']:.0f} % "
                     f"| {pooled['reached']}/{pooled['n']}, {_interval_text(pooled['interval'])} |")
    if baseline is not None and "starts" in baseline:
        b = baseline["starts"]
        lines.append(f"| {baseline['reward']} (classical baseline) | 1 x {b['n']} | {100 * b['success_rate']:.0f} % "
                     f"| – | {b['reached']}/{b['n']}, {_interval_text(b['success_interval'])} |")
    return "\n".join(lines)


def markdown_training(outcomes: Mapping[str, Mapping], tol_xy: float = 0.5, tol_theta: float = 0.25) -> str:
    """Training-episode outcomes per variant: endings, position box and heading reached separately."""
    lines = ["| Variant | Episodes (last per seed x seeds) | Endings "
             f"| Final position in the target box (dx, dy < {tol_xy} m) | Final heading within {tol_theta} rad "
             "| Median final distance (m) | Median final heading error (rad) | Ended on the target (95 % Wilson "
             "interval) |", "|---|---|---|---|---|---|---|---|"]
    for variant, o in outcomes.items():
        n = o["episodes"]
        endings = ", ".join(f"{k} {v}" for k, v in sorted(o["ended"].items(), key=lambda kv: -kv[1]))
        counted = (f"{o['last']} x {o['seeds']}" if n == o["last"] * o["seeds"]
                   else f"up to {o['last']} per seed x {o['seeds']}")  # seeds trained to different lengths
        lines.append(f"| {variant} | {n} ({counted}) | {endings} | {o['in_box']}/{n} "
                     f"({100 * o['in_box'] / n:.0f} %) | {o['heading_ok']}/{n} ({100 * o['heading_ok'] / n:.0f} %) "
                     f"| {o['median_distance_m']:.2f} | {o['median_heading_error_rad']:.2f} "
                     f"| {o['reached']}/{n} {_interval_text(o['reached_interval'])} |")
    return "\n".join(lines)


__all__ = ["PAPER_TABLE8", "PAPER_TARGET", "AXES", "NEAR_M", "ended_2pi_off", "distance_error", "error_percent",
           "average_error_percent", "rounding_tolerance", "within_tolerance", "table8_row", "spread",
           "variant_statistics", "training_outcomes", "wilson_interval", "mcnemar_exact", "first_target_episodes",
           "markdown_table8", "markdown_outcomes", "markdown_success", "markdown_starts", "markdown_training"]
