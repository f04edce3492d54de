"""The paper's Figures 9-13 from a run directory's metrics and the evaluation rollouts (SPEC section 7).

- Figure 9: average reward per episode; Figure 10: average steps per episode. Both use MATLAB Episode
  Manager's "average" (mean of the last 5 episodes, ``ScoreAveragingWindowLength`` = 5), one line per
  reward variant; with several seeds the line is the mean over seeds and the band +-1 std.
- Figure 11: x and y over time; Figure 12: theta over time with the target line; Figure 13: paths on
  the map. With several seeds: mean over seeds with a +-1 std band (a finished episode holds its pose).
- Not the paper's: the share of each seed's training episodes that ended on the target pose, over a
  50-episode window, a line per seed (``training_success``).
- An animated GIF of the evaluation episodes (the first seed of each variant) and, for random start
  poses, a panel per variant of the paths from every start.

Drawing uses matplotlib's Agg canvas directly (no pyplot, no screen), like ``jaxnav.render``.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Sequence

import matplotlib

matplotlib.use("Agg", force=False)

import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from jaxnav.render import PALETTE, animate, draw, figure  # noqa: E402
from jaxnav.env import DONE_REASONS, REACHED  # noqa: E402

EPISODE_MANAGER_WINDOW = 5  # MATLAB rlTrainingOptions ScoreAveragingWindowLength default
# Same order as jaxnav.render's trajectory colours, so the GIF and the figures agree per variant.
VARIANT_COLORS = PALETTE
DPI = 120
from jaxnav.render import START_COLOR, TARGET_COLOR  # noqa: E402  the markers jaxnav.render.draw uses


def moving_average(values, window: int = EPISODE_MANAGER_WINDOW) -> np.ndarray:
    """Trailing mean over the last ``window`` episodes (fewer at the start), as MATLAB's Episode Manager shows."""
    v = np.asarray(values, float)
    if v.ndim != 1:
        raise ValueError(f"moving_average takes a 1-D series, got shape {v.shape}")
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    c = np.concatenate([[0.0], np.cumsum(v)])
    idx = np.arange(1, len(v) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def line_width(index: int, count: int) -> float:
    """Earlier variants draw wider, so curves that coincide (identical early training) stay visible."""
    return 1.0 + 0.6 * (count - 1 - index)


def color_of(spec, variant: str) -> str:
    """The colour of a reward variant (its position in the run spec)."""
    return VARIANT_COLORS[list(spec.rewards).index(variant) % len(VARIANT_COLORS)]


def _figure(figsize) -> Figure:
    """A pyplot-free figure at the figures' resolution."""
    return figure(figsize, DPI)


def _save(fig: Figure, path) -> None:
    """Save a PNG with a tight layout."""
    fig.savefig(path, format="png", dpi=DPI, bbox_inches="tight")


def _line_with_band(ax, x, series: np.ndarray, color: str, label: str, **kw) -> None:
    """Mean over axis 0 as a line; with more than one series, a +-1 std band around it."""
    series = np.atleast_2d(np.asarray(series, float))
    mean = np.nanmean(series, axis=0)
    if len(series) > 1:
        std = np.nanstd(series, axis=0)
        ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, lw=0)
    ax.plot(x, mean, color=color, label=label, **kw)


def _band_title(num_seeds: int) -> str | None:
    """Legend title explaining the band when lines are means over seeds."""
    return f"mean ± 1 std over {num_seeds} seeds" if num_seeds > 1 else None


def _legend_outside(ax_or_fig, handles=None, title=None, anchor_ax=None) -> None:
    """A legend to the right of the axes, so it never hides a curve."""
    ax = anchor_ax or ax_or_fig
    kw = {"handles": handles} if handles is not None else {}
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, title=title, title_fontsize=8,
              borderaxespad=0.0, **kw)


def training_curves(rows: Sequence[dict], spec, column: str) -> dict[str, np.ndarray]:
    """metrics.csv ``column`` per variant as a (seeds, episodes) array (NaN where a seed has fewer episodes)."""
    by_run: dict[tuple[str, int], dict[int, float]] = defaultdict(dict)
    for row in rows:
        by_run[(row["reward"], int(row["seed"]))][int(row["episode"])] = float(row[column])
    curves = {}
    for variant in spec.rewards:
        runs = [by_run.get((variant, s), {}) for s in spec.seeds]
        length = max((max(r) for r in runs if r), default=0)
        arr = np.full((len(runs), length), np.nan)
        for k, r in enumerate(runs):
            for ep, value in r.items():
                arr[k, ep - 1] = value
        curves[variant] = arr
    return curves


