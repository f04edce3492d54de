"""Occupancy maps as pytrees: loaders, the paper's map, and a jittable random-map generator.

A map is a binary occupancy grid (SPEC section 1) stored with row 0 at the *bottom* (y up), so the cell
holding world point (x, y) is ``grid[floor((y - oy) / res), floor((x - ox) / res)]``. Next to the grid
the map carries the same occupied set as a list of half-open axis-aligned boxes (a greedy rectangle
cover of the occupied cells); the lidar casts against the boxes, which is exact and needs no march over
cells.
Both are arrays, so a map is data: maps of one shape (grid shape and box capacity) never recompile.
"""

from __future__ import annotations

import inspect
import math
import os
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.errors import JaxnavError, did_you_mean, key_problem
from jaxnav.errors import flag as _flag
from jaxnav.errors import integer as _integer

DATA_DIR = Path(__file__).parent / "data"

# Padding boxes are degenerate (zero area, far away) so the slab test never reports a hit on them.
PAD_BOX = np.array([1e9, 1e9, 1e9, 1e9], dtype=np.float32)


class MapError(JaxnavError, ValueError):
    """A map file or map configuration that cannot be used, with the file and the problem named."""

    def __init__(self, problem: str, source: str | os.PathLike | None = None):
        self.source = None if source is None else str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}" if self.source else problem)


@struct.dataclass
class OccupancyMap:
    """A binary occupancy grid with its box cover; every field is a traced array. ``load``, ``from_grid`` and
    ``random_map`` build one; ``check_map`` checks one built by hand."""

    grid: jax.Array
    """(H, W) bool, True where occupied; row 0 at the bottom."""
    boxes: jax.Array
    """(B, 4) float32 world-frame [x0, y0, x1, y1] covering exactly the occupied cells (the lidar's slab test
    reads these), padded with far-away empty boxes to a shared capacity."""
    resolution: jax.Array
    """() float32 metres per cell."""
    origin: jax.Array
    """(2,) float32 world coordinates of the lower-left corner of cell (0, 0)."""

    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape (rows, cols)."""
        return tuple(self.grid.shape[-2:])

    @property
    def extent(self) -> jax.Array:
        """World size (width, height) in metres."""
        rows, cols = self.grid.shape[-2:]
        return self.resolution * jnp.array([cols, rows], dtype=jnp.float32)

    @property
    def box_capacity(self) -> int:
        """Number of box slots (real boxes plus padding); part of the map's static shape."""
        return int(self.boxes.shape[-2])

    def with_box_capacity(self, capacity: int) -> "OccupancyMap":
        """Pad the box list to ``capacity`` slots so several maps share one compiled shape."""
        boxes = np.asarray(self.boxes)
        if boxes.ndim != 2:
            raise MapError("with_box_capacity works on a single map, not a stacked batch of maps")
        real = boxes[boxes[:, 0] < boxes[:, 2]]
        capacity = _integer("capacity", capacity, low=0, error=MapError)
        if capacity < len(real):
            raise MapError(f"box capacity {capacity} is smaller than the map's {len(real)} boxes")
        return self.replace(boxes=jnp.asarray(_pad_boxes(real, capacity)))

    def is_occupied(self, xy: jax.Array) -> jax.Array:
        """Whether world point(s) ``xy`` (..., 2) lie in an occupied cell; outside the map is free."""
        idx = jnp.floor((xy - self.origin) / self.resolution).astype(jnp.int32)
        rows, cols = self.grid.shape[-2:]
        inside = (idx[..., 0] >= 0) & (idx[..., 0] < cols) & (idx[..., 1] >= 0) & (idx[..., 1] < rows)
        ix = jnp.clip(idx[..., 0], 0, cols - 1)
        iy = jnp.clip(idx[..., 1], 0, rows - 1)
        return inside & self.grid[iy, ix]


# ----------------------------------------------------------------------------------------------
# Construction from a grid
# ----------------------------------------------------------------------------------------------


def _next_capacity(n: int) -> int:
    """Default box capacity: the next power of two (at least 4), so similar maps share a shape."""
    return max(4, 1 << max(0, math.ceil(math.log2(max(n, 1)))))


def _pad_boxes(boxes: np.ndarray, capacity: int) -> np.ndarray:
    """Boxes followed by degenerate padding boxes, ``capacity`` rows in all."""
    out = np.tile(PAD_BOX, (capacity, 1))
    out[: len(boxes)] = boxes
    return out


def _runs(mask: np.ndarray) -> np.ndarray:
    """(start, stop) column ranges of the runs of True in a 1-D bool array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[False], mask, [False]]).astype(np.int8)))
    return edges.reshape(-1, 2)


def _row_major_cover(grid: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Greedy disjoint cover: each run of uncovered cells in a row, grown upward while it stays full."""
    rows = grid.shape[0]
    used = np.zeros_like(grid)
    rects = []
    for r in range(rows):
        # Runs are computed once per row: rectangles started in this row only cover their own run.
        for c0, c1 in _runs(grid[r] & ~used[r]):
            r1 = r + 1
            while r1 < rows and grid[r1, c0:c1].all() and not used[r1, c0:c1].any():
                r1 += 1
            used[r:r1, c0:c1] = True
            rects.append((int(c0), r, int(c1), r1))
    return rects


