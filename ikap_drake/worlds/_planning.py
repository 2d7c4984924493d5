"""Free space for a round robot, grid paths and start/goal sampling.

A robot of radius ``robot_radius`` is a point in the free space inflated by
that radius plus a safety ``margin``: a planning cell is free when the ESDF at
its centre is at least ``robot_radius + margin`` and it lies inside the
world's drivable bounds (shrunk by the robot radius).

Paths are 8-connected. A step into cell c costs its length times
``1 + clearance_weight * max(0, 1 - esdf(c) / preferred_clearance)``, which
keeps paths off the walls. :func:`astar` finds the cheapest path between two
cells; :func:`sample_start_goal` runs scipy's compiled Dijkstra from each
start on the same costs (about 10x faster than A* in Python when the goal is
not fixed in advance) and the tests check its pairs with :func:`astar`.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.worlds._esdf import Esdf, compute_esdf
from ikap_drake.worlds._world import World

__all__ = ["DEFAULT_ROBOT_RADIUS", "PlanningGrid", "StartGoal", "astar",
           "make_planning_grid", "sample_start_goal"]

DEFAULT_ROBOT_RADIUS = DEFAULT_PROFILE.radius
"""The default robot's footprint radius, meters (:data:`ikap_drake.profile.DEFAULT_PROFILE`)."""
_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


@dataclass(frozen=True, eq=False)
class PlanningGrid:
    """An 8-connected occupancy grid for a round robot.

    Args:
        origin_W: (2,) world xy of cell (0, 0)'s centre, meters.
        resolution: cell size, meters.
        free: (h, w) bool, rows along y and columns along x (as :class:`Esdf`).
        clearance: (h, w) float32, ESDF at the cell centres, meters.
        clearance_weight, preferred_clearance: the step cost (module doc).
    """

    origin_W: np.ndarray
    resolution: float
    free: np.ndarray
    clearance: np.ndarray
    clearance_weight: float = 1.0
    preferred_clearance: float = 1.0

    def to_cell(self, p_W) -> tuple[int, int]:
        """(row, column) of the cell containing the point (x, y)."""
        j, i = np.round((np.asarray(p_W, dtype=np.float64) - self.origin_W) / self.resolution)
        return int(i), int(j)

    def to_point(self, cells: np.ndarray) -> np.ndarray:
        """World xy (..., 2) of cell centres given as (..., 2) (row, column)."""
        cells = np.asarray(cells, dtype=np.float64)
        return self.origin_W + self.resolution * cells[..., ::-1]

    def penalty(self) -> np.ndarray:
        """(h, w) cost multiplier of a step into each cell (>= 1)."""
        return 1.0 + self.clearance_weight * np.clip(
            1.0 - self.clearance / self.preferred_clearance, 0.0, 1.0)

    @cached_property
    def graph(self) -> sparse.csr_matrix:
        """The step costs as a sparse (h*w, h*w) matrix, cell index i*w + j
        (computed once)."""
        h, w = self.free.shape
        index = np.arange(h * w).reshape(h, w)
        free, penalty = self.free.ravel(), self.penalty().ravel().astype(np.float64)
        rows, cols, costs = [], [], []
        for di, dj in _NEIGHBOURS:
            a = index[max(0, -di):h - max(0, di), max(0, -dj):w - max(0, dj)].ravel()
            b = index[max(0, di):h + min(0, di), max(0, dj):w + min(0, dj)].ravel()
            ok = free[a] & free[b]
            rows.append(a[ok])
            cols.append(b[ok])
            costs.append(math.hypot(di, dj) * penalty[b[ok]])
        return sparse.csr_matrix((np.concatenate(costs),
                                  (np.concatenate(rows), np.concatenate(cols))),
                                 shape=(h * w, h * w))

    def path_cost(self, cells: np.ndarray) -> float:
        """Cost of a path of (K, 2) cells under the step cost, in cells."""
        cells = np.asarray(cells)
        steps = np.linalg.norm(np.diff(cells, axis=0), axis=1)
        return float((steps * self.penalty()[cells[1:, 0], cells[1:, 1]]).sum())


def make_planning_grid(world: World, esdf: Esdf | None = None, *,
                       robot_radius: float = DEFAULT_ROBOT_RADIUS, margin: float = 0.2,
                       resolution: float = 0.1) -> PlanningGrid:
    """The planning grid of ``world`` for a robot of ``robot_radius`` meters
    that keeps ``margin`` meters more from obstacles; ``resolution`` in meters."""
    if esdf is None:
        esdf = compute_esdf(world)
    x_min, y_min, x_max, y_max = world.bounds
    inner = np.array([x_min + robot_radius, y_min + robot_radius,
                      x_max - robot_radius, y_max - robot_radius])
    w = int(math.floor((inner[2] - inner[0]) / resolution)) + 1
    h = int(math.floor((inner[3] - inner[1]) / resolution)) + 1
    origin = inner[:2]
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    centres = origin + resolution * np.stack((jj, ii), axis=-1)
    clearance = esdf.distance(centres).astype(np.float32)
    return PlanningGrid(origin, resolution, clearance >= robot_radius + margin, clearance)