def _windowed(arr: np.ndarray) -> np.ndarray:
    """Episode Manager average of each seed's series (NaN tail kept NaN)."""
    out = np.full_like(arr, np.nan)
    for k, row in enumerate(arr):
        n = int(np.sum(~np.isnan(row)))
        out[k, :n] = moving_average(row[:n])
    return out


def _training_figure(rows, spec, column: str, path, title: str, ylabel: str, hline=None) -> None:
    """Figures 9/10: the windowed average of ``column`` per variant against the episode number."""
    fig = _figure((8.0, 4.8))
    ax = fig.add_subplot(1, 1, 1)
    curves = training_curves(rows, spec, column)
    done = [int(np.sum(~np.isnan(row))) for arr in curves.values() for row in arr]
    for k, (variant, arr) in enumerate(curves.items()):
        if arr.shape[1] == 0:
            continue
        episodes = np.arange(1, arr.shape[1] + 1)
        _line_with_band(ax, episodes, _windowed(arr), color_of(spec, variant), variant,
                        lw=line_width(k, len(curves)),
                        marker="o" if arr.shape[1] < 30 else None, ms=3)
    if hline is not None:
        ax.axhline(hline[0], color="0.4", ls=":", lw=1.0, label=hline[1])
    if done and len(spec.seeds) > 1 and min(done) < max(done):  # a run still training: later means hold fewer seeds
        ax.axvline(min(done), color="0.5", ls="--", lw=0.8,
                   label=f"episode {min(done)}: every seed up to here, fewer after")
    ax.set_xlabel("Episode")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best", title=_band_title(len(spec.seeds)), title_fontsize=8)
    _save(fig, path)


def fig9_average_reward(rows, spec, path) -> None:
    """Figure 9: average reward per episode (5-episode Episode Manager window), one line per reward variant."""
    _training_figure(rows, spec, "return", path, "Figure 9: average reward during training",
                     f"Average reward ({EPISODE_MANAGER_WINDOW}-episode window)")


def fig10_average_steps(rows, spec, path, max_steps: int | None = None) -> None:
    """Figure 10: average steps per episode (5-episode Episode Manager window), one line per reward variant."""
    hline = None if max_steps is None else (max_steps, f"episode maximum ({max_steps} steps, Table 5)")
    _training_figure(rows, spec, "steps", path, "Figure 10: average steps per episode during training",
                     f"Average steps per episode ({EPISODE_MANAGER_WINDOW}-episode window)", hline)


SUCCESS_WINDOW = 50  # training episodes per point of the success figure


def target_endings(rows: Sequence[dict], spec) -> dict[str, np.ndarray]:
    """Per variant, a (seeds, episodes) array: 1 where a training episode ended on the target, else 0
    (NaN where a seed has fewer episodes)."""
    marked = [dict(r, reached=float(r["ended"] == DONE_REASONS[REACHED])) for r in rows]
    return training_curves(marked, spec, "reached")


def training_success(rows, spec, path, window: int = SUCCESS_WINDOW) -> None:
    """Not in the paper: the fraction of each seed's last ``window`` training episodes that ended on the
    target pose, one thin line per seed and the mean over seeds in bold, a panel per variant; a claim
    that rests on some seeds shows as lines that rise while others stay at 0."""
    curves = target_endings(rows, spec)
    fig = _figure((4.2 * len(curves), 3.6))
    for k, (variant, arr) in enumerate(curves.items()):
        ax = fig.add_subplot(1, len(curves), k + 1, sharey=fig.axes[0] if k else None)
        color = color_of(spec, variant)
        rates = np.full_like(arr, np.nan)
        for j, row in enumerate(arr):
            n = int(np.sum(~np.isnan(row)))
            rates[j, :n] = moving_average(row[:n], window)
            ax.plot(np.arange(1, n + 1), rates[j, :n], color=color, lw=0.8, alpha=0.6)
        common = int(np.min(np.sum(~np.isnan(arr), axis=1))) if arr.size else 0  # episodes every seed has
        if common:
            ax.plot(np.arange(1, common + 1), rates[:, :common].mean(axis=0), color=color, lw=2.2,
                    label=f"mean of {len(arr)} seed{'s' if len(arr) > 1 else ''}")
            ax.legend(fontsize=8, loc="center left")
        ax.set_title(variant, fontsize=10)
        ax.set_xlabel("Episode")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # episodes are whole: no 2.5 on a short run
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    fig.axes[0].set_ylabel(f"Ended on the target (last {window} episodes)")
    fig.suptitle("Training episodes that ended on the target pose, per seed", fontsize=11, y=1.03)
    _save(fig, path)