def rectangle_cover(grid: np.ndarray) -> np.ndarray:
    """Cover of the occupied cells by disjoint rectangles, in cell units.

    Greedy: in row-major order, each maximal run of uncovered occupied cells becomes a rectangle grown
    upward while the rows stay fully occupied; the same is done column-major (on the transpose) and the
    cover with fewer rectangles is kept. Returns an (N, 4) int array of [col0, row0, col1, row1)
    half-open cell ranges whose union is exactly the occupied set.
    """
    grid = np.asarray(grid, dtype=bool)
    by_rows = _row_major_cover(grid)
    by_cols = [(r0, c0, r1, c1) for c0, r0, c1, r1 in _row_major_cover(np.ascontiguousarray(grid.T))]
    rects = by_cols if len(by_cols) < len(by_rows) else by_rows
    return np.asarray(rects, dtype=np.int64).reshape(-1, 4)


# Above this many boxes a map warns of its cost (a 1 % noise map of 10,000 x 10,000 cells ran at ~9 env
# steps/s on a 2-core CPU).
MANY_BOXES = 100_000


def _check_cells(cells: np.ndarray, source) -> None:
    """MapError unless the cells are bool or real numbers, all finite (NaN is not 'occupied')."""
    if not (cells.dtype == bool or np.issubdtype(cells.dtype, np.integer) or np.issubdtype(cells.dtype, np.floating)):
        raise MapError(f"occupancy cells must be numeric or bool (integer or real), got dtype {cells.dtype}", source)
    if np.issubdtype(cells.dtype, np.floating) and not np.all(np.isfinite(cells)):
        bad = int(np.size(cells) - np.isfinite(cells).sum())
        raise MapError(f"occupancy cells must be finite, got {bad} NaN or infinite value(s)", source)


def _as_cells(cells, what: str, source) -> np.ndarray:
    """``cells`` as a numpy array, or MapError when it is not one (a ragged nested list, say)."""
    try:
        return np.asarray(cells)
    except (TypeError, ValueError):
        raise MapError(f"{what} must be a rectangular 2-D array, got a {type(cells).__name__} that is not one",
                       source) from None


def _check_resolution(resolution, source) -> float:
    """``resolution`` as a float, or MapError unless it is a finite positive number."""
    try:
        value = float(resolution)
    except (TypeError, ValueError):
        raise MapError(f"resolution must be a positive number of metres per cell, got {resolution!r}",
                       source) from None
    if not math.isfinite(value) or value <= 0:
        raise MapError(f"resolution must be a positive number of metres per cell, got {resolution!r}",
                       source)
    return value


def finite_numbers(value, size: int, rule: str, source: str | None = None) -> np.ndarray:
    """``value`` as a flat (size,) float64 array, or MapError "<rule>, got <value>" unless it is ``size`` finite
    real numbers (a non-finite one is named by the converted values, anything else by its repr)."""
    refusal = f"{rule}, got {value!r}"
    if value is None or isinstance(value, (str, bytes, bool, dict)):
        raise MapError(refusal, source)
    try:
        values = np.asarray(value)
    except (TypeError, ValueError):
        raise MapError(refusal, source) from None
    if values.dtype.kind not in "iuf" or values.size != size:
        raise MapError(refusal, source)
    values = values.astype(np.float64).reshape(-1)
    if not np.all(np.isfinite(values)):
        raise MapError(f"{rule}, got {values.tolist()}", source)
    return values


def _check_origin(origin, source) -> np.ndarray:
    """``origin`` as a (2,) float64 array, or MapError unless it is two finite numbers (x, y)."""
    return finite_numbers(origin, 2, "origin must be two finite numbers (x, y)", source)


def from_grid(grid, resolution: float = 0.1, origin=(0.0, 0.0), box_capacity: int | None = None,
              source: str | None = None) -> OccupancyMap:
    """Build a map from a bool grid with row 0 at the bottom (world-aligned, y up)."""
    grid = _as_cells(grid, "occupancy grid", source)
    if grid.ndim != 2 or grid.size == 0:
        raise MapError(f"occupancy grid must be a non-empty 2-D array, got shape {grid.shape}", source)
    _check_cells(grid, source)
    resolution = _check_resolution(resolution, source)
    origin = _check_origin(origin, source)
    if box_capacity is not None:
        box_capacity = _integer("box_capacity", box_capacity, low=0, error=lambda m: MapError(m, source))
    grid = grid.astype(bool)
    rects = rectangle_cover(grid)
    boxes = np.empty((len(rects), 4), dtype=np.float32)
    # World edges are computed as origin + index * resolution, the same formula the cell lookup
    # inverts, so a box edge and the grid line it came from agree to the last bit.
    boxes[:, 0] = origin[0] + rects[:, 0] * resolution
    boxes[:, 1] = origin[1] + rects[:, 1] * resolution
    boxes[:, 2] = origin[0] + rects[:, 2] * resolution
    boxes[:, 3] = origin[1] + rects[:, 3] * resolution
    if len(rects) > MANY_BOXES:
        warnings.warn(f"{source or 'map'}: its occupied cells need {len(rects):,} boxes; every lidar scan tests each "
                      f"beam against every box, so each env step costs ~{len(rects) // MANY_BOXES}x that of a "
                      f"{MANY_BOXES:,}-box map (a coarser resolution or a cleaned map is faster)", stacklevel=2)
    capacity = _next_capacity(len(rects)) if box_capacity is None else box_capacity
    if capacity < len(rects):
        raise MapError(f"box capacity {capacity} is smaller than the map's {len(rects)} boxes", source)
    return OccupancyMap(
        grid=jnp.asarray(grid),
        boxes=jnp.asarray(_pad_boxes(boxes, capacity)),
        resolution=jnp.asarray(resolution, dtype=jnp.float32),
        origin=jnp.asarray(origin, dtype=jnp.float32),
    )


