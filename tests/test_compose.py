"""The closed loop added to a user's own Diagram: with the user's systems
around it, or only its camera and planner in front of the user's plant and
controller; ``build_closed_loop`` equals the loop added and exported by hand."""

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from ikap_drake import _threads
from ikap_drake.diagrams import (CAMERA_AND_PLANNER_NAMES, CLOSED_LOOP_NAMES, ClosedLoopConfig,
                                 PlantConfig, add_camera_and_planner, add_closed_loop,
                                 build_closed_loop, run_episode)
from ikap_drake.evaluation._planners import CHECKPOINT_DIR
from ikap_drake.planning import load_planner
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems import (DepthCameraConfig, Outcome, PidTracker, ReferencePathLogger,
                                ScriptedPlanner)
from ikap_drake.worlds import Cylinder, World, make_world

FIELD = World("field", 0, (-10.0, -10.0, 10.0, 10.0), (Cylinder((3.0, 4.0), 0.4, 2.0),))
SMALL = ClosedLoopConfig(controller="pid", camera=DepthCameraConfig(width=64, height=36))
GOAL = np.array([6.0, 1.0])


def _simulate(diagram, monitor, plant, X_WB_start, max_time, goal_port=None):
    """Simulates a user's Diagram as ``run_episode`` does: one torch thread,
    the monitor ending the episode; returns the root context."""
    simulator = Simulator(diagram)
    if monitor is not None:
        simulator.set_monitor(monitor.simulator_monitor)
    context = simulator.get_mutable_context()
    plant.set_pose(plant.GetMyMutableContextFromRoot(context), X_WB_start)
    if goal_port is not None:
        goal_port.FixValue(context, GOAL)
    with _threads.torch_threads(1):
        simulator.Initialize()
        simulator.AdvanceTo(max_time)
    return context


def _structure(diagram) -> list:
    """The Diagram's systems (name, type) in order and its connections by name."""
    def name(system, port):
        return f"{system.get_name()}:{port}"
    return [[(s.get_name(), type(s).__name__) for s in diagram.GetSystems()],
            sorted((name(*src), name(*dst)) for dst, src in diagram.connection_map().items())]


def test_the_loop_composes_with_a_users_goal_source_and_logger():
    builder = DiagramBuilder()
    goal = builder.AddNamedSystem("my_goal", ConstantVectorSource(GOAL))
    parts = add_closed_loop(builder, world=FIELD, config=SMALL)
    for port in parts.get_goal_input_ports():
        builder.Connect(goal.get_output_port(), port)
    mine = LogVectorOutput(parts.output_ports()["state"], builder, publish_period=0.1)
    mine.set_name("my_state_logger")
    diagram = builder.Build()
    assert diagram.num_input_ports() == diagram.num_output_ports() == 0  # nothing exported
    context = _simulate(diagram, parts.monitor, parts.plant, [0.0, 0.0, 0.0], 20.0)
    outcome, _ = parts.monitor.outcome(parts.monitor.GetMyContextFromRoot(context))
    assert outcome is Outcome.REACHED_GOAL  # the monitor ended it, at the user's goal
    final = parts.plant.get_state_output_port().Eval(parts.plant.GetMyContextFromRoot(context))
    assert np.linalg.norm(final[:2] - GOAL) <= SMALL.monitor.goal_tolerance + 0.05
    ours, theirs = mine.FindLog(context), parts.state_logger.FindLog(context)
    assert ours.num_samples() == pytest.approx(context.get_time() / 0.1, abs=1.01)
    # Every 0.1 s sample of the user's logger is the loop's own 20 ms sample
    # at the same time.
    index = np.searchsorted(theirs.sample_times(), ours.sample_times() - 1e-9)
    np.testing.assert_allclose(theirs.sample_times()[index], ours.sample_times(), atol=1e-12)
    np.testing.assert_allclose(theirs.data()[:, index], ours.data(), atol=1e-9)


def test_a_taken_name_is_refused_before_anything_is_added():
    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", ConstantVectorSource([0.0]))
    with pytest.raises(ValueError, match=r"^add_closed_loop: the builder already has systems "
                                         r"named plant;") as error:
        add_closed_loop(builder, world=FIELD, config=SMALL)
    assert "\n" not in str(error.value) and all(name in str(error.value)
                                                for name in CLOSED_LOOP_NAMES)
    assert len(builder.GetSystems()) == 1
    with pytest.raises(ValueError, match="add_camera_and_planner: planner must be a Planner"):
        add_camera_and_planner(DiagramBuilder(), world=FIELD, planner="ikap")


