"""The minimum-time value iteration under ``jaxnav.time_to_go`` and the grid it lives on.

Below the env (it imports no env module), so that ``NavEnv.step_env`` can read the values as a reward's
potential (docs/SPEC.md section 9, ``time_progress``) and ``jaxnav.make`` can solve them for a reward that
weighs it. ``jaxnav.time_to_go`` is the public entry: the method, its assumptions and its cost are described
there. Everything here takes the task's ``EnvParams`` by attribute and the integrator by name.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav import maps, robot
from jaxnav.errors import JaxnavError, integer, real

# Steps: the value of a pose from which the target cannot be reached (or that has failed). Far above any
# episode's length, and finite so that interpolating next to such a pose stays a number.
UNREACHABLE = 1e4
TOLERANCE = 1e-3  # steps: a sweep that moves no value by more than this has converged
# max_sweeps: a cap far above the ~240 sweeps the paper's map needs to converge; the values do not depend on the
# episode's step limit, so neither does the cap.
DEFAULTS = {"cell": 0.25, "heading_cell": 0.1, "speeds": 3, "turn_rates": 5, "hold": 2, "max_sweeps": 2000}


@struct.dataclass
class ValueGrid:
    """Values on a grid over (x, y, theta): ``values[i, j, k]`` at the cell centre ``low + (i, j, k) * cell``."""

    values: jax.Array  # (nx, ny, ntheta) float32
    low: jax.Array  # (3,) the first cell centre (x, y, theta)
    cell: jax.Array  # (3,) the cell size (m, m, rad)

    def at(self, pose: jax.Array) -> jax.Array:
        """The value at ``pose`` (..., 3), trilinear between cell centres, clamped at the grid's edges; jittable."""
        pose = jnp.asarray(pose, jnp.float32)
        shape = jnp.asarray(self.values.shape, jnp.float32)
        u = jnp.clip((pose - self.low) / self.cell, 0.0, shape - 1.0)
        return jax.scipy.ndimage.map_coordinates(self.values, [u[..., 0], u[..., 1], u[..., 2]], order=1,
                                                 mode="nearest")


def empty_grid() -> ValueGrid:
    """A grid with no cells: what params hold where no reward reads the time-to-go."""
    return ValueGrid(values=jnp.zeros((0, 0, 0), jnp.float32), low=jnp.zeros(3, jnp.float32),
                     cell=jnp.ones(3, jnp.float32))


def check_options(options: dict) -> dict:
    """``time_to_go``'s options with defaults filled in, or JaxnavError naming an unknown or bad one."""
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise JaxnavError(f"unknown time-to-go option {unknown[0]!r} (options: {', '.join(DEFAULTS)})")
    o = {**DEFAULTS, **options}
    return {"cell": real("cell", o["cell"], 0.0), "heading_cell": real("heading_cell", o["heading_cell"], 0.0),
            "speeds": integer("speeds", o["speeds"], low=2),
            "turn_rates": integer("turn_rates", o["turn_rates"], low=2),
            "hold": integer("hold", o["hold"], low=1),
            "max_sweeps": integer("max_sweeps", o["max_sweeps"], low=1)}


def lattice_actions(speeds: int, turn_rates: int) -> jax.Array:
    """The action lattice (speeds x turn_rates, 2) of commands in [-1, 1] (Eq. 8): every pair of ``speeds``
    evenly spaced linear commands and ``turn_rates`` evenly spaced turn rates, both ends included."""
    v, omega = jnp.meshgrid(jnp.linspace(-1.0, 1.0, speeds), jnp.linspace(-1.0, 1.0, turn_rates), indexing="ij")
    return jnp.stack([v, omega], axis=-1).reshape(-1, 2)


def in_target(pose: jax.Array, params) -> jax.Array:
    """Table 4's target test on poses (..., 3): within the position tolerance on x and y and the heading
    tolerance on the unwrapped heading."""
    t = params.target
    return ((jnp.abs(pose[..., 0] - t[0]) < params.goal_tolerance_xy)
            & (jnp.abs(pose[..., 1] - t[1]) < params.goal_tolerance_xy)
            & (jnp.abs(pose[..., 2] - t[2]) < params.goal_tolerance_theta))


def fails(pose: jax.Array, params) -> jax.Array:
    """Whether poses (..., 3) end an episode without the target: closer to an obstacle box than the collision
    distance, off the map, or the heading at the theta limit."""
    m = params.map
    low, high = m.origin, m.origin + m.extent
    off = ((pose[..., 0] < low[0]) | (pose[..., 0] > high[0]) | (pose[..., 1] < low[1])
           | (pose[..., 1] > high[1]))
    near = maps.box_distance(m.boxes, pose[..., :2]) < params.collision_distance
    return off | near | (jnp.abs(pose[..., 2]) >= params.theta_limit)


def grid(params, cell: float, heading_cell: float) -> tuple[tuple[int, int, int], np.ndarray, np.ndarray]:
    """The grid's shape, first cell centre and cell size: cells that tile the map and (-theta_limit, theta_limit)."""
    origin = np.asarray(params.map.origin, np.float64)
    extent = np.asarray(params.map.extent, np.float64)
    limit = float(params.theta_limit)
    shape = (max(int(math.ceil(extent[0] / cell - 1e-9)), 2), max(int(math.ceil(extent[1] / cell - 1e-9)), 2),
             max(int(math.ceil(2 * limit / heading_cell - 1e-9)), 2))
    size = np.array([extent[0] / shape[0], extent[1] / shape[1], 2 * limit / shape[2]])
    low = np.array([origin[0], origin[1], -limit]) + size / 2
    return shape, low.astype(np.float32), size.astype(np.float32)


