"""Plain float64 NumPy reference of the jaxnav environment, written from SPEC sections 1-5 and the paper.

This module deliberately shares no code with ``jaxnav``: the lidar is a brute-force cast against every
occupied cell separately, the kinematics are the textbook arc formulas, and the observation, reward and
isDone follow the paper's Eq. 3-16 and Tables 1, 2 and 4 line by line. It is the oracle the JAX
environment is compared against in ``tests/test_env_parity.py``.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

# Table 2: weights on (R^2, v^2, omega^2, D_T, P, AC) for Eq. 9-12, written out from the paper.
# Weights on (R^2, v^2, omega^2, D_T, P, AC) and the remedy's shaping terms (distance gained, unwrapped
# heading error gained, failure, never-negative heading potential gained, path distance gained, 1 per step,
# minimum time to the target pose gained: the reference reads no time-to-go values, so it refuses a weight there).
REFERENCE_REWARDS = {
    "RFAC": (0.01, 1.0, -1.0, 1.0, 2000.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # Eq. 9
    "RFWAC": (0.01, 1.0, -1.0, 1.0, 2000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # Eq. 10
    "RFWSR": (0.01, 1.0, -1.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # Eq. 11
    "RFWSRAC": (0.01, 1.0, -1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # Eq. 12
    "SHAPED": (0.0, 0.0, 0.0, 0.0, 2000.0, 0.0, 10.0, 10.0, -100.0, 0.0, 0.0, 0.0, 0.0),  # docs/SPEC.md section 9
    "GUIDED": (0.01, 1.0, -1.0, 1.0, 2000.0, 0.0, 0.0, 30.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # docs/SPEC.md section 9
    "HOMING": (0.01, 1.0, -1.0, 1.0, 2000.0, 0.0, 0.0, 0.0, 0.0, 30.0, 0.0, 0.0, 0.0),  # docs/SPEC.md section 9
    "POTENTIAL": (0.0, 0.0, 0.0, 0.0, 2000.0, 0.0, 100.0, 0.0, -1000.0, 30.0, 0.0, 0.0, 0.0),  # docs/SPEC.md section 9
    "TURNING": (0.0, 0.0, 0.0, 0.0, 2000.0, 0.0, 100.0, 0.0, -1000.0, 300.0, 0.0, 0.0, 0.0),  # docs/SPEC.md section 9
    "PATH": (0.0, 0.0, 0.0, 0.0, 2000.0, 0.0, 0.0, 0.0, -1000.0, 30.0, 100.0, 0.0, 0.0),  # docs/SPEC.md section 9
    "PATHSTEP": (0.0, 0.0, 0.0, 0.0, 2000.0, 0.0, 0.0, 0.0, -1000.0, 30.0, 100.0, -1.0, 0.0),  # docs/SPEC.md section 9
}

DONE_REASONS = ("running", "reached", "collision", "theta_limit", "off_map", "truncated")

# Below this |omega| (rad/s) the arc formula loses precision to cancellation; drive straight instead.
_STRAIGHT_OMEGA = 1e-6


def _axis_interval(p, u, lo, hi):
    """Interval of t where p + t u lies in [lo, hi) on one axis, as (lo, lo_closed, hi, hi_closed) arrays."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (lo - p) / u  # t at which the coordinate equals lo
        b = (hi - p) / u  # t at which the coordinate equals hi
    pos, neg = u > 0, u < 0
    inside = (lo <= p) & (p < hi)  # decides the u == 0 case: every t, or none
    # u > 0: t in [a, b);  u < 0: t in (b, a];  u == 0: (-inf, inf) if inside else empty.
    t_lo = np.where(pos, a, np.where(neg, b, np.where(inside, -np.inf, np.inf)))
    t_hi = np.where(pos, b, np.where(neg, a, np.where(inside, np.inf, -np.inf)))
    lo_closed = np.broadcast_to(pos, t_lo.shape)
    hi_closed = np.broadcast_to(neg, t_hi.shape)
    return t_lo, lo_closed, t_hi, hi_closed


def _intersect(a, b):
    """Intersection of two intervals given as (lo, lo_closed, hi, hi_closed) arrays."""
    a_lo, a_lc, a_hi, a_hc = a
    b_lo, b_lc, b_hi, b_hc = b
    lo = np.maximum(a_lo, b_lo)
    lo_closed = np.where(a_lo > b_lo, a_lc, np.where(b_lo > a_lo, b_lc, a_lc & b_lc))
    hi = np.minimum(a_hi, b_hi)
    hi_closed = np.where(a_hi < b_hi, a_hc, np.where(b_hi < a_hi, b_hc, a_hc & b_hc))
    return lo, lo_closed, hi, hi_closed