def test_the_camera_and_planner_drive_a_users_own_plant_and_controller():
    planner = load_planner(CHECKPOINT_DIR / "ikap_cpu.pt")
    builder = DiagramBuilder()
    parts = add_camera_and_planner(builder, world=FIELD, planner=planner, config=SMALL)
    plant = builder.AddNamedSystem("my_plant",
                                   PlantConfig.from_profile(parts.profile).make_plant())
    tracker = builder.AddNamedSystem("my_tracker", PidTracker(plant.model))
    plans = builder.AddNamedSystem("my_plans", ReferencePathLogger())
    state = plant.get_state_output_port()
    for port in (parts.get_X_WB_input_port(), parts.get_state_input_port(),
                 tracker.GetInputPort("state")):
        builder.Connect(state, port)
    builder.Connect(tracker.GetOutputPort("actuation"), plant.get_actuation_input_port())
    for port in (tracker.GetInputPort("reference_path"), plans.get_reference_path_input_port()):
        builder.Connect(parts.get_reference_path_output_port(), port)
    builder.Connect(parts.get_collision_probability_output_port(),
                    plans.get_collision_probability_input_port())
    goal_index = builder.ExportInput(parts.get_goal_input_port(), "goal")
    poses = LogVectorOutput(state, builder, publish_period=0.02)
    diagram = builder.Build()
    context = _simulate(diagram, None, plant, [0.0, 0.0, 0.0], 3.0,
                        diagram.get_input_port(goal_index))
    log = plans.FindLog(context)
    assert 30 <= len(log.plans) == len(log.collision_probabilities) <= 31  # at 10 Hz
    times, path = poses.FindLog(context).sample_times(), poses.FindLog(context).data().T
    for plan in log.plans[::5]:  # each plan starts where it was made
        k = np.argmin(abs(times - plan.start_time))
        np.testing.assert_allclose(plan.X_WP[0, :2], path[k, :2], atol=1e-9)
    assert np.linalg.norm(path[-1, :2] - GOAL) < np.linalg.norm(GOAL) - 1.5  # toward the goal


def test_build_closed_loop_is_add_closed_loop_with_the_ports_exported():
    world = make_world("forest", 3, size=12.0)
    planner = load_planner(CHECKPOINT_DIR / "ikap_cpu.pt")
    config = SMALL.with_controller("mpc")
    start, max_time = np.array([-4.0, -4.0, 0.7]), 4.0
    loop = build_closed_loop(world=world, planner=planner, config=config)
    result = run_episode(loop, X_WB_start=start, p_WG=GOAL, max_time=max_time)

    builder = DiagramBuilder()
    parts = add_closed_loop(builder, world=world, planner=planner, config=config)
    goal = parts.export_goal(builder)
    for name, port in parts.output_ports().items():
        builder.ExportOutput(port, name)
    diagram = builder.Build()
    assert _structure(diagram) == _structure(loop.diagram)
    context = _simulate(diagram, parts.monitor, parts.plant, start, max_time,
                        diagram.get_input_port(goal))
    log = parts.state_logger.FindLog(context)
    assert len(result.plans) > 30 and log.num_samples() > 150
    np.testing.assert_allclose(log.sample_times(), result.times[:log.num_samples()], atol=1e-12)
    np.testing.assert_allclose(log.data().T, result.path[:log.num_samples()], atol=1e-12)
    by_hand = parts.reference_logger.FindLog(context).plans
    assert len(by_hand) == len(result.plans)
    np.testing.assert_allclose(by_hand[-1].X_WP, result.plans[-1].X_WP, atol=1e-12)


def test_the_camera_and_planner_join_a_users_scene_graph():
    builder = DiagramBuilder()
    scene_graph = builder.AddNamedSystem("my_scene_graph", SceneGraph())
    parts = add_camera_and_planner(builder, world=FIELD, planner=ScriptedPlanner(),
                                   config=SMALL, scene_graph=scene_graph)
    assert parts.rig.scene_graph is scene_graph and parts.profile == DEFAULT_PROFILE
    assert [system.get_name() for system in builder.GetSystems()] == [
        "my_scene_graph", *CAMERA_AND_PLANNER_NAMES[1:]]