def _successors(integrator: str, params, shape, low, size, o: dict):
    """Per lattice action and cell: the flat index of the successor's lower trilinear corner, its three
    fractions, and the action's fixed value (the step it reaches the target, UNREACHABLE if it fails first,
    -1 if neither); and which cells fail themselves."""
    axes = [low[d] + size[d] * jnp.arange(shape[d], dtype=jnp.float32) for d in range(3)]
    start = jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=0)  # (3, nx, ny, nt)
    integrate = robot.INTEGRATORS[integrator]
    strides = (shape[1] * shape[2], shape[2], 1)
    top = jnp.asarray(shape, jnp.float32) - 1.0

    def one(command):
        """The successors of every cell under one held command."""
        v = robot.linear_velocity(command[0], params.min_linear_velocity)
        v, omega = robot.clip_wheel_speeds(v, command[1], params.wheel_radius, params.track_width,
                                           params.max_wheel_speed)
        pose, fixed = start, jnp.full(shape, -1.0, jnp.float32)
        for step in range(1, o["hold"] + 1):  # the env's own test order: reached before failed, every step
            pose = integrate(pose, v, omega, params.dt)
            moved = jnp.moveaxis(pose, 0, -1)
            open_ = fixed < 0
            fixed = jnp.where(open_ & in_target(moved, params), float(step), fixed)
            fixed = jnp.where((fixed < 0) & fails(moved, params), UNREACHABLE, fixed)
        u = [jnp.clip((pose[d] - low[d]) / size[d], 0.0, top[d]) for d in range(3)]
        corner = [jnp.clip(jnp.floor(u[d]), 0, shape[d] - 2).astype(jnp.int32) for d in range(3)]
        base = corner[0] * strides[0] + corner[1] * strides[1] + corner[2]
        return base, *(u[d] - corner[d] for d in range(3)), fixed

    successors = jax.lax.map(one, lattice_actions(o["speeds"], o["turn_rates"]))
    return successors, fails(jnp.moveaxis(start, 0, -1), params)


def _solve(successors, failing, shape, hold: int, max_sweeps: int):
    """Value iteration from UNREACHABLE everywhere: (values, sweeps run, whether the last sweep converged)."""
    base, fx, fy, ft, fixed = successors
    sx, sy = shape[1] * shape[2], shape[2]

    def sweep(values):
        """One Bellman backup of every cell (module docstring)."""
        flat = values.reshape(-1)

        def corner(offset):
            """The values at the successors' corner ``offset`` (flat)."""
            return flat[base + offset]

        def along_t(offset):
            """Interpolated along theta at a corner's (x, y)."""
            return corner(offset) * (1 - ft) + corner(offset + 1) * ft

        near_x = along_t(0) * (1 - fy) + along_t(sy) * fy
        far_x = along_t(sx) * (1 - fy) + along_t(sx + sy) * fy
        through = hold + near_x * (1 - fx) + far_x * fx
        q = jnp.where(fixed >= 0, fixed, through)
        return jnp.where(failing, UNREACHABLE, jnp.minimum(jnp.min(q, axis=0), UNREACHABLE))

    def cond(carry):
        """Sweep on while a value still moves and sweeps are left."""
        _, moved, sweeps = carry
        return (moved > TOLERANCE) & (sweeps < max_sweeps)

    def body(carry):
        """One sweep and how far it moved the values."""
        values, _, sweeps = carry
        new = sweep(values)
        return new, jnp.max(jnp.abs(new - values)), sweeps + 1

    init = (jnp.full(shape, UNREACHABLE, jnp.float32), jnp.asarray(jnp.inf, jnp.float32), jnp.zeros((), jnp.int32))
    values, moved, sweeps = jax.lax.while_loop(cond, body, init)
    return values, sweeps, moved <= TOLERANCE


def solve(params, integrator: str, **options) -> tuple[ValueGrid, int, bool]:
    """The minimum steps to ``params``' target pose from every cell (``jaxnav.time_to_go``), unchecked: the
    grid, the sweeps run and whether the last one converged. Options as ``check_options`` fills them."""
    o = check_options(options)
    shape, low, size = grid(params, o["cell"], o["heading_cell"])
    # The solve reads neither field; without them every task of one map size shares one compiled program.
    params = params.replace(time_to_go=empty_grid(), path_distance=jnp.zeros((0, 0), jnp.float32))
    cells = (shape, tuple(float(v) for v in low), tuple(float(v) for v in size))
    values, sweeps, converged = _build(params, integrator, cells, tuple(sorted(o.items())))
    return (ValueGrid(values=values, low=jnp.asarray(low), cell=jnp.asarray(size)), int(sweeps),
            bool(converged))


@partial(jax.jit, static_argnames=("integrator", "cells", "lattice"))
def _build(params, integrator, cells, lattice):
    """Successors, then value iteration, in one program; compiled once per integrator, grid and options, so a
    second solve of the same configuration (another task's params of the same shapes) is not traced again."""
    shape, low, size = cells
    o = dict(lattice)
    successors, failing = _successors(integrator, params, shape, low, size, o)
    return _solve(successors, failing, shape, o["hold"], o["max_sweeps"])


__all__ = ["UNREACHABLE", "TOLERANCE", "DEFAULTS", "ValueGrid", "empty_grid", "check_options", "lattice_actions",
           "in_target", "fails", "grid", "solve"]
