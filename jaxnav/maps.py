"""Occupancy maps as pytrees: loaders, the paper's map, and a jittable random-map generator.

A map is a binary occupancy grid (SPEC section 1) stored with row 0 at the *bottom* (y up), so the cell
holding world point (x, y) is ``grid[floor((y - oy) / res), floor((x - ox) / res)]``. Next to the grid
the map carries the same occupied set as a list of axis-aligned boxes (a greedy rectangle cover of the
occupied cells); the lidar casts against the boxes, which is exact and needs no march over cells.
Both are arrays, so a map is data: maps of one shape (grid shape and box capacity) never recompile.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

DATA_DIR = Path(__file__).parent / "data"

# Padding boxes are degenerate (zero area, far away) so the slab test never reports a hit on them.
PAD_BOX = np.array([1e9, 1e9, 1e9, 1e9], dtype=np.float32)


class MapError(ValueError):
    """A map file or map configuration that cannot be used, with the file and the problem named."""

    def __init__(self, problem: str, source: str | os.PathLike | None = None):
        self.source = None if source is None else str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}" if self.source else problem)


@struct.dataclass
class OccupancyMap:
    """A binary occupancy grid with its box cover; every field is a traced array."""

    grid: jax.Array  # (H, W) bool, row 0 at the bottom
    boxes: jax.Array  # (B, 4) float32 world-frame [x0, y0, x1, y1] covering exactly the occupied cells
    resolution: jax.Array  # () float32, metres per cell
    origin: jax.Array  # (2,) float32, world coordinates of the lower-left corner of cell (0, 0)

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
        n = int(np.sum(boxes[:, 0] < boxes[:, 2]))
        if capacity < n:
            raise MapError(f"box capacity {capacity} is smaller than the map's {n} boxes")
        real = boxes[boxes[:, 0] < boxes[:, 2]]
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
    return max(4, 1 << max(0, math.ceil(math.log2(max(n, 1)))))


def _pad_boxes(boxes: np.ndarray, capacity: int) -> np.ndarray:
    out = np.tile(PAD_BOX, (capacity, 1))
    out[: len(boxes)] = boxes
    return out


def rectangle_cover(grid: np.ndarray) -> np.ndarray:
    """Greedy cover of the occupied cells by disjoint maximal-width rectangles, in cell units.

    Returns an (N, 4) int array of [col0, row0, col1, row1) half-open cell ranges whose union is
    exactly the occupied set.
    """
    grid = np.asarray(grid, dtype=bool)
    rows, cols = grid.shape
    used = np.zeros_like(grid)
    rects = []
    for r in range(rows):
        c = 0
        row_free = ~grid[r] | used[r]
        while c < cols:
            if row_free[c]:
                c += 1
                continue
            c1 = c
            while c1 < cols and grid[r, c1] and not used[r, c1]:
                c1 += 1
            r1 = r + 1
            while r1 < rows and grid[r1, c:c1].all() and not used[r1, c:c1].any():
                r1 += 1
            used[r:r1, c:c1] = True
            rects.append((c, r, c1, r1))
            c = c1
    return np.asarray(rects, dtype=np.int64).reshape(-1, 4)


def from_grid(grid, resolution: float = 0.1, origin=(0.0, 0.0), box_capacity: int | None = None,
              source: str | None = None) -> OccupancyMap:
    """Build a map from a bool grid with row 0 at the bottom (world-aligned, y up)."""
    grid = np.asarray(grid)
    if grid.ndim != 2 or grid.size == 0:
        raise MapError(f"occupancy grid must be a non-empty 2-D array, got shape {grid.shape}", source)
    if not np.isfinite(resolution) or resolution <= 0:
        raise MapError(f"resolution must be a positive number of metres per cell, got {resolution}",
                       source)
    origin = np.asarray(origin, dtype=np.float64).reshape(-1)
    if origin.shape != (2,) or not np.all(np.isfinite(origin)):
        raise MapError(f"origin must be two finite numbers (x, y), got {origin.tolist()}", source)
    grid = grid.astype(bool)
    rects = rectangle_cover(grid)
    boxes = np.empty((len(rects), 4), dtype=np.float32)
    # World edges are computed as origin + index * resolution, the same formula the cell lookup
    # inverts, so a box edge and the grid line it came from agree to the last bit.
    boxes[:, 0] = origin[0] + rects[:, 0] * resolution
    boxes[:, 1] = origin[1] + rects[:, 1] * resolution
    boxes[:, 2] = origin[0] + rects[:, 2] * resolution
    boxes[:, 3] = origin[1] + rects[:, 3] * resolution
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
    cells = np.asarray(cells)
    if cells.ndim != 2 or cells.size == 0:
        raise MapError(f"occupancy array must be 2-D and non-empty, got shape {cells.shape}", "array")
    if not np.issubdtype(cells.dtype, np.number) and cells.dtype != bool:
        raise MapError(f"occupancy array must be numeric or bool, got dtype {cells.dtype}", "array")
    grid = cells != 0
    if top_row_first:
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
    text = _read_text(path)
    lines = [ln.rstrip("\r\n") for ln in text.splitlines()]
    lines = [ln for ln in lines if not ln.startswith(";")]  # ';' starts a comment line
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise MapError("ASCII map is empty", path)
    width = max(len(ln) for ln in lines)
    cells = np.zeros((len(lines), width), dtype=bool)
    for r, ln in enumerate(lines):
        for c, ch in enumerate(ln):
            if ch in ASCII_OCCUPIED:
                cells[r, c] = True
            elif ch not in ASCII_FREE:
                raise MapError(f"unexpected character {ch!r} at line {r + 1}, column {c + 1} "
                               f"(use '#' for occupied, '.' for free)", path)
    return from_grid(cells[::-1], resolution, origin, source=str(path))


def load_image(path, resolution: float = 0.1, origin=(0.0, 0.0), negate: bool = False,
               occupied_thresh: float = 0.65, free_thresh: float = 0.196, mode: str = "trinary",
               unknown_as_occupied: bool = False) -> OccupancyMap:
    """Load a PNG/PGM image with ROS map_server semantics (dark = occupied unless ``negate``)."""
    path = Path(path)
    pixels = _read_image(path)
    grid = _classify_pixels(pixels, negate, occupied_thresh, free_thresh, mode, unknown_as_occupied,
                            path)
    return from_grid(grid[::-1], resolution, origin, source=str(path))


def load_map_server(path, unknown_as_occupied: bool = False) -> OccupancyMap:
    """Load a ROS ``map_server`` map: a YAML file naming an image, resolution, origin, negate, thresholds."""
    import yaml

    path = Path(path)
    text = _read_text(path)
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise MapError(f"not valid YAML ({str(err).splitlines()[0]})", path) from None
    if not isinstance(meta, dict):
        raise MapError("map YAML must be a mapping with keys image, resolution, origin", path)
    missing = [k for k in ("image", "resolution", "origin") if k not in meta]
    if missing:
        raise MapError(f"map YAML lacks required key(s): {', '.join(missing)}", path)
    try:
        resolution = float(meta["resolution"])
        origin = [float(v) for v in meta["origin"]]
        negate = bool(int(meta.get("negate", 0)))
        occupied_thresh = float(meta.get("occupied_thresh", 0.65))
        free_thresh = float(meta.get("free_thresh", 0.196))
    except (TypeError, ValueError) as err:
        raise MapError(f"bad value in map YAML ({err})", path) from None
    mode = str(meta.get("mode", "trinary"))
    if len(origin) not in (2, 3):
        raise MapError(f"origin must be [x, y] or [x, y, yaw], got {origin}", path)
    if len(origin) == 3 and abs(origin[2]) > 1e-9:
        raise MapError(f"rotated maps (origin yaw {origin[2]}) are not supported", path)
    if not (0.0 <= free_thresh <= occupied_thresh <= 1.0):
        raise MapError(f"thresholds must satisfy 0 <= free_thresh ({free_thresh}) <= "
                       f"occupied_thresh ({occupied_thresh}) <= 1", path)
    if not math.isfinite(resolution) or resolution <= 0:
        raise MapError(f"resolution must be a positive number of metres per cell, got {resolution}",
                       path)
    image_path = Path(str(meta["image"]))
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    pixels = _read_image(image_path)
    grid = _classify_pixels(pixels, negate, occupied_thresh, free_thresh, mode, unknown_as_occupied,
                            path)
    return from_grid(grid[::-1], resolution, origin[:2], source=str(path))


def _read_text(path: Path) -> str:
    if not path.exists():
        raise MapError("file not found", path)
    if path.is_dir():
        raise MapError("is a directory, not a map file", path)
    try:
        return path.read_text()
    except UnicodeDecodeError:
        raise MapError("not a text file", path) from None
    except OSError as err:
        raise MapError(f"cannot read ({err.strerror})", path) from None


def _read_image(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not path.exists():
        raise MapError("image file not found", path)
    try:
        with Image.open(path) as img:
            img.load()
            if img.mode in ("RGBA", "LA", "PA") or "transparency" in img.info:
                img = img.convert("RGBA")
                rgba = np.asarray(img, dtype=np.float64)
                gray = rgba[..., :3].mean(axis=-1)
                # map_server treats transparent pixels as unknown; mark them with NaN.
                return np.where(rgba[..., 3] == 0, np.nan, gray)
            if img.mode not in ("L", "1", "I", "I;16", "F"):
                img = img.convert("RGB")
                return np.asarray(img, dtype=np.float64).mean(axis=-1)
            arr = np.asarray(img, dtype=np.float64)
            if img.mode in ("I", "I;16"):
                arr = arr * (255.0 / max(arr.max(), 1.0))
            if img.mode == "1":
                arr = arr * 255.0
            return arr
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as err:
        raise MapError(f"not a readable image ({type(err).__name__}: {err})", path) from None


def _classify_pixels(pixels, negate, occupied_thresh, free_thresh, mode, unknown_as_occupied, source):
    if mode not in ("trinary", "scale", "raw"):
        raise MapError(f"unknown map mode {mode!r} (expected 'trinary', 'scale' or 'raw')", source)
    if pixels.ndim != 2 or pixels.size == 0:
        raise MapError(f"image must be 2-D and non-empty, got shape {pixels.shape}", source)
    if mode == "raw":
        occupied = pixels >= 50  # raw mode: values are occupancy percentages, 0..100
        unknown = np.isnan(pixels) | (pixels > 100)
    else:
        p = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
        occupied = p > occupied_thresh
        unknown = np.isnan(pixels) | ((p >= free_thresh) & ~occupied)
    occupied = np.where(np.isnan(pixels), False, occupied)
    return occupied | (unknown & unknown_as_occupied)


# ----------------------------------------------------------------------------------------------
# Named maps and dispatch
# ----------------------------------------------------------------------------------------------

PAPER_SIZE_M = 25.0

# SPEC section 1: our reconstruction of the paper's Figure 7, in metres [x0, y0, x1, y1].
PAPER_OBSTACLES = (
    (10.0, 19.0, 20.0, 19.5),  # wall A, 4 m ahead of the initial heading
    (19.0, 5.0, 19.5, 14.0),  # wall B, right of the start
    (2.0, 10.0, 4.0, 12.0),  # block C
    (10.0, 2.0, 12.0, 4.0),  # block D
)


def rasterize_rectangles(rects_m, size_m: float, resolution: float) -> np.ndarray:
    """Rasterise metre rectangles into a square bool grid (row 0 at the bottom)."""
    n = int(round(size_m / resolution))
    grid = np.zeros((n, n), dtype=bool)
    for x0, y0, x1, y1 in rects_m:
        c0, c1 = int(round(x0 / resolution)), int(round(x1 / resolution))
        r0, r1 = int(round(y0 / resolution)), int(round(y1 / resolution))
        grid[r0:r1, c0:c1] = True
    return grid


def paper_map(resolution: float = 0.1) -> OccupancyMap:
    """The default 25 m x 25 m map (SPEC section 1), loaded from the package's data file at 0.1 m."""
    if abs(resolution - 0.1) < 1e-12:
        return load_map_server(DATA_DIR / "paper.yaml")
    if resolution <= 0:
        raise MapError(f"resolution must be positive, got {resolution}", "paper")
    cells = PAPER_SIZE_M / resolution
    if abs(cells - round(cells)) > 1e-6:
        raise MapError(f"resolution {resolution} does not divide the 25 m map into whole cells", "paper")
    return from_grid(rasterize_rectangles(PAPER_OBSTACLES, PAPER_SIZE_M, resolution), resolution,
                     source="paper")


