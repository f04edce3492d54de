"""Pictures of the task: the occupancy map in world coordinates with start, target, robot, lidar and paths.

- ``draw(ax, params, ...)`` draws onto a matplotlib ``Axes`` (for composing multi-panel figures);
- ``render(params, ...)`` makes one figure, optionally saves it as a PNG, and returns its RGB array;
- ``animate(params, trajectories, path, ...)`` writes an animated GIF of one or more episodes.

Everything uses matplotlib's Agg canvas directly (no pyplot, no screen). The map is drawn with y up and
its true extent, ``[ox, ox + cols * res] x [oy, oy + rows * res]``; occupied cells are dark.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any, Mapping, Sequence, Union

import matplotlib

matplotlib.use("Agg", force=False)  # no-op if a backend is already chosen; we never use pyplot anyway

import numpy as np  # noqa: E402
from jax.typing import ArrayLike  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402
from PIL import Image  # noqa: E402

from jaxnav import lidar  # noqa: E402
from jaxnav._files import atomic_write  # noqa: E402
from jaxnav.errors import JaxnavError, flag, integer, one_line, real  # noqa: E402

if TYPE_CHECKING:
    from jaxnav.env import EnvParams
    from jaxnav.maps import OccupancyMap

# What the drawing functions take: a task (its map, start and target) or a bare map, and paths as one array,
# a list of them or a {label: array} dict.
Task = Union["EnvParams", "OccupancyMap"]
Trajectories = Union[ArrayLike, Sequence[ArrayLike], Mapping[str, ArrayLike]]

_MAP_CMAP = ListedColormap(["#ffffff", "#2b2b2b"])
PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")
# The start and target markers take colours no trajectory takes (PALETTE's green and red were the third
# and second variants' colours too), so a path is never read as a marker or the other way round.
START_COLOR, TARGET_COLOR = "#000000", "#bcbd22"
_START_COLOR, _TARGET_COLOR, _BEAM_COLOR = START_COLOR, TARGET_COLOR, "#ff7f0e"


# ------------------------------------------------------------------------------------------------
# input normalisation
# ------------------------------------------------------------------------------------------------


def _split_params(params) -> tuple[Any, np.ndarray | None, np.ndarray | None, dict]:
    """(map, start, target, extras) from ``EnvParams`` or a bare ``OccupancyMap``."""
    occupancy_map = getattr(params, "map", params)
    if not hasattr(occupancy_map, "grid"):
        raise JaxnavError(f"params must be EnvParams or an OccupancyMap, got {type(params).__name__}")
    if np.ndim(occupancy_map.grid) != 2:
        raise JaxnavError(f"render draws one map, got a batch of grids with shape {np.shape(occupancy_map.grid)}; "
                          "select one first, e.g. jax.tree_util.tree_map(lambda x: x[i], params)")
    if occupancy_map is params:
        return occupancy_map, None, None, {}
    start, target = np.asarray(params.start, float), np.asarray(params.target, float)
    if start.shape != (3,) or target.shape != (3,):
        raise JaxnavError("render draws one task; params.start and params.target must be single poses")
    extras = {"lidar_range": float(params.lidar_range), "goal_tolerance_xy": float(params.goal_tolerance_xy)}
    return occupancy_map, start, target, extras


def _floats(name: str, value) -> np.ndarray:
    """``value`` as a float array, or JaxnavError naming ``name`` unless it holds numbers."""
    if isinstance(value, (str, bytes)):
        raise JaxnavError(f"{name} must be an array of numbers, got {value!r}")
    try:
        return np.asarray(value, float)
    except (TypeError, ValueError):
        raise JaxnavError(f"{name} must be an array of numbers, got {type(value).__name__}") from None


def _output_path(path, suffix: str) -> str:
    """``path`` as text, or JaxnavError before anything is drawn unless it names a file that can be made: not
    a directory, in a folder that exists."""
    if not isinstance(path, (str, os.PathLike)) or not isinstance(os.fspath(path), str):
        raise JaxnavError(f"path must be a file path such as 'scene{suffix}', got {path!r} ({type(path).__name__})")
    text = os.fspath(path)
    if os.path.isdir(text):
        raise JaxnavError(f"{text}: a directory; name the file to write, e.g. {os.path.join(text, 'scene' + suffix)}")
    folder = os.path.dirname(os.path.abspath(text))
    if not os.path.isdir(folder):
        raise JaxnavError(f"{text}: its folder {folder} does not exist; make it first")
    return text


def _write(path: str, write) -> None:
    """Write ``path`` atomically through ``write(file)``; JaxnavError naming the file where that fails."""
    try:
        atomic_write(path, write, binary=True)
    except OSError as err:
        raise JaxnavError(f"{path}: cannot be written ({err.strerror or one_line(err)})") from None


def _figure_options(figsize, dpi) -> tuple[tuple[float, float], int]:
    """(figsize, dpi) checked: two positive inches and a positive integer."""
    size = _floats("figsize", figsize)
    if size.shape != (2,) or not np.all(np.isfinite(size) & (size > 0)):
        raise JaxnavError(f"figsize must be (width, height) in inches, two positive numbers, got {figsize!r}")
    return (float(size[0]), float(size[1])), integer("dpi", dpi, low=1)


def _map_bounds(occupancy_map) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) of the map in world coordinates."""
    rows, cols = np.shape(occupancy_map.grid)
    res = float(occupancy_map.resolution)
    ox, oy = (float(v) for v in np.asarray(occupancy_map.origin))
    return ox, ox + cols * res, oy, oy + rows * res