def _by_variant(rollouts) -> dict[str, list[int]]:
    """Run indices of each variant, in label order."""
    groups: dict[str, list[int]] = {}
    for i, (variant, _) in enumerate(rollouts.labels):
        groups.setdefault(variant, []).append(i)
    return groups


def _variant_label(rollouts, idx: list[int]) -> str:
    """'RFAC (reached)' for one seed, 'RFAC (2/3 reached)' for several."""
    variant = rollouts.labels[idx[0]][0]
    reasons = [int(rollouts.done_reason[i]) for i in idx]
    if len(idx) == 1:
        return f"{variant} ({DONE_REASONS[reasons[0]].replace('_', ' ')})"
    return f"{variant} ({sum(r == REACHED for r in reasons)}/{len(idx)} seeds reached)"


def _time_axis(rollouts) -> np.ndarray:
    """Seconds at each recorded pose, up to the longest episode."""
    horizon = int(rollouts.steps.max()) + 1
    return np.arange(horizon) * rollouts.dt


def fig11_xy_over_time(rollouts, target, path) -> None:
    """Figure 11: x and y of the robot against time in the evaluation episode, target values dashed."""
    target = np.asarray(target, float)
    t = _time_axis(rollouts)
    fig = _figure((9.5, 6.4))
    axes = [fig.add_subplot(2, 1, k + 1) for k in range(2)]
    groups = _by_variant(rollouts)
    for n, (variant, idx) in enumerate(groups.items()):
        color = VARIANT_COLORS[n % len(VARIANT_COLORS)]
        for k, ax in enumerate(axes):
            _line_with_band(ax, t, rollouts.poses[idx, : len(t), k], color, _variant_label(rollouts, idx),
                            lw=line_width(n, len(groups)))
    for k, (ax, name) in enumerate(zip(axes, ("x", "y"))):
        ax.axhline(target[k], color="k", ls="--", lw=1.0, label=f"target {name} = {target[k]:g} m")
        ax.set_ylabel(f"{name} position (m)")
        ax.grid(alpha=0.3)
        _legend_outside(ax, title=_band_title(max(len(i) for i in groups.values())) if k == 0 else None)
    axes[0].set_title("Figure 11: movement of the agent along the x and y axes (evaluation)")
    axes[1].set_xlabel("Time (s)")
    _save(fig, path)


def fig12_theta_over_time(rollouts, params, path) -> None:
    """Figure 12: heading theta against time with the target line, its tolerance and the +-2 pi limits."""
    target = float(np.asarray(params.target)[2])
    tol = float(params.goal_tolerance_theta)
    limit = float(params.theta_limit)
    t = _time_axis(rollouts)
    fig = _figure((9.5, 4.8))
    ax = fig.add_subplot(1, 1, 1)
    groups = _by_variant(rollouts)
    for n, (variant, idx) in enumerate(groups.items()):
        _line_with_band(ax, t, rollouts.poses[idx, : len(t), 2], VARIANT_COLORS[n % len(VARIANT_COLORS)],
                        _variant_label(rollouts, idx), lw=line_width(n, len(groups)))
    ax.axhline(target, color="k", ls="--", lw=1.0, label=f"target θ = {target:.2f} rad (3π/2)"
               if math.isclose(target, 1.5 * math.pi, abs_tol=1e-4) else f"target θ = {target:.2f} rad")
    ax.axhspan(target - tol, target + tol, color="k", alpha=0.08, lw=0, label=f"target tolerance ± {tol:g} rad")
    for sign in (-1, 1):
        ax.axhline(sign * limit, color="0.4", ls=":", lw=1.0, label="θ limit ± 2π (Table 4)" if sign > 0 else None)
    ax.set_xlabel("Time (s)")
    ax.set_ylabel("θ (rad)")
    ax.set_title("Figure 12: rotation angle of the agent (evaluation)")
    ax.grid(alpha=0.3)
    _legend_outside(ax, title=_band_title(max(len(i) for i in groups.values())))
    _save(fig, path)