def astar(grid: PlanningGrid, start: tuple[int, int],
          goal: tuple[int, int]) -> np.ndarray | None:
    """Cheapest 8-connected path between two free cells, by A*.

    The octile-distance heuristic never overestimates the step cost (module
    doc), so the path is optimal.

    Args:
        grid: the planning grid.
        start, goal: (row, column) cells.

    Returns:
        (K, 2) int cells from start to goal inclusive, or None if the goal is
        not reachable (or either end is not free).
    """
    h, w = grid.free.shape
    for name, (i, j) in (("start", start), ("goal", goal)):
        if not (0 <= i < h and 0 <= j < w):
            raise ValueError(f"astar: {name} cell {(i, j)} is outside the {h}x{w} grid")
    if not (grid.free[start] and grid.free[goal]):
        return None
    # A border of blocked cells removes bounds checks from the inner loop.
    width = w + 2
    free = np.pad(grid.free, 1).ravel().tolist()
    penalty = np.pad(grid.penalty(), 1, constant_values=1.0).ravel().tolist()
    steps = [(di * width + dj, math.hypot(di, dj)) for di, dj in _NEIGHBOURS]
    goal_i, goal_j = goal[0] + 1, goal[1] + 1
    start_index, goal_index = (start[0] + 1) * width + start[1] + 1, goal_i * width + goal_j
    g_cost = [math.inf] * len(free)
    parent = [-1] * len(free)
    closed = bytearray(len(free))
    g_cost[start_index] = 0.0
    diagonal_saving = 2 - math.sqrt(2)
    heap = [(0.0, start_index)]
    while heap:
        _, index = heapq.heappop(heap)
        if closed[index]:
            continue
        if index == goal_index:
            break
        closed[index] = 1
        g = g_cost[index]
        for offset, length in steps:
            neighbour = index + offset
            if not free[neighbour] or closed[neighbour]:
                continue
            cost = g + length * penalty[neighbour]
            if cost < g_cost[neighbour]:
                g_cost[neighbour] = cost
                parent[neighbour] = index
                di, dj = divmod(neighbour, width)
                di, dj = abs(di - goal_i), abs(dj - goal_j)
                heapq.heappush(heap, (cost + di + dj - diagonal_saving * min(di, dj),
                                      neighbour))
    if g_cost[goal_index] == math.inf:
        return None
    path = [goal_index]
    while path[-1] != start_index:
        path.append(parent[path[-1]])
    return np.array([divmod(index, width) for index in reversed(path)], dtype=np.int64) - 1


@dataclass(frozen=True, eq=False)
class StartGoal:
    """A start pose and goal with a collision-free path between them.

    Args:
        X_WS: (3,) start pose (x, y, yaw), heading along the path's first meter.
        p_WG: (2,) goal position, meters.
        path_W: (K, 2) cheapest grid path from start to goal (cell centres), meters.
        length: path length, meters.
    """

    X_WS: np.ndarray
    p_WG: np.ndarray
    path_W: np.ndarray
    length: float

    @classmethod
    def along(cls, path_W: np.ndarray) -> "StartGoal":
        """The pair at the ends of ``path_W``, starting along its first meter."""
        steps = np.linalg.norm(np.diff(path_W, axis=0), axis=1)
        ahead = path_W[min(len(path_W) - 1, int(np.searchsorted(np.cumsum(steps), 1.0)) + 1)]
        yaw = math.atan2(ahead[1] - path_W[0, 1], ahead[0] - path_W[0, 0])
        return cls(np.array([*path_W[0], yaw]), path_W[-1].copy(), path_W, float(steps.sum()))

    def reversed(self) -> "StartGoal":
        """The same path driven from the goal to the start (collision-free too,
        not necessarily the cheapest that way)."""
        return StartGoal.along(self.path_W[::-1].copy())


def sample_start_goal(world: World, rng: np.random.Generator, *, num_pairs: int = 1,
                      grid: PlanningGrid | None = None, min_distance: float = 5.0,
                      max_distance: float = math.inf, goals_per_start: int = 1,
                      max_tries: int = 50, **grid_options) -> list[StartGoal]:
    """Samples start/goal pairs joined by a collision-free grid path.

    The start is a uniformly drawn free cell; the goal is drawn uniformly from
    the cells reachable from it (Dijkstra on :attr:`PlanningGrid.graph`) that
    lie ``min_distance`` to ``max_distance`` meters away in a straight line;
    the path is the cheapest one (as :func:`astar` would return).

    Args:
        world: the world.
        rng: the random generator (advanced).
        num_pairs: how many pairs.
        grid: a precomputed planning grid; else built with ``grid_options``
            (see :func:`make_planning_grid`).
        min_distance, max_distance: straight-line start-goal distance, meters.
        goals_per_start: consecutive pairs sharing a start (and one search).
        max_tries: start draws per search before giving up.

    Raises:
        ValueError: if no pair can be found in ``max_tries`` draws.
    """
    grid = make_planning_grid(world, **grid_options) if grid is None else grid
    cells = np.argwhere(grid.free)
    if len(cells) == 0:
        raise ValueError(f"world {world.family}/{world.seed} has no free cell for the robot")
    w = grid.free.shape[1]
    pairs = []
    while len(pairs) < num_pairs:
        for _ in range(max_tries):
            start = cells[rng.integers(len(cells))]
            cost, parent = csgraph.dijkstra(grid.graph, indices=start[0] * w + start[1],
                                            return_predecessors=True)
            straight = np.hypot(*(cells - start).T) * grid.resolution
            reachable = np.isfinite(cost[cells[:, 0] * w + cells[:, 1]])
            choices = cells[reachable & (straight >= min_distance) & (straight <= max_distance)]
            if len(choices):
                break
        else:
            raise ValueError(f"no start/goal pair {min_distance}-{max_distance} m apart found "
                             f"in world {world.family}/{world.seed} after {max_tries} draws")
        count = min(goals_per_start, num_pairs - len(pairs), len(choices))
        for goal in choices[rng.choice(len(choices), size=count, replace=False)]:
            path = [goal[0] * w + goal[1]]
            while parent[path[-1]] >= 0:
                path.append(parent[path[-1]])
            pairs.append(StartGoal.along(grid.to_point(
                np.array([divmod(i, w) for i in reversed(path)]))))
    return pairs