def from_array(cells, resolution: float = 0.1, origin=(0.0, 0.0), top_row_first: bool = True,
               box_capacity: int | None = None) -> OccupancyMap:
    """Build a map from a numpy array (nonzero = occupied); by default row 0 is the top, as in images."""
    cells = _as_cells(cells, "occupancy array", "array")
    if cells.ndim != 2 or cells.size == 0:
        raise MapError(f"occupancy array must be 2-D and non-empty, got shape {cells.shape}", "array")
    _check_cells(cells, "array")
    grid = cells != 0
    if _flag("top_row_first", top_row_first, error=lambda m: MapError(m, "array")):
        grid = grid[::-1]
    return from_grid(grid, resolution, origin, box_capacity, source="array")


# ----------------------------------------------------------------------------------------------
# File loaders
# ----------------------------------------------------------------------------------------------

ASCII_OCCUPIED = set("#X1@")
ASCII_FREE = set(".0 _")


def load_ascii(path, resolution: float = 0.1, origin=(0.0, 0.0)) -> OccupancyMap:
    """Load an ASCII grid: one line per row, top row first; '#', 'X', '1', '@' occupied; '.', '0', ' ', '_' free."""
    path = Path(path)
    resolution = _check_resolution(resolution, path)
    text = _read_text(path)
    lines = [ln.rstrip("\r\n") for ln in text.splitlines()]
    lines = [ln for ln in lines if not ln.startswith(";")]  # ';' starts a comment line
    while lines and not lines[-1].strip():
        lines.pop()
    while lines and not lines[0].strip():
        lines.pop(0)
    if not lines:
        raise MapError("ASCII map is empty (no rows of '#' and '.')", path)
    width = max(len(ln) for ln in lines)
    cells = np.zeros((len(lines), width), dtype=bool)  # short lines are padded with free cells
    for r, ln in enumerate(lines):
        for c, ch in enumerate(ln):
            if ch in ASCII_OCCUPIED:
                cells[r, c] = True
            elif ch not in ASCII_FREE:
                raise MapError(f"unexpected character {ch!r} at line {r + 1}, column {c + 1} (occupied: "
                               f"{' '.join(sorted(ASCII_OCCUPIED))}; free: . 0 _ and space; "
                               f"lines starting with ';' are comments)", path)
    return from_grid(cells[::-1], resolution, origin, source=str(path))


MAP_MODES = ("trinary", "scale", "raw")


def _check_pixel_params(negate, occupied_thresh, free_thresh, mode, source) -> tuple[bool, float, float]:
    """Validate map_server pixel-classification parameters; returns (negate, occupied_thresh, free_thresh)."""
    if mode not in MAP_MODES:
        raise MapError(f"unknown map mode {mode!r} (expected 'trinary', 'scale' or 'raw')", source)
    try:
        negate_int = int(negate)
        occupied_thresh, free_thresh = float(occupied_thresh), float(free_thresh)
    except (TypeError, ValueError):
        raise MapError(f"negate must be 0 or 1 and the thresholds numbers, got negate={negate!r}, "
                       f"occupied_thresh={occupied_thresh!r}, free_thresh={free_thresh!r}", source) from None
    if negate_int not in (0, 1) or isinstance(negate, float) and negate != negate_int:
        raise MapError(f"negate must be 0 or 1, got {negate!r}", source)
    if not (0.0 <= free_thresh <= occupied_thresh <= 1.0):
        raise MapError(f"thresholds must satisfy 0 <= free_thresh ({free_thresh}) <= "
                       f"occupied_thresh ({occupied_thresh}) <= 1", source)
    return bool(negate_int), occupied_thresh, free_thresh


def load_image(path, resolution: float = 0.1, origin=(0.0, 0.0), negate: bool = False,
               occupied_thresh: float = 0.65, free_thresh: float = 0.196, mode: str = "trinary",
               unknown_as_occupied: bool = False) -> OccupancyMap:
    """Load a PNG/PGM image with ROS map_server semantics (dark = occupied unless ``negate``).

    The image's top row is the map's top (largest y); ``origin`` is the world position of the
    lower-left corner of the bottom-left pixel. Unknown pixels are free unless ``unknown_as_occupied``.
    """
    path = Path(path)
    resolution = _check_resolution(resolution, path)
    _flag("unknown_as_occupied", unknown_as_occupied, error=lambda m: MapError(m, path))
    negate, occupied_thresh, free_thresh = _check_pixel_params(negate, occupied_thresh, free_thresh, mode,
                                                               path)
    pixels = _read_image(path)
    grid = _classify_pixels(pixels, negate, occupied_thresh, free_thresh, mode, unknown_as_occupied, path)
    return from_grid(grid[::-1], resolution, origin, source=str(path))


_MAP_YAML_KEYS = "image, resolution, origin (and optionally negate, occupied_thresh, free_thresh, mode)"


