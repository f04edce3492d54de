"""Exact 2-D lidar against an occupancy map (SPEC section 2).

A reading is ``inf {t in [0, max_range] : p + t u is inside an occupied cell}``: the exact distance to
the boundary of the first occupied cell the beam enters (what MATLAB's ray cast returns), 0 when the
robot stands in an occupied cell, and ``max_range`` when no cell is entered within range. Cells outside
the map are free. Cells are half-open, ``[x0, x1) x [y0, y1)``, matching ``floor`` cell lookup, so:

- a beam running exactly along a grid line belongs to the cell above / right of it;
- a beam that only touches a cell's corner hits it only at the corner the cell owns, its lower-left
  ``(x0, y0)`` (the other three corners belong to neighbouring cells);
- a robot standing on a cell's lower or left edge is inside it (reads 0); on its upper or right edge it
  is not.

Beam directions within ``AXIS_SNAP`` (2e-6) of an axis are snapped onto it: float32 cannot represent
pi/2, pi or 3pi/2, and without the snap a "vertical" beam would drift by ~1e-7 m/m to whichever side
the rounding picked, making the grid-line convention above a coin toss. The snap moves a beam by at
most 4e-5 m over 20 m, below float32 position noise at that range.

The map's occupied set is a union of half-open boxes (``OccupancyMap.boxes``), so the first hit is the
minimum over boxes of the slab-test entry distance: branch-free and exact. Per beam-box pair that is 4
multiplies and ~15 compares/selects (per-beam inverse directions are computed once). The minimum over
boxes runs as a loop over chunks of ``BOX_CHUNK`` boxes, each chunk unrolled into one fused elementwise
kernel that keeps a running minimum per beam, so the beams x boxes array is never written to memory
(writing and re-reading it made the plain broadcast version memory-bound), and the loop's trip count
is data: it stops after the last real box, so padding slots cost nothing. The cost is linear in the
number of real boxes; ``benchmarks/bench_lidar.py`` compares it with the broadcast version
(benchmarks/RESULTS.md has the figures and the machine).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.errors import integer
from jaxnav.maps import PAD_BOX, OccupancyMap

AXIS_SNAP = 2e-6  # |cos| or |sin| below this is treated as exactly 0 (an axis-parallel beam)
# A zero direction component is replaced by this tiny positive one before inverting. A parallel axis
# then gives t = (lo - p) / _PARALLEL_EPS: 0 when the robot is on the box's lower edge (the closed side,
# as for a positive direction) and beyond any range (or +-inf) otherwise, so "p in [lo, hi)" falls out
# of the same slab arithmetic, with no NaN (no 0 * inf). Normal in float32 (> 1.2e-38).
_PARALLEL_EPS = 1e-37
_FINITE_INV = 1e30  # |1/d| of a real (non-parallel) component is at most 1/AXIS_SNAP = 5e5
BOX_CHUNK = 16  # boxes unrolled per step of the loop over boxes (see ``cast_rays``)


def beam_offsets(num_beams: int = 36) -> np.ndarray:
    """Beam offsets k * 2 pi / num_beams, k = 0..num_beams-1, rounded once from float64 to float32."""
    num_beams = integer("num_beams", num_beams, low=1)  # static: checked once, when traced
    return (np.arange(num_beams) * (2.0 * np.pi / num_beams)).astype(np.float32)


def beam_angles(heading: jax.Array, num_beams: int = 36) -> jax.Array:
    """Beam directions heading + k * 2 pi / num_beams, k = 0..num_beams-1 (SPEC section 2).

    The offsets are float32 constants, so each angle is one float32 addition: the compiler cannot fuse
    it into an FMA in one program and not in another, which would move a beam by an ulp of angle (a
    grazing beam's reading is sensitive to that at the 1e-4 m level).
    """
    return jnp.asarray(heading, jnp.float32) + jnp.asarray(beam_offsets(num_beams))


def beam_directions(angles: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Unit direction (cos, sin) of each angle, with components below ``AXIS_SNAP`` snapped to 0."""
    angles = jnp.asarray(angles, jnp.float32)
    c, s = jnp.cos(angles), jnp.sin(angles)
    c = jnp.where(jnp.abs(c) < AXIS_SNAP, 0.0, c)
    s = jnp.where(jnp.abs(s) < AXIS_SNAP, 0.0, s)
    return c, s


def _inverse(d: jax.Array) -> jax.Array:
    """1/d, with a zero component (a parallel beam) inverted as +``_PARALLEL_EPS`` (see above)."""
    # One division whose output is the result: the fused ray kernel reads it instead of re-deriving a
    # select from d, which would pull sin and cos into the kernel.
    return 1.0 / jnp.where(d == 0.0, _PARALLEL_EPS, d)


def _box_entry(px, py, opposite, inv_x, inv_y, box) -> jax.Array:
    """Entry distance of every beam into one half-open box [x0, x1) x [y0, y1), inf where it misses."""
    # Beam parameter at each edge. Per axis the beam is inside [lo, hi) for t in [t(lo), t(hi)) when it
    # moves up that axis (or is parallel: d = +_PARALLEL_EPS), and for t in (t(hi), t(lo)] when it
    # moves down.
    tx0, tx1 = (box[0] - px) * inv_x, (box[2] - px) * inv_x
    ty0, ty1 = (box[1] - py) * inv_y, (box[3] - py) * inv_y
    t_enter = jnp.maximum(jnp.maximum(jnp.minimum(tx0, tx1), jnp.minimum(ty0, ty1)), 0.0)
    t_exit = jnp.minimum(jnp.maximum(tx0, tx1), jnp.maximum(ty0, ty1))
    # The one non-empty degenerate intersection away from t = 0: a beam moving (+x, -y) or (-x, +y)
    # that touches only the box's lower-left corner (x0, y0), which the half-open box owns.
    corner = opposite & (tx0 == ty0) & (tx0 >= 0.0)
    return jnp.where((t_enter < t_exit) | corner, t_enter, jnp.inf)


def cast_rays(position: jax.Array, angles: jax.Array, boxes: jax.Array, max_range,
              chunk: int = BOX_CHUNK) -> jax.Array:
    """Exact ranges (num_beams,) from ``position`` (2,) along ``angles`` against half-open ``boxes`` (B, 4)."""
    position = jnp.asarray(position, jnp.float32)
    boxes = jnp.asarray(boxes, jnp.float32)
    c, s = beam_directions(angles)
    inv_x, inv_y = _inverse(c), _inverse(s)
    # Beams moving (+x, -y) or (-x, +y), from the inverses (not from c, s) so that the fused kernel
    # below reads the precomputed inverses and does not recompute sin and cos.
    opposite = (inv_x * inv_y < 0.0) & (jnp.abs(inv_x) < _FINITE_INV) & (jnp.abs(inv_y) < _FINITE_INV)
    px, py = position[0], position[1]
    num_boxes = boxes.shape[0]
    # At least two loop steps: XLA inlines a one-step loop, and the kernel, a pure elementwise fusion,
    # then gets duplicated into each consumer of the readings (observation, min-range, state update),
    # casting every ray several times per step. A loop's result is materialised once.
    chunk = max(1, min(chunk, -(-num_boxes // 2)))
    num_chunks = max(2, -(-num_boxes // chunk))
    if num_chunks * chunk > num_boxes:  # pad with degenerate boxes, which never report a hit
        pad = jnp.broadcast_to(jnp.asarray(PAD_BOX), (num_chunks * chunk - num_boxes, 4))
        boxes = jnp.concatenate([boxes, pad])

    # Running minimum over boxes, a chunk of boxes unrolled per loop step: XLA fuses the unrolled chunk
    # into one elementwise loop over beams, so no (beams x boxes) array is ever written to memory.
    def over_chunk(first, chunk_boxes):
        for j in range(chunk):
            first = jnp.minimum(first, _box_entry(px, py, opposite, inv_x, inv_y, chunk_boxes[j]))
        return first, None

    # Only the chunks up to the last real box run (a data-dependent trip count, so a map's padding
    # slots cost nothing); degenerate boxes (x0 >= x1) are padding wherever they sit.
    real = boxes[:, 0] < boxes[:, 2]
    last = jnp.max(jnp.where(real, jnp.arange(boxes.shape[0]), -1))
    num_steps = jnp.maximum((last + chunk) // chunk, 2)  # >= 2, see above; runs past the end are padding
    chunks = boxes.reshape(num_chunks, chunk, 4)

    def step(i, first):
        return over_chunk(first, chunks[i])[0]

    first = jnp.full(inv_x.shape, jnp.inf, jnp.float32)
    first = jax.lax.fori_loop(0, jnp.minimum(num_steps, num_chunks), step, first)
    # A robot inside a box reads 0 on every beam; on the box's lower/left edge the slab arithmetic alone
    # gives an empty (single-point, t = 0) interval for beams leaving through that edge.
    inside = jnp.any((boxes[:, 0] <= px) & (px < boxes[:, 2]) & (boxes[:, 1] <= py) & (py < boxes[:, 3]))
    first = jnp.where(inside, 0.0, first)
    return jnp.clip(first, 0.0, max_range).astype(jnp.float32)


def scan(occupancy_map: OccupancyMap, pose: jax.Array, num_beams: int = 36, max_range=20.0) -> jax.Array:
    """Lidar scan (num_beams,) of a robot at ``pose`` (x, y, theta); vmaps over poses and maps."""
    pose = jnp.asarray(pose, jnp.float32)
    return cast_rays(pose[:2], beam_angles(pose[2], num_beams), occupancy_map.boxes, max_range)
