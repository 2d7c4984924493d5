r"""Shortest forward paths for a car of minimum turning radius R_min on a
world's ESDF: hybrid A* over (x, y, yaw) with Dubins shots to the goal.

The vehicle drives forward only, along arcs of curvature
:math:`\kappa \in \{-1, -\tfrac12, 0, \tfrac12, 1\} / R_{\min}`, ``step``
meters each (the motion primitives). A primitive is collision-free when the
ESDF (bilinear, :meth:`Esdf.distance`) at points at most ``spacing`` meters
apart along it is at least ``clearance`` (robot radius plus margin) and the
points lie inside the world's drivable bounds shrunk by the robot radius;
within ``escape`` meters of the start a pose closer to an obstacle than
``clearance`` may keep its own distance (a vehicle that replans near a wall
can leave it).

The search keeps one state per cell of ``cell`` meters and ``yaw_bins``
headings (the cheapest reaching it) and orders states by path length plus

.. math::

    h = \max\big(d_{\text{Dubins}}(X, p_G),\ d_{\text{grid}}(p) - \text{cell}\big),

the obstacle-free Dubins distance to the goal point (free final heading,
:func:`dubins_to_point`) and the 8-connected distance to the goal on the
ESDF grid's free cells (one compiled Dijkstra per goal), less a cell for
where the state lies in it. The grid distance overestimates the Euclidean
one by at most 8 %, so paths are within that of the shortest. From states
whose grid distance equals the octile distance (a clear line), the search
tries the Dubins path to the goal point and ends when it is collision-free,
so paths end exactly at the goal.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from numba import typed, types

from ikap_drake._compiled_kinematics import compiled
from ikap_drake._validation import check_count, check_non_negative, check_positive, fail
from ikap_drake.worlds._esdf import Esdf, _bilinear
from ikap_drake.worlds._world import World

__all__ = ["KinematicPath", "KinematicPlanner", "dubins_to_point"]

_CURVATURES = (-1.0, -0.5, 0.0, 0.5, 1.0)  # primitive curvatures, units of 1 / R_min
_SQRT2 = math.sqrt(2.0)


@compiled
def _advance(x: float, y: float, yaw: float, kappa: float, s: float):
    """The pose after ``s`` meters along curvature ``kappa`` (1/m) from (x, y, yaw)."""
    if kappa == 0.0:
        return x + s * math.cos(yaw), y + s * math.sin(yaw), yaw
    end = yaw + kappa * s
    return (x + (math.sin(end) - math.sin(yaw)) / kappa,
            y - (math.cos(end) - math.cos(yaw)) / kappa, end)


@compiled
def _dubins(x: float, y: float, yaw: float, gx: float, gy: float, radius: float):
    """The shortest forward path from (x, y, yaw) to the point (gx, gy):
    (length, kappa_1, s_1, kappa_2, s_2), two segments of curvatures kappa
    (1/m) and lengths s (m): an arc then a straight (CS) or two arcs (CC)."""
    best = (math.inf, 0.0, 0.0, 0.0, 0.0)
    c, s = math.cos(yaw), math.sin(yaw)
    for side in (1.0, -1.0):  # left, right
        # the goal in the start's frame, mirrored so that the first turn is left
        u = c * (gx - x) + s * (gy - y)
        v = side * (-s * (gx - x) + c * (gy - y))
        # CS: around the circle centred at (0, R), then the tangent to the goal
        d = math.hypot(u, v - radius)
        if d >= radius:
            angle = math.atan2(v - radius, u) - math.acos(radius / d) + 0.5 * math.pi
            angle = angle % (2.0 * math.pi)
            straight = math.sqrt(max(d * d - radius * radius, 0.0))
            if radius * angle + straight < best[0]:
                best = (radius * angle + straight, side / radius, radius * angle, 0.0, straight)
        # CC: a right arc on the circle centred at (0, -R), then a left arc of
        # the circle 2R from that centre that passes through the goal
        e = math.hypot(u, v + radius)
        if radius <= e <= 3.0 * radius:
            gamma = math.atan2(v + radius, u)
            delta = math.acos(min(1.0, (3.0 * radius * radius + e * e) / (4.0 * radius * e)))
            for psi in (gamma + delta, gamma - delta):
                first = (0.5 * math.pi - psi) % (2.0 * math.pi)
                cu, cv = 2.0 * radius * math.cos(psi), -radius + 2.0 * radius * math.sin(psi)
                second = (math.atan2(v - cv, u - cu) - (psi + math.pi)) % (2.0 * math.pi)
                if radius * (first + second) < best[0]:
                    best = (radius * (first + second), -side / radius, radius * first,
                            side / radius, radius * second)
    return best


@compiled
def _free(values, origin, resolution, bounds, x, y, yaw, kappa, length, spacing,
          start_arc, clearance, floor, escape):
    """Whether the arc from (x, y, yaw) of curvature ``kappa`` and ``length``
    m, starting ``start_arc`` m along the path, is collision-free (module doc)."""
    n = max(1, int(math.ceil(length / spacing)))
    points = np.empty((n, 2))
    for k in range(n):
        px, py, _ = _advance(x, y, yaw, kappa, length * (k + 1) / n)
        if not (bounds[0] <= px <= bounds[2] and bounds[1] <= py <= bounds[3]):
            return False
        points[k, 0], points[k, 1] = px, py
    distances = _bilinear(values, origin, resolution, points)
    for k in range(n):
        need = floor if start_arc + length * (k + 1) / n <= escape else clearance
        if distances[k] < need:
            return False
    return True


@compiled
def _grid_distance(free: np.ndarray, goal_i: int, goal_j: int) -> np.ndarray:
    """8-connected distance (cells) from every cell of the (h, w) mask ``free``
    to (goal_i, goal_j), inf where none leads there (Dijkstra)."""
    h, w = free.shape
    cost = np.full((h, w), np.inf)
    cost[goal_i, goal_j] = 0.0
    heap = [(0.0, goal_i * w + goal_j)]
    while heap:
        g, index = heapq.heappop(heap)
        i, j = index // w, index % w
        if g > cost[i, j]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if (di == 0 and dj == 0) or a < 0 or b < 0 or a >= h or b >= w \
                        or not free[a, b]:
                    continue
                step = g + (1.4142135623730951 if di != 0 and dj != 0 else 1.0)
                if step < cost[a, b]:
                    cost[a, b] = step
                    heapq.heappush(heap, (step, a * w + b))
    return cost


@compiled
def _heuristic(x, y, yaw, gx, gy, radius, grid, grid_origin, grid_resolution):
    """(h, whether the grid distance is the octile one) at (x, y, yaw) (module doc)."""
    h, w = grid.shape
    j = min(max(int(round((x - grid_origin[0]) / grid_resolution)), 0), w - 1)
    i = min(max(int(round((y - grid_origin[1]) / grid_resolution)), 0), h - 1)
    cells = grid[i, j]
    if not math.isfinite(cells):
        return math.inf, False
    gj = (gx - grid_origin[0]) / grid_resolution
    gi = (gy - grid_origin[1]) / grid_resolution
    a, b = abs(gi - i), abs(gj - j)
    octile = max(a, b) + (_SQRT2 - 1.0) * min(a, b)
    dubins = _dubins(x, y, yaw, gx, gy, radius)[0]
    return max(dubins, (cells - 1.0) * grid_resolution), cells <= octile + 1.5


@compiled
def _key(x: float, y: float, yaw: float, cell: float, yaw_bins: int) -> int:
    """The state cell of (x, y, yaw): one int64 per cell and heading bin."""
    heading = int(math.floor((yaw % (2.0 * math.pi)) / (2.0 * math.pi) * yaw_bins)) % yaw_bins
    return ((int(math.floor(x / cell)) + (1 << 20)) * (1 << 21)
            + int(math.floor(y / cell)) + (1 << 20)) * yaw_bins + heading


@compiled
def _search(values, origin, resolution, bounds, grid, grid_origin, grid_resolution,
            start, gx, gy, radius, step, cell, yaw_bins, spacing, clearance, floor, escape,
            max_states):
    """Hybrid A* (module doc) from ``start`` (3,) to (gx, gy): (states (n, 5)
    as x, y, yaw, parent, curvature of the arc from the parent, n, the state
    the Dubins shot leaves from or -1, expansions)."""
    states = np.empty((max_states, 5))
    cost = np.empty(max_states)
    keys = np.empty(max_states, dtype=np.int64)
    expanded = np.zeros(max_states, dtype=np.bool_)
    states[0, 0], states[0, 1], states[0, 2] = start[0], start[1], start[2]
    states[0, 3], states[0, 4], cost[0] = -1.0, 0.0, 0.0
    keys[0] = _key(start[0], start[1], start[2], cell, yaw_bins)
    count = 1
    best = typed.Dict.empty(types.int64, types.int64)
    best[keys[0]] = 0
    h0, _ = _heuristic(start[0], start[1], start[2], gx, gy, radius, grid, grid_origin,
                       grid_resolution)
    heap = [(h0, 0)]
    if not math.isfinite(h0):
        heap.pop()
    expansions = 0
    while heap:
        _, k = heapq.heappop(heap)
        if expanded[k] or best[keys[k]] != k:
            continue
        expanded[k] = True
        expansions += 1
        x, y, yaw, g = states[k, 0], states[k, 1], states[k, 2], cost[k]
        _, clear_line = _heuristic(x, y, yaw, gx, gy, radius, grid, grid_origin,
                                   grid_resolution)
        if clear_line or k == 0:
            shot = _dubins(x, y, yaw, gx, gy, radius)
            if _free(values, origin, resolution, bounds, x, y, yaw, shot[1], shot[2], spacing,
                     g, clearance, floor, escape):
                ex, ey, eyaw = _advance(x, y, yaw, shot[1], shot[2])
                if shot[4] <= 0.0 or _free(values, origin, resolution, bounds, ex, ey, eyaw,
                                           shot[3], shot[4], spacing, g + shot[2], clearance,
                                           floor, escape):
                    return states[:count], count, k, expansions
        for fraction in _CURVATURES:
            kappa = fraction / radius
            if not _free(values, origin, resolution, bounds, x, y, yaw, kappa, step, spacing,
                         g, clearance, floor, escape):
                continue
            nx, ny, nyaw = _advance(x, y, yaw, kappa, step)
            key = _key(nx, ny, nyaw, cell, yaw_bins)
            ng = g + step
            if key in best:
                other = best[key]
                if expanded[other] or cost[other] <= ng + 1e-12:
                    continue
            if count == max_states:
                return states[:count], count, -1, expansions
            h, _ = _heuristic(nx, ny, nyaw, gx, gy, radius, grid, grid_origin,
                              grid_resolution)
            if not math.isfinite(h):
                continue
            states[count, 0], states[count, 1], states[count, 2] = nx, ny, nyaw
            states[count, 3], states[count, 4], cost[count] = k, kappa, ng
            keys[count] = key
            best[key] = count
            heapq.heappush(heap, (ng + h, count))
            count += 1
    return states[:count], count, -1, expansions


def dubins_to_point(X_WS, p_WG, turning_radius: float) -> tuple[float, tuple]:
    """The shortest forward path of curvature at most 1/``turning_radius``
    from the pose X_WS (3,) (m, m, rad) to the point p_WG (2,) (m), any final
    heading: (length in meters, ((curvature 1/m, length m), (curvature, length))),
    an arc then a straight or two arcs."""
    length, k1, s1, k2, s2 = _dubins(float(X_WS[0]), float(X_WS[1]), float(X_WS[2]),
                                     float(p_WG[0]), float(p_WG[1]), float(turning_radius))
    return length, ((k1, s1), (k2, s2))


@dataclass(frozen=True, eq=False)
class KinematicPath:
    """A forward path of bounded curvature.

    Args:
        X_WP: (K, 3) poses (x, y, yaw) at most ``spacing`` meters apart along
            the path, from the start pose to the goal, meters and radians
            (yaw continuous).
        length: path length, meters.
        arcs: ((curvature 1/m, length m), ...) the arcs it is made of.
        expansions: states the search expanded.
    """

    X_WP: np.ndarray
    length: float
    arcs: tuple
    expansions: int


class KinematicPlanner:
    """Shortest forward paths on ``esdf`` for a car of ``turning_radius``
    (module docstring).

    Args:
        esdf: the world's ESDF (``compute_esdf``).
        bounds: the drivable region (x_min, y_min, x_max, y_max), meters
            (``World.bounds``).
        turning_radius: R_min, meters.
        robot_radius: the footprint radius, meters.
        margin: clearance kept beyond ``robot_radius``, meters.
        step: primitive length, meters.
        cell: state cell size, meters.
        yaw_bins: heading cells per turn.
        escape: meters from the start within which a pose may keep its own
            distance to obstacles.
        max_states: states the search may create before it gives up.
    """

    def __init__(self, esdf: Esdf, bounds, turning_radius: float, robot_radius: float, *,
                 margin: float = 0.15, step: float = 0.3, cell: float = 0.1,
                 yaw_bins: int = 72, escape: float = 1.0, max_states: int = 1_000_000):
        owner = "KinematicPlanner"
        if not isinstance(esdf, Esdf):
            fail(owner, f"esdf must be an Esdf (compute_esdf), got {type(esdf).__name__}")
        check_positive(owner, turning_radius=turning_radius, robot_radius=robot_radius,
                       step=step, cell=cell)
        check_non_negative(owner, margin=margin, escape=escape)
        check_count(owner, yaw_bins=yaw_bins, max_states=max_states)
        bounds = np.asarray(bounds, dtype=np.float64)
        if bounds.shape != (4,) or not np.isfinite(bounds).all():
            fail(owner, f"bounds must be (x_min, y_min, x_max, y_max) meters, got {bounds!r}")
        self.esdf, self.turning_radius = esdf, float(turning_radius)
        self.robot_radius, self.margin = float(robot_radius), float(margin)
        self.clearance = self.robot_radius + self.margin
        self.bounds = bounds + np.array([1, 1, -1, -1]) * self.robot_radius
        self.step, self.cell, self.yaw_bins = float(step), float(cell), yaw_bins
        self.escape, self.max_states = float(escape), max_states
        self.spacing = esdf.resolution
        stride = max(1, int(round(0.1 / esdf.resolution)))
        self._grid_resolution = stride * esdf.resolution
        self._grid_origin = esdf.origin_W
        centres = esdf.cell_centers()[::stride, ::stride]
        slack = self._grid_resolution
        inside = ((centres[..., 0] >= self.bounds[0] - slack)
                  & (centres[..., 0] <= self.bounds[2] + slack)
                  & (centres[..., 1] >= self.bounds[1] - slack)
                  & (centres[..., 1] <= self.bounds[3] + slack))
        self._grid_free = inside & (esdf.values[::stride, ::stride] >= self.clearance - slack)
        self._distances: dict = {}  # goal cell -> grid distance (h, w): a memo

    @classmethod
    def for_world(cls, world: World, esdf: Esdf, turning_radius: float, robot_radius: float,
                  **options) -> "KinematicPlanner":
        """The planner of ``world`` (its bounds) on its ``esdf``."""
        return cls(esdf, world.bounds, turning_radius, robot_radius, **options)

    def _grid(self, p_WG: np.ndarray) -> np.ndarray:
        h, w = self._grid_free.shape
        j, i = np.round((p_WG - self._grid_origin) / self._grid_resolution).astype(int)
        key = (min(max(i, 0), h - 1), min(max(j, 0), w - 1))
        if key not in self._distances:
            if len(self._distances) >= 16:
                self._distances.pop(next(iter(self._distances)))
            free = self._grid_free.copy()
            free[key] = True
            self._distances[key] = _grid_distance(free, *key)
        return self._distances[key]

    def clearance_at(self, p_W) -> float:
        """The ESDF at p_W (2,), meters."""
        return float(self.esdf.distance(np.asarray(p_W, dtype=np.float64)))

    def plan(self, X_WS, p_WG) -> KinematicPath | None:
        """The shortest forward path from the pose X_WS (3,) (m, m, rad) to
        the point p_WG (2,) (m), or None when the search finds none (the goal
        is unreachable for the kinematics, or ``max_states`` ran out)."""
        X_WS = np.asarray(X_WS, dtype=np.float64)
        p_WG = np.asarray(p_WG, dtype=np.float64)
        if X_WS.shape != (3,) or p_WG.shape != (2,) or not (
                np.isfinite(X_WS).all() and np.isfinite(p_WG).all()):
            fail("KinematicPlanner.plan", f"needs a finite pose (3,) and goal (2,), got shapes "
                                          f"{X_WS.shape} and {p_WG.shape}")
        floor = min(self.clearance, self.clearance_at(X_WS[:2]) - 1e-6)
        if self.clearance_at(p_WG) < self.clearance:
            return None
        states, count, shot_from, expansions = _search(
            self.esdf.values, self.esdf.origin_W, self.esdf.resolution, self.bounds,
            self._grid(p_WG), self._grid_origin, self._grid_resolution, X_WS,
            p_WG[0], p_WG[1], self.turning_radius, self.step, self.cell, self.yaw_bins,
            self.spacing, self.clearance, floor, self.escape, self.max_states)
        if shot_from < 0:
            return None
        chain = [shot_from]
        while states[chain[-1], 3] >= 0:
            chain.append(int(states[chain[-1], 3]))
        arcs = [(float(states[k, 4]), self.step) for k in reversed(chain[:-1])]
        _, shot = dubins_to_point(states[shot_from, :3], p_WG, self.turning_radius)
        arcs += [arc for arc in shot if arc[1] > 0]
        return KinematicPath(_sample(X_WS, arcs, self.spacing), float(sum(s for _, s in arcs)),
                             tuple(arcs), int(expansions))


def _sample(X_WS: np.ndarray, arcs, spacing: float) -> np.ndarray:
    """Poses (K, 3) at most ``spacing`` m apart along ``arcs`` from X_WS."""
    poses = [X_WS.copy()]
    for kappa, length in arcs:
        n = max(1, int(math.ceil(length / spacing)))
        x, y, yaw = poses[-1]
        poses += [np.array(_advance(x, y, yaw, kappa, length * k / n)) for k in range(1, n + 1)]
    return np.array(poses)
