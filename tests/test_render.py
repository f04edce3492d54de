"""Rendering: PNGs and GIFs are valid images, and the map, beams and paths land where the world says."""

from __future__ import annotations

import io

import jax
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

import jaxnav
from jaxnav import maps
from jaxnav.render import animate, beam_segments, draw, render


@pytest.fixture(scope="module")
def task():
    """The paper task and a short scripted episode on it: poses (T, 3) and lidar ranges (T, 36)."""
    env, params = jaxnav.make()
    _, state = env.reset_env(jax.random.PRNGKey(0), params)
    poses, ranges = [np.asarray(state.pose)], [np.asarray(state.ranges)]
    step = jax.jit(env.step_env)
    for _ in range(30):
        _, state, *_ = step(jax.random.PRNGKey(0), state, np.array([1.0, 0.4], np.float32), params)
        poses.append(np.asarray(state.pose))
        ranges.append(np.asarray(state.ranges))
    return params, np.stack(poses), np.stack(ranges)


def test_render_writes_a_png(tmp_path, task):
    params, poses, ranges = task
    path = tmp_path / "scene.png"
    rgb = jaxnav.render.render(params, poses=poses[-1], ranges=ranges[-1], trajectory={"scripted": poses}, path=path,
                        title="paper map", figsize=(4, 4), dpi=50)
    assert rgb.shape == (200, 200, 3) and rgb.dtype == np.uint8
    assert path.stat().st_size > 0
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size == (200, 200)
        png = np.asarray(im.convert("RGB"))
    # The PNG and the returned array are the same picture, and it is not blank.
    assert np.abs(png.astype(int) - rgb.astype(int)).mean() < 2.0
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 10


def test_markers_take_colours_no_trajectory_takes(task):
    """The start and target markers differ from every trajectory colour, and are drawn in them."""
    from matplotlib.colors import to_rgb

    from jaxnav.render import PALETTE, START_COLOR, TARGET_COLOR

    palette = {to_rgb(c) for c in PALETTE}
    assert to_rgb(START_COLOR) not in palette and to_rgb(TARGET_COLOR) not in palette
    assert to_rgb(START_COLOR) != to_rgb(TARGET_COLOR)
    params, poses, _ = task
    rgb = jaxnav.render.render(params, trajectory=[poses] * 3, figsize=(4, 4), dpi=50).reshape(-1, 3)
    for color in (START_COLOR, TARGET_COLOR):
        assert (np.abs(rgb.astype(int) - np.round(np.asarray(to_rgb(color)) * 255)).sum(axis=1) == 0).any(), color


def test_map_is_drawn_in_world_coordinates():
    # A 10 m x 6 m map with its origin at (-2, 3) and one occupied block in the top-right quarter.
    cells = np.zeros((12, 20), bool)  # rows x cols at 0.5 m, row 0 at the bottom
    cells[8:12, 14:20] = True  # x in [5, 8), y in [7, 9)
    occupancy_map = maps.from_grid(cells, resolution=0.5, origin=(-2.0, 3.0))
    fig = Figure(figsize=(5, 4), dpi=60)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    draw(ax, occupancy_map, trajectory=np.array([[-1.0, 4.0], [0.0, 5.0]]))
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    assert x0 < -2.0 < 8.0 < x1 and y0 < 3.0 < 9.0 < y1  # extent = origin + shape * resolution
    assert x1 - x0 < 11.0 and y1 - y0 < 7.0  # ... and not much more
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    height = img.shape[0]

    def pixel(x, y):
        px, py = ax.transData.transform((x, y))
        return img[int(round(height - py)), int(round(px))]

    assert pixel(6.5, 8.0).sum() < 200  # inside the block: dark
    assert pixel(6.5, 4.0).sum() > 700  # below it (y up, not flipped): white
    assert pixel(-1.5, 8.0).sum() > 700  # left of it: white


def test_beam_segments_have_measured_length_and_direction():
    poses = np.array([[1.0, 2.0, 0.3], [-4.0, 0.5, -2.0]])
    ranges = np.array([np.linspace(1.0, 8.0, 36), np.full(36, 20.0)])
    segs = beam_segments(poses, ranges)
    assert segs.shape == (72, 2, 2)
    np.testing.assert_allclose(segs[:36, 0], np.broadcast_to(poses[0, :2], (36, 2)))
    np.testing.assert_allclose(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1), ranges.reshape(-1), rtol=1e-9)
    # Beam k points along heading + k * 2 pi / 36, as in jaxnav.lidar.beam_angles.
    d = segs[36 + 9, 1] - segs[36 + 9, 0]
    expected = np.asarray(jaxnav.lidar.beam_angles(np.float32(-2.0), 36))[9]
    np.testing.assert_allclose(np.arctan2(d[1], d[0]), np.arctan2(np.sin(expected), np.cos(expected)), atol=1e-6)


def test_render_input_forms_and_errors(task):
    params, poses, ranges = task
    a = render(params, trajectory=[poses, poses[:10, :2]], labels=["a", "b"], figsize=(2, 2), dpi=40)
    b = render(params, trajectory=np.stack([poses, poses]), figsize=(2, 2), dpi=40)
    c = render(params.map, poses=poses[:3], ranges=ranges[:3], figsize=(2, 2), dpi=40)  # map only
    assert a.shape == b.shape == c.shape == (80, 80, 3)
    with pytest.raises(ValueError, match="labels"):
        render(params, trajectory=[poses, poses], labels=["only one"])
    with pytest.raises(ValueError, match="ranges"):
        render(params, poses=poses[:2], ranges=ranges[:3])
    with pytest.raises(ValueError, match="batch"):
        render(maps.stack([params.map, params.map]))
    with pytest.raises(jaxnav.JaxnavError, match="params must be EnvParams"):
        render("paper")


def test_animate_writes_a_gif(tmp_path, task):
    params, poses, ranges = task
    other = poses[:20].copy()
    other[:, 0] = 30.0 - other[:, 0]  # a mirrored, shorter episode that ends first
    path = tmp_path / "episodes.gif"
    steps = animate(params, {"left": poses, "right": other}, path, ranges=[ranges, ranges[:20]], max_frames=6,
                    fps=5, figsize=(3, 3), dpi=40)
    assert steps == 6
    assert path.stat().st_size > 0
    with Image.open(path) as im:
        assert im.format == "GIF" and im.size == (120, 120)
        assert im.n_frames == 6
        im.seek(5)
        assert im.info["duration"] == 200 + 1000  # last frame held hold_s = 1 s
        frames = []
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")).astype(int))
    assert all(np.abs(f - g).sum() > 0 for f, g in zip(frames, frames[1:]))  # the robots move
    with pytest.raises(ValueError, match="theta"):
        animate(params, poses[:, :2], tmp_path / "bad.gif")
    with pytest.raises(ValueError, match="ranges"):
        animate(params, [poses], tmp_path / "bad.gif", ranges=[ranges[:5]])


def test_gymnasium_render_shows_the_robot(task):
    pytest.importorskip("gymnasium")
    from jaxnav.wrappers import GymnasiumNavEnv

    env = GymnasiumNavEnv(render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(15):
        env.step(np.array([1.0, 0.0], np.float32))
    later = env.render()
    assert first.shape == later.shape and np.abs(first.astype(int) - later.astype(int)).sum() > 0
    buf = io.BytesIO()
    Image.fromarray(later).save(buf, format="PNG")
    assert buf.tell() > 0
