"""Benchmark variant (see benchmarks/bench_lidar.py --variant): the original broadcast slab lidar.

This is jaxnav/lidar.py as of commit 4909b75: every beam against every box slot as one (beams, boxes)
array, then a min over boxes. Kept only to reproduce the "before" timings; ``jaxnav.lidar`` is the
implementation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.maps import OccupancyMap


def beam_angles(heading: jax.Array, num_beams: int = 36) -> jax.Array:
    """Beam directions heading + k * 2 pi / num_beams, k = 0..num_beams-1 (SPEC section 2)."""
    return heading + jnp.arange(num_beams, dtype=jnp.float32) * (2.0 * jnp.pi / num_beams)


def _axis_interval(p, d, lo, hi):
    """Parameter interval where p + t d lies in [lo, hi) along one axis; (-inf, inf) or empty when d == 0."""
    parallel = d == 0.0
    safe_d = jnp.where(parallel, 1.0, d)
    t_lo = (lo - p) / safe_d
    t_hi = (hi - p) / safe_d
    t_enter = jnp.minimum(t_lo, t_hi)
    t_exit = jnp.maximum(t_lo, t_hi)
    inside = (p >= lo) & (p < hi)
    t_enter = jnp.where(parallel, jnp.where(inside, -jnp.inf, jnp.inf), t_enter)
    t_exit = jnp.where(parallel, jnp.where(inside, jnp.inf, -jnp.inf), t_exit)
    return t_enter, t_exit


def cast_rays(position: jax.Array, angles: jax.Array, boxes: jax.Array, max_range) -> jax.Array:
    """Exact ranges (num_beams,) from ``position`` (2,) along ``angles`` against ``boxes`` (B, 4)."""
    dx = jnp.cos(angles)[:, None]
    dy = jnp.sin(angles)[:, None]
    ex0, ex1 = _axis_interval(position[0], dx, boxes[None, :, 0], boxes[None, :, 2])
    ey0, ey1 = _axis_interval(position[1], dy, boxes[None, :, 1], boxes[None, :, 3])
    t_enter = jnp.maximum(jnp.maximum(ex0, ey0), 0.0)
    t_exit = jnp.minimum(ex1, ey1)
    hit = t_enter < t_exit
    first = jnp.min(jnp.where(hit, t_enter, jnp.inf), axis=-1)
    return jnp.minimum(first, max_range).astype(jnp.float32)


def scan(occupancy_map: OccupancyMap, pose: jax.Array, num_beams: int = 36, max_range=20.0) -> jax.Array:
    """Lidar scan (num_beams,) of a robot at ``pose`` (x, y, theta); vmaps over poses and maps."""
    return cast_rays(pose[:2], beam_angles(pose[2], num_beams), occupancy_map.boxes, max_range)