def raycast_bruteforce(occupied, resolution, origin, position, angles, max_range) -> np.ndarray:
    """Exact lidar ranges by testing every occupied cell separately (SPEC section 2).

    ``occupied[iy, ix]`` has row 0 at the bottom; cell (ix, iy) is the half-open square
    [ox + ix res, ox + (ix+1) res) x [oy + iy res, oy + (iy+1) res). A reading is the infimum of t >= 0
    with p + t u inside an occupied cell (0 when the beam starts inside one), or ``max_range`` when no
    cell is entered within range. Cells outside the grid are free.
    """
    occupied = np.asarray(occupied, bool)
    res = float(resolution)
    ox, oy = float(origin[0]), float(origin[1])
    px, py = float(position[0]), float(position[1])
    angles = np.atleast_1d(np.asarray(angles, np.float64))
    max_range = float(max_range)
    iy, ix = np.nonzero(occupied)
    if len(ix) == 0:
        return np.full(angles.shape, max_range)
    x0 = ox + ix * res
    x1 = ox + (ix + 1) * res
    y0 = oy + iy * res
    y1 = oy + (iy + 1) * res
    ux = np.cos(angles)[:, None]
    uy = np.sin(angles)[:, None]
    interval = _intersect(_axis_interval(px, ux, x0[None], x1[None]),
                          _axis_interval(py, uy, y0[None], y1[None]))
    # Only t >= 0 counts: intersect with the closed half-line [0, inf).
    shape = interval[0].shape
    half_line = (np.zeros(shape), np.ones(shape, bool), np.full(shape, np.inf), np.zeros(shape, bool))
    lo, lo_closed, hi, hi_closed = _intersect(interval, half_line)
    nonempty = (lo < hi) | ((lo == hi) & lo_closed & hi_closed)
    entry = np.where(nonempty, lo, np.inf).min(axis=1)
    return np.minimum(entry, max_range)


def theta_error_table1(current: float, target: float) -> float:
    """Etheta by the paper's Table 1, in the SPEC's order (cases 5, 1, 2, 3, 4; t == 0 gives t - c)."""
    c, t = float(current), float(target)
    if c == 0:
        return t  # case 5
    if c > 0 and t > 0:
        return t - c  # case 1
    if c > 0 and t < 0:
        return -t + (math.pi - c)  # case 2
    if c < 0 and t > 0:
        return t + (math.pi - c)  # case 3
    if c < 0 and t < 0:
        return t - c  # case 4
    return t - c  # t == 0, c != 0: not in Table 1; SPEC section 3 says t - c


def theta_error_wrapped(current: float, target: float) -> float:
    """Etheta as atan2 of the difference (the SPEC's ``theta_error="wrapped"`` option)."""
    d = float(target) - float(current)
    return math.atan2(math.sin(d), math.cos(d))


def arc_step(x, y, theta, v, omega, dt):
    """Exact unicycle motion for constant (v, omega) over dt (Eq. 16), in the textbook arc form."""
    if abs(omega) < _STRAIGHT_OMEGA:
        return x + v * math.cos(theta) * dt, y + v * math.sin(theta) * dt, theta + omega * dt
    th1 = theta + omega * dt
    return (x + v / omega * (math.sin(th1) - math.sin(theta)),
            y - v / omega * (math.cos(th1) - math.cos(theta)),
            th1)


def euler_step(x, y, theta, v, omega, dt):
    """Forward-Euler unicycle step (Eq. 16 with the heading held at its start value)."""
    return x + v * math.cos(theta) * dt, y + v * math.sin(theta) * dt, theta + omega * dt


