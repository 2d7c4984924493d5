"""The any-angle geodesic against closed forms and the grid paths."""

import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from ikap_drake.data import world_seed
from ikap_drake.worlds import (DEFAULT_ROBOT_RADIUS, Box, Cylinder, World, compute_esdf,
                               geodesic_grid, geodesic_length, make_world, sample_start_goal,
                               shortest_path)

CELL = 0.1
RADIUS = DEFAULT_ROBOT_RADIUS


def _sees_free_space(esdf, path, radius):
    """Every point along the path (every 1 cm) keeps at least ``radius`` less
    the grid's half cell, its half diagonal and the ESDF's cell from the
    obstacles."""
    points = np.concatenate([np.linspace(a, b, max(2, int(np.linalg.norm(b - a) / 0.01)))
                             for a, b in zip(path[:-1], path[1:])])
    return esdf.distance(points).min() >= radius - CELL / 2 - CELL / math.sqrt(2) - esdf.resolution


def test_in_an_empty_world_it_is_the_straight_line():
    grid = geodesic_grid(World("open", 0, (-10.0, -10.0, 10.0, 10.0)))
    for start, goal in (((-5.0, -3.0), (6.0, 4.2)), ((-8.03, 7.9), (8.4, -7.77)),
                        ((0.0, 0.0), (0.0, 0.0))):
        assert geodesic_length(grid, start, goal) == pytest.approx(math.dist(start, goal),
                                                                   abs=1e-9)


def test_around_a_disc_it_is_tangent_arc_tangent_within_a_cell():
    disc = 1.0
    world = World("disc", 0, (-10.0, -10.0, 10.0, 10.0), (Cylinder((0.0, 0.0), disc, 2.0),))
    grid = geodesic_grid(world)
    rho = disc + RADIUS  # the inflated disc
    for d_s, d_g, turn in ((6.0, 6.0, math.pi), (4.0, 7.0, 0.9 * math.pi),
                           (5.0, 3.0, 0.85 * math.pi)):
        start = np.array([-d_s, 0.0])
        goal = d_g * np.array([-math.cos(turn), math.sin(turn)])
        # tangent lengths, and the arc between the tangent points
        arc = turn - math.acos(rho / d_s) - math.acos(rho / d_g)
        assert arc > 0  # the straight segment is blocked
        expected = math.sqrt(d_s ** 2 - rho ** 2) + math.sqrt(d_g ** 2 - rho ** 2) + rho * arc
        assert geodesic_length(grid, start, goal) == pytest.approx(expected, abs=CELL)


def _taut_string_around_box(start, goal, box, radius):
    """Length of the shorter way from start to goal around a box inflated by
    ``radius`` (a rounded rectangle, convex) that blocks the segment: the
    shorter of the two chains of the convex hull of the box and the ends."""
    (x0, y0), (x1, y1) = box
    angles = np.linspace(0.0, 2 * math.pi, 4000, endpoint=False)
    circle = radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    corners = np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
    points = np.concatenate([c + circle for c in corners] + [[start, goal]])
    hull = list(ConvexHull(points).vertices)
    k = hull.index(len(points) - 2)
    hull = hull[k:] + hull[:k] + [hull[k]]  # from the start around and back
    split = hull.index(len(points) - 1)
    chains = [points[hull[:split + 1]], points[hull[split:]]]
    return min(float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) for c in chains)


def test_through_a_gap_it_is_the_taut_string_around_the_inflated_corner():
    # a wall along y = 0 (0.2 m thick) from x = -10 to 0 and from 2 to 10: a 2 m gap
    wall = [Box((-5.0, 0.0), 0.0, (10.0, 0.2, 2.0)), Box((6.0, 0.0), 0.0, (8.0, 0.2, 2.0))]
    world = World("gap", 0, (-10.0, -10.0, 10.0, 10.0), tuple(wall))
    grid = geodesic_grid(world)
    start, goal = np.array([-4.0, -3.0]), np.array([-2.0, 4.0])
    # the path bends around the left wall's end, the box [-10, 0] x [-0.1, 0.1]
    expected = _taut_string_around_box(start, goal, ((-10.0, -0.1), (0.0, 0.1)), RADIUS)
    assert expected > math.dist(start, goal) + 0.5
    assert geodesic_length(grid, start, goal) == pytest.approx(expected, abs=CELL)
    # and the path's two long segments pass the corner on the gap's side
    path = shortest_path(grid, start, goal)
    assert path[1:-1, 0].min() > 0.0


@pytest.mark.parametrize("family", ["forest", "garage", "indoor", "campus"])
def test_in_procedural_worlds_it_lies_between_the_straight_line_and_the_grid_path(family):
    world = make_world(family, world_seed(0, family, 0, split="eval"))
    esdf = compute_esdf(world)
    grid = geodesic_grid(world, esdf)
    pairs = sample_start_goal(world, np.random.default_rng(3), num_pairs=6, min_distance=4.0,
                              goals_per_start=2)
    for pair in pairs:
        path = shortest_path(grid, pair.X_WS[:2], pair.p_WG)
        length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        assert math.dist(pair.X_WS[:2], pair.p_WG) - 1e-9 <= length <= pair.length + 1e-9
        assert np.allclose(path[0], pair.X_WS[:2]) and np.allclose(path[-1], pair.p_WG)
        assert _sees_free_space(esdf, path, RADIUS)


def test_unreachable_goals_and_points_in_obstacles():
    world = World("split", 0, (-5.0, -5.0, 5.0, 5.0), (Box((0.0, 0.0), 0.0, (0.4, 12.0, 2.0)),))
    grid = geodesic_grid(world)
    assert geodesic_length(grid, (-3.0, 0.0), (3.0, 0.0)) == math.inf
    assert shortest_path(grid, (-3.0, 0.0), (3.0, 0.0)) is None
    with pytest.raises(ValueError, match="the goal \\[0.0, 1.0\\] is not in the free space"):
        shortest_path(grid, (-3.0, 0.0), (0.0, 1.0))