def load_map_server(path, unknown_as_occupied: bool = False) -> OccupancyMap:
    """Load a ROS ``map_server`` map: a YAML file naming an image, resolution, origin, negate, thresholds."""
    import yaml

    path = Path(path)
    _flag("unknown_as_occupied", unknown_as_occupied, error=lambda m: MapError(m, path))
    text = _read_text(path)
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise MapError(f"not valid YAML ({' '.join(str(err).split())})", path) from None
    if not isinstance(meta, dict):
        raise MapError(f"map YAML must be a mapping with keys {_MAP_YAML_KEYS}, got a "
                       f"{type(meta).__name__}", path)
    missing = [k for k in ("image", "resolution", "origin") if k not in meta]
    if missing:
        raise MapError(f"map YAML lacks required key(s) {', '.join(missing)}; a map_server YAML has "
                       f"{_MAP_YAML_KEYS}", path)
    image = meta["image"]
    if not isinstance(image, str) or not image.strip():
        raise MapError(f"'image' must name an image file, got {image!r}", path)
    resolution = _check_resolution(meta["resolution"], path)
    origin = meta["origin"]
    if not isinstance(origin, (list, tuple)) or len(origin) not in (2, 3):
        raise MapError(f"origin must be [x, y] or [x, y, yaw], got {origin!r}", path)
    try:
        origin = [float(v) for v in origin]
    except (TypeError, ValueError):
        raise MapError(f"origin must be numbers [x, y, yaw], got {meta['origin']!r}", path) from None
    if not all(math.isfinite(v) for v in origin):
        raise MapError(f"origin must be finite, got {origin}", path)
    if len(origin) == 3 and abs(origin[2]) > 1e-9:
        raise MapError(f"rotated maps (origin yaw {origin[2]}) are not supported", path)
    mode = meta.get("mode", "trinary")
    negate, occupied_thresh, free_thresh = _check_pixel_params(
        meta.get("negate", 0), meta.get("occupied_thresh", 0.65), meta.get("free_thresh", 0.196), mode,
        path)
    image_path = Path(image).expanduser()
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    pixels = _read_image(image_path, named_by=path)
    grid = _classify_pixels(pixels, negate, occupied_thresh, free_thresh, mode, unknown_as_occupied, path)
    return from_grid(grid[::-1], resolution, origin[:2], source=str(path))


def _read_text(path: Path) -> str:
    """The text of a map file, or MapError naming the file and why it cannot be read."""
    if not path.exists():
        raise MapError("file not found", path)
    if path.is_dir():
        raise MapError("is a directory, not a map file", path)
    try:
        return path.read_text()
    except UnicodeDecodeError:
        raise MapError("not a text file (cannot decode it as UTF-8)", path) from None
    except OSError as err:
        raise MapError(f"cannot read ({err.strerror or err})", path) from None


def _read_image(path: Path, named_by: Path | None = None) -> np.ndarray:
    """Grey levels 0..255 (float, NaN where transparent) of an image, or MapError naming the file."""
    from PIL import Image, UnidentifiedImageError

    # An image named by a map YAML is reported against the YAML, with the image's path in the message.
    source = path if named_by is None else named_by
    what = "" if named_by is None else f"image {str(path)!r} named in the YAML: "
    if not path.exists():
        raise MapError(f"{what}image file not found", source)
    if path.is_dir():
        raise MapError(f"{what}is a directory, not an image", source)
    try:
        with Image.open(path) as img:
            img.load()
            if img.mode in ("RGBA", "LA", "PA") or "transparency" in img.info:
                rgba = np.asarray(img.convert("RGBA"), dtype=np.float64)
                gray = rgba[..., :3].mean(axis=-1)  # map_server averages the colour channels
                # Fully transparent pixels are unknown; mark them with NaN.
                return np.where(rgba[..., 3] == 0, np.nan, gray)
            if img.mode in ("I", "I;16", "I;16B", "I;16L"):
                # 16-bit images (PIL scales a PGM's maxval to 65535): full scale is 65535.
                return np.asarray(img, dtype=np.float64) * (255.0 / 65535.0)
            if img.mode == "1":
                return np.asarray(img, dtype=np.float64) * 255.0
            if img.mode in ("L", "F"):
                return np.asarray(img, dtype=np.float64)
            return np.asarray(img.convert("RGB"), dtype=np.float64).mean(axis=-1)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, Image.DecompressionBombError) as err:
        reason = " ".join(str(err).split()) or type(err).__name__
        raise MapError(f"{what}not a readable image ({reason})", source) from None


def _classify_pixels(pixels, negate, occupied_thresh, free_thresh, mode, unknown_as_occupied, source):
    """ROS map_server classification of grey levels into an occupied mask (image orientation)."""
    if mode not in MAP_MODES:
        raise MapError(f"unknown map mode {mode!r} (expected 'trinary', 'scale' or 'raw')", source)
    if pixels.ndim != 2 or pixels.size == 0:
        raise MapError(f"image must be 2-D and non-empty, got shape {pixels.shape}", source)
    transparent = np.isnan(pixels)
    if mode == "raw":
        # Raw: the pixel value is the occupancy in percent (0..100); above 100 (e.g. 255) is unknown.
        value = 255.0 - pixels if negate else pixels
        unknown = transparent | (value > 100)
        occupied = ~unknown & (value > occupied_thresh * 100.0)
    else:
        # Trinary / scale: p = (255 - v) / 255 (v / 255 when negated) is the occupancy probability;
        # occupied when p > occupied_thresh, free when p < free_thresh, unknown in between.
        p = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
        occupied = ~transparent & (p > occupied_thresh)
        unknown = transparent | ((p >= free_thresh) & ~occupied)
    return occupied | (unknown & bool(unknown_as_occupied))


# ----------------------------------------------------------------------------------------------
# Named maps and dispatch
# ----------------------------------------------------------------------------------------------

PAPER_SIZE_M = 25.0
TABLE6_START = (15.0, 15.0, math.pi / 2)  # Table 6: initial pose x, y, theta (jaxnav.make's default start)
TABLE6_TARGET = (5.0, 5.0, 3 * math.pi / 2)  # Table 6: target pose (jaxnav.make's default target)

# SPEC section 1: our reconstruction of the paper's Figure 7, in metres [x0, y0, x1, y1].
PAPER_OBSTACLES = (
    (10.0, 19.0, 20.0, 19.5),  # wall A, 4 m ahead of the initial heading
    (19.0, 5.0, 19.5, 14.0),  # wall B, right of the start
    (2.0, 10.0, 4.0, 12.0),  # block C
    (10.0, 2.0, 12.0, 4.0),  # block D
)


