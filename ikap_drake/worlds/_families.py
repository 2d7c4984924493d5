"""Seeded procedural world generators, one per environment family of the paper.

Every generator is ``f(seed, *, size) -> World`` over the square drivable region
``[-size/2, size/2]^2`` (meters) and draws all its randomness from
``numpy.random.default_rng(seed)``, so the same seed gives the same world on
every machine. Obstacles are kept apart by a rejection test on their
axis-aligned footprints, which is conservative for rotated boxes.

- ``forest``: dense trees of varied radius, some rocks and fallen logs.
- ``garage``: outer walls, long partition walls with gaps, pillars, parked cars.
- ``indoor``: narrow corridors (a spine and branches) with rooms, doors and
  furniture.
- ``campus``: buildings, trees, low obstacles (benches, bollards, planters,
  low walls) and an open plaza.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ikap_drake.worlds._world import Box, Cylinder, Primitive, World

__all__ = ["DEFAULT_WORLD_SIZE", "MAX_WORLD_SIZE", "WORLD_FAMILIES", "make_world"]

DEFAULT_WORLD_SIZE = 30.0
_MIN_WORLD_SIZE = 8.0
MAX_WORLD_SIZE = 200.0
"""The largest world side, meters: its 5 cm ESDF holds 16 M cells (64 MB)."""
_WALL_THICKNESS = 0.2
_INDEX_CELL = 4.0  # side of the cells that index placed footprints, meters
_INDEX_SLACK = 1e-6  # grows the searched cells beyond the clearance by rounding's worth, m


class _Layout:
    """Obstacles placed so far, with an axis-aligned clearance test.

    The placed footprints are indexed by the square cells of side
    ``_INDEX_CELL`` meters that they overlap, so a test looks only at the
    footprints near the candidate; it gives the same answer as a test against
    every footprint."""

    def __init__(self, size: float):
        self.half = size / 2
        self.obstacles: list[Primitive] = []
        self._aabbs: list[tuple[float, float, float, float]] = []
        self._index: dict[tuple[int, int], list[int]] = {}

    @staticmethod
    def _cells(x0: float, y0: float, x1: float, y1: float):
        """The index cells (i, j) that the rectangle (x0, y0, x1, y1) overlaps."""
        i0, i1 = math.floor(x0 / _INDEX_CELL), math.floor(x1 / _INDEX_CELL)
        j0, j1 = math.floor(y0 / _INDEX_CELL), math.floor(y1 / _INDEX_CELL)
        return ((i, j) for i in range(i0, i1 + 1) for j in range(j0, j1 + 1))

    def fits(self, obstacle: Primitive, clearance: float, inside: float = 0.0) -> bool:
        """True if ``obstacle`` keeps ``clearance`` meters from every placed one
        and stays ``inside`` meters within the bounds."""
        x0, y0, x1, y1 = obstacle.aabb()
        limit = self.half - inside
        if x0 < -limit or y0 < -limit or x1 > limit or y1 > limit:
            return False
        # Every footprint closer than the clearance overlaps this grown rectangle.
        reach = clearance + _INDEX_SLACK
        for cell in self._cells(x0 - reach, y0 - reach, x1 + reach, y1 + reach):
            for index in self._index.get(cell, ()):
                a0, b0, a1, b1 = self._aabbs[index]
                gap_x = max(a0 - x1, x0 - a1, 0.0)
                gap_y = max(b0 - y1, y0 - b1, 0.0)
                if math.hypot(gap_x, gap_y) < clearance:
                    return False
        return True

    def add(self, obstacle: Primitive) -> None:
        aabb = obstacle.aabb()
        for cell in self._cells(*aabb):
            self._index.setdefault(cell, []).append(len(self._aabbs))
        self.obstacles.append(obstacle)
        self._aabbs.append(aabb)

    def try_add(self, obstacle: Primitive, clearance: float, inside: float = 0.0) -> bool:
        if self.fits(obstacle, clearance, inside):
            self.add(obstacle)
            return True
        return False

    def world(self, family: str, seed: int) -> World:
        h = self.half
        return World(family, seed, (-h, -h, h, h), tuple(self.obstacles))


def _wall(x0: float, y0: float, x1: float, y1: float, height: float,
          tag: str = "wall") -> Box:
    """An axis-aligned wall from (x0, y0) to (x1, y1) (one of them equal)."""
    length = math.hypot(x1 - x0, y1 - y0)
    yaw = 0.0 if abs(y1 - y0) < 1e-9 else math.pi / 2
    return Box(((x0 + x1) / 2, (y0 + y1) / 2), yaw,
               (length + _WALL_THICKNESS, _WALL_THICKNESS, height), tag)


def _wall_with_gaps(layout: _Layout, start: float, stop: float, at: float,
                    gaps: list[tuple[float, float]], along_x: bool, height: float):
    """Adds wall pieces along x (at y = ``at``) or along y (at x = ``at``) from
    ``start`` to ``stop``, leaving the (lo, hi) ``gaps`` open."""
    cursor = start
    for lo, hi in sorted(gaps) + [(stop, stop)]:
        if lo - cursor > 0.05:
            if along_x:
                layout.add(_wall(cursor, at, lo, at, height))
            else:
                layout.add(_wall(at, cursor, at, lo, height))
        cursor = max(cursor, hi)


def _outer_walls(layout: _Layout, height: float):
    h = layout.half
    for a, b in (((-h, -h), (h, -h)), ((-h, h), (h, h)),
                 ((-h, -h), (-h, h)), ((h, -h), (h, h))):
        layout.add(_wall(*a, *b, height))


def _xy(values) -> tuple[float, float]:
    return (float(values[0]), float(values[1]))


def _scatter(count: int, try_one: Callable[[], bool], attempts_per_item: int = 20) -> int:
    """Calls ``try_one`` until it has succeeded ``count`` times (or gives up
    after ``attempts_per_item * count`` calls); returns the successes."""
    placed = 0
    for _ in range(attempts_per_item * count):
        if placed >= count:
            break
        placed += try_one()
    return placed


def forest(seed: int, *, size: float = DEFAULT_WORLD_SIZE) -> World:
    """Dense trees (radius 0.1-0.45 m, 0.12 per m^2 where they fit) with a few
    rocks and fallen logs."""
    rng = np.random.default_rng(seed)
    layout = _Layout(size)
    h, area = layout.half, size * size
    for _ in range(int(0.015 * area)):
        log = Box(_xy(rng.uniform(-h, h, 2)), float(rng.uniform(0, math.pi)),
                  (float(rng.uniform(2.0, 4.0)), float(rng.uniform(0.3, 0.5)),
                   float(rng.uniform(0.3, 0.5))), "log")
        layout.try_add(log, clearance=1.2)
    for _ in range(int(0.01 * area)):
        rock = Cylinder(_xy(rng.uniform(-h, h, 2)), float(rng.uniform(0.3, 0.7)),
                        float(rng.uniform(0.3, 0.9)), "rock")
        layout.try_add(rock, clearance=1.0)
    _scatter(int(0.12 * area), lambda: layout.try_add(
        Cylinder(_xy(rng.uniform(-h, h, 2)), float(rng.uniform(0.1, 0.45)),
                 float(rng.uniform(4.0, 10.0)), "tree"),
        clearance=float(rng.uniform(0.9, 1.6))))
    return layout.world("forest", seed)


def garage(seed: int, *, size: float = DEFAULT_WORLD_SIZE) -> World:
    """A walled warehouse split into bays by partition walls with gaps, with
    parked cars along the walls and pillars in the aisles."""
    rng = np.random.default_rng(seed)
    layout = _Layout(size)
    h, height = layout.half, 3.0
    _outer_walls(layout, height)
    bays = max(2, round(size / 15))
    bay_width = size / bays
    walls_y = [-h + k * bay_width for k in range(1, bays)]
    gaps_x: list[list[tuple[float, float]]] = []
    for y in walls_y:
        gaps = []
        for centre in rng.choice([-0.5, 0.0, 0.5], size=rng.integers(1, 3), replace=False):
            width = float(rng.uniform(3.0, 5.0))
            centre = float(centre * (size - width - 2) + rng.uniform(-1, 1))
            gaps.append((centre - width / 2, centre + width / 2))
        gaps_x.append(gaps)
        _wall_with_gaps(layout, -h, h, y, gaps, along_x=True, height=height)
    # Cars park nose-in (4.4 m deep) where that leaves a 5 m aisle, else
    # parallel to the wall.
    nose_in = bay_width - 2 * 4.6 >= 5.0
    depth, spot = (4.4, 2.6) if nose_in else (1.8, 5.5)
    footprint = (1.8, 4.4) if nose_in else (4.4, 1.8)
    rows = [(-h, +1, [])] + [(y, side, gaps) for y, gaps in zip(walls_y, gaps_x)
                             for side in (-1, +1)] + [(h, -1, [])]
    for wall_y, side, gaps in rows:
        y = wall_y + side * (_WALL_THICKNESS / 2 + 0.2 + depth / 2)
        for x in np.arange(-h + 1.0 + spot / 2, h - 1.0 - spot / 2, spot):
            if rng.random() > 0.65 or any(lo - 1.0 < x < hi + 1.0 for lo, hi in gaps):
                continue
            car = Box((float(x), float(y)), float(rng.normal(0, 0.03)),
                      (*footprint, float(rng.uniform(1.3, 1.7))), "car")
            layout.try_add(car, clearance=0.1)
    spacing = float(rng.uniform(6.5, 8.5))
    for x in np.arange(-h + rng.uniform(0, spacing), h, spacing):
        for y in np.arange(-h + bay_width / 2, h, bay_width / 2):
            pillar = Box((float(x), float(y)), 0.0, (0.5, 0.5, height), "pillar")
            layout.try_add(pillar, clearance=1.5, inside=1.5)
    return layout.world("garage", seed)


def indoor(seed: int, *, size: float = DEFAULT_WORLD_SIZE) -> World:
    """Narrow corridors (a spine along y, branches along x) lined with rooms;
    every room has a door onto a corridor, some have doors to their
    neighbours, and most hold furniture."""
    rng = np.random.default_rng(seed)
    layout = _Layout(size)
    h, height = layout.half, 2.8
    _outer_walls(layout, height)
    corridor = float(rng.uniform(1.8, 2.4))
    spine_x = float(rng.uniform(-size / 6, size / 6))
    branches = max(1, round(size / 12))
    band = size / branches
    edges_y = [-h]
    for k in range(branches):
        y = -h + band * (k + 0.5) + float(rng.uniform(-0.1, 0.1)) * band
        edges_y += [y - corridor / 2, y + corridor / 2]
    edges_y.append(h)
    # Rows of rooms: (x0, y0, x1, y1, y of the corridor side).
    rows = []
    for k in range(0, len(edges_y), 2):
        y0, y1 = edges_y[k], edges_y[k + 1]
        for x0, x1 in ((-h, spine_x - corridor / 2), (spine_x + corridor / 2, h)):
            if x1 - x0 < 2.5 or y1 - y0 < 2.5:
                continue
            open_low, open_high = k > 0, k + 2 < len(edges_y)
            if open_low and open_high and y1 - y0 > 8.0:
                middle = (y0 + y1) / 2
                layout.add(_wall(x0, middle, x1, middle, height))
                rows += [(x0, y0, x1, middle, y0), (x0, middle, x1, y1, y1)]
            else:
                rows.append((x0, y0, x1, y1, y0 if open_low else y1))

    def door_in(lo: float, hi: float) -> tuple[float, float]:
        """A door (from, to) 1.2-1.6 m wide, at least 0.3 m from both ends of
        the wall from ``lo`` to ``hi``; one that fills the wall is centred."""
        width = min(float(rng.uniform(1.2, 1.6)), hi - lo - 0.6)
        low = lo + 0.3 + width / 2
        # A door that fills the wall leaves no room to move: its range of
        # centres is one point, whose two ends may round an ulp apart.
        centre = float(rng.uniform(low, max(low, hi - 0.3 - width / 2)))
        return (centre - width / 2, centre + width / 2)

    for x0, y0, x1, y1, door_y in rows:
        cuts = [x0]
        while x1 - cuts[-1] > 7.0:
            cuts.append(cuts[-1] + float(rng.uniform(3.5, 6.0)))
        cuts.append(x1)
        doors = [door_in(a, b) for a, b in zip(cuts[:-1], cuts[1:])]
        for (a, b), door in zip(zip(cuts[:-1], cuts[1:]), doors):
            _furnish(layout, rng, (a, y0, b, y1), ((door[0] + door[1]) / 2, door_y))
        _wall_with_gaps(layout, x0, x1, door_y, doors, along_x=True, height=height)
        for a in cuts[1:-1]:
            gaps = [door_in(y0, y1)] if rng.random() < 0.4 else []
            _wall_with_gaps(layout, y0, y1, a, gaps, along_x=False, height=height)
        for x_side in (x0, x1):
            if abs(abs(x_side) - h) > 1e-6:  # faces the spine corridor
                _wall_with_gaps(layout, y0, y1, x_side, [door_in(y0, y1)],
                                along_x=False, height=height)
    return layout.world("indoor", seed)


def _furnish(layout: _Layout, rng: np.random.Generator,
             room: tuple[float, float, float, float], door: tuple[float, float]):
    """Puts up to three pieces of furniture in ``room`` (x0, y0, x1, y1),
    keeping clear of the ``door`` centre (x, y)."""
    pieces = (("table", (1.2, 0.8, 0.75)), ("cabinet", (0.5, 1.2, 1.8)),
              ("sofa", (1.8, 0.8, 0.8)), ("desk", (1.4, 0.7, 0.75)))
    x0, y0, x1, y1 = room
    margin = 0.15 + _WALL_THICKNESS / 2
    for _ in range(int(rng.integers(0, 4))):
        tag, (sx, sy, sz) = pieces[int(rng.integers(len(pieces)))]
        if rng.random() < 0.5:
            sx, sy = sy, sx
        if x1 - x0 < sx + 2 * margin or y1 - y0 < sy + 2 * margin:
            continue
        centre = (float(rng.uniform(x0 + margin + sx / 2, x1 - margin - sx / 2)),
                  float(rng.uniform(y0 + margin + sy / 2, y1 - margin - sy / 2)))
        if math.dist(centre, door) >= 1.8 + max(sx, sy) / 2:
            layout.try_add(Box(centre, 0.0, (sx, sy, sz), tag), clearance=0.7)


def campus(seed: int, *, size: float = DEFAULT_WORLD_SIZE) -> World:
    """Buildings, trees and low obstacles (benches, bollards, planters, low
    walls) around an open plaza."""
    rng = np.random.default_rng(seed)
    layout = _Layout(size)
    h, area = layout.half, size * size
    plaza_centre = _xy(rng.uniform(-h / 2, h / 2, 2))
    plaza_radius = float(rng.uniform(3.0, 5.0)) * size / 30

    def place(obstacle: Primitive, clearance: float, inside: float = 0.0) -> bool:
        if math.dist(obstacle.center, plaza_centre) < plaza_radius + 1.0:
            return False
        return layout.try_add(obstacle, clearance, inside)

    _scatter(max(1, round(area / 250)), lambda: place(
        Box(_xy(rng.uniform(-h, h, 2)), float(rng.uniform(-0.4, 0.4)),
            (float(rng.uniform(4.0, 9.0)), float(rng.uniform(4.0, 9.0)),
             float(rng.uniform(6.0, 15.0))), "building"), clearance=3.0, inside=-1.0),
        attempts_per_item=5)

    def low_obstacle() -> bool:
        centre, yaw = _xy(rng.uniform(-h, h, 2)), float(rng.uniform(0, math.pi))
        kind = int(rng.integers(4))
        if kind == 0:
            obstacle = Box(centre, yaw, (1.6, 0.5, 0.45), "bench")
        elif kind == 1:
            obstacle = Cylinder(centre, 0.1, 0.8, "bollard")
        elif kind == 2:
            obstacle = Box(centre, yaw, (1.2, 1.2, 0.5), "planter")
        else:
            obstacle = Box(centre, yaw, (float(rng.uniform(2.0, 5.0)), 0.3, 0.6), "low_wall")
        return place(obstacle, clearance=1.2)

    _scatter(int(0.025 * area), low_obstacle)
    _scatter(int(0.035 * area), lambda: place(
        Cylinder(_xy(rng.uniform(-h, h, 2)), float(rng.uniform(0.15, 0.4)),
                 float(rng.uniform(3.0, 7.0)), "tree"), clearance=1.2))
    return layout.world("campus", seed)


WORLD_FAMILIES: dict[str, Callable[..., World]] = {
    "forest": forest, "garage": garage, "indoor": indoor, "campus": campus}


def make_world(family: str, seed: int, *, size: float = DEFAULT_WORLD_SIZE) -> World:
    """Generates the world of ``family`` for ``seed``.

    Args:
        family: one of :data:`WORLD_FAMILIES` (forest, garage, indoor, campus).
        seed: any non-negative integer; same seed, same world.
        size: side of the square drivable region, meters (8 to 200).

    Raises:
        ValueError: for an unknown family, a negative seed or a size that is
            not a number from 8 to 200.
    """
    if family not in WORLD_FAMILIES:
        raise ValueError(f"unknown world family {family!r}; valid: "
                         f"{', '.join(sorted(WORLD_FAMILIES))}")
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ValueError(f"world seed must be a non-negative integer, got {seed!r}")
    if not (isinstance(size, (int, float, np.floating, np.integer)) and math.isfinite(size)
            and _MIN_WORLD_SIZE <= size <= MAX_WORLD_SIZE):
        raise ValueError(f"make_world: size must be a number of meters from "
                         f"{_MIN_WORLD_SIZE:g} to {MAX_WORLD_SIZE:g}, got {size!r}")
    return WORLD_FAMILIES[family](int(seed), size=float(size))
