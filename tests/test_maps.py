"""Occupancy maps: every loader, the MapError cases, the real turtlebot3 ROS map, the paper map, random maps.

Expected values are computed here independently of ``jaxnav.maps`` (a hand-written PGM parser, the
SPEC section 1 rectangles drawn from cell centres, distances from every occupied cell), so a wrong
loader or cover cannot agree with itself.
"""

from __future__ import annotations

import math
import os
import traceback
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shared_files import turtlebot3_map
from PIL import Image

import jaxnav
from jaxnav import maps
from jaxnav.maps import MapError

# SPEC section 1, in metres [x0, y0, x1, y1]: walls A, B and blocks C, D.
SPEC_RECTANGLES = ((10.0, 19.0, 20.0, 19.5), (19.0, 5.0, 19.5, 14.0), (2.0, 10.0, 4.0, 12.0),
                   (10.0, 2.0, 12.0, 4.0))
START, TARGET = (15.0, 15.0, math.pi / 2), (5.0, 5.0, 3 * math.pi / 2)  # Table 6


def turtlebot3_yaml() -> Path:
    """The real ROS map_server map of the TurtleBot3 world (map.yaml + map.pgm)."""
    return turtlebot3_map()


def read_pgm(path: Path) -> np.ndarray:
    """Pixels of a binary (P5) 8-bit PGM, top row first, parsed by hand (no PIL)."""
    data = path.read_bytes()
    fields, pos = [], 0
    while len(fields) < 4:  # magic, width, height, maxval; '#' starts a comment to end of line
        while data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end:end + 1].isspace():
            end += 1
        fields.append(data[pos:end])
        pos = end
    assert fields[0] == b"P5" and int(fields[3]) == 255
    width, height = int(fields[1]), int(fields[2])
    pixels = np.frombuffer(data, dtype=np.uint8, count=width * height, offset=pos + 1)
    return pixels.reshape(height, width)


def real_boxes(occupancy_map) -> np.ndarray:
    """The non-padding boxes of a map, float64."""
    boxes = np.asarray(occupancy_map.boxes, dtype=np.float64)
    return boxes[boxes[:, 0] < boxes[:, 2]]


def rasterize_boxes(occupancy_map) -> np.ndarray:
    """Count, per cell, the boxes covering it (boxes must lie on grid lines; checked)."""
    res = float(occupancy_map.resolution)
    origin = np.asarray(occupancy_map.origin, dtype=np.float64)
    rows, cols = occupancy_map.shape
    counts = np.zeros((rows, cols), dtype=np.int64)
    for x0, y0, x1, y1 in real_boxes(occupancy_map):
        idx = (np.array([x0, y0, x1, y1]) - np.concatenate([origin, origin])) / res
        cells = np.round(idx).astype(int)
        np.testing.assert_allclose(idx, cells, atol=1e-3)  # on grid lines
        c0, r0, c1, r1 = cells
        assert 0 <= c0 < c1 <= cols and 0 <= r0 < r1 <= rows
        counts[r0:r1, c0:c1] += 1
    return counts


def assert_exact_cover(occupancy_map, disjoint: bool = True) -> None:
    """The map's boxes cover exactly its occupied cells (and, if ``disjoint``, each cell once)."""
    counts = rasterize_boxes(occupancy_map)
    grid = np.asarray(occupancy_map.grid)
    np.testing.assert_array_equal(counts > 0, grid)
    if disjoint:
        assert counts.max(initial=0) <= 1


def cell_clearance(grid, resolution, origin, xy) -> float:
    """Distance from a point to the nearest occupied cell square, from every cell separately."""
    iy, ix = np.nonzero(np.asarray(grid))
    x0 = origin[0] + ix * resolution
    y0 = origin[1] + iy * resolution
    dx = np.maximum(np.maximum(x0 - xy[0], xy[0] - (x0 + resolution)), 0.0)
    dy = np.maximum(np.maximum(y0 - xy[1], xy[1] - (y0 + resolution)), 0.0)
    return float(np.hypot(dx, dy).min())


def assert_map_error(excinfo, *fragments: str) -> None:
    """A MapError (a ValueError) whose message holds every fragment and whose traceback ends in jaxnav."""
    err = excinfo.value
    assert type(err) is MapError and isinstance(err, ValueError)
    message = str(err)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    # No chained library exception, and no frame from inside PIL or PyYAML.
    assert err.__cause__ is None and (err.__context__ is None or err.__suppress_context__)
    files = [frame.filename for frame in traceback.extract_tb(err.__traceback__)]
    assert not any(("PIL" + os.sep) in f or ("yaml" + os.sep) in f for f in files), files


def write_pgm(path: Path, pixels: np.ndarray) -> Path:
    """Write an 8-bit binary PGM (top row first)."""
    pixels = np.asarray(pixels, dtype=np.uint8)
    path.write_bytes(b"P5\n# test\n%d %d\n255\n" % (pixels.shape[1], pixels.shape[0]) + pixels.tobytes())
    return path


def write_yaml(path: Path, text: str) -> Path:
    """Write a map YAML file."""
    path.write_text(text)
    return path


# 3 rows x 4 cols image, top row first: 0 = occupied, 254 = free, 205 = unknown (ROS map_saver values).
IMAGE = np.array([[0, 254, 254, 205],
                  [254, 0, 254, 254],
                  [254, 254, 254, 0]], dtype=np.uint8)
IMAGE_OCCUPIED = IMAGE == 0
IMAGE_UNKNOWN = IMAGE == 205