def _finite(value, what: str, source) -> float:
    """``value`` as a float, or MapError naming ``what`` unless it is one finite number."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or value is None:
        raise MapError(f"{what} must be a finite number of metres, got {value!r}", source)
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise MapError(f"{what} must be a finite number of metres, got {value!r}", source) from None
    if not math.isfinite(number):
        raise MapError(f"{what} must be a finite number of metres, got {value!r}", source)
    return number


def _grid_index(value_m: float, resolution: float, what: str, source) -> int:
    """``value_m / resolution`` as an int, or MapError unless it is a whole number of cells."""
    cells = value_m / resolution
    index = int(round(cells))
    if abs(cells - index) > 1e-6 * max(1.0, abs(cells)):
        raise MapError(f"{what} {value_m:g} m is not on the {resolution:g} m grid (not a whole number "
                       f"of cells); pick a resolution that divides it", source)
    return index


def rasterize_rectangles(rects_m, size_m: float, resolution: float) -> np.ndarray:
    """Rasterise metre rectangles [x0, y0, x1, y1] into a square bool grid (row 0 at the bottom).

    Every edge must lie on a grid line and inside [0, size_m], so the grid is exactly the rectangles.
    """
    resolution = _check_resolution(resolution, "rectangles")
    size = _finite(size_m, "map size", "rectangles")
    n = _grid_index(size, resolution, "map size", "rectangles")
    if n <= 0:
        raise MapError(f"map size must be positive, got {size_m}", "rectangles")
    grid = np.zeros((n, n), dtype=bool)
    for rect in rects_m:
        try:
            x0, y0, x1, y1 = (_finite(v, "rectangle edge", "rectangles") for v in rect)
        except MapError:
            raise
        except (TypeError, ValueError):  # not an iterable of four values
            raise MapError(f"a rectangle is four numbers [x0, y0, x1, y1], got {rect!r}", "rectangles") from None
        c0, c1 = (_grid_index(v, resolution, "rectangle edge", "rectangles") for v in (x0, x1))
        r0, r1 = (_grid_index(v, resolution, "rectangle edge", "rectangles") for v in (y0, y1))
        if not (0 <= c0 <= c1 <= n and 0 <= r0 <= r1 <= n):
            raise MapError(f"rectangle {tuple(rect)} is not an ordered [x0, y0, x1, y1] inside "
                           f"[0, {size_m:g}] x [0, {size_m:g}]", "rectangles")
        grid[r0:r1, c0:c1] = True
    return grid


def paper_map(resolution: float = 0.1) -> OccupancyMap:
    """The default 25 m x 25 m map (SPEC section 1), loaded from the package's data file at 0.1 m."""
    resolution = _check_resolution(resolution, "paper")
    if abs(resolution - 0.1) < 1e-12:
        return load_map_server(DATA_DIR / "paper.yaml")
    try:
        grid = rasterize_rectangles(PAPER_OBSTACLES, PAPER_SIZE_M, resolution)
    except MapError as err:
        raise MapError(f"resolution {resolution:g} m cannot draw the paper map exactly: {err.problem}",
                       "paper") from None
    return from_grid(grid, resolution, source="paper")


def empty_map(size_m: float = 25.0, resolution: float = 0.1) -> OccupancyMap:
    """An obstacle-free square map of side ``size_m`` metres."""
    resolution = _check_resolution(resolution, "empty")
    try:
        size = float(size_m)
    except (TypeError, ValueError):
        raise MapError(f"map size must be a positive number of metres, got {size_m!r}", "empty") from None
    if not math.isfinite(size) or size <= 0:
        raise MapError(f"map size must be a positive number of metres, got {size_m!r}", "empty")
    n = _grid_index(size, resolution, "map size", "empty")
    return from_grid(np.zeros((max(n, 1), max(n, 1)), dtype=bool), resolution, source="empty")


