"""Geodesic (any-angle) shortest paths for a round robot.

The free space is the set of points whose ESDF is at least the robot
radius. On a grid (:func:`geodesic_grid`: the planning grid's cells,
:func:`make_planning_grid`) :func:`shortest_path` runs Theta* (Nash et al.,
AAAI 2007): A* on the 8-connected cells where a cell's parent may be any
cell it sees, so paths bend at cell centres, at any angle; each bend is then
moved to the neighbouring centre that shortens the path most. A segment is
in sight when every cell square it meets, corners included, is free (an
exact grid traversal). The bends lie at cell centres, up to half a cell
inside the free squares' boundary, so a cell is free when the ESDF at its
centre is at least the robot radius less half a cell: that centres the
error on the exact free space. There is no clearance cost: the length is
the geodesic distance, within a cell of the closed forms (tested).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from ikap_drake._compiled_kinematics import compiled
from ikap_drake.worlds._esdf import Esdf
from ikap_drake.worlds._planning import DEFAULT_ROBOT_RADIUS, PlanningGrid, make_planning_grid
from ikap_drake.worlds._world import World

__all__ = ["geodesic_grid", "geodesic_length", "shortest_path"]

_TIE = 1e-9  # crossings closer than this (in cells) pass through a corner


def geodesic_grid(world: World, esdf: Esdf | None = None, *,
                  robot_radius: float = DEFAULT_ROBOT_RADIUS,
                  resolution: float = 0.1) -> PlanningGrid:
    """The free space of a robot of ``robot_radius`` meters on cells of
    ``resolution`` meters (module doc): the planning grid widened by half a
    cell."""
    return make_planning_grid(world, esdf, robot_radius=robot_radius,
                              margin=-0.5 * resolution, resolution=resolution)


@compiled
def _sees(free: np.ndarray, ax: float, ay: float, bx: float, by: float) -> bool:
    """Whether every cell square the segment a-b meets is free; points in
    cell units, x along columns and y along rows, cell (i, j) is the square
    of side 1 centred at (j, i)."""
    h, w = free.shape
    j, i = int(math.floor(ax + 0.5)), int(math.floor(ay + 0.5))
    j_end, i_end = int(math.floor(bx + 0.5)), int(math.floor(by + 0.5))
    dx, dy = bx - ax, by - ay
    step_j = 1 if dx > 0 else -1
    step_i = 1 if dy > 0 else -1
    t_dx = abs(1.0 / dx) if dx != 0 else math.inf
    t_dy = abs(1.0 / dy) if dy != 0 else math.inf
    next_x = (j + 0.5 * step_j - ax) / dx if dx != 0 else math.inf
    next_y = (i + 0.5 * step_i - ay) / dy if dy != 0 else math.inf
    while True:
        if not (0 <= i < h and 0 <= j < w) or not free[i, j]:
            return False
        if (i == i_end and j == j_end) or min(next_x, next_y) > 1.0 + _TIE:
            return True
        if abs(next_x - next_y) * max(abs(dx), abs(dy)) < _TIE:  # through a corner
            for a, b in ((i + step_i, j), (i, j + step_j)):
                if not (0 <= a < h and 0 <= b < w) or not free[a, b]:
                    return False
            i += step_i
            j += step_j
            next_x += t_dx
            next_y += t_dy
        elif next_x < next_y:
            j += step_j
            next_x += t_dx
        else:
            i += step_i
            next_y += t_dy


@compiled
def _theta_star(free: np.ndarray, sx: float, sy: float, gx: float, gy: float) -> np.ndarray:
    """Theta* from point s to point g (cell units, as :func:`_sees`); the
    parents of the nodes: cells ``i * w + j``, then s (``h * w``) and g
    (``h * w + 1``). Returns (K, 2) waypoints (x, y), or (0, 2) if none."""
    h, w = free.shape
    start, goal = h * w, h * w + 1
    xs = np.empty(h * w + 2)
    ys = np.empty(h * w + 2)
    for i in range(h):
        for j in range(w):
            xs[i * w + j] = j
            ys[i * w + j] = i
    xs[start], ys[start], xs[goal], ys[goal] = sx, sy, gx, gy
    g_cost = np.full(h * w + 2, math.inf)
    parent = np.full(h * w + 2, -1, dtype=np.int64)
    closed = np.zeros(h * w + 2, dtype=np.bool_)
    s_j, s_i = int(math.floor(sx + 0.5)), int(math.floor(sy + 0.5))
    g_j, g_i = int(math.floor(gx + 0.5)), int(math.floor(gy + 0.5))
    g_cost[start] = 0.0
    parent[start] = start
    heap = [(math.hypot(gx - sx, gy - sy), start)]
    neighbours = np.empty(10, dtype=np.int64)
    while heap:
        _, node = heapq.heappop(heap)
        if closed[node]:
            continue
        if node == goal:
            break
        closed[node] = True
        if node == start:
            ci, cj = s_i, s_j
        else:
            ci, cj = node // w, node % w
        count = 0
        for di in range(-1, 2):
            for dj in range(-1, 2):
                a, b = ci + di, cj + dj
                if (di != 0 or dj != 0 or node == start) and 0 <= a < h and 0 <= b < w \
                        and free[a, b]:
                    neighbours[count] = a * w + b
                    count += 1
        if abs(ci - g_i) <= 1 and abs(cj - g_j) <= 1:
            neighbours[count] = goal
            count += 1
        for k in range(count):
            other = neighbours[k]
            if closed[other]:
                continue
            back = parent[node]
            if _sees(free, xs[back], ys[back], xs[other], ys[other]):
                via, cost = back, g_cost[back] + math.hypot(xs[other] - xs[back],
                                                            ys[other] - ys[back])
            elif _sees(free, xs[node], ys[node], xs[other], ys[other]):
                via, cost = node, g_cost[node] + math.hypot(xs[other] - xs[node],
                                                            ys[other] - ys[node])
            else:
                continue
            if cost < g_cost[other]:
                g_cost[other] = cost
                parent[other] = via
                heapq.heappush(heap, (cost + math.hypot(gx - xs[other], gy - ys[other]),
                                      other))
    if not math.isfinite(g_cost[goal]):
        return np.empty((0, 2))
    count = 1
    node = goal
    while node != start:
        node = parent[node]
        count += 1
    path = np.empty((count, 2))
    node = goal
    for k in range(count - 1, -1, -1):
        path[k, 0], path[k, 1] = xs[node], ys[node]
        node = parent[node]
    return path


def shortest_path(grid: PlanningGrid, p_WS, p_WG) -> np.ndarray | None:
    """The any-angle shortest path (Theta*, module doc) between two points.

    Args:
        grid: the free space (:func:`geodesic_grid`).
        p_WS, p_WG: (2,) start and goal in W, meters.

    Returns:
        (K, 2) waypoints from p_WS to p_WG in W, meters, or None if the goal
        is not reachable.

    Raises:
        ValueError: if the start or the goal is not in a free cell.
    """
    ends = []
    for name, p_W in (("start", p_WS), ("goal", p_WG)):
        p_W = np.asarray(p_W, dtype=np.float64)[:2]
        cell = grid.to_cell(p_W)
        inside = all(0 <= c < n for c, n in zip(cell, grid.free.shape))
        if not (np.isfinite(p_W).all() and inside and grid.free[cell]):
            raise ValueError(f"shortest_path: the {name} {p_W.tolist()} is not in the free "
                             f"space (a free cell of the grid)")
        ends.append((p_W - grid.origin_W) / grid.resolution)
    (sx, sy), (gx, gy) = ends
    path = _theta_star(grid.free, sx, sy, gx, gy)
    if len(path) == 0:
        return None
    return grid.origin_W + grid.resolution * _pull_taut(grid.free, path)


def _pull_taut(free: np.ndarray, path: np.ndarray, reach: int = 2) -> np.ndarray:
    """Theta*'s path with each bend moved to the cell centre within ``reach``
    cells that shortens the path most while both its segments stay in
    sight, until none does (Theta* keeps a bend where the search met the
    corner, not always the best centre next to it)."""
    path = path.copy()
    offsets = [(di, dj) for di in range(-reach, reach + 1) for dj in range(-reach, reach + 1)
               if di or dj]
    moved = True
    while moved:
        moved = False
        for k in range(1, len(path) - 1):
            (ax, ay), (bx, by) = path[k - 1], path[k + 1]
            best = math.hypot(*(path[k] - path[k - 1])) + math.hypot(*(path[k + 1] - path[k]))
            for di, dj in offsets:
                x, y = path[k, 0] + dj, path[k, 1] + di
                length = math.hypot(x - ax, y - ay) + math.hypot(bx - x, by - y)
                if length < best - 1e-12 and _sees(free, ax, ay, x, y) \
                        and _sees(free, x, y, bx, by):
                    best, path[k] = length, (x, y)
                    moved = True
    return path


def geodesic_length(grid: PlanningGrid, p_WS, p_WG) -> float:
    """Length of :func:`shortest_path`, meters (inf if not reachable)."""
    path = shortest_path(grid, p_WS, p_WG)
    return math.inf if path is None else float(np.linalg.norm(np.diff(path, axis=0),
                                                                axis=1).sum())