# ----------------------------------------------------------------------------------------------
# MapError cases
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["absent.yaml", "absent.pgm", "absent.png", "absent.txt"])
def test_missing_file_names_the_file(tmp_path, name):
    """A missing map file of any type is a MapError naming the path."""
    path = tmp_path / name
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), "not found")


def test_unknown_name_without_suffix_names_it():
    """A word that is neither a named map nor a file lists the named maps."""
    with pytest.raises(MapError) as excinfo:
        maps.load("papr")
    assert_map_error(excinfo, "papr", "not a named map", "paper")


def test_existing_file_of_unknown_type(tmp_path):
    """An existing file with an unsupported suffix is refused by suffix."""
    path = tmp_path / "map.csv"
    path.write_text("0,1\n")
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), "unknown map file type '.csv'")


@pytest.mark.parametrize("payload", [b"this is not an image", b"\x89PNG\r\n\x1a\n" + b"\x00" * 20,
                                     b"P5\n4 3\n255\n\x00\x01"])
def test_corrupt_image_bytes(tmp_path, payload):
    """Garbage, a truncated PNG and a short PGM are unreadable images, named."""
    suffix = ".pgm" if payload.startswith(b"P5") else ".png"
    path = tmp_path / ("broken" + suffix)
    path.write_bytes(payload)
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), "not a readable image")


def test_invalid_yaml(tmp_path):
    """A YAML syntax error is reported against the YAML file."""
    path = write_yaml(tmp_path / "map.yaml", "image: [map.pgm\nresolution: 0.05\n")
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), "not valid YAML")


def test_yaml_that_is_not_a_mapping(tmp_path):
    """A YAML list instead of a mapping names the keys a map YAML needs."""
    path = write_yaml(tmp_path / "map.yaml", "- image\n- resolution\n")
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), "must be a mapping", "image, resolution, origin")


@pytest.mark.parametrize("drop", ["image", "resolution", "origin"])
def test_yaml_missing_key(tmp_path, drop):
    """Each required key (image, resolution, origin) is named when absent."""
    write_pgm(tmp_path / "map.pgm", IMAGE)
    keys = {"image": "map.pgm", "resolution": "0.5", "origin": "[0.0, 0.0, 0.0]"}
    del keys[drop]
    path = write_yaml(tmp_path / "map.yaml", "".join(f"{k}: {v}\n" for k, v in keys.items()))
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), "lacks required key(s) " + drop)


def test_yaml_whose_image_is_missing(tmp_path):
    """A YAML naming an absent image names both the YAML and the image path."""
    path = write_yaml(tmp_path / "map.yaml", "image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), str(tmp_path / "gone.pgm"), "image file not found")


def test_yaml_whose_image_is_corrupt(tmp_path):
    """A YAML naming an unreadable image names both files."""
    (tmp_path / "map.pgm").write_bytes(b"garbage")
    path = write_yaml(tmp_path / "map.yaml", "image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), str(tmp_path / "map.pgm"), "not a readable image")


@pytest.mark.parametrize("line, problem", [
    ("origin: 5", "origin must be [x, y] or [x, y, yaw]"),
    ("origin: [a, b, 0]", "origin must be numbers"),
    ("origin: [0, 0, 0.5]", "rotated maps"),
    ("negate: 2", "negate must be 0 or 1"),
    ("occupied_thresh: 0.1", "thresholds must satisfy"),
    ("image: 7", "'image' must name an image file"),
])
def test_yaml_bad_values(tmp_path, line, problem):
    """Malformed origin, negate, thresholds or image values are refused with the reason."""
    write_pgm(tmp_path / "map.pgm", IMAGE)
    base = {"image": "map.pgm", "resolution": "0.5", "origin": "[0, 0, 0]"}
    key, value = line.split(": ", 1)
    base[key] = value
    path = write_yaml(tmp_path / "map.yaml", "".join(f"{k}: {v}\n" for k, v in base.items()))
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), problem)


def test_wrong_mode(tmp_path):
    """An unknown map mode is refused, as an argument and in the YAML."""
    image = write_pgm(tmp_path / "map.pgm", IMAGE)
    with pytest.raises(MapError) as excinfo:
        maps.load_image(image, mode="binary")
    assert_map_error(excinfo, str(image), "unknown map mode 'binary'")
    path = write_yaml(tmp_path / "map.yaml", "image: map.pgm\nresolution: 0.5\norigin: [0, 0, 0]\n"
                                              "mode: fancy\n")
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), "unknown map mode 'fancy'")


