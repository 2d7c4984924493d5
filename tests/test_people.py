"""Walking people: their paths stay in free space, the camera sees them where
they are (against the analytic ray-cylinder distance), the monitor tells a
collision with a person from one with the world, and the config."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from ikap_drake.diagrams import (CLOSED_LOOP_NAMES, PEOPLE_NAME, ClosedLoopConfig, PlantConfig,
                                 add_camera_and_planner, build_closed_loop, run_episode)
from ikap_drake.evaluation import NavigationConfig
from ikap_drake.paths import ReferencePath
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems import (DepthCameraConfig, EpisodeMonitor, MonitorConfig, Outcome,
                                PeopleConfig, ScriptedPlanner, add_people,
                                add_world_and_depth_camera, walk_people)
from ikap_drake.worlds import Box, World, compute_esdf, make_world

EMPTY = World("empty", 0, (-10.0, -10.0, 10.0, 10.0))
CAMERA = DepthCameraConfig(width=65, height=9)  # odd: the middle column is the optical axis
DUBINS = PlantConfig(DEFAULT_PROFILE.replace(model="dubins"))
SPEED = DUBINS.profile.max_speed
NO_END = MonitorConfig(goal_tolerance=None, deadlock_window=None, untrackable_duration=None)


def legs_clearance(walks, esdf) -> float:
    s = np.linspace(0.0, 1.0, 41)[None, :, None]
    return min(float(esdf.distance((p[:-1, None] + s * np.diff(p, axis=0)[:, None]).reshape(
        -1, 2)).min()) for p in walks.points)


def test_paths_are_seeded_stay_off_obstacles_keep_away_from_the_start_and_walk_in_speed():
    world = make_world("forest", 3, size=16.0)
    esdf = compute_esdf(world)
    config = PeopleConfig(count=3, horizon=40.0, seed=5)
    start = np.array([0.5, 0.5])
    walks = walk_people(config, world, esdf, start=start)
    assert legs_clearance(walks, esdf) >= config.radius + 0.05
    for times, points in zip(walks.times, walks.points):
        assert times[0] == 0 and times[-1] >= 40.0 and (np.diff(times) > 0).all()
        assert np.linalg.norm(points[0] - start) >= 2.0
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        speeds = steps[steps > 0] / np.diff(times)[steps > 0]
        assert speeds.min() >= 0.5 - 1e-9 and speeds.max() <= 1.5 + 1e-9
    again = walk_people(config, world, esdf, start=start)
    fewer = walk_people(config.replace(count=2), world, esdf, start=start)
    other = walk_people(config.replace(seed=6), world, esdf, start=start)
    assert all(np.array_equal(a, b) for a, b in zip(walks.points, again.points))
    assert all(np.array_equal(a, b) for a, b in zip(walks.points, fewer.points))  # per person
    assert not np.array_equal(walks.points[0], other.points[0])
    assert walks.positions(1e6).shape == (3, 2)


def test_a_crossing_person_passes_the_segment_when_the_robot_would():
    start, goal = np.array([-6.0, 0.0]), np.array([6.0, 0.0])
    walks = walk_people(PeopleConfig(count=2, crossing=2), EMPTY, compute_esdf(EMPTY),
                        start=start, goal=goal, max_speed=SPEED)
    for k, fraction in enumerate((1 / 3, 2 / 3)):
        c = start + fraction * (goal - start)
        t_c = np.linalg.norm(c - start) / SPEED
        assert walks.positions(t_c)[k] == pytest.approx(c, abs=1e-9)
        assert np.linalg.norm(walks.positions(t_c - 1.0)[k] - c) > 0.4  # it walks in


def render_at(t: float, people: PeopleConfig, world: World = EMPTY):
    """The People system's positions at t and, from 2 m away looking at
    person 0, the camera's middle row and its pose."""
    builder = DiagramBuilder()
    rig = add_world_and_depth_camera(builder, world=world, camera=CAMERA, robot_radius=None)
    system = add_people(builder, rig.scene_graph, people, world, compute_esdf(world))
    builder.ExportInput(rig.get_X_WB_input_port(), "X_WB")
    builder.ExportOutput(rig.get_depth_image_output_port(), "depth")
    builder.ExportOutput(system.get_positions_output_port(), "p_WP")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    context.SetTime(t)
    p_WP = diagram.GetOutputPort("p_WP").Eval(context).reshape(-1, 2)
    away = -p_WP[0] / np.linalg.norm(p_WP[0])
    camera = p_WP[0] + 2.0 * away
    X_WB = np.array([*camera, math.atan2(-away[1], -away[0])])
    diagram.GetInputPort("X_WB").FixValue(context, X_WB)
    depth = diagram.GetOutputPort("depth").Eval(context).data[CAMERA.height // 2, :, 0]
    return p_WP, X_WB, np.array(depth)


def ray_cylinder_depth(X_WB, centre, radius) -> np.ndarray:
    """The Z-depth of each middle-row pixel's ray to the cylinder (inf: missed)."""
    f, (cx, _) = CAMERA.focal_length, CAMERA.principal_point
    lateral = (np.arange(CAMERA.width) - cx) / f  # x_C / z_C, +x_C to the robot's right
    yaw = X_WB[2]
    forward, right = np.array([math.cos(yaw), math.sin(yaw)]), np.array([math.sin(yaw),
                                                                         -math.cos(yaw)])
    depths = []
    for a in lateral:
        d = forward + a * right  # per unit of z_C
        o = X_WB[:2] - centre
        qa, qb, qc = d @ d, 2 * o @ d, o @ o - radius ** 2
        disc = qb * qb - 4 * qa * qc
        depths.append((-qb - math.sqrt(disc)) / (2 * qa) if disc > 0 else math.inf)
    return np.array(depths)


def test_the_camera_sees_a_walking_person_where_it_is_at_two_times():
    people = PeopleConfig(count=1, seed=2)
    seen = []
    for t in (3.0, 9.0):
        p_WP, X_WB, depth = render_at(t, people)
        expected = ray_cylinder_depth(X_WB, p_WP[0], people.radius)
        hit = np.isfinite(expected)
        # Pixels whose neighbours agree on hitting (off the silhouette's edge).
        inner = hit & np.roll(hit, 1) & np.roll(hit, -1)
        outer = ~hit & ~np.roll(hit, 1) & ~np.roll(hit, -1)
        assert inner.sum() >= 5 and outer.sum() >= 5
        assert depth[inner] == pytest.approx(expected[inner], abs=0.01)
        assert np.isinf(depth[outer]).all()
        assert depth[CAMERA.width // 2] == pytest.approx(2.0 - people.radius, abs=0.005)
        seen.append(p_WP[0])
    assert np.linalg.norm(seen[1] - seen[0]) > 1.0  # it moved between the two frames


def monitor_outcome(p_WB, people_path, times, max_time=6.0, esdf=None):
    """The monitor's outcome for a robot standing at p_WB and one person
    moving linearly through ``people_path`` at ``times``."""
    builder = DiagramBuilder()
    monitor = builder.AddSystem(EpisodeMonitor(NO_END, esdf, people=PeopleConfig(count=1)))
    state = builder.AddSystem(ConstantVectorSource([*p_WB, 0.0]))
    goal = builder.AddSystem(ConstantVectorSource([100.0, 100.0]))
    person = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        times, np.asarray(people_path, dtype=np.float64).T)))
    builder.Connect(state.get_output_port(), monitor.get_state_input_port())
    builder.Connect(goal.get_output_port(), monitor.get_goal_input_port())
    builder.Connect(person.get_output_port(), monitor.get_people_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    monitor.get_reference_path_input_port().FixValue(
        monitor.GetMyMutableContextFromRoot(simulator.get_mutable_context()),
        ReferencePath.empty())
    simulator.set_monitor(monitor.simulator_monitor)
    simulator.AdvanceTo(max_time)
    context = monitor.GetMyContextFromRoot(simulator.get_context())
    return (*monitor.outcome(context), simulator.get_context().get_time(),
            monitor.reason(context))


def test_a_person_walking_into_a_stopped_robot_is_a_person_collision():
    # 1 m/s from x = 3 toward a robot at the origin: the discs (0.25 + 0.3 m)
    # touch at t = 2.45 s; the first 20 ms check after it, at 2.46 s, decides
    # and the simulation stops at the end of that step.
    outcome, measure, time, reason = monitor_outcome([0.0, 0.0], [[3.0, 0.0], [-3.0, 0.0]],
                                                     [0.0, 6.0])
    assert outcome is Outcome.COLLISION_PERSON
    assert time == pytest.approx(2.48, abs=1e-6)
    assert measure == pytest.approx(3.0 - 2.46 - 0.25, abs=1e-6)
    assert reason.startswith("collision_person: ") and "\n" not in reason
    # Passing 1 m to the side: no contact.
    outcome, *_ = monitor_outcome([0.0, 0.0], [[3.0, 1.0], [-3.0, 1.0]], [0.0, 6.0])
    assert outcome is Outcome.RUNNING


def test_a_crossing_person_meets_the_straight_driving_robot_in_the_closed_loop():
    config = ClosedLoopConfig(controller="pid", plant=DUBINS, camera=CAMERA,
                              people=PeopleConfig(count=2, crossing=1))
    loop = build_closed_loop(world=EMPTY, planner=ScriptedPlanner(speed=SPEED), config=config)
    names = [system.get_name() for system in loop.diagram.GetSystems()]
    assert set(names) == {*CLOSED_LOOP_NAMES, PEOPLE_NAME}
    result = run_episode(loop, X_WB_start=[-6.0, 0.0, 0.0], p_WG=[6.0, 0.0], max_time=12.0)
    assert result.outcome is Outcome.COLLISION_PERSON
    walks = loop.people.walks(loop.people.GetMyContextFromRoot(loop.simulator.get_context()))
    p_WP = walks.positions(result.time)
    gaps = np.linalg.norm(p_WP - result.path[-1, :2], axis=1)
    assert gaps.min() < config.people.radius + config.monitor.robot_radius
    # At the crossing point, the segment's middle, when the robot gets there.
    assert np.linalg.norm(result.path[-1, :2]) < 1.0
    assert result.time == pytest.approx(6.0 / SPEED, abs=0.6)
    assert result.to_dict()["config"]["people"]["crossing"] == 1


def test_driving_into_a_wall_with_people_elsewhere_is_a_world_collision():
    world = World("wall", 0, (-10.0, -10.0, 10.0, 10.0),
                  (Box((2.0, 0.0), 0.0, (0.4, 4.0, 1.0), "wall"),))
    people = PeopleConfig(count=2, seed=1)
    config = ClosedLoopConfig(controller="pid", plant=DUBINS, camera=CAMERA, people=people)
    loop = build_closed_loop(world=world, planner=ScriptedPlanner(speed=SPEED), config=config)
    result = run_episode(loop, X_WB_start=[-2.0, 0.0, 0.0], p_WG=[6.0, 0.0], max_time=10.0)
    assert result.outcome is Outcome.COLLISION
    walks = loop.people.walks(loop.people.GetMyContextFromRoot(loop.simulator.get_context()))
    gaps = [np.linalg.norm(walks.positions(t) - p[:2], axis=1).min()
            for t, p in zip(result.times, result.path)]
    assert min(gaps) > people.radius + config.monitor.robot_radius  # elsewhere throughout


def test_people_off_leave_the_loop_and_its_config_as_they_were():
    config = ClosedLoopConfig(camera=CAMERA)
    assert "people" not in config.to_dict()
    loop = build_closed_loop(world=EMPTY, config=config)
    assert [s.get_name() for s in loop.diagram.GetSystems()] == list(CLOSED_LOOP_NAMES)
    assert loop.people is None and len(loop.get_goal_input_ports()) == 2
    on = ClosedLoopConfig(people=PeopleConfig(count=2, speed=[0.6, 1.0]))
    assert ClosedLoopConfig.from_dict(on.to_dict()) == on
    assert NavigationConfig(people=3).loop("mpc").people == PeopleConfig(count=3, crossing=1)
    assert NavigationConfig().loop("mpc").people is None
    assert "people" not in NavigationConfig().to_dict()
    assert NavigationConfig(people=3).to_dict()["people"] == 3
    with pytest.raises(ValueError, match=r"^add_camera_and_planner: config.people"):
        add_camera_and_planner(DiagramBuilder(), world=EMPTY, config=on)


@pytest.mark.parametrize("data, message", [
    ({"count": 0}, r"^PeopleConfig: count must be an integer >= 1, got 0$"),
    ({"speed": [1.5, 0.5]}, r"^PeopleConfig: speed must be \(min, max\) m/s"),
    ({"speed": [1.0]}, r"^PeopleConfig: speed must be \(min, max\) m/s"),
    ({"count": 2, "crossing": 3}, r"^PeopleConfig: crossing must be at most count \(2\)"),
    ({"radius": -0.1}, r"^PeopleConfig: radius must be a positive number"),
    ({"legs": 2}, r"^ClosedLoopConfig.people: unknown field\(s\) legs; valid fields: count"),
])
def test_a_bad_people_config_fails_with_one_line_naming_the_field(data, message):
    with pytest.raises(ValueError, match=message) as error:
        ClosedLoopConfig.from_dict({"people": data})
    assert "\n" not in str(error.value)
