"""The kinematic oracle: Dubins distances against a brute-force scan, hybrid
A* paths checked against the analytic distance to the world's primitives
and the curvature bound, a door that needs a wide swing, a dead end that no
forward car can turn in, and the Drake system in closed loop."""

import math

import numpy as np
import pytest

from ikap_drake.diagrams import ClosedLoopConfig, build_closed_loop, run_episode
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems import KinematicOraclePlanner, Outcome
from ikap_drake.worlds import (Box, Cylinder, KinematicPlanner, World, compute_esdf,
                               dubins_to_point)

R = DEFAULT_PROFILE.turning_radius
RADIUS, MARGIN = DEFAULT_PROFILE.radius, 0.15
EMPTY = World("empty", 0, (-12.0, -12.0, 12.0, 12.0))
CLUTTER = World("clutter", 0, (-6.0, -4.0, 6.0, 4.0), (
    Box((0.0, 0.6), 0.3, (0.4, 3.0, 1.0), "wall"), Cylinder((-2.5, -1.5), 0.5, 1.0, "tree"),
    Cylinder((2.8, 1.8), 0.6, 1.0, "tree"), Box((3.0, -2.2), -0.5, (1.6, 0.8, 1.0), "car")))
# A wall along y = 0 with a 1.1 m door at x in [-0.55, 0.55]; the room below.
DOOR = World("door", 0, (-6.0, -6.0, 6.0, 4.0), (
    Box((-3.275, 0.0), 0.0, (5.45, 0.2, 2.0), "wall"),
    Box((3.275, 0.0), 0.0, (5.45, 0.2, 2.0), "wall")))
# A corridor 2.2 m wide, closed at both ends: its free band (2.2 m less twice
# the clearance) is narrower than 2 R_min, so a forward car cannot turn round.
DEAD_END = World("dead-end", 0, (-5.0, -1.1, 5.0, 1.1), (
    Box((0.0, -1.2), 0.0, (10.4, 0.2, 2.0), "wall"), Box((0.0, 1.2), 0.0, (10.4, 0.2, 2.0), "wall"),
    Box((-5.1, 0.0), 0.0, (0.2, 2.6, 2.0), "wall"), Box((5.1, 0.0), 0.0, (0.2, 2.6, 2.0), "wall")))


def _planner(world, margin=MARGIN):
    return KinematicPlanner.for_world(world, compute_esdf(world), R, RADIUS, margin=margin)


def _scan_dubins(u: float, v: float) -> float:
    """Shortest arc-straight or arc-arc path (curvature 1/R) from the origin
    heading +x to (u, v), by scanning the first arc's angle for the roots
    (linearly interpolated) of the goal's lateral offset (CS) or of its
    distance to the second circle less R (CC)."""
    best = math.inf
    angle = np.linspace(0.0, 2 * math.pi, 50_001)

    def roots(values):
        k = np.flatnonzero(np.diff(np.sign(values)) != 0)
        t = values[k] / (values[k] - values[k + 1])
        return angle[k] + t * (angle[k + 1] - angle[k])

    for side in (1.0, -1.0):
        w = side * v

        def offsets(a):  # the goal ahead of and left of the pose after a left arc `a`
            x, y = R * np.sin(a), R * (1 - np.cos(a))
            return (np.cos(a) * (u - x) + np.sin(a) * (w - y),
                    -np.sin(a) * (u - x) + np.cos(a) * (w - y))

        for a in roots(offsets(angle)[1]):
            forward = offsets(a)[0]
            if forward > 0:
                best = min(best, R * a + forward)

        def gap(a):  # a right arc `a`, then the left circle 2R from its centre
            return np.hypot(u - 2 * R * np.sin(a), w + R - 2 * R * np.cos(a)) - R

        for a in roots(gap(angle)):
            cx, cy = 2 * R * math.sin(a), -R + 2 * R * math.cos(a)
            switch = math.atan2(-math.cos(a), -math.sin(a))  # q1 - c2 = -R (sin a, cos a)
            best = min(best, R * (a + (math.atan2(w - cy, u - cx) - switch) % (2 * math.pi)))
    return best