@pytest.mark.parametrize("resolution", [0, -0.05, float("nan"), float("inf")])
def test_non_positive_resolution(tmp_path, resolution):
    """Zero, negative, NaN and infinite resolutions are refused by every loader."""
    write_pgm(tmp_path / "map.pgm", IMAGE)
    path = write_yaml(tmp_path / "map.yaml", f"image: map.pgm\nresolution: {resolution}\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), "resolution must be a positive number")
    ascii_path = tmp_path / "map.txt"
    ascii_path.write_text("#.\n")
    with pytest.raises(MapError) as excinfo:
        maps.load_ascii(ascii_path, resolution=resolution)
    assert_map_error(excinfo, str(ascii_path), "resolution must be a positive number")
    with pytest.raises(MapError) as excinfo:
        maps.load_image(tmp_path / "map.pgm", resolution=resolution)
    assert_map_error(excinfo, str(tmp_path / "map.pgm"), "resolution must be a positive number")
    with pytest.raises(MapError) as excinfo:
        maps.from_array(np.zeros((2, 2)), resolution=resolution)
    assert_map_error(excinfo, "array", "resolution must be a positive number")


def test_bad_ascii_character(tmp_path):
    """An unexpected ASCII character is reported with its line and column."""
    path = tmp_path / "map.txt"
    path.write_text("#..#\n.x..\n")
    with pytest.raises(MapError) as excinfo:
        maps.load(path)
    assert_map_error(excinfo, str(path), "unexpected character 'x' at line 2, column 2")


def test_ascii_that_is_empty_or_binary(tmp_path):
    """An ASCII map with no rows, or with undecodable bytes, is refused."""
    empty = tmp_path / "empty.txt"
    empty.write_text("; only a comment\n\n")
    with pytest.raises(MapError) as excinfo:
        maps.load(empty)
    assert_map_error(excinfo, str(empty), "ASCII map is empty")
    binary = tmp_path / "binary.txt"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(MapError) as excinfo:
        maps.load(binary)
    assert_map_error(excinfo, str(binary), "not a text file")


def test_bad_arrays():
    """Arrays of the wrong rank or dtype, and a non-finite origin, are refused."""
    with pytest.raises(MapError) as excinfo:
        maps.from_array(np.zeros(5))
    assert_map_error(excinfo, "array", "2-D")
    with pytest.raises(MapError) as excinfo:
        maps.from_array(np.array([["a", "b"]]))
    assert_map_error(excinfo, "array", "numeric or bool")
    with pytest.raises(MapError) as excinfo:
        maps.from_grid(np.zeros((2, 2)), origin=(0.0, float("nan")))
    assert_map_error(excinfo, "origin must be two finite numbers")


@pytest.mark.parametrize("what, pose, problem", [
    ("start", (19.2, 10.0, 0.0), "is inside (or on the edge of) an obstacle"),  # in wall B
    ("start", (18.7, 10.0, 0.0), "is 0.300 m from an obstacle; it needs more than 0.5 m"),
    ("start", (18.5, 10.0, 0.0), "is 0.500 m from an obstacle"),  # exactly 0.5 is not enough
    ("start", (30.0, 5.0, 0.0), "is outside the map [0, 25] x [0, 25]"),
    ("start", (5.0, -0.1, 0.0), "is outside the map"),
    ("start", (15.0, 15.0, 7.0), "heading 7 rad is outside"),
    ("target", (11.0, 3.0, 0.0), "is inside (or on the edge of) an obstacle"),  # in block D
    ("target", (3.0, 9.8, 0.0), "is 0.200 m from an obstacle"),  # below block C
    ("target", (-1.0, 5.0, 0.0), "is outside the map"),
    ("target", (5.0, float("nan"), 0.0), "three finite numbers"),
])
def test_bad_start_or_target(what, pose, problem):
    """Poses inside, within 0.5 m of an obstacle, off the map or non-finite are refused."""
    with pytest.raises(MapError) as excinfo:
        jaxnav.make("paper", **{what: pose})
    assert_map_error(excinfo, "paper: ", what, problem)
    with pytest.raises(MapError) as excinfo:
        maps.check_pose(maps.paper_map(), pose, what, 0.5, source="paper")
    assert_map_error(excinfo, "paper: ", what, problem)


def test_bad_start_names_the_map_file(tmp_path):
    """A bad start or target on a map file names that file."""
    path = tmp_path / "room.txt"
    path.write_text(("#" * 10 + "." * 40 + "\n") * 50)  # 5 m x 5 m at 0.1 m; x in [0, 1) is a wall
    maps.check_pose(maps.load(path), (3.0, 2.5, 0.0), "start")  # valid
    with pytest.raises(MapError) as excinfo:
        jaxnav.make(str(path), start=(0.5, 2.5, 0.0), target=(3.0, 2.5, 0.0))
    assert_map_error(excinfo, str(path), "start (0.5, 2.5) is inside")
    with pytest.raises(MapError) as excinfo:
        jaxnav.make(str(path), start=(3.0, 2.5, 0.0), target=(1.2, 2.5, 0.0))
    assert_map_error(excinfo, str(path), "target (1.2, 2.5) is 0.200 m from an obstacle")


def test_valid_poses_pass():
    """The paper's poses, and one just over 0.5 m from a wall, are accepted."""
    paper = maps.paper_map()
    maps.check_pose(paper, START, "start")
    maps.check_pose(paper, TARGET, "target")
    maps.check_pose(paper, (18.49, 10.0, -6.28), "start")  # 0.51 m from wall B, heading inside (-2pi, 2pi)


def test_capacity_and_stack_errors():
    """Too small a box capacity, mismatched shapes and an empty stack are refused."""
    paper = maps.paper_map()
    with pytest.raises(MapError) as excinfo:
        paper.with_box_capacity(3)
    assert_map_error(excinfo, "box capacity 3 is smaller than the map's 4 boxes")
    with pytest.raises(MapError) as excinfo:
        maps.from_grid(np.eye(3, dtype=bool), box_capacity=2)
    assert_map_error(excinfo, "box capacity 2 is smaller than the map's 3 boxes")
    with pytest.raises(MapError) as excinfo:
        maps.stack([paper, maps.empty_map(10.0)])
    assert_map_error(excinfo, "share one grid shape", "(100, 100)", "(250, 250)")
    with pytest.raises(MapError) as excinfo:
        maps.stack([])
    assert_map_error(excinfo, "no maps to stack")


def test_named_map_errors():
    """Resolutions that cannot draw the paper or empty map exactly are refused."""
    with pytest.raises(MapError) as excinfo:
        maps.paper_map(0.2)  # 19.5 m / 0.2 m = 97.5 cells
    assert_map_error(excinfo, "paper: ", "resolution 0.2 m cannot draw the paper map exactly", "19.5")
    with pytest.raises(MapError) as excinfo:
        maps.paper_map(0.0)
    assert_map_error(excinfo, "paper: ", "resolution must be a positive number")
    with pytest.raises(MapError) as excinfo:
        maps.empty_map(10.05, 0.1)
    assert_map_error(excinfo, "empty: ", "map size 10.05 m is not on the 0.1 m grid")


@pytest.mark.parametrize("kwargs, problem", [
    ({"max_block_cells": 300}, "<= the smaller grid side (250)"),
    ({"min_block_cells": 0}, "1 <= min_block_cells (0)"),
    ({"min_block_cells": 9, "max_block_cells": 8}, "min_block_cells (9) <= max_block_cells (8)"),
    ({"num_blocks": -1}, "num_blocks must be an integer >= 0"),
    ({"num_blocks": 2.5}, "num_blocks must be an integer, got 2.5"),
    ({"resolution": -1.0}, "resolution must be a positive number"),
    ({"shape": (0, 5)}, "shape must be positive"),
])
def test_random_map_argument_errors(kwargs, problem):
    """random_map refuses block sizes, counts, resolutions and shapes that cannot work."""
    with pytest.raises(MapError) as excinfo:
        maps.random_map(jax.random.PRNGKey(0), **kwargs)
    assert_map_error(excinfo, "random_map: ", problem)


# ----------------------------------------------------------------------------------------------
# The real ROS map
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def turtlebot3():
    """The turtlebot3 world map as loaded by jaxnav, and its PGM pixels parsed by hand."""
    path = turtlebot3_yaml()
    return maps.load(path), read_pgm(path.with_name("map.pgm"))


def test_turtlebot3_loads_as_it_is(turtlebot3):
    """The ROS map loads with its shape, resolution, origin and extent."""
    occupancy_map, _ = turtlebot3
    assert occupancy_map.shape == (384, 384)
    assert float(occupancy_map.resolution) == pytest.approx(0.05, abs=1e-9)
    np.testing.assert_array_equal(np.asarray(occupancy_map.origin), [-10.0, -10.0])
    np.testing.assert_allclose(np.asarray(occupancy_map.extent), [19.2, 19.2], atol=1e-5)
    assert maps.load(str(turtlebot3_yaml())).shape == (384, 384)  # str path as well as Path


def test_turtlebot3_grid_matches_the_pgm(turtlebot3):
    """The grid is the PGM's black pixels, flipped to row 0 at the bottom."""
    occupancy_map, pixels = turtlebot3
    grid = np.asarray(occupancy_map.grid)
    assert set(np.unique(pixels)) == {0, 205, 254}  # occupied, unknown, free as map_saver writes them
    # Trinary with occupied_thresh 0.65: only black pixels are occupied; unknown (205) counts as free.
    np.testing.assert_array_equal(grid, (pixels == 0)[::-1])
    assert grid.sum() == 795


@pytest.mark.parametrize("image_row, col, value", [(132, 184, 0), (132, 185, 254), (132, 180, 205),
                                                   (200, 150, 0), (200, 250, 0), (192, 192, 254),
                                                   (0, 0, 205)])
def test_turtlebot3_known_pixels(turtlebot3, image_row, col, value):
    """Known pixels are occupied or free at the right grid cell and world point."""
    occupancy_map, pixels = turtlebot3
    assert pixels[image_row, col] == value
    grid_row = 383 - image_row  # images are top row first; the grid has row 0 at the bottom
    assert bool(occupancy_map.grid[grid_row, col]) == (value == 0)
    centre = (-10.0 + (col + 0.5) * 0.05, -10.0 + (grid_row + 0.5) * 0.05)
    assert bool(occupancy_map.is_occupied(jnp.asarray(centre))) == (value == 0)


def test_turtlebot3_pixel_world_position(turtlebot3):
    """The top-most occupied pixel sits at its world coordinates."""
    occupancy_map, _ = turtlebot3
    # Image (row 132, col 184) is the top-most occupied pixel: world x in [-0.8, -0.75), y in [2.55, 2.6).
    assert bool(occupancy_map.is_occupied(jnp.array([-0.78, 2.57])))
    assert not bool(occupancy_map.is_occupied(jnp.array([-0.78, 2.61])))


def test_turtlebot3_cover_reproduces_the_grid(turtlebot3):
    """The rectangle cover of the ROS map rasterises back to its grid."""
    occupancy_map, _ = turtlebot3
    assert_exact_cover(occupancy_map)
    assert 100 < len(real_boxes(occupancy_map)) <= occupancy_map.box_capacity


def test_turtlebot3_unknown_as_occupied(turtlebot3):
    """With unknown_as_occupied every non-free pixel is occupied."""
    _, pixels = turtlebot3
    occupancy_map = maps.load_map_server(turtlebot3_yaml(), unknown_as_occupied=True)
    np.testing.assert_array_equal(np.asarray(occupancy_map.grid), (pixels != 254)[::-1])


# ----------------------------------------------------------------------------------------------
# Loaders
# ----------------------------------------------------------------------------------------------


def test_ascii_loader(tmp_path):
    """ASCII: comments, CRLF, short rows, every occupied/free character, orientation, origin."""
    path = tmp_path / "room.map"
    path.write_bytes(b"; a comment line\r\n#..X\r\n.@_ \r\n10\r\n\r\n")  # CRLF, short last row
    occupancy_map = maps.load(path, resolution=0.5, origin=(1.0, -2.0))
    expected_top_first = np.array([[1, 0, 0, 1], [0, 1, 0, 0], [1, 0, 0, 0]], dtype=bool)
    np.testing.assert_array_equal(np.asarray(occupancy_map.grid), expected_top_first[::-1])
    assert float(occupancy_map.resolution) == 0.5
    np.testing.assert_array_equal(np.asarray(occupancy_map.origin), [1.0, -2.0])
    # Top-left character '#' is the cell [1, 1.5) x [-1, -0.5): the top row of a 3-row map from y = -2.
    assert bool(occupancy_map.is_occupied(jnp.array([1.25, -0.75])))
    assert not bool(occupancy_map.is_occupied(jnp.array([1.75, -0.75])))
    assert bool(occupancy_map.is_occupied(jnp.array([1.25, -1.75])))  # bottom row "10": '1' occupied
    assert not bool(occupancy_map.is_occupied(jnp.array([1.75, -1.75])))
    assert_exact_cover(occupancy_map)


@pytest.mark.parametrize("suffix", [".png", ".pgm"])
def test_image_loader_trinary(tmp_path, suffix):
    """PNG and PGM load with ROS trinary semantics, unknown optionally occupied."""
    path = tmp_path / ("map" + suffix)
    if suffix == ".pgm":
        write_pgm(path, IMAGE)
    else:
        Image.fromarray(IMAGE, mode="L").save(path)
    occupancy_map = maps.load(path, resolution=0.25, origin=(-1.0, 2.0))
    np.testing.assert_array_equal(np.asarray(occupancy_map.grid), IMAGE_OCCUPIED[::-1])
    assert float(occupancy_map.resolution) == 0.25
    unknown_occupied = maps.load_image(path, unknown_as_occupied=True)
    np.testing.assert_array_equal(np.asarray(unknown_occupied.grid), (IMAGE_OCCUPIED | IMAGE_UNKNOWN)[::-1])


def test_image_loader_negate_and_thresholds(tmp_path):
    """negate, occupied/free thresholds (and their exact edges) and raw mode."""
    pixels = np.array([[0, 60, 128, 200, 255]], dtype=np.uint8)
    path = write_pgm(tmp_path / "ramp.pgm", pixels)
    p = (255.0 - pixels[0]) / 255.0  # occupancy probability: 1, .76, .50, .22, 0

    def occupied(**kwargs):
        """Occupied cells of the one-row image, left to right."""
        return np.asarray(maps.load_image(path, **kwargs).grid)[0]

    np.testing.assert_array_equal(occupied(), p > 0.65)
    np.testing.assert_array_equal(occupied(occupied_thresh=0.4), p > 0.4)
    np.testing.assert_array_equal(occupied(negate=True), (1.0 - p) > 0.65)  # white is occupied
    # Unknown band [free_thresh, occupied_thresh]: 128 (p = .5) and 200 (p = .22) with the defaults.
    np.testing.assert_array_equal(occupied(unknown_as_occupied=True), p >= 0.196)
    np.testing.assert_array_equal(occupied(unknown_as_occupied=True, free_thresh=0.3), p >= 0.3)
    # Exactly at a threshold: occupied needs p > occupied_thresh, free needs p < free_thresh (ROS).
    edge = write_pgm(tmp_path / "edge.pgm", np.array([[102, 204]], dtype=np.uint8))  # p = .6 and .2 exactly

    def edge_occupied(**kwargs):
        """Occupied cells of the two-pixel threshold image."""
        return np.asarray(maps.load_image(edge, **kwargs).grid)[0]

    np.testing.assert_array_equal(edge_occupied(occupied_thresh=0.6), [False, False])
    np.testing.assert_array_equal(edge_occupied(occupied_thresh=0.59), [True, False])
    both = dict(occupied_thresh=0.6, unknown_as_occupied=True)
    np.testing.assert_array_equal(edge_occupied(free_thresh=0.2, **both), [True, True])  # unknown: [.2, .6]
    np.testing.assert_array_equal(edge_occupied(free_thresh=0.21, **both), [True, False])
    raw = write_pgm(tmp_path / "raw.pgm", np.array([[0, 50, 66, 100, 255]], dtype=np.uint8))
    np.testing.assert_array_equal(np.asarray(maps.load_image(raw, mode="raw").grid)[0],
                                  [False, False, True, True, False])  # percent > 65; 255 = unknown


def test_image_loader_colour_alpha_and_16_bit(tmp_path):
    """RGB averages channels, transparent is unknown, 16-bit and 1-bit scale."""
    rgb = np.zeros((2, 2, 3), dtype=np.uint8)
    rgb[0, 0] = (255, 255, 255)
    rgb[0, 1] = (250, 10, 10)  # mean 90: p = .647, not > .65
    rgb[1, 0] = (30, 30, 30)
    rgb[1, 1] = (200, 200, 255)
    Image.fromarray(rgb, mode="RGB").save(tmp_path / "rgb.png")
    np.testing.assert_array_equal(np.asarray(maps.load(tmp_path / "rgb.png").grid),
                                  np.array([[False, False], [True, False]])[::-1])
    rgba = np.zeros((1, 2, 4), dtype=np.uint8)
    rgba[0, 0] = (0, 0, 0, 255)
    rgba[0, 1] = (0, 0, 0, 0)  # transparent black: unknown, not occupied
    Image.fromarray(rgba, mode="RGBA").save(tmp_path / "rgba.png")
    np.testing.assert_array_equal(np.asarray(maps.load(tmp_path / "rgba.png").grid)[0], [True, False])
    np.testing.assert_array_equal(
        np.asarray(maps.load_image(tmp_path / "rgba.png", unknown_as_occupied=True).grid)[0], [True, True])
    wide = np.array([[0, 20000, 65535]], dtype=np.uint16)  # p = 1, .69, 0 at 16-bit full scale
    Image.fromarray(wide).save(tmp_path / "wide.png")
    np.testing.assert_array_equal(np.asarray(maps.load(tmp_path / "wide.png").grid)[0], [True, True, False])
    Image.fromarray(np.array([[False, True]])).save(tmp_path / "bits.png")  # mode "1": white is free
    np.testing.assert_array_equal(np.asarray(maps.load(tmp_path / "bits.png").grid)[0], [True, False])


def test_map_server_yaml(tmp_path):
    """A map_server YAML with a relative or absolute image, origin and negate."""
    (tmp_path / "img").mkdir()
    write_pgm(tmp_path / "img" / "map.pgm", IMAGE)
    path = write_yaml(tmp_path / "map.yml", "image: img/map.pgm\nresolution: 0.5\n"
                                             "origin: [-1.5, 2.0, 0.0]\nnegate: 0\n"
                                             "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    occupancy_map = maps.load(path)
    np.testing.assert_array_equal(np.asarray(occupancy_map.grid), IMAGE_OCCUPIED[::-1])
    np.testing.assert_array_equal(np.asarray(occupancy_map.origin), [-1.5, 2.0])
    assert float(occupancy_map.resolution) == 0.5
    # The top-left pixel is the cell [-1.5, -1) x [3, 3.5).
    assert bool(occupancy_map.is_occupied(jnp.array([-1.25, 3.25])))
    absolute = write_yaml(tmp_path / "abs.yaml", f"image: {tmp_path / 'img' / 'map.pgm'}\n"
                                                  "resolution: 0.5\norigin: [0, 0]\nnegate: 1\n")
    negated = (IMAGE / 255.0) > 0.65  # negate: p = v / 255, so light pixels (254 and 205) are occupied
    np.testing.assert_array_equal(np.asarray(maps.load(absolute).grid), negated[::-1])


def test_numpy_array_loader():
    """Arrays (numpy, lists, jax) with either row order; nonzero is occupied."""
    cells = np.array([[1, 0, 0], [0, 0, 2]])  # nonzero = occupied, top row first by default
    top_first = maps.from_array(cells, resolution=0.5)
    np.testing.assert_array_equal(np.asarray(top_first.grid), (cells != 0)[::-1])
    bottom_first = maps.from_array(cells, resolution=0.5, top_row_first=False)
    np.testing.assert_array_equal(np.asarray(bottom_first.grid), cells != 0)
    np.testing.assert_array_equal(np.asarray(maps.load(cells).grid), (cells != 0)[::-1])
    np.testing.assert_array_equal(np.asarray(maps.load(cells.tolist()).grid), (cells != 0)[::-1])
    np.testing.assert_array_equal(np.asarray(maps.load(jnp.asarray(cells)).grid), (cells != 0)[::-1])
    assert_exact_cover(top_first)


def test_named_maps_and_passthrough():
    """Named maps load by name; an OccupancyMap passes through load unchanged."""
    paper = maps.load("paper")
    assert maps.load(paper) is paper
    empty = maps.load("empty", size_m=5.0, resolution=0.5)
    assert empty.shape == (10, 10) and not np.asarray(empty.grid).any()
    assert len(real_boxes(empty)) == 0


# ----------------------------------------------------------------------------------------------
# The packaged paper map
# ----------------------------------------------------------------------------------------------


def spec_grid(resolution: float) -> np.ndarray:
    """The SPEC section 1 rectangles drawn independently: a cell is occupied when its centre is inside."""
    n = int(round(25.0 / resolution))
    centres = (np.arange(n) + 0.5) * resolution
    cx, cy = np.meshgrid(centres, centres)  # cy varies along rows: row 0 at the bottom
    grid = np.zeros((n, n), dtype=bool)
    for x0, y0, x1, y1 in SPEC_RECTANGLES:
        grid |= (cx > x0) & (cx < x1) & (cy > y0) & (cy < y1)
    return grid


@pytest.mark.parametrize("resolution", [0.1, 0.5, 0.05])
def test_paper_map_is_the_spec_rectangles(resolution):
    """The paper map is exactly the SPEC rectangles at several resolutions."""
    paper = maps.paper_map(resolution)
    assert paper.shape == (round(25 / resolution),) * 2
    np.testing.assert_array_equal(np.asarray(paper.grid), spec_grid(resolution))
    np.testing.assert_allclose(np.asarray(paper.extent), [25.0, 25.0], atol=1e-5)
    assert_exact_cover(paper)


def test_paper_map_boxes_are_the_four_obstacles():
    """The paper map's cover is the four SPEC obstacles themselves."""
    boxes = real_boxes(maps.paper_map())
    assert sorted(map(tuple, np.round(boxes, 4))) == sorted(SPEC_RECTANGLES)


def test_paper_start_and_target_clearance():
    """Start and target are more than 0.5 m from every occupied cell."""
    paper = maps.paper_map()
    grid = np.asarray(paper.grid)
    for pose in (START, TARGET):
        gap = cell_clearance(grid, 0.1, (0.0, 0.0), pose)
        assert gap > 0.5
        assert maps.clearance(paper, pose[:2]) == pytest.approx(gap, abs=1e-6)
    # The nearest obstacles: wall A 4 m ahead of the start; blocks C and D sqrt(26) m from the target.
    assert cell_clearance(grid, 0.1, (0.0, 0.0), START) == pytest.approx(4.0, abs=1e-9)
    assert cell_clearance(grid, 0.1, (0.0, 0.0), TARGET) == pytest.approx(math.hypot(5.0, 1.0), abs=1e-9)


def test_packaged_data_files_exist():
    """The packaged paper.yaml/paper.pgm exist and the image is the SPEC map."""
    assert (maps.DATA_DIR / "paper.yaml").is_file() and (maps.DATA_DIR / "paper.pgm").is_file()
    np.testing.assert_array_equal(read_pgm(maps.DATA_DIR / "paper.pgm") < 128, spec_grid(0.1)[::-1])


# ----------------------------------------------------------------------------------------------
# Covers, capacity, stacking, random maps
# ----------------------------------------------------------------------------------------------


def test_rectangle_cover_is_exact_on_random_grids():
    """The cover is exact and disjoint on random grids of any density."""
    rng = np.random.default_rng(0)
    for density in (0.05, 0.3, 0.7, 1.0):
        grid = rng.random((23, 17)) < density
        rects = maps.rectangle_cover(grid)
        counts = np.zeros(grid.shape, dtype=int)
        for c0, r0, c1, r1 in rects:
            counts[r0:r1, c0:c1] += 1
        np.testing.assert_array_equal(counts, grid.astype(int))  # exact and disjoint
    assert len(maps.rectangle_cover(np.ones((23, 17), bool))) == 1
    assert len(maps.rectangle_cover(np.zeros((3, 3), bool))) == 0


def test_rectangle_cover_prefers_the_shorter_orientation():
    """Row- or column-major, whichever needs fewer rectangles."""
    comb = np.zeros((9, 9), dtype=bool)
    comb[:, ::2] = True
    comb[0, :] = True  # a comb: 1 bar + 5 teeth either way round
    assert len(maps.rectangle_cover(comb)) <= 6
    assert len(maps.rectangle_cover(comb.T)) <= 6


def test_with_box_capacity():
    """Padding the box list keeps the boxes, the grid and the scan."""
    paper = maps.paper_map()
    assert paper.box_capacity == 4
    wide = paper.with_box_capacity(16)
    assert wide.box_capacity == 16
    np.testing.assert_array_equal(real_boxes(wide), real_boxes(paper))
    np.testing.assert_array_equal(np.asarray(wide.grid), np.asarray(paper.grid))
    pose = jnp.array([15.0, 15.0, 0.3])
    scan = jax.jit(jaxnav.lidar.scan)
    np.testing.assert_array_equal(np.asarray(scan(wide, pose)), np.asarray(scan(paper, pose)))
    assert wide.with_box_capacity(4).box_capacity == 4


def test_stack_pads_to_a_common_capacity():
    """stack pads box lists to the largest capacity and stacks every field."""
    small = maps.from_grid(spec_grid(0.5), 0.5)  # 4 boxes
    other = maps.from_grid(np.random.default_rng(1).random((50, 50)) < 0.05, 0.5, origin=(1.0, 2.0))
    assert other.box_capacity > small.box_capacity
    batch = maps.stack([small, other])
    assert batch.grid.shape == (2, 50, 50) and batch.boxes.shape == (2, other.box_capacity, 4)
    np.testing.assert_array_equal(np.asarray(batch.grid[0]), np.asarray(small.grid))
    np.testing.assert_array_equal(np.asarray(batch.grid[1]), np.asarray(other.grid))
    np.testing.assert_array_equal(real_boxes(jax.tree_util.tree_map(lambda x: np.asarray(x)[0], batch)),
                                  real_boxes(small))
    np.testing.assert_array_equal(np.asarray(batch.origin), [[0.0, 0.0], [1.0, 2.0]])
    assert batch.resolution.shape == (2,)


RANDOM_KW = dict(num_blocks=24, min_block_cells=10, max_block_cells=60)


@jax.jit
def _random_maps(keys):
    """Random maps for ``keys`` with start and target kept clear, and the same maps without."""
    kept = jax.vmap(lambda k: maps.random_map(k, keep_clear=(START[:2], TARGET[:2]), clear_radius=0.6,
                                              **RANDOM_KW))(keys)
    return kept, jax.vmap(lambda k: maps.random_map(k, keep_clear=(), **RANDOM_KW))(keys)


@pytest.fixture(scope="module")
def random_batch():
    """Eight random 25 m maps from one jit(vmap(random_map)) call, start and target kept clear."""
    return _random_maps(jax.random.split(jax.random.PRNGKey(7), 8))[0]


def test_random_map_jit_vmap_shapes_and_keys(random_batch):
    """jit(vmap(random_map)) gives one map per key, independent of batch slot."""
    assert random_batch.grid.shape == (8, 250, 250) and random_batch.boxes.shape == (8, 24, 4)
    grids = np.asarray(random_batch.grid)
    assert len({g.tobytes() for g in grids}) == 8  # different keys, different maps
    reversed_keys = jax.random.split(jax.random.PRNGKey(7), 8)[::-1]
    again = _random_maps(reversed_keys)[0]  # a map depends on its key only, not on its batch slot
    np.testing.assert_array_equal(np.asarray(again.grid)[::-1], grids)
    np.testing.assert_array_equal(np.asarray(again.boxes)[::-1], np.asarray(random_batch.boxes))


def test_random_map_boxes_cover_exactly_the_grid(random_batch):
    """A random map's boxes rasterise to exactly its grid."""
    for i in range(8):
        one = jax.tree_util.tree_map(lambda x: np.asarray(x)[i], random_batch)
        assert np.asarray(one.grid).any()
        assert_exact_cover(one, disjoint=False)  # blocks may overlap; their union is the grid


def test_random_map_keep_clear(random_batch):
    """keep_clear drops exactly the blocks near the start and target."""
    grids = np.asarray(random_batch.grid)
    dropped = 0
    for i in range(8):
        for point in (START, TARGET):
            assert cell_clearance(grids[i], 0.1, (0.0, 0.0), point) > 0.6
        dropped += int(np.sum(np.asarray(random_batch.boxes[i])[:, 0] >= 1e8))
    # The same keys without keep_clear do put blocks near the start or target (so the test can fail).
    free = _random_maps(jax.random.split(jax.random.PRNGKey(7), 8))[1]
    near = [min(cell_clearance(g, 0.1, (0.0, 0.0), p) for p in (START, TARGET))
            for g in np.asarray(free.grid)]
    assert dropped > 0 and min(near) <= 0.6
    kept_blocks = np.asarray(random_batch.boxes)[:, :, 0] < 1e8
    np.testing.assert_array_equal(np.asarray(random_batch.boxes)[kept_blocks],
                                  np.asarray(free.boxes)[kept_blocks])


def test_random_map_keeps_the_default_task_clear():
    """By default random_map keeps make's default start and target (Table 6) clear, so every random map
    is a valid task for jaxnav.make; with keep_clear=() the same keys put blocks next to them (the test
    can fail), and jaxnav.make refuses some of those maps."""
    assert maps.TABLE6_POINTS == ((15.0, 15.0), (5.0, 5.0))
    refused = 0
    for seed in range(8):
        key = jax.random.PRNGKey(seed)
        env, params = jaxnav.make(maps.random_map(key))
        for point in (START, TARGET):
            assert cell_clearance(np.asarray(params.map.grid), 0.1, (0.0, 0.0), point) > 0.6
        try:
            jaxnav.make(maps.random_map(key, keep_clear=()))
        except MapError:
            refused += 1
    assert refused > 0
    # Explicit points replace the default: only they are kept clear.
    one = maps.random_map(jax.random.PRNGKey(0), keep_clear=((20.0, 20.0),))
    assert cell_clearance(np.asarray(one.grid), 0.1, (0.0, 0.0), (20.0, 20.0)) > 0.6
    np.testing.assert_array_equal(np.asarray(maps.random_map(jax.random.PRNGKey(0), keep_clear=()).boxes),
                                  np.asarray(maps.random_map(jax.random.PRNGKey(0), keep_clear=[]).boxes))


def test_random_map_edges_match_from_grid():
    """Random-map box edges are from_grid's float32 grid lines, with an origin."""
    one = jax.jit(lambda k: maps.random_map(k, shape=(40, 30), resolution=0.1, origin=(-1.3, 2.7),
                                            num_blocks=5, min_block_cells=2, max_block_cells=9))(
        jax.random.PRNGKey(3))
    x_lines = (-1.3 + np.arange(31) * 0.1).astype(np.float32)
    y_lines = (2.7 + np.arange(41) * 0.1).astype(np.float32)
    boxes = np.asarray(one.boxes)
    assert np.isin(boxes[:, [0, 2]], x_lines).all() and np.isin(boxes[:, [1, 3]], y_lines).all()
    assert_exact_cover(one, disjoint=False)


def test_path_distance_field_by_hand():
    """On an open 5 x 5 grid of 1 m cells the field is the 8-connected (octile) distance to the goal cell;
    a wall makes the path around it longer; the lookup is the field at cell centres, bilinear between."""
    from jaxnav.env import EnvParams

    open_map = maps.from_grid(np.zeros((5, 5), bool), 1.0)
    field = maps.path_distance_field(open_map, (0.5, 0.5), clearance=0.0)
    rows, cols = np.mgrid[0:5, 0:5]
    octile = np.maximum(rows, cols) + (math.sqrt(2) - 1) * np.minimum(rows, cols)
    np.testing.assert_allclose(field, octile, rtol=1e-6)
    look = lambda f, m, xy: float(maps.path_distance_at(jnp.asarray(f), m, jnp.asarray(xy, jnp.float32)))  # noqa: E731
    assert look(field, open_map, (2.5, 0.5)) == pytest.approx(2.0)
    assert look(field, open_map, (3.0, 0.5)) == pytest.approx(2.5)  # halfway between the centres 2 and 3
    walled = np.zeros((5, 5), bool)
    walled[2, 0:4] = True  # a wall across row 2, open at the right-hand end
    wall_map = maps.from_grid(walled, 1.0)
    around = maps.path_distance_field(wall_map, (0.5, 0.5), clearance=0.1)
    # From the top-left cell straight down is 4 m; around the wall's open end (row 2, column 4) it is
    # 2 diagonal + 2 straight steps there and as many back: 2 (2 sqrt 2 + 2).
    assert around[4, 0] == pytest.approx(2 * (2 * math.sqrt(2) + 2), rel=1e-6)
    assert around[2, 0] == pytest.approx(10 * 1.0 + around[1, 0], rel=1e-6)  # leaving a wall cell costs 10x
    assert np.all(np.isfinite(around)) and around[0, 0] == 0.0
    assert EnvParams(map=wall_map).path_distance.shape == (0, 0)