def _as_trajectories(trajectory, labels=None) -> list[tuple[str | None, np.ndarray]]:
    """A (T, >=2) array, a sequence of them, or a {label: array} mapping, as [(label, array)]."""
    if trajectory is None:
        return []
    if isinstance(trajectory, Mapping):
        items = [(str(k), v) for k, v in trajectory.items()]
    elif isinstance(trajectory, (list, tuple)) and len(trajectory) and np.ndim(trajectory[0]) >= 2:
        items = [(None, t) for t in trajectory]  # a list of trajectories
    else:
        arr = _floats("trajectory", trajectory)  # one (T, k) trajectory, or a (N, T, k) batch
        items = [(None, a) for a in arr] if arr.ndim == 3 else [(None, arr)]
    if labels is not None:
        if isinstance(labels, (str, bytes)) or not hasattr(labels, "__len__"):
            raise JaxnavError(f"labels must be a sequence of names, one per trajectory, got {labels!r}")
        labels = list(labels)
        if len(labels) != len(items):
            raise JaxnavError(f"{len(labels)} labels for {len(items)} trajectories")
        items = [(None if lab is None else str(lab), t) for lab, (_, t) in zip(labels, items)]
    out = []
    for label, t in items:
        t = _floats("trajectory", t)
        if t.ndim != 2 or t.shape[1] < 2 or len(t) == 0:
            raise JaxnavError(f"a trajectory must be a non-empty (T, 2) or (T, 3) array, got shape {t.shape}")
        out.append((label, t))
    return out


def _as_poses(poses) -> np.ndarray:
    """(N, 3) array of poses from one (3,) pose or several."""
    if poses is None:
        return np.zeros((0, 3))
    p = _floats("poses", poses)
    p = p.reshape(1, 3) if p.shape == (3,) else p
    if p.ndim != 2 or p.shape[1] != 3:
        raise JaxnavError(f"poses must be (3,) or (N, 3), got shape {np.shape(poses)}")
    return p


def _as_ranges(ranges, num_poses: int) -> np.ndarray | None:
    """(N, B) lidar ranges matching ``num_poses`` poses."""
    if ranges is None:
        return None
    r = _floats("ranges", ranges)
    r = r.reshape(1, -1) if r.ndim == 1 else r
    if r.ndim != 2 or r.shape[0] != num_poses:
        raise JaxnavError(f"ranges must be (B,) or (N, B) for {num_poses} pose(s), got shape {np.shape(ranges)}")
    return r