def _analytic_distance(world: World, points: np.ndarray) -> np.ndarray:
    """Distance (N,) from points (N, 2) to the nearest footprint, from the
    primitives' geometry (no ESDF)."""
    distance = np.full(len(points), np.inf)
    for o in world.obstacles:
        d = points - o.center
        if isinstance(o, Cylinder):
            distance = np.minimum(distance, np.hypot(d[:, 0], d[:, 1]) - o.radius)
            continue
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        local = np.abs(np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1])))
        excess = local - np.array(o.size[:2]) / 2
        distance = np.minimum(distance, np.hypot(*np.maximum(excess, 0).T)
                              + np.minimum(excess.max(axis=1), 0))
    return distance


def _check_path(world, path, X_WS, p_WG, resolution=0.05):
    """Collision-free for the inflated radius (analytic distance, less the
    ESDF's one-cell error), curvature <= 1/R_min, from X_WS to p_WG."""
    X = path.X_WP
    assert np.allclose(X[0], X_WS) and np.allclose(X[-1, :2], p_WG, atol=1e-9)
    assert _analytic_distance(world, X[:, :2]).min() >= RADIUS + MARGIN - resolution
    x0, y0, x1, y1 = world.bounds
    assert (X[:, 0] >= x0 + RADIUS).all() and (X[:, 0] <= x1 - RADIUS).all()
    assert (X[:, 1] >= y0 + RADIUS).all() and (X[:, 1] <= y1 - RADIUS).all()
    steps = np.diff(X, axis=0)
    chords = np.hypot(steps[:, 0], steps[:, 1])
    assert chords.max() <= resolution + 1e-9
    # each step is an arc of constant curvature kappa <= 1/R: the chord
    # (2 sin(turn / 2) / kappa) points halfway between the headings
    turn = steps[:, 2]
    assert np.all(np.abs(turn) <= 2 * np.arcsin(np.minimum(chords / (2 * R), 1)) * (1 + 1e-6)
                  + 1e-12)
    middle = X[:-1, 2] + turn / 2
    assert np.allclose(np.arctan2(steps[:, 1], steps[:, 0]),
                       np.arctan2(np.sin(middle), np.cos(middle)), atol=1e-6)
    assert path.length == pytest.approx(np.sum(
        [abs(s) for _, s in path.arcs]), rel=1e-12) and path.length >= chords.sum() - 1e-9
    assert all(abs(kappa) <= 1 / R + 1e-12 for kappa, _ in path.arcs)


@pytest.mark.parametrize("goal", [(5.0, 0.0), (R, R), (0.0, 2 * R), (3.0, 4.0), (-4.0, 1.0),
                                  (-2.0, -6.0), (0.4, 1.2), (-0.3, -1.0), (1.0, -0.8)])
def test_dubins_to_point_is_the_shortest_arc_straight_or_arc_arc_path(goal):
    length, arcs = dubins_to_point([0.0, 0.0, 0.0], goal, R)
    assert sum(s for _, s in arcs) == pytest.approx(length)
    if goal in ((R, R), (0.0, 2 * R)):  # on the turning circle: a quarter and a half turn
        assert length == pytest.approx(R * math.pi * (0.5 if goal[1] == R else 1.0))
    else:  # (the scan misses the double root of a goal on the circle)
        assert length == pytest.approx(_scan_dubins(*goal), abs=1e-4)
    if goal == (5.0, 0.0):
        assert length == pytest.approx(5.0)


def test_on_an_empty_world_the_path_has_the_dubins_length():
    planner = _planner(EMPTY)
    for X_WS, p_WG in (([0.0, 0.0, 0.0], [-4.0, 1.0]), ([1.0, 2.0, 2.0], [5.0, -3.0]),
                       ([-3.0, -3.0, -1.0], [-3.5, -2.0])):
        path = planner.plan(X_WS, p_WG)
        _check_path(EMPTY, path, X_WS, p_WG)
        X = np.array(X_WS)
        u, v = (np.array(p_WG) - X[:2]) @ np.array([[math.cos(X[2]), -math.sin(X[2])],
                                                     [math.sin(X[2]), math.cos(X[2])]])
        assert path.length == pytest.approx(_scan_dubins(u, v), abs=1e-4)