NAMED_MAPS = {"paper": paper_map, "empty": empty_map}
IMAGE_SUFFIXES = (".png", ".pgm", ".ppm", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff")
ASCII_SUFFIXES = (".txt", ".map", ".ascii")


def check_map(occupancy_map: OccupancyMap, source: str | None = None) -> OccupancyMap:
    """``occupancy_map`` if its fields have the shapes and types of a map (or of a stacked batch of maps),
    else MapError naming the field: a bool (..., H, W) grid, (..., B, 4) float boxes, a positive finite
    resolution and a finite (..., 2) origin; every box finite. Host-side (``load`` and ``jaxnav.make`` call it)."""
    if not isinstance(occupancy_map, OccupancyMap):
        raise MapError(f"expected an OccupancyMap, got {type(occupancy_map).__name__}", source)
    fields = {}
    for name in ("grid", "boxes", "resolution", "origin"):
        value = getattr(occupancy_map, name)
        if isinstance(value, jax.core.Tracer):  # a traced map is checked where it was built, not here
            return occupancy_map
        try:
            fields[name] = np.asarray(value)
        except (TypeError, ValueError):
            raise MapError(f"OccupancyMap.{name} must be an array, got {type(value).__name__}", source) from None
    grid, boxes, resolution, origin = (fields[k] for k in ("grid", "boxes", "resolution", "origin"))
    if grid.dtype != bool or grid.ndim < 2 or grid.size == 0:
        raise MapError(f"OccupancyMap.grid must be a non-empty bool array (rows, cols), got {grid.dtype} of "
                       f"shape {grid.shape} (from_grid builds a map from any occupancy array)", source)
    batch = grid.shape[:-2]
    if boxes.dtype.kind != "f" or boxes.shape[:-2] != batch or boxes.ndim != grid.ndim or boxes.shape[-1] != 4:
        raise MapError(f"OccupancyMap.boxes must be float [x0, y0, x1, y1] rows of shape {batch + ('B', 4)}, "
                       f"got {boxes.dtype} of shape {boxes.shape}", source)
    if not np.all(np.isfinite(boxes)):  # a NaN box is never hit: the lidar would see through an obstacle
        raise MapError("OccupancyMap.boxes must be finite numbers (padding slots are far away, not NaN), got "
                       f"{int(np.sum(~np.isfinite(boxes)))} non-finite values", source)
    positive = np.all(np.isfinite(resolution) & (resolution > 0)) if resolution.dtype.kind == "f" else False
    if resolution.shape != batch or not positive:
        raise MapError(f"OccupancyMap.resolution must be a positive finite float of shape {batch}, got "
                       f"{resolution.tolist()}", source)
    if origin.dtype.kind != "f" or origin.shape != batch + (2,) or not np.all(np.isfinite(origin)):
        raise MapError(f"OccupancyMap.origin must be finite floats (x, y) of shape {batch + (2,)}, got "
                       f"{origin.tolist()}", source)
    return occupancy_map


def _check_options(loader, kwargs, source) -> None:
    """MapError naming the options ``loader`` does not take (instead of Python's TypeError)."""
    accepted = [name for name in inspect.signature(loader).parameters if name not in ("path", "source")]
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise MapError(f"unknown map option(s) {', '.join(map(repr, unknown))}{did_you_mean(unknown[0], accepted)} "
                       f"({loader.__name__} takes {', '.join(accepted) or 'no options'})", source)


def load(source, **kwargs) -> OccupancyMap:
    """Load a map by name ('paper', 'empty'), file path (.yaml, .png/.pgm/..., .txt/.map) or array."""
    if isinstance(source, OccupancyMap):
        if kwargs:
            raise MapError(f"options {sorted(kwargs)} do not apply to an already built OccupancyMap")
        return check_map(source)
    if not isinstance(source, (str, os.PathLike)):
        if hasattr(source, "__array__") or isinstance(source, (list, tuple)):
            _check_options(from_array, kwargs, "array")
            return from_array(_as_cells(source, "occupancy array", "array"), **kwargs)
        raise MapError(f"a map is a name, a file path, an array or an OccupancyMap, got "
                       f"{type(source).__name__}")
    name = os.fspath(source)
    if isinstance(name, bytes):
        raise MapError(f"a map file path must be text, got bytes {name!r}")
    if isinstance(source, str) and name in NAMED_MAPS:
        _check_options(NAMED_MAPS[name], kwargs, name)
        return NAMED_MAPS[name](**kwargs)
    path = Path(name).expanduser()
    suffix = path.suffix.lower()
    loader = ({".yaml": load_map_server, ".yml": load_map_server} | dict.fromkeys(IMAGE_SUFFIXES, load_image)
              | dict.fromkeys(ASCII_SUFFIXES, load_ascii)).get(suffix)
    if loader is not None:
        _check_options(loader, kwargs, name)
        return loader(path, **kwargs)
    if not path.exists():
        raise MapError(f"no such map file, and not a named map ({', '.join(NAMED_MAPS)})", name)
    raise MapError(f"unknown map file type {suffix!r} (expected .yaml/.yml, an image "
                   f"({', '.join(IMAGE_SUFFIXES)}) or an ASCII grid ({', '.join(ASCII_SUFFIXES)}))", name)


# ----------------------------------------------------------------------------------------------
# Validation of poses against a map (host side, numpy)
# ----------------------------------------------------------------------------------------------


def box_distances(boxes, xy, xp=jnp):
    """Euclidean distance (m) from point(s) ``xy`` (..., 2) to each box [x0, y0, x1, y1]: shape (..., B).

    0 inside a box; padding boxes (``PAD_BOX``) are ~1e9 m away. ``xp`` is ``jax.numpy`` (jittable) or
    ``numpy`` (float64 on the host).
    """
    boxes = xp.asarray(boxes)
    x, y = xp.asarray(xy)[..., 0, None], xp.asarray(xy)[..., 1, None]
    dx = xp.maximum(xp.maximum(boxes[:, 0] - x, x - boxes[:, 2]), 0.0)
    dy = xp.maximum(xp.maximum(boxes[:, 1] - y, y - boxes[:, 3]), 0.0)
    return xp.sqrt(dx * dx + dy * dy)


def box_distance(boxes, xy, xp=jnp):
    """Distance (m) from point(s) ``xy`` (..., 2) to the nearest box (see ``box_distances``)."""
    return box_distances(boxes, xy, xp).min(axis=-1)


def clearance(occupancy_map: OccupancyMap, xy) -> float:
    """Euclidean distance (m) from a point to the nearest occupied cell (0 inside one)."""
    boxes = np.asarray(occupancy_map.boxes, dtype=np.float64)
    boxes = boxes[boxes[:, 0] < boxes[:, 2]]
    if len(boxes) == 0:
        return math.inf
    return float(box_distance(boxes, np.asarray(xy, np.float64)[:2], xp=np))


_NEIGHBOURS = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]