def beam_segments(poses: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """(N * B, 2, 2) line segments from each pose along its beams (heading + k 2pi/B) to the reading:
    ``poses`` (3,) or (N, 3), ``ranges`` (B,) or (N, B)."""
    poses = _as_poses(poses)
    ranges = _as_ranges(ranges, len(poses))
    num_beams = ranges.shape[1]
    angles = poses[:, 2:3] + lidar.beam_offsets(num_beams).astype(float)
    ends = poses[:, None, :2] + ranges[..., None] * np.stack([np.cos(angles), np.sin(angles)], -1)
    starts = np.broadcast_to(poses[:, None, :2], ends.shape)
    return np.stack([starts, ends], axis=2).reshape(-1, 2, 2)


# ------------------------------------------------------------------------------------------------
# drawing
# ------------------------------------------------------------------------------------------------


def _view_limits(bounds, points: list[np.ndarray], margin: float) -> tuple[float, float, float, float]:
    """Map bounds grown to include every point, plus a margin."""
    x0, x1, y0, y1 = bounds
    for p in points:
        if len(p):
            finite = p[np.all(np.isfinite(p[:, :2]), axis=1), :2]
            if len(finite):
                x0, y0 = min(x0, finite[:, 0].min()), min(y0, finite[:, 1].min())
                x1, y1 = max(x1, finite[:, 0].max()), max(y1, finite[:, 1].max())
    return x0 - margin, x1 + margin, y0 - margin, y1 + margin


def _pose_arrows(ax, poses: np.ndarray, length: float, color, zorder=5, **kwargs):
    """Quiver of heading arrows of ``length`` metres at ``poses``."""
    return ax.quiver(poses[:, 0], poses[:, 1], np.cos(poses[:, 2]), np.sin(poses[:, 2]), color=color,
                     angles="xy", scale_units="xy", scale=1.0 / length, width=0.006, zorder=zorder, **kwargs)


def draw(ax: Axes, params: Task, poses: ArrayLike | None = None, ranges: ArrayLike | None = None,
         trajectory: Trajectories | None = None, *, labels: Sequence[str] | None = None, show_start: bool = True,
         show_target: bool = True, title: str | None = None, arrow_length: float | None = None,
         legend: bool = True) -> Axes:
    """Draw map, start/target, robot pose arrows, lidar beams and trajectories onto matplotlib ``ax``.

    The arguments are ``render``'s; ``ax`` is a matplotlib ``Axes``. Returns ``ax``.
    """
    if not isinstance(ax, Axes):
        raise JaxnavError(f"ax must be a matplotlib Axes (figure.add_subplot()), got {type(ax).__name__}")
    show_start, show_target, legend = (flag(n, v) for n, v in (("show_start", show_start),
                                                              ("show_target", show_target), ("legend", legend)))
    if title is not None and not isinstance(title, str):
        raise JaxnavError(f"title must be text or None, got {title!r}")
    arrow_length = real("arrow_length", arrow_length, 0.0, allow_none=True)
    occupancy_map, start, target, extras = _split_params(params)
    bounds = _map_bounds(occupancy_map)
    x0, x1, y0, y1 = bounds
    size = max(x1 - x0, y1 - y0)
    arrow_length = 0.04 * size if arrow_length is None else arrow_length
    poses = _as_poses(poses)
    ranges = _as_ranges(ranges, len(poses))
    trajectories = _as_trajectories(trajectory, labels)

    ax.imshow(np.asarray(occupancy_map.grid, np.uint8), cmap=_MAP_CMAP, vmin=0, vmax=1, origin="lower",
              extent=bounds, interpolation="nearest", zorder=0)
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", lw=0.8, ec="0.5", zorder=1))

    for i, (label, traj) in enumerate(trajectories):
        color = PALETTE[i % len(PALETTE)]
        ax.plot(traj[:, 0], traj[:, 1], "-", color=color, lw=1.6, label=label, zorder=3)
        ax.plot(traj[-1, 0], traj[-1, 1], "o", color=color, ms=4, zorder=4)

    if start is not None and show_start:
        ax.plot(*start[:2], "s", color=_START_COLOR, ms=7, label="start", zorder=4)
        _pose_arrows(ax, start[None], arrow_length, _START_COLOR)
    if target is not None and show_target:
        tol = extras["goal_tolerance_xy"]
        ax.add_patch(Rectangle((target[0] - tol, target[1] - tol), 2 * tol, 2 * tol, fill=False,
                               ec=_TARGET_COLOR, lw=1.0, zorder=2))
        ax.plot(*target[:2], "*", color=_TARGET_COLOR, ms=11, label="target", zorder=4)
        _pose_arrows(ax, target[None], arrow_length, _TARGET_COLOR)

    if ranges is not None:
        segs = beam_segments(poses, ranges)
        ax.add_collection(LineCollection(segs, colors=_BEAM_COLOR, linewidths=0.6, alpha=0.6, zorder=2))
        max_range = extras.get("lidar_range", np.inf)
        hits = segs[(ranges.reshape(-1) < max_range), 1]
        ax.plot(hits[:, 0], hits[:, 1], ".", color=_BEAM_COLOR, ms=3, zorder=3)
    for pose in poses:
        ax.add_patch(Circle(pose[:2], 0.25 * arrow_length, color="#1f3b73", zorder=5))
    if len(poses):
        _pose_arrows(ax, poses, arrow_length, "#1f3b73", zorder=6)

    lx0, lx1, ly0, ly1 = _view_limits(bounds, [poses] + [t for _, t in trajectories], 0.02 * size)
    ax.set_xlim(lx0, lx1)
    ax.set_ylim(ly0, ly1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
    return ax


def figure(figsize, dpi) -> Figure:
    """A pyplot-free figure on an Agg canvas."""
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _canvas_rgb(canvas) -> np.ndarray:
    """What an Agg canvas holds now, as an (H, W, 3) uint8 array."""
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _to_rgb(fig: Figure) -> np.ndarray:
    """The figure rendered as an (H, W, 3) uint8 array."""
    fig.canvas.draw()
    return _canvas_rgb(fig.canvas)


def render(params: Task, poses: ArrayLike | None = None, ranges: ArrayLike | None = None,
           trajectory: Trajectories | None = None, path: str | os.PathLike | None = None, *,
           labels: Sequence[str] | None = None, show_start: bool = True, show_target: bool = True,
           title: str | None = None, arrow_length: float | None = None, figsize: tuple[float, float] = (6.0, 6.0),
           dpi: int = 100) -> np.ndarray:
    """Draw the task, save a PNG to ``path`` if given, and return the picture.

    Args:
        params: an ``EnvParams`` (map, start, target) or an ``OccupancyMap``.
        poses: robots to draw: one (3,) pose or (N, 3).
        ranges: their lidar readings, (B,) or (N, B), drawn as beams.
        trajectory: paths: a (T, 2 or 3) array, a list of them, or a {label: array} dict.
        path: a PNG file to write (atomically); its folder must exist.
        labels: one legend label per trajectory.
        show_start: draw the start pose.
        show_target: draw the target pose and its tolerance box.
        title: the axes' title.
        arrow_length: heading arrows' length in metres (default: 4 % of the map).
        figsize: (width, height) in inches.
        dpi: pixels per inch.

    Returns:
        The RGB array (H, W, 3), uint8.

    Raises:
        JaxnavError: a wrong argument, before anything is drawn or written.
    """
    figsize, dpi = _figure_options(figsize, dpi)
    path = None if path is None else _output_path(path, ".png")
    fig = figure(figsize, dpi)
    ax = fig.add_axes((0.1, 0.08, 0.86, 0.86))
    draw(ax, params, poses, ranges, trajectory, labels=labels, show_start=show_start, show_target=show_target,
         title=title, arrow_length=arrow_length)
    rgb = _to_rgb(fig)
    if path is not None:
        _write(path, lambda f: fig.savefig(f, format="png", dpi=dpi))
    return rgb


def animate(params: Task, trajectories: Trajectories, path: str | os.PathLike, *,
            ranges: ArrayLike | Sequence[ArrayLike] | None = None, labels: Sequence[str] | None = None,
            fps: float = 10.0, max_frames: int = 100, hold_s: float = 1.0, title: str | None = None,
            arrow_length: float | None = None, figsize: tuple[float, float] = (6.0, 6.0), dpi: int = 80) -> int:
    """Write an animated GIF of one or more pose trajectories on the map (the ``experiment`` extra).

    Episodes of different lengths stop at their last pose.

    Args:
        params: an ``EnvParams`` or an ``OccupancyMap``, as ``render`` takes it.
        trajectories: (T, 3) poses with theta: one array, a list, or a {label: array} dict.
        path: the GIF file to write (atomically); its folder must exist.
        ranges: one (T, B) lidar array per trajectory, to draw each robot's beams.
        labels: one legend label per trajectory.
        fps: frames per second.
        max_frames: at most this many evenly spaced time steps are drawn.
        hold_s: seconds the last frame is held.
        title: the axes' title.
        arrow_length: heading arrows' length in metres (default: 4 % of the map).
        figsize: (width, height) in inches.
        dpi: pixels per inch.

    Returns:
        The number of time steps drawn.

    Raises:
        JaxnavError: a wrong argument, before anything is drawn or written.
    """
    path = _output_path(path, ".gif")
    fps, hold_s = real("fps", fps, 0.0), real("hold_s", hold_s, 0.0, closed=True)
    max_frames = integer("max_frames", max_frames, low=1)
    figsize, dpi = _figure_options(figsize, dpi)
    if title is not None and not isinstance(title, str):
        raise JaxnavError(f"title must be text or None, got {title!r}")
    trajs = _as_trajectories(trajectories, labels)
    if not trajs:
        raise JaxnavError("animate needs at least one trajectory")
    for label, t in trajs:
        if t.shape[1] < 3:
            raise JaxnavError(f"animate needs (T, 3) poses with theta, got shape {t.shape} for {label or 'a path'}")
    if ranges is not None:
        ranges = [_floats("ranges", r) for r in (ranges if isinstance(ranges, (list, tuple)) else [ranges])]
        if len(ranges) != len(trajs) or any(r.ndim != 2 or len(r) != len(t) for r, (_, t) in zip(ranges, trajs)):
            raise JaxnavError("ranges must hold one (T, B) array per trajectory, with the trajectory's T")
    occupancy_map, _, _, extras = _split_params(params)
    x0, x1, y0, y1 = _map_bounds(occupancy_map)
    arrow_length = 0.04 * max(x1 - x0, y1 - y0) if arrow_length is None else real("arrow_length", arrow_length, 0.0)
    horizon = max(len(t) for _, t in trajs)
    steps = np.unique(np.round(np.linspace(0, horizon - 1, min(horizon, max(int(max_frames), 2)))).astype(int))

    fig = figure(figsize, dpi)
    ax = fig.add_axes((0.1, 0.08, 0.86, 0.86))
    # Static layer: map, start/target, faint full paths (also fixes the view to include them).
    names = [lab or (f"episode {i}" if len(trajs) > 1 else None) for i, (lab, _) in enumerate(trajs)]
    draw(ax, params, trajectory=[t for _, t in trajs], labels=names, title=title, arrow_length=arrow_length)
    for line in ax.lines[: 2 * len(trajs)]:
        line.set_alpha(0.25)
    # Moving layer, in drawing order (beams under paths under robots). Its artists are animated: the full
    # draw below leaves them out, and each frame draws only them onto a copy of the static layer, so the
    # axes, ticks and labels are rasterised once per GIF instead of once per frame.
    colors = [PALETTE[i % len(PALETTE)] for i in range(len(trajs))]
    beams = LineCollection([], linewidths=0.5, alpha=0.45, zorder=2)
    if ranges is not None:  # each robot's beams in its trajectory's colour
        beams.set_colors([c for c, r in zip(colors, ranges) for _ in range(r.shape[1])])
    ax.add_collection(beams)
    paths = [ax.plot([], [], "-", color=c, lw=2.0, zorder=4)[0] for c in colors]
    first = np.stack([t[0, :3] for _, t in trajs])
    arrows = _pose_arrows(ax, first, arrow_length, colors, zorder=7)
    clock = ax.text(0.99, 0.01, "", transform=ax.transAxes, ha="right", va="bottom", fontsize=8)
    legend = ax.get_legend()  # over the beams, as in a still figure
    moving = [beams, *paths, arrows, clock, *([legend] if legend is not None else [])]
    for artist in moving:
        artist.set_animated(True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)

    images = []
    for k in steps:
        now = np.stack([t[min(k, len(t) - 1), :3] for _, t in trajs])
        for line, (_, t) in zip(paths, trajs):
            seg = t[: min(k, len(t) - 1) + 1]
            line.set_data(seg[:, 0], seg[:, 1])
        arrows.set_offsets(now[:, :2])
        arrows.set_UVC(np.cos(now[:, 2]), np.sin(now[:, 2]))
        if ranges is not None:
            scan = np.stack([r[min(k, len(r) - 1)] for r in ranges])
            beams.set_segments(beam_segments(now, scan))
        clock.set_text(f"step {k}")
        canvas.restore_region(background)
        for artist in moving:
            ax.draw_artist(artist)
        images.append(Image.fromarray(_canvas_rgb(canvas)))
    frame_ms = int(round(1000.0 / fps))
    durations = [frame_ms] * len(images)
    durations[-1] += int(round(1000.0 * hold_s))  # hold the final poses
    _write(path, lambda f: images[0].save(f, format="GIF", save_all=True, append_images=images[1:],
                                          duration=durations, loop=0))
    return len(steps)


__all__ = ["render", "draw", "animate", "beam_segments", "PALETTE", "START_COLOR", "TARGET_COLOR", "figure"]