class NumpyNavEnv:
    """Reference environment: one robot, float64, no auto-reset (SPEC sections 1-5)."""

    collision_distance = 0.5  # Table 4
    goal_tolerance_xy = 0.5  # Table 4 / Table 6
    goal_tolerance_theta = 0.25  # Table 4 / Table 6
    angle_radius = 1.0  # Eq. 13

    def __init__(self, occupied, resolution=0.1, origin=(0.0, 0.0), reward="RFAC",
                 start=(15.0, 15.0, math.pi / 2), target=(5.0, 5.0, 3 * math.pi / 2), num_beams=36,
                 max_range=20.0, dt=0.1, max_steps=300, theta_error="paper", integrator="exact",
                 min_v=-1.0):
        self.occupied = np.asarray(occupied, bool)
        self.resolution = float(resolution)
        self.origin = np.asarray(origin, np.float64).reshape(2)
        if isinstance(reward, str):
            self.weights = np.asarray(REFERENCE_REWARDS[reward], np.float64)
        else:
            self.weights = np.asarray(reward, np.float64).reshape(len(REFERENCE_REWARDS["RFAC"]))
        self.start = np.asarray(start, np.float64).reshape(3)
        self.target = np.asarray(target, np.float64).reshape(3)
        self.num_beams = int(num_beams)
        self.max_range = float(max_range)
        self.dt = float(dt)
        self.max_steps = int(max_steps)
        self.min_v = float(min_v)  # SPEC section 9: the lowest linear velocity (-1: Eq. 8 as is)
        if theta_error not in ("paper", "wrapped"):
            raise ValueError(f"unknown theta_error {theta_error!r}")
        if integrator not in ("exact", "euler"):
            raise ValueError(f"unknown integrator {integrator!r}")
        self.theta_error = theta_error_table1 if theta_error == "paper" else theta_error_wrapped
        self.integrate = arc_step if integrator == "exact" else euler_step
        rows, cols = self.occupied.shape
        self.size = np.array([cols * self.resolution, rows * self.resolution])
        self.pose = self.start.copy()
        self.ranges = self.scan(self.pose)
        self.time = 0

    def path_distance(self, xy) -> float:
        """Shortest 8-connected path length from ``xy`` to the target's cell over the cell centres, a step
        out of a cell within the collision distance of an occupied cell costing 10x, bilinear between cell
        centres (docs/SPEC.md section 9); Dijkstra from the target cell, computed once."""
        if getattr(self, "_field", None) is None:
            rows, cols = self.occupied.shape
            res = self.resolution
            occ = np.argwhere(self.occupied)
            x0 = self.origin[0] + occ[:, 1] * res
            y0 = self.origin[1] + occ[:, 0] * res
            xs = self.origin[0] + (np.arange(cols) + 0.5) * res
            near = np.zeros((rows, cols), bool)
            for r in range(rows):
                if not len(occ):
                    break
                y = self.origin[1] + (r + 0.5) * res
                dx = np.maximum(np.maximum(x0[None] - xs[:, None], xs[:, None] - (x0[None] + res)), 0.0)
                dy = np.maximum(np.maximum(y0[None] - y, y - (y0[None] + res)), 0.0)
                near[r] = np.sqrt(dx ** 2 + dy ** 2).min(axis=1) < self.collision_distance
            goal = (min(max(int((self.target[1] - self.origin[1]) // res), 0), rows - 1),
                    min(max(int((self.target[0] - self.origin[0]) // res), 0), cols - 1))
            field = np.full((rows, cols), np.inf)
            field[goal] = 0.0
            heap = [(0.0, goal)]
            while heap:
                d, (r, c) = heapq.heappop(heap)
                if d > field[r, c]:
                    continue
                for dr in (-1, 0, 1):
                    for dc in (-1, 0, 1):
                        nr, nc = r + dr, c + dc
                        if (dr or dc) and 0 <= nr < rows and 0 <= nc < cols:
                            nd = d + res * math.hypot(dr, dc) * (10.0 if near[nr, nc] else 1.0)
                            if nd < field[nr, nc]:
                                field[nr, nc] = nd
                                heapq.heappush(heap, (nd, (nr, nc)))
            self._field = field
        rows, cols = self._field.shape
        u = min(max((xy[0] - self.origin[0]) / self.resolution - 0.5, 0.0), cols - 1.0)
        v = min(max((xy[1] - self.origin[1]) / self.resolution - 0.5, 0.0), rows - 1.0)
        c0, r0 = min(int(u), max(cols - 2, 0)), min(int(v), max(rows - 2, 0))
        c1, r1 = min(c0 + 1, cols - 1), min(r0 + 1, rows - 1)
        fu, fv = u - c0, v - r0
        f = self._field
        return float((f[r0, c0] * (1 - fu) + f[r0, c1] * fu) * (1 - fv) + (f[r1, c0] * (1 - fu) + f[r1, c1] * fu) * fv)

    def scan(self, pose) -> np.ndarray:
        """Lidar at ``pose``: beams at heading + k 2pi/num_beams (SPEC section 2)."""
        angles = pose[2] + np.arange(self.num_beams) * (2 * math.pi / self.num_beams)
        return raycast_bruteforce(self.occupied, self.resolution, self.origin, pose[:2], angles,
                                  self.max_range)

    def _distances(self, pose):
        """(Ex, Ey, Etheta, D_ct, D_T) of Eq. 3-7 and Table 1."""
        cx, cy, ct = pose
        tx, ty, tt = self.target
        ix, iy = self.start[0], self.start[1]
        ex = cx - tx  # Eq. 3
        ey = cy - ty  # Eq. 4
        etheta = self.theta_error(ct, tt)  # Table 1
        d_ct = math.sqrt((cx - tx) ** 2 + (cy - ty) ** 2)  # Eq. 5
        d_ti = math.sqrt((tx - ix) ** 2 + (ty - iy) ** 2)  # Eq. 6
        return ex, ey, etheta, d_ct, d_ti - d_ct  # Eq. 7

    def observation(self) -> np.ndarray:
        """[x, y, theta, lidar_0..lidar_{n-1}, tx, ty, ttheta, Ex, Ey, Etheta, D_T] (SPEC section 3)."""
        ex, ey, etheta, _, d_t = self._distances(self.pose)
        return np.concatenate([self.pose, self.ranges, self.target, [ex, ey, etheta, d_t]])

    def reset(self) -> np.ndarray:
        """Put the robot at the start pose with step count 0 and return the observation."""
        self.pose = self.start.copy()
        self.ranges = self.scan(self.pose)
        self.time = 0
        return self.observation()

    def step(self, action):
        """Advance one dt: (obs, reward, terminated, truncated, info); never resets by itself."""
        action = np.asarray(action, np.float64).reshape(2)
        before = self.pose.copy()
        finite = np.isfinite(action)
        v, omega = np.clip(np.where(finite, action, 0.0), -1.0, 1.0)  # SPEC section 2, Eq. 8
        if self.min_v != -1.0:  # SPEC section 9: [-1, 1] onto [min_v, 1]
            v = self.min_v + (v + 1.0) / 2.0 * (1.0 - self.min_v)
        x, y, theta = self.integrate(self.pose[0], self.pose[1], self.pose[2], float(v), float(omega),
                                     self.dt)
        self.pose = np.array([x, y, theta])
        self.ranges = self.scan(self.pose)
        self.time += 1
        obs = self.observation()

        ex, ey, etheta, d_ct, d_t = self._distances(self.pose)
        min_range = float(self.ranges.min())
        # isDone, Table 4, on the post-step pose.
        reached = (abs(x - self.target[0]) < self.goal_tolerance_xy
                   and abs(y - self.target[1]) < self.goal_tolerance_xy
                   and abs(theta - self.target[2]) < self.goal_tolerance_theta)
        collision = min_range < self.collision_distance
        theta_limit = not (-2 * math.pi < theta < 2 * math.pi)
        low, high = self.origin, self.origin + self.size
        off_map = not (low[0] <= x <= high[0] and low[1] <= y <= high[1])
        terminated = reached or collision or theta_limit or off_map
        truncated = (not terminated) and self.time >= self.max_steps
        if reached:
            reason = "reached"
        elif collision:
            reason = "collision"
        elif theta_limit:
            reason = "theta_limit"
        elif off_map:
            reason = "off_map"
        elif truncated:
            reason = "truncated"
        else:
            reason = "running"

        # Eq. 9-13: r = w . (R^2, v^2, omega^2, D_T, P, AC), then the shaping terms.
        angle_correction = math.pi - abs(etheta) if d_ct < self.angle_radius else 0.0  # Eq. 13
        d_before = math.hypot(before[0] - self.target[0], before[1] - self.target[1])
        # The heading potential -|dtheta| x max(0, 1 - D_ct / 2 m) (docs/SPEC.md section 9).
        def heading_potential(pose):
            d = math.hypot(pose[0] - self.target[0], pose[1] - self.target[1])
            return -abs(pose[2] - self.target[2]) * min(max(1.0 - d / 2.0, 0.0), 1.0)

        heading_gain = heading_potential((x, y, theta)) - heading_potential(before)

        # The never-negative one, (4pi - |dtheta|) x max(0, 1 - D_ct / 2 m) (docs/SPEC.md section 9).
        def approach_potential(pose):
            d = math.hypot(pose[0] - self.target[0], pose[1] - self.target[1])
            return (4 * math.pi - abs(pose[2] - self.target[2])) * min(max(1.0 - d / 2.0, 0.0), 1.0)

        approach_gain = approach_potential((x, y, theta)) - approach_potential(before)
        failed = terminated and not reached
        # Only a reward that weighs it needs the field (jaxnav.make builds it only then, too).
        path_gain = self.path_distance(before) - self.path_distance((x, y)) if self.weights[10] else 0.0
        if self.weights[12]:
            raise NotImplementedError("the NumPy reference holds no time-to-go values (time_progress)")
        components = np.array([min_range ** 2, v ** 2, omega ** 2, d_t, 1.0 if reached else 0.0,
                               angle_correction, d_before - d_ct, heading_gain, 1.0 if failed else 0.0,
                               approach_gain, path_gain, 1.0, 0.0])
        reward = float(self.weights @ components)
        info = {
            "done_reason": reason,
            "reward_components": components,
            "action_nonfinite": bool(not finite.all()),
            "applied_action": np.array([v, omega]),
        }
        return obs, reward, bool(terminated), bool(truncated), info


def paper_grid(resolution: float = 0.1) -> np.ndarray:
    """The SPEC section 1 paper map (walls A, B, blocks C, D) as a bool grid, row 0 at the bottom."""
    n = int(round(25.0 / resolution))
    grid = np.zeros((n, n), bool)
    for x0, y0, x1, y1 in ((10, 19.0, 20, 19.5), (19.0, 5, 19.5, 14), (2, 10, 4, 12), (10, 2, 12, 4)):
        grid[int(round(y0 / resolution)):int(round(y1 / resolution)),
             int(round(x0 / resolution)):int(round(x1 / resolution))] = True
    return grid


def time_to_go_reference(boxes, size, target, tolerance_xy, tolerance_theta, collision, theta_limit, dt,
                         cells, lattice, hold, sweeps) -> np.ndarray:
    """Minimum steps to the target pose on a (x, y, theta) grid by plain value iteration (float64, loops over
    actions): ``cells`` = (nx, ny, ntheta) tile [0, size]^2 x (-theta_limit, theta_limit); ``lattice`` holds
    (v m/s, omega rad/s) pairs, each held ``hold`` arc steps; a pose fails within ``collision`` of a box, off the
    map or at the theta limit; interpolation is trilinear between cell centres, clamped at the edges."""
    unreachable = 1e4
    nx, ny, nt = cells
    step = np.array([size / nx, size / ny, 2 * theta_limit / nt])
    low = np.array([0.0, 0.0, -theta_limit]) + step / 2
    grid = np.stack(np.meshgrid(*[low[d] + step[d] * np.arange(cells[d]) for d in range(3)], indexing="ij"))

    def failed(x, y, theta):
        dx = np.maximum(np.maximum(boxes[:, 0, None, None, None] - x, x - boxes[:, 2, None, None, None]), 0)
        dy = np.maximum(np.maximum(boxes[:, 1, None, None, None] - y, y - boxes[:, 3, None, None, None]), 0)
        near = np.sqrt(dx * dx + dy * dy).min(axis=0) < collision
        return near | (x < 0) | (x > size) | (y < 0) | (y > size) | (np.abs(theta) >= theta_limit)

    def reached(x, y, theta):
        return ((np.abs(x - target[0]) < tolerance_xy) & (np.abs(y - target[1]) < tolerance_xy)
                & (np.abs(theta - target[2]) < tolerance_theta))

    moves = []
    for v, omega in lattice:
        x, y, theta = grid
        fixed = np.full(cells, -1.0)
        for j in range(1, hold + 1):
            if abs(omega) < _STRAIGHT_OMEGA:  # the textbook arc (as arc_step), on arrays
                x, y, theta = x + v * np.cos(theta) * dt, y + v * np.sin(theta) * dt, theta + omega * dt
            else:
                th1 = theta + omega * dt
                x, y = x + v / omega * (np.sin(th1) - np.sin(theta)), y - v / omega * (np.cos(th1) - np.cos(theta))
                theta = th1
            fixed = np.where((fixed < 0) & reached(x, y, theta), j, fixed)
            fixed = np.where((fixed < 0) & failed(x, y, theta), unreachable, fixed)
        u = [np.clip((c - low[d]) / step[d], 0, cells[d] - 1) for d, c in enumerate((x, y, theta))]
        moves.append((u, fixed))
    failing = failed(*grid)
    values = np.full(cells, unreachable)
    for _ in range(sweeps):
        best = np.full(cells, unreachable)
        for u, fixed in moves:
            lo = [np.minimum(np.floor(u[d]).astype(int), cells[d] - 2) for d in range(3)]
            f = [u[d] - lo[d] for d in range(3)]
            through = np.zeros(cells)
            for corner in np.ndindex(2, 2, 2):
                weight = np.ones(cells)
                for d in range(3):
                    weight = weight * (f[d] if corner[d] else 1 - f[d])
                through += weight * values[lo[0] + corner[0], lo[1] + corner[1], lo[2] + corner[2]]
            best = np.minimum(best, np.where(fixed >= 0, fixed, hold + through))
        values = np.where(failing, unreachable, np.minimum(best, unreachable))
    return values