def path_distance_field(occupancy_map: OccupancyMap, goal, clearance: float = 0.5,
                        blocked_cost: float = 10.0) -> np.ndarray:
    """Not in the paper (docs/SPEC.md section 9): per cell, the length (m) of the shortest 8-connected path
    from the cell's centre to the cell holding ``goal`` (x, y). A step into a cell whose centre lies within
    ``clearance`` of an obstacle costs ``blocked_cost`` times its length, so the field is finite everywhere
    and rises steeply into obstacles. (H, W) float32 in the grid's layout (row 0 at the bottom)."""
    grid = np.asarray(occupancy_map.grid, bool)
    rows, cols = grid.shape
    res = float(occupancy_map.resolution)
    origin = np.asarray(occupancy_map.origin, np.float64)
    xs = origin[0] + (np.arange(cols) + 0.5) * res
    ys = origin[1] + (np.arange(rows) + 0.5) * res
    centres = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    boxes = np.asarray(occupancy_map.boxes, np.float64)
    boxes = boxes[boxes[:, 0] < boxes[:, 2]]
    near = np.zeros(len(centres), bool)
    for lo in range(0, len(centres) if len(boxes) else 0, 8192):  # chunks keep (points x boxes) small
        near[lo:lo + 8192] = box_distance(boxes, centres[lo:lo + 8192], xp=np) < clearance
    weight = np.where(near.reshape(rows, cols), blocked_cost, 1.0)
    gc = int(np.clip((goal[0] - origin[0]) // res, 0, cols - 1))
    gr = int(np.clip((goal[1] - origin[1]) // res, 0, rows - 1))
    dist = np.full((rows + 2, cols + 2), np.inf)  # a border of inf so shifted views stay in bounds
    dist[gr + 1, gc + 1] = 0.0
    inner = dist[1:-1, 1:-1]
    while True:  # Bellman relaxation, all cells at once, until no distance shrinks
        best = inner.copy()
        for dr, dc in _NEIGHBOURS:
            step = res * math.hypot(dr, dc) * weight
            np.minimum(best, dist[1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc] + step, out=best)
        if np.array_equal(best, inner):
            return inner.astype(np.float32)
        inner[...] = best


def path_distance_at(field: jax.Array, occupancy_map: OccupancyMap, xy: jax.Array) -> jax.Array:
    """``path_distance_field`` at a point, bilinear between cell centres (clamped at the map's edge);
    jittable."""
    rows, cols = field.shape[-2:]
    u = (xy[0] - occupancy_map.origin[0]) / occupancy_map.resolution - 0.5
    v = (xy[1] - occupancy_map.origin[1]) / occupancy_map.resolution - 0.5
    u = jnp.clip(u, 0.0, cols - 1.0)
    v = jnp.clip(v, 0.0, rows - 1.0)
    c0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, max(cols - 2, 0))
    r0 = jnp.clip(jnp.floor(v).astype(jnp.int32), 0, max(rows - 2, 0))
    c1, r1 = jnp.minimum(c0 + 1, cols - 1), jnp.minimum(r0 + 1, rows - 1)
    fu, fv = u - c0, v - r0
    top = field[r1, c0] * (1 - fu) + field[r1, c1] * fu
    bottom = field[r0, c0] * (1 - fu) + field[r0, c1] * fu
    return bottom * (1 - fv) + top * fv


def check_pose(occupancy_map: OccupancyMap, pose, what: str, min_clearance: float = 0.5,
               source: str | None = None, theta_limit: float | None = 2 * math.pi) -> None:
    """Raise MapError unless ``pose`` is finite, inside the map and farther than ``min_clearance`` from obstacles.

    With ``theta_limit`` (default 2 pi, SPEC section 5) the heading must also lie in
    (-theta_limit, theta_limit), or the episode would end on its first step.
    """
    pose = finite_numbers(pose, 3, f"{what} pose must be three finite numbers (x, y, theta)", source)
    if np.ndim(occupancy_map.grid) != 2:
        raise MapError(f"cannot check the {what} pose against a stacked batch of maps; check each map")
    origin = np.asarray(occupancy_map.origin, dtype=np.float64)
    extent = np.asarray(occupancy_map.extent, dtype=np.float64)
    x, y, theta = pose
    if not (origin[0] <= x <= origin[0] + extent[0] and origin[1] <= y <= origin[1] + extent[1]):
        raise MapError(f"{what} ({x:g}, {y:g}) is outside the map "
                       f"[{origin[0]:g}, {origin[0] + extent[0]:g}] x [{origin[1]:g}, {origin[1] + extent[1]:g}]",
                       source)
    if theta_limit is not None and not -theta_limit < theta < theta_limit:
        raise MapError(f"{what} heading {theta:g} rad is outside (-{theta_limit:g}, {theta_limit:g}); the "
                       f"episode would end at once (theta is not wrapped)", source)
    gap = clearance(occupancy_map, pose[:2])
    if gap == 0.0:
        raise MapError(f"{what} ({x:g}, {y:g}) is inside (or on the edge of) an obstacle", source)
    if gap <= min_clearance:
        raise MapError(f"{what} ({x:g}, {y:g}) is {gap:.3f} m from an obstacle; "
                       f"it needs more than {min_clearance:g} m", source)


# ----------------------------------------------------------------------------------------------
# Jittable random maps
# ----------------------------------------------------------------------------------------------


_CLEAR_MARGIN = 1e-4  # metres, see random_map


# What random_map keeps clear unless told otherwise: the positions of jaxnav.make's default start and target.
TABLE6_POINTS = (TABLE6_START[:2], TABLE6_TARGET[:2])


def _random_map_error(problem: str) -> MapError:
    return MapError(problem, "random_map")


def random_map(key, shape=(250, 250), resolution: float = 0.1, num_blocks: int = 8,
               min_block_cells: int = 5, max_block_cells: int = 30, keep_clear=None, clear_radius: float = 0.6,
               origin=(0.0, 0.0)) -> OccupancyMap:
    """Random map of ``num_blocks`` axis-aligned blocks; jittable and vmappable over ``key``.

    Blocks whose box comes within ``clear_radius`` metres of any point in ``keep_clear`` are dropped, so
    those points keep a clearance of more than ``clear_radius``. By default (``keep_clear=None``) these are
    the positions of ``jaxnav.make``'s default start and target (Table 6), so on a map that holds them
    (the default 25 m) ``jaxnav.make(random_map(key))`` is a valid task; ``keep_clear=()`` keeps nothing
    clear. The box list is the blocks themselves: overlaps are fine, since the first hit on a union of
    boxes is the first hit on one of them. Everything but ``key`` is static (Python numbers). Box edges are
    the same float32 numbers ``from_grid`` would give.
    """
    problem = key_problem(key)
    if problem:
        raise _random_map_error(problem)
    if isinstance(shape, (str, bytes)) or not hasattr(shape, "__len__") or len(shape) != 2:
        raise _random_map_error(f"shape must be (rows, cols), got {shape!r}")
    rows, cols = (_integer("shape", v, error=_random_map_error) for v in shape)
    if rows < 1 or cols < 1:
        raise _random_map_error(f"shape must be positive (rows, cols), got {shape!r}")
    resolution = _check_resolution(resolution, "random_map")
    num_blocks = _integer("num_blocks", num_blocks, low=0, error=_random_map_error)
    lo_cells = _integer("min_block_cells", min_block_cells, error=_random_map_error)
    hi_cells = _integer("max_block_cells", max_block_cells, error=_random_map_error)
    if not 1 <= lo_cells <= hi_cells <= min(rows, cols):
        raise _random_map_error(f"block sizes need 1 <= min_block_cells ({lo_cells}) <= max_block_cells "
                                f"({hi_cells}) <= the smaller grid side ({min(rows, cols)})")
    radius = _finite(clear_radius, "clear_radius", "random_map")
    if radius < 0:
        raise _random_map_error(f"clear_radius must be a finite number >= 0, got {clear_radius!r}")
    origin = _check_origin(origin, "random_map")
    points = _keep_clear_points(TABLE6_POINTS if keep_clear is None else keep_clear)

    k_size, k_pos = jax.random.split(key)
    sizes = jax.random.randint(k_size, (num_blocks, 2), lo_cells, hi_cells + 1)
    upper = jnp.array([cols, rows]) - sizes
    corner = jnp.floor(jax.random.uniform(k_pos, (num_blocks, 2)) * (upper + 1)).astype(jnp.int32)
    lo, hi = corner, corner + sizes
    # Grid-line coordinates as from_grid computes them (origin + index * resolution in float64, rounded
    # once to float32), looked up by index, so both constructions give bit-identical boxes.
    x_lines = jnp.asarray((origin[0] + np.arange(cols + 1) * resolution).astype(np.float32))
    y_lines = jnp.asarray((origin[1] + np.arange(rows + 1) * resolution).astype(np.float32))
    boxes = jnp.stack([x_lines[lo[:, 0]], y_lines[lo[:, 1]], x_lines[hi[:, 0]], y_lines[hi[:, 1]]], axis=-1)
    keep = jnp.ones((num_blocks,), dtype=bool)
    for px, py, *_ in points:
        # float32 box edges are off by up to ~1e-6 m: demand a 1e-4 m margin, so a block exactly
        # clear_radius away (closer in exact arithmetic than "more than clear_radius") is dropped.
        keep &= box_distances(boxes, jnp.asarray([px, py], jnp.float32)) > radius + _CLEAR_MARGIN
    boxes = jnp.where(keep[:, None], boxes, jnp.asarray(PAD_BOX))
    cy = jnp.arange(rows)[None, :, None]
    cx = jnp.arange(cols)[None, None, :]
    inside = ((cx >= lo[:, 0, None, None]) & (cx < hi[:, 0, None, None]) & (cy >= lo[:, 1, None, None])
              & (cy < hi[:, 1, None, None]) & keep[:, None, None])
    grid = inside.any(axis=0)
    return OccupancyMap(grid=grid, boxes=boxes, resolution=jnp.asarray(resolution, jnp.float32),
                        origin=jnp.asarray(origin, jnp.float32))


def _keep_clear_points(keep_clear) -> list[tuple[float, float]]:
    """The (x, y) of each point of ``keep_clear`` (points or poses), or MapError naming keep_clear."""
    refusal = f"keep_clear must be a sequence of (x, y) points of finite numbers, got {keep_clear!r}"
    if isinstance(keep_clear, (str, bytes)):
        raise _random_map_error(refusal)
    try:
        points = [np.asarray(point) for point in keep_clear]
    except (TypeError, ValueError):
        raise _random_map_error(refusal) from None
    for p in points:
        if p.ndim != 1 or len(p) < 2 or p.dtype.kind not in "iuf" or not np.all(np.isfinite(p[:2])):
            raise _random_map_error(refusal)
    return [(float(p[0]), float(p[1])) for p in points]


def stack(maps) -> OccupancyMap:
    """Stack maps of one grid shape into a batched map (leading axis), padding box lists to a common capacity."""
    maps = list(maps)
    if not maps:
        raise MapError("no maps to stack")
    if any(not isinstance(m, OccupancyMap) for m in maps):
        raise MapError(f"stack takes OccupancyMaps, got {sorted({type(m).__name__ for m in maps})}")
    if any(np.ndim(m.grid) != 2 for m in maps):
        raise MapError("stack takes single maps, not already stacked batches")
    shapes = {m.shape for m in maps}
    if len(shapes) != 1:
        raise MapError(f"maps to stack must share one grid shape, got {sorted(shapes)}")
    capacity = max(m.box_capacity for m in maps)
    maps = [m if m.box_capacity == capacity else m.with_box_capacity(capacity) for m in maps]
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *maps)