def empty_map(size_m: float = 25.0, resolution: float = 0.1) -> OccupancyMap:
    """An obstacle-free square map."""
    n = int(round(size_m / resolution))
    return from_grid(np.zeros((n, n), dtype=bool), resolution, source="empty")


NAMED_MAPS = {"paper": paper_map, "empty": empty_map}


def load(source, **kwargs) -> OccupancyMap:
    """Load a map by name ('paper', 'empty'), file path (.yaml, .png/.pgm/..., .txt/.map) or array."""
    if isinstance(source, OccupancyMap):
        return source
    if isinstance(source, np.ndarray):
        return from_array(source, **kwargs)
    name = str(source)
    if name in NAMED_MAPS:
        return NAMED_MAPS[name](**kwargs)
    path = Path(name)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return load_map_server(path, **kwargs)
    if suffix in (".png", ".pgm", ".ppm", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff"):
        return load_image(path, **kwargs)
    if suffix in (".txt", ".map", ".ascii"):
        return load_ascii(path, **kwargs)
    if not path.exists():
        raise MapError(f"no such map file, and not a named map ({', '.join(NAMED_MAPS)})", name)
    raise MapError(f"unknown map file type {suffix!r} (expected .yaml, an image, or .txt)", name)


# ----------------------------------------------------------------------------------------------
# Validation of poses against a map (host side, numpy)
# ----------------------------------------------------------------------------------------------


def clearance(occupancy_map: OccupancyMap, xy) -> float:
    """Euclidean distance (m) from a point to the nearest occupied cell (0 inside one)."""
    boxes = np.asarray(occupancy_map.boxes, dtype=np.float64)
    boxes = boxes[boxes[:, 0] < boxes[:, 2]]
    if len(boxes) == 0:
        return math.inf
    x, y = float(xy[0]), float(xy[1])
    dx = np.maximum(np.maximum(boxes[:, 0] - x, x - boxes[:, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 1] - y, y - boxes[:, 3]), 0.0)
    return float(np.sqrt(dx * dx + dy * dy).min())


def check_pose(occupancy_map: OccupancyMap, pose, what: str, min_clearance: float = 0.5,
               source: str | None = None) -> None:
    """Raise MapError unless ``pose`` is finite, inside the map and farther than ``min_clearance`` from obstacles."""
    pose = np.asarray(pose, dtype=np.float64).reshape(-1)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise MapError(f"{what} pose must be three finite numbers (x, y, theta), got {pose.tolist()}",
                       source)
    origin = np.asarray(occupancy_map.origin, dtype=np.float64)
    extent = np.asarray(occupancy_map.extent, dtype=np.float64)
    if not (origin[0] <= pose[0] <= origin[0] + extent[0] and origin[1] <= pose[1] <= origin[1] + extent[1]):
        raise MapError(f"{what} ({pose[0]:g}, {pose[1]:g}) is outside the map "
                       f"[{origin[0]:g}, {origin[0] + extent[0]:g}] x [{origin[1]:g}, {origin[1] + extent[1]:g}]",
                       source)
    gap = clearance(occupancy_map, pose[:2])
    if gap == 0.0:
        raise MapError(f"{what} ({pose[0]:g}, {pose[1]:g}) is inside an obstacle", source)
    if gap <= min_clearance:
        raise MapError(f"{what} ({pose[0]:g}, {pose[1]:g}) is {gap:.3f} m from an obstacle; "
                       f"it needs more than {min_clearance} m", source)


# ----------------------------------------------------------------------------------------------
# Jittable random maps
# ----------------------------------------------------------------------------------------------


def random_map(key, shape=(250, 250), resolution: float = 0.1, num_blocks: int = 8,
               min_block_cells: int = 5, max_block_cells: int = 30, keep_clear=(), clear_radius: float = 0.6,
               ) -> OccupancyMap:
    """Random map of ``num_blocks`` axis-aligned blocks; jittable and vmappable over ``key``.

    Blocks whose box comes within ``clear_radius`` metres of any point in ``keep_clear`` (e.g. the start
    and target) are dropped, so those poses stay valid. The box list is the blocks themselves: overlaps
    are fine, since the first hit on a union of boxes is the first hit on one of them.
    """
    rows, cols = shape
    k_size, k_pos = jax.random.split(key)
    sizes = jax.random.randint(k_size, (num_blocks, 2), min_block_cells, max_block_cells + 1)
    upper = jnp.array([cols, rows]) - sizes
    corner = jnp.floor(jax.random.uniform(k_pos, (num_blocks, 2)) * (upper + 1)).astype(jnp.int32)
    lo, hi = corner, corner + sizes
    res = jnp.asarray(resolution, jnp.float32)
    boxes = jnp.concatenate([lo * res, hi * res], axis=-1).astype(jnp.float32)
    keep = jnp.ones((num_blocks,), dtype=bool)
    for point in keep_clear:
        px, py = float(point[0]), float(point[1])
        dx = jnp.maximum(jnp.maximum(boxes[:, 0] - px, px - boxes[:, 2]), 0.0)
        dy = jnp.maximum(jnp.maximum(boxes[:, 1] - py, py - boxes[:, 3]), 0.0)
        keep &= jnp.sqrt(dx * dx + dy * dy) > clear_radius
    boxes = jnp.where(keep[:, None], boxes, jnp.asarray(PAD_BOX))
    cy = jnp.arange(rows)[None, :, None]
    cx = jnp.arange(cols)[None, None, :]
    inside = ((cx >= lo[:, 0, None, None]) & (cx < hi[:, 0, None, None]) & (cy >= lo[:, 1, None, None])
              & (cy < hi[:, 1, None, None]) & keep[:, None, None])
    grid = inside.any(axis=0)
    return OccupancyMap(grid=grid, boxes=boxes, resolution=res, origin=jnp.zeros(2, jnp.float32))


def stack(maps) -> OccupancyMap:
    """Stack maps of one grid shape into a batched map (leading axis), padding box lists to a common capacity."""
    maps = list(maps)
    shapes = {m.shape for m in maps}
    if len(shapes) != 1:
        raise MapError(f"maps to stack must share one grid shape, got {sorted(shapes)}")
    capacity = max(m.box_capacity for m in maps)
    maps = [m if m.box_capacity == capacity else m.with_box_capacity(capacity) for m in maps]
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *maps)