def fig13_paths(rollouts, params, path) -> None:
    """Figure 13: each run's evaluation path on the map (all seeds of a variant in its colour), end poses marked."""
    fig = _figure((7.0, 7.0))
    ax = fig.add_subplot(1, 1, 1)
    draw(ax, params, legend=False, title="Figure 13: simulation paths for all reward functions")
    tol = float(params.goal_tolerance_xy)
    handles = [Line2D([], [], color=START_COLOR, marker="s", ls="", label="start"),
               Line2D([], [], color=TARGET_COLOR, marker="*", ms=10, ls="", label=f"target (± {tol:g} m box)")]
    groups = _by_variant(rollouts)
    for n, (variant, idx) in enumerate(groups.items()):
        color = VARIANT_COLORS[n % len(VARIANT_COLORS)]
        width = line_width(n, len(groups))
        alpha = 1.0 if len(idx) == 1 else 0.6
        for i in idx:
            traj = rollouts.trajectory(i)
            ax.plot(traj[:, 0], traj[:, 1], "-", color=color, lw=width, alpha=alpha, zorder=3)
            end = traj[-1]
            ax.plot(end[0], end[1], "o", color=color, ms=5, zorder=4)
            ax.quiver(end[0], end[1], math.cos(end[2]), math.sin(end[2]), color=color, angles="xy",
                      scale_units="xy", scale=1.0, width=0.005, zorder=5)
        handles.append(Line2D([], [], color=color, lw=width, label=_variant_label(rollouts, idx)))
    # The view must include every path (RFWSR in the paper leaves the map).
    pts = np.concatenate([rollouts.trajectory(i)[:, :2] for i in range(len(rollouts.labels))])
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    ax.set_xlim(min(x0, pts[:, 0].min() - 0.5), max(x1, pts[:, 0].max() + 0.5))
    ax.set_ylim(min(y0, pts[:, 1].min() - 0.5), max(y1, pts[:, 1].max() + 0.5))
    ax.legend(handles=handles, fontsize=7, loc="upper left", framealpha=0.85)
    _save(fig, path)


def evaluation_gif(rollouts, params, path, max_frames: int = 100) -> int:
    """Animated GIF of the evaluation episodes (first seed of each variant) with their lidar; returns frames."""
    groups = _by_variant(rollouts)
    idx = [g[0] for g in groups.values()]
    trajectories = [rollouts.trajectory(i) for i in idx]
    ranges = [rollouts.ranges[i, : int(rollouts.steps[i]) + 1] for i in idx]
    labels = [f"{rollouts.labels[i][0]}/seed{rollouts.labels[i][1]} "
              f"({DONE_REASONS[int(rollouts.done_reason[i])].replace('_', ' ')})" for i in idx]
    return animate(params, trajectories, path, ranges=ranges, labels=labels, max_frames=max_frames,
                          fps=1.0 / rollouts.dt if rollouts.dt > 0 else 10.0,
                          title="Evaluation episodes (deterministic policy)")


def starts_paths(spec, start_poses, out: dict, params, path) -> None:
    """Paths from every random start pose, one panel per variant (first seed): green reached, red not."""
    variants = list(spec.rewards)
    cols = min(2, len(variants))
    rows = math.ceil(len(variants) / cols)
    fig = _figure((5.0 * cols, 5.0 * rows))
    labels = list(spec.labels)
    for n, variant in enumerate(variants):
        i = labels.index((variant, spec.seeds[0]))
        ax = fig.add_subplot(rows, cols, n + 1)
        reached = out["done_reason"][i] == REACHED
        draw(ax, params, show_start=False, legend=False,
                    title=f"{variant}/seed{spec.seeds[0]}: {int(reached.sum())}/{len(reached)} reached")
        for k in range(len(start_poses)):
            steps = int(out["steps"][i, k])
            p = out["paths"][i, k, : steps + 1]
            color = "#2ca02c" if reached[k] else "#d62728"
            ax.plot(p[:, 0], p[:, 1], "-", color=color, lw=0.9, alpha=0.8, zorder=3)
            ax.plot(start_poses[k, 0], start_poses[k, 1], ".", color="k", ms=4, zorder=4)
    handles = [Line2D([], [], color="#2ca02c", label="reached the target"),
               Line2D([], [], color="#d62728", label="did not reach it"),
               Line2D([], [], color="k", marker=".", ls="", label="random start")]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8)
    fig.suptitle("Generalisation: deterministic episodes from random start poses")
    _save(fig, path)


__all__ = ["moving_average", "training_curves", "fig9_average_reward", "fig10_average_steps",
           "fig11_xy_over_time", "fig12_theta_over_time", "fig13_paths", "evaluation_gif", "starts_paths",
           "EPISODE_MANAGER_WINDOW", "VARIANT_COLORS", "line_width", "color_of", "target_endings",
           "training_success"]