def test_paths_among_obstacles_keep_the_clearance_and_the_curvature_bound():
    planner = _planner(CLUTTER)
    rng = np.random.default_rng(3)
    found = 0
    while found < 6:
        X_WS = np.array([*rng.uniform((-5.5, -3.5), (5.5, 3.5)), rng.uniform(-math.pi, math.pi)])
        p_WG = rng.uniform((-5.5, -3.5), (5.5, 3.5))
        if min(_analytic_distance(CLUTTER, np.array([X_WS[:2], p_WG]))) < RADIUS + MARGIN + 0.1:
            continue
        path = planner.plan(X_WS, p_WG)
        if path is not None:
            _check_path(CLUTTER, path, X_WS, p_WG)
            assert path.length >= dubins_to_point(X_WS, p_WG, R)[0] - 1e-9
            found += 1


def test_a_door_too_narrow_to_enter_from_alongside_is_reached_by_swinging_wide():
    planner = _planner(DOOR)
    X_WS, p_WG = np.array([0.0, -1.0, 0.0]), np.array([0.0, 2.0])
    path = planner.plan(X_WS, p_WG)
    _check_path(DOOR, path, X_WS, p_WG)
    crossing = np.flatnonzero(np.diff(np.sign(path.X_WP[:, 1])) != 0)
    assert len(crossing) == 1 and abs(path.X_WP[crossing[0], 0]) < 0.55  # through the door
    assert path.X_WP[:, 1].min() < X_WS[1] - 1.0  # it swung away from the wall first
    assert path.length > dubins_to_point(X_WS, p_WG, R)[0] + 1.0


def test_a_u_turn_in_a_dead_end_narrower_than_two_turning_radii_is_unreachable():
    planner = _planner(DEAD_END)
    assert planner.plan([2.0, 0.0, 0.0], [-2.0, 0.0]) is None
    assert planner.plan([-2.0, 0.0, 0.0], [2.0, 0.0]) is not None  # ahead: reachable
    assert planner.plan([0.0, 0.0, 0.0], [0.0, 1.0]) is None  # the goal is too close to a wall


def _loop(world, planner, fallback=None):
    oracle = KinematicOraclePlanner(planner, speed=DEFAULT_PROFILE.max_speed, fallback=fallback)
    return build_closed_loop(world=world, planner=oracle, config=ClosedLoopConfig(
        controller="mpc"), esdf=planner.esdf)


def test_the_system_drives_the_dubins_plant_through_the_door_and_repeats_itself():
    start, goal = [0.0, -1.0, 0.0], [0.0, 2.0]
    wide = _planner(DOOR, margin=0.4)  # 0.7 m from both jambs: more than half the door
    assert wide.plan(start, goal) is None
    loop = _loop(DOOR, wide, fallback=_planner(DOOR))  # the fallback finds the path
    result = run_episode(loop, X_WB_start=start, p_WG=goal, max_time=30.0)
    assert result.outcome is Outcome.REACHED_GOAL, result.reason
    assert _analytic_distance(DOOR, result.path[:, :2]).min() > RADIUS
    assert result.path[:, 1].min() < -2.0
    again = run_episode(loop, X_WB_start=start, p_WG=goal, max_time=30.0)
    assert np.array_equal(again.path, result.path)  # the route lives in the Context


def test_an_unreachable_goal_holds_the_vehicle_without_an_exception():
    result = run_episode(_loop(DEAD_END, _planner(DEAD_END)), X_WB_start=[2.0, 0.0, 0.0],
                         p_WG=[-2.0, 0.0], max_time=4.0)
    assert result.outcome in (Outcome.TIMEOUT, Outcome.DEADLOCK)
    assert np.abs(result.path[:, :2] - [2.0, 0.0]).max() < 0.05
