"""Lidar (SPEC section 2): analytic geometry to 1e-5 m, the half-open cell conventions, and agreement
with the brute-force per-cell NumPy reference (``tests/numpy_reference.py``) to 1e-4 m in float32.

Geometry uses cell sizes and coordinates that are exact in binary (0.5 m, 0.25 m), so the distances
below are exact numbers and the conventions (a beam along a grid line belongs to the cell above/right,
only a cell's lower-left corner is its own) are tested, not float noise.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shared_files import turtlebot3_map

from jaxnav import lidar, maps

sys.path.insert(0, str(Path(__file__).resolve().parent))
from numpy_reference import raycast_bruteforce  # noqa: E402  (the other worker's independent oracle)

MAX_RANGE = 20.0
ATOL = 1e-5
CAPACITY = 64  # every hand-made map is padded to this, so each jitted function compiles once


_cast = jax.jit(lidar.cast_rays)
_scan = jax.jit(lidar.scan, static_argnums=2)


def cells_map(cells, resolution=0.5, origin=(0.0, 0.0), shape=(20, 20)) -> maps.OccupancyMap:
    """A map with the given occupied (col, row) cells or (c0, r0, c1, r1) cell rectangles."""
    grid = np.zeros(shape, dtype=bool)
    for cell in cells:
        if len(cell) == 2:
            grid[cell[1], cell[0]] = True
        else:
            c0, r0, c1, r1 = cell
            grid[r0:r1, c0:c1] = True
    return maps.from_grid(grid, resolution, origin, box_capacity=CAPACITY)


def cast(occupancy_map, position, angles, max_range=MAX_RANGE) -> np.ndarray:
    """Readings from ``position`` along float32 ``angles`` (jitted cast against the map's boxes)."""
    angles = np.atleast_1d(np.asarray(angles, dtype=np.float32))
    return np.asarray(_cast(jnp.asarray(position, jnp.float32), jnp.asarray(angles), occupancy_map.boxes,
                            max_range))


def scan(occupancy_map, pose, num_beams=36, max_range=MAX_RANGE) -> np.ndarray:
    """Jitted ``lidar.scan``."""
    return np.asarray(_scan(occupancy_map, jnp.asarray(pose, jnp.float32), num_beams, max_range))


# ----------------------------------------------------------------------------------------------
# Beam directions
# ----------------------------------------------------------------------------------------------


def test_beam_angles_are_heading_plus_k_times_ten_degrees():
    """Beam k points at heading + k 2pi/36."""
    angles = np.asarray(lidar.beam_angles(jnp.float32(0.3)), np.float64)
    assert angles.shape == (36,)
    np.testing.assert_allclose(angles, 0.3 + np.arange(36) * 2 * np.pi / 36, atol=1e-6)
    np.testing.assert_allclose(np.asarray(lidar.beam_angles(jnp.float32(-1.0), 4)),
                               -1.0 + np.arange(4) * np.pi / 2, atol=1e-6)


def test_nominal_axis_beams_are_snapped_onto_the_axis():
    """Beams 0, 9, 18, 27 at heading 0 are exactly axis-aligned."""
    c, s = lidar.beam_directions(lidar.beam_angles(jnp.float32(0.0)))
    c, s = np.asarray(c), np.asarray(s)
    for k, (cx, sy) in {0: (1, 0), 9: (0, 1), 18: (-1, 0), 27: (0, -1)}.items():
        assert (c[k], s[k]) == (cx, sy)  # exactly, although float32 cannot hold pi/2, pi, 3pi/2
    assert np.all(np.abs(np.delete(c, [9, 27])) > 1e-3) and np.all(np.abs(np.delete(s, [0, 18])) > 1e-3)


# ----------------------------------------------------------------------------------------------
# Analytic geometry
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def room():
    """A 10 m x 10 m room at 0.5 m cells: walls one cell thick, interior [0.5, 9.5) x [0.5, 9.5)."""
    return cells_map([(0, 0, 20, 1), (0, 19, 20, 20), (0, 0, 1, 20), (19, 0, 20, 20)])


@pytest.mark.parametrize("pose", [(3.0, 4.0, 0.0), (5.1, 2.3, 0.7), (0.75, 9.2, -2.0), (9.4, 0.6, 6.0)])
def test_room_readings_are_the_distances_to_the_walls(room, pose):
    """In a square room every beam reads its distance to the walls."""
    readings = scan(room, pose)
    angles = np.asarray(lidar.beam_angles(jnp.float32(pose[2])), np.float64)
    x, y = np.float32(pose[0]), np.float32(pose[1])
    expected = []
    for a in angles:
        c, s = math.cos(a), math.sin(a)
        tx = ((9.5 - x) / c if c > 0 else (0.5 - x) / c) if abs(c) > 1e-9 else math.inf
        ty = ((9.5 - y) / s if s > 0 else (0.5 - y) / s) if abs(s) > 1e-9 else math.inf
        expected.append(min(tx, ty))
    np.testing.assert_allclose(readings, expected, atol=ATOL)


def test_room_axis_beams(room):
    """Axis and 40-degree beams in the room read the hand-computed distances."""
    readings = scan(room, (3.0, 4.0, 0.0))
    np.testing.assert_allclose(readings[[0, 9, 18, 27]], [6.5, 5.5, 2.5, 3.5], atol=ATOL)
    # Beam 4 (40 deg) meets the right wall (6.5 / cos 40 < 5.5 / sin 40); beam 22 (220 deg) the left one.
    cos40 = math.cos(math.radians(40))
    np.testing.assert_allclose(readings[[4, 22]], [6.5 / cos40, 2.5 / cos40], atol=ATOL)


def test_single_block_and_beams_that_miss_it():
    """One block: beams that hit read the face distance, the rest max range."""
    block = cells_map([(12, 8, 14, 12)])  # x in [6, 7), y in [4, 6)
    readings = scan(block, (2.0, 5.0, 0.0))
    assert readings[0] == pytest.approx(4.0, abs=ATOL)
    # At +-10 deg the beam meets x = 6 at y = 5 +- 4 tan 10 deg, inside [4, 6); at +-20 deg it passes by.
    np.testing.assert_allclose(readings[[1, 35]], 4.0 / math.cos(math.radians(10)), atol=ATOL)
    np.testing.assert_array_equal(readings[2:35], MAX_RANGE)  # these leave the map: no hit
    # Aimed from below-left, the beam enters through the left face x = 6 (at y = 2 + 4 * 3 / 4.5).
    angle = math.atan2(3.0, 4.5)
    np.testing.assert_allclose(cast(block, (2.0, 2.0), [angle]), [4.0 / math.cos(angle)], atol=ATOL)
    assert cast(block, (2.0, 6.0), [0.0])[0] == MAX_RANGE  # along y = 6: the top edge is not the block's


def test_beam_along_a_horizontal_grid_line_belongs_to_the_cell_above():
    """Along y = const, the cell above is hit, not below."""
    above = cells_map([(12, 10)])  # x in [6, 6.5), y in [5, 5.5): the grid line y = 5 is its bottom edge
    below = cells_map([(12, 9)])  # y in [4.5, 5): y = 5 is its (excluded) top edge
    left_above = cells_map([(1, 10)])  # x in [0.5, 1), y in [5, 5.5)
    left_below = cells_map([(1, 9)])
    pose = (2.0, 5.0, 0.0)  # on the grid line; beams 0 and 18 run along it
    assert scan(above, pose)[0] == pytest.approx(4.0, abs=ATOL)
    assert scan(below, pose)[0] == MAX_RANGE
    assert scan(left_above, pose)[18] == pytest.approx(1.0, abs=ATOL)
    assert scan(left_below, pose)[18] == MAX_RANGE


def test_beam_along_a_vertical_grid_line_belongs_to_the_cell_right():
    """Along x = const, the cell right is hit, not left."""
    right = cells_map([(6, 14)])  # x in [3, 3.5), y in [7, 7.5)
    left = cells_map([(5, 14)])  # x in [2.5, 3)
    right_low = cells_map([(6, 2)])  # x in [3, 3.5), y in [1, 1.5)
    left_low = cells_map([(5, 2)])
    pose = (3.0, 4.0, 0.0)  # on the grid line x = 3; beams 9 (up) and 27 (down) run along it
    assert scan(right, pose)[9] == pytest.approx(3.0, abs=ATOL)
    assert scan(left, pose)[9] == MAX_RANGE
    assert scan(right_low, pose)[27] == pytest.approx(2.5, abs=ATOL)
    assert scan(left_low, pose)[27] == MAX_RANGE


def test_beam_along_a_block_face_from_a_rotated_heading():
    # Heading pi/2: beam 27 points along +x (pi/2 + 3pi/2 = 2pi in float32 is not exactly 2pi).
    """The grid-line rule holds for a beam made axial by rotation."""
    above = cells_map([(12, 10)])
    assert scan(above, (2.0, 5.0, math.pi / 2))[27] == pytest.approx(4.0, abs=ATOL)
    assert scan(cells_map([(12, 9)]), (2.0, 5.0, math.pi / 2))[27] == MAX_RANGE


DIAGONALS = {"ne": math.pi / 4, "nw": 3 * math.pi / 4, "se": -math.pi / 4}


def test_float32_diagonals_have_equal_components():
    # The corner cases below rely on |cos| == |sin| exactly for these float32 angles.
    """The float32 diagonals used below have |cos| == |sin| exactly."""
    for angle in DIAGONALS.values():
        c, s = lidar.beam_directions(jnp.float32(angle))
        assert abs(float(c)) == abs(float(s))


def test_beams_through_corners():
    """Corner touches hit only the owned lower-left corner; diagonal gaps let beams pass."""
    box = cells_map([(6, 6)])  # [3, 3.5) x [3, 3.5); of its corners it owns only (3, 3)
    ne, nw, se = DIAGONALS["ne"], DIAGONALS["nw"], DIAGONALS["se"]
    root2 = math.sqrt(2.0)
    # Into the box through its lower-left corner.
    assert cast(box, (1.0, 1.0), [ne])[0] == pytest.approx(2 * root2, abs=ATOL)
    # Touching only the lower-left corner (3, 3), which the box owns: a hit there.
    assert cast(box, (2.0, 4.0), [se])[0] == pytest.approx(root2, abs=ATOL)  # from the upper left
    assert cast(box, (4.0, 2.0), [nw])[0] == pytest.approx(root2, abs=ATOL)  # from the lower right
    # Touching only another corner: (3.5, 3), (3, 3.5), (3.5, 3.5) belong to neighbouring cells.
    assert cast(box, (2.5, 2.0), [ne])[0] == MAX_RANGE  # grazes the lower-right corner
    assert cast(box, (2.0, 2.5), [ne])[0] == MAX_RANGE  # grazes the upper-left corner
    assert cast(box, (2.5, 4.5), [se])[0] == MAX_RANGE  # grazes the upper-right corner
    # Between two diagonal neighbours: the shared corner (3.5, 3.5) is in the free cell above-right.
    gap = cells_map([(6, 7), (7, 6)])  # [3, 3.5) x [3.5, 4) and [3.5, 4) x [3, 3.5)
    assert cast(gap, (2.5, 2.5), [ne])[0] == MAX_RANGE
    assert cast(cells_map([(6, 7), (7, 6), (7, 7)]), (2.5, 2.5), [ne])[0] == pytest.approx(root2, abs=ATOL)


def test_rays_leaving_the_map_read_max_range():
    """Outside the map is free: no hit reads max range, even from off the map."""
    empty = cells_map([])
    np.testing.assert_array_equal(scan(empty, (5.0, 5.0, 0.2)), MAX_RANGE)
    # Outside the map every cell is free: a robot off the map sees the map's blocks, and nothing else.
    block = cells_map([(0, 0, 2, 2)])  # [0, 1) x [0, 1)
    readings = scan(block, (-3.0, 0.5, 0.0))
    assert readings[0] == pytest.approx(3.0, abs=ATOL)
    np.testing.assert_array_equal(readings[1:], MAX_RANGE)
    assert cast(block, (0.5, -4.0), [math.pi / 2])[0] == pytest.approx(4.0, abs=ATOL)


def test_max_range_clipping():
    """Hits beyond max range read max range; nearer hits read their distance."""
    wide = cells_map([(40, 4)], resolution=0.5, shape=(10, 80))  # x in [20, 20.5), y in [2, 2.5)
    assert cast(wide, (0.5, 2.25), [0.0])[0] == pytest.approx(19.5, abs=ATOL)
    assert cast(wide, (0.0, 2.25), [0.0])[0] == MAX_RANGE  # the hit at exactly 20 m is the range
    assert cast(wide, (-0.5, 2.25), [0.0])[0] == MAX_RANGE  # 20.5 m: beyond range
    assert cast(wide, (0.5, 2.25), [0.0], max_range=5.0)[0] == 5.0
    assert cast(wide, (19.0, 2.25), [0.0], max_range=5.0)[0] == pytest.approx(1.0, abs=ATOL)


def test_robot_inside_an_obstacle_reads_zero():
    """Inside, or on the lower/left edge of, an obstacle reads 0 on every beam."""
    block = cells_map([(4, 4, 8, 8)])  # [2, 4) x [2, 4)
    for pose in [(3.0, 3.0, 0.4), (2.0, 3.0, 0.0), (3.0, 2.0, 1.0), (2.0, 2.0, -2.0)]:
        np.testing.assert_array_equal(scan(block, pose), 0.0)  # inside, or on the lower/left edge
    # On the upper/right edge the robot is outside: beams into the block read 0, the others do not.
    readings = scan(block, (4.0, 3.0, 0.0))
    assert readings[18] == 0.0 and np.all(readings[:9] > 1.0)
    readings = scan(block, (3.0, 4.0, 0.0))
    assert readings[27] == 0.0 and readings[9] == MAX_RANGE


def test_readings_stay_in_range_everywhere():
    """Readings are finite and in [0, max_range] for poses anywhere."""
    rng = np.random.default_rng(3)
    grid = rng.random((20, 20)) < 0.3
    occupancy_map = maps.from_grid(grid, 0.5, (-2.0, -2.0), box_capacity=256)
    poses = np.column_stack([rng.uniform(-6, 14, 100), rng.uniform(-6, 14, 100), rng.uniform(-7, 7, 100)])
    for max_range in (20.0, 1.5):
        readings = np.asarray(jax.jit(jax.vmap(lidar.scan, in_axes=(None, 0, None, None)), static_argnums=2)(
            occupancy_map, jnp.asarray(poses, jnp.float32), 36, max_range))
        assert np.all(np.isfinite(readings)) and readings.min() >= 0.0 and readings.max() <= max_range
        assert (readings == 0.0).any() and (readings == max_range).any()  # both ends occur here


# ----------------------------------------------------------------------------------------------
# vmap over beams, poses and maps
# ----------------------------------------------------------------------------------------------


def test_vmap_over_beams_poses_and_maps():
    """vmap over beams, poses and maps agrees with casting each alone."""
    rng = np.random.default_rng(5)
    grids = rng.random((3, 20, 20)) < 0.1
    batch = maps.stack([maps.from_grid(g, 0.5, box_capacity=CAPACITY) for g in grids])
    poses = np.column_stack([rng.uniform(0, 10, 4), rng.uniform(0, 10, 4), rng.uniform(-3, 3, 4)])
    poses = jnp.asarray(poses, jnp.float32)
    one = lambda i: jax.tree_util.tree_map(lambda x: np.asarray(x)[i], batch)  # noqa: E731  (host slice)
    # Beams: one angle at a time equals all at once.
    angles = lidar.beam_angles(poses[0, 2])
    per_beam = jax.jit(jax.vmap(lambda a: lidar.cast_rays(poses[0, :2], a[None], one(0).boxes, MAX_RANGE)[0]))
    np.testing.assert_allclose(np.asarray(per_beam(angles)), cast(one(0), poses[0, :2], angles), atol=1e-6)
    # Poses x maps: a doubly vmapped scan equals scanning each pair alone.
    both = jax.jit(jax.vmap(jax.vmap(lidar.scan, in_axes=(None, 0)), in_axes=(0, None)))(batch, poses)
    assert both.shape == (3, 4, 36)
    for i in range(3):
        for j in range(4):
            np.testing.assert_allclose(np.asarray(both[i, j]), scan(one(i), poses[j]), atol=1e-6)
    # Maps and poses paired (one pose per map).
    paired = jax.jit(jax.vmap(lidar.scan))(batch, poses[:3])
    for i in range(3):
        np.testing.assert_allclose(np.asarray(paired[i]), scan(one(i), poses[i]), atol=1e-6)


def test_maps_of_one_shape_share_one_compilation():
    """Two maps of one shape and capacity trace the scan once."""
    traces = []

    def counted(occupancy_map, pose):
        """``lidar.scan`` that records each trace."""
        traces.append(1)
        return lidar.scan(occupancy_map, pose)

    f = jax.jit(counted)
    a, b = cells_map([(3, 3)]), cells_map([(10, 2, 15, 9), (1, 1)])
    ra, rb = f(a, jnp.array([1.0, 1.0, 0.0])), f(b, jnp.array([1.0, 1.0, 0.0]))
    assert len(traces) == 1 and not np.allclose(np.asarray(ra), np.asarray(rb))


# ----------------------------------------------------------------------------------------------
# Against the brute-force per-cell reference
# ----------------------------------------------------------------------------------------------


def reference(occupancy_map, position, angles, max_range=MAX_RANGE, resolution=None,
              origin=None) -> np.ndarray:
    """The NumPy brute-force reading for the same float32 position and angles, in float64.

    ``resolution`` and ``origin`` are the map's true (float64) values where the test knows them; the
    map itself holds their float32 roundings.
    """
    resolution = float(occupancy_map.resolution) if resolution is None else resolution
    origin = np.asarray(occupancy_map.origin if origin is None else origin, np.float64)
    return raycast_bruteforce(np.asarray(occupancy_map.grid), resolution, origin,
                              np.asarray(position, np.float32).astype(np.float64),
                              np.asarray(angles, np.float32).astype(np.float64), max_range)


@pytest.mark.parametrize("seed", range(4))
def test_matches_bruteforce_on_random_maps(seed):
    """Random maps, origins, resolutions and poses agree with the reference."""
    rng = np.random.default_rng(seed)
    rows, cols = rng.integers(8, 30, 2)
    resolution = float(rng.choice([0.05, 0.1, 0.25, 0.3]))
    origin = rng.uniform(-5, 5, 2)
    grid = rng.random((rows, cols)) < rng.uniform(0.02, 0.25)
    occupancy_map = maps.from_grid(grid, resolution, origin, box_capacity=256)
    size = np.array([cols, rows]) * resolution
    max_range = float(rng.choice([MAX_RANGE, 2.0]))
    for _ in range(12):
        position = (origin + rng.uniform(-0.2, 1.2, 2) * size).astype(np.float32)  # some off the map
        angles = rng.uniform(-4 * np.pi, 4 * np.pi, 36).astype(np.float32)
        np.testing.assert_allclose(cast(occupancy_map, position, angles, max_range),
                                   reference(occupancy_map, position, angles, max_range, resolution, origin),
                                   atol=1e-4)


def test_matches_bruteforce_on_grid_lines_and_cell_corners():
    """Robots exactly on grid corners agree with the reference."""
    rng = np.random.default_rng(11)
    grid = rng.random((16, 16)) < 0.2
    occupancy_map = maps.from_grid(grid, 0.5, (-1.0, -1.0), box_capacity=256)
    for _ in range(20):
        position = (-1.0 + rng.integers(-2, 18, 2) * 0.5).astype(np.float32)  # exactly on grid corners
        angles = rng.uniform(-np.pi, np.pi, 36).astype(np.float32)
        np.testing.assert_allclose(cast(occupancy_map, position, angles),
                                   reference(occupancy_map, position, angles), atol=1e-4)


def test_scan_matches_bruteforce_with_beam_angles():
    """lidar.scan on the paper map agrees with the reference."""
    rng = np.random.default_rng(2)
    occupancy_map = maps.paper_map()
    for _ in range(5):
        pose = np.array([rng.uniform(0, 25), rng.uniform(0, 25), rng.uniform(-6, 6)], np.float32)
        angles = np.asarray(lidar.beam_angles(jnp.float32(pose[2])))
        np.testing.assert_allclose(scan(occupancy_map, pose),
                                   reference(occupancy_map, pose[:2], angles, resolution=0.1), atol=1e-4)


def test_matches_bruteforce_on_random_maps_from_random_map():
    """random_map maps agree with the reference."""
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    batch = jax.jit(jax.vmap(lambda k: maps.random_map(k, shape=(60, 60), num_blocks=10, min_block_cells=2,
                                                       max_block_cells=15, keep_clear=())))(keys)
    rng = np.random.default_rng(9)
    for i in range(2):
        one = jax.tree_util.tree_map(lambda x: np.asarray(x)[i], batch).with_box_capacity(256)  # one compile
        for _ in range(6):
            position = rng.uniform(-1, 7, 2).astype(np.float32)
            angles = rng.uniform(-np.pi, np.pi, 36).astype(np.float32)
            np.testing.assert_allclose(cast(one, position, angles),
                                       reference(one, position, angles, resolution=0.1), atol=1e-4)


def test_matches_bruteforce_on_the_turtlebot3_map():
    """The real ROS map agrees with the reference, with many hits."""
    occupancy_map = maps.load(turtlebot3_map())
    rng = np.random.default_rng(4)
    hits = 0
    for _ in range(8):
        position = rng.uniform(-2.5, 2.5, 2).astype(np.float32)  # inside and around the arena
        angles = rng.uniform(-np.pi, np.pi, 36).astype(np.float32)
        got = cast(occupancy_map, position, angles)
        np.testing.assert_allclose(got, reference(occupancy_map, position, angles, resolution=0.05,
                                                  origin=(-10.0, -10.0)), atol=1e-4)
        hits += int(np.sum(got < MAX_RANGE))
    assert hits > 100  # the arena walls are really hit
