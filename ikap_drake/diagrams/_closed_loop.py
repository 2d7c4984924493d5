"""The closed-loop Diagram: world + camera + planner + controller + plant.

::

                 +-------------------------------------------------+
                 |                                                 v
    goal --> [planner] --reference_path--> [controller] --actuation--> [plant] --state--+
                 ^ depth_image                    ^ state                                |
                 |                                |                                      |
    [scene_graph + RgbdSensor] <--X_WB-- [pose source] <---------------------------------+
                 |
                 +--> [monitor] (state, reference_path, goal[, geometry_query]) --> outcome

plus a :class:`~ikap_drake.systems.ReferencePathLogger`, ``VectorLogSink``
loggers of the state and the actuation, and optionally Meshcat. Every block
that closes the loop outputs state (plant: continuous; controller: discrete;
planner: abstract), so there is no algebraic loop; the camera renders only
when the planner samples it.
"""

from __future__ import annotations

from dataclasses import dataclass

from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem, System
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from ikap_drake.diagrams._config import ClosedLoopConfig, build_tracker
from ikap_drake.planning import Planner
from ikap_drake.profile import DEFAULT_PROFILE, RobotProfile
from ikap_drake.systems import (PLANNER, TRACKER, DepthCameraRig, EpisodeMonitor, PlannerSystem,
                                ReferencePathLogger, ReferencePathVisualizer, ScriptedPlanner,
                                VehiclePlant, add_world_and_depth_camera, update_period)
from ikap_drake.worlds import Esdf, World, compute_esdf

__all__ = ["ClosedLoop", "build_closed_loop"]

@dataclass(frozen=True)
class ClosedLoop:
    """A built closed loop and handles to its parts.

    Args:
        diagram: the Diagram (input ``goal``; outputs ``state``,
            ``actuation``, ``reference_path``, ``collision_probability``,
            ``outcome``).
        config: what it was built from.
        profile: the planner's robot profile (the default one for a
            scripted planner).
        world, esdf: the world and its signed distance field.
        rig: the camera rig (SceneGraph, sensor, pose source).
        plant, controller, planner, monitor: the blocks.
        reference_logger, state_logger, actuation_logger: the recordings.
        simulator: the Simulator (its monitor is the EpisodeMonitor's) that
            :func:`~ikap_drake.diagrams.run_episode` reuses for every episode.
        meshcat, visualizer: Meshcat and its visualizer, or None.
    """

    diagram: Diagram
    config: ClosedLoopConfig
    profile: RobotProfile
    world: World
    esdf: Esdf
    rig: DepthCameraRig
    plant: VehiclePlant
    controller: System
    planner: System
    monitor: EpisodeMonitor
    reference_logger: ReferencePathLogger
    state_logger: VectorLogSink
    actuation_logger: VectorLogSink
    simulator: Simulator
    meshcat: Meshcat | None = None
    visualizer: MeshcatVisualizer | None = None

    def get_goal_input_port(self):
        return self.diagram.GetInputPort("goal")


def _planner_block(planner, config: ClosedLoopConfig) -> LeafSystem:
    if planner is None:
        return ScriptedPlanner(period=config.planner_period,
                               reference_dt=config.reference_dt or DEFAULT_PROFILE.dt)
    if isinstance(planner, Planner):
        return PlannerSystem(planner, period=config.planner_period,
                             reference_dt=config.reference_dt, recovery=config.recovery)
    if isinstance(planner, System):
        return PLANNER.check(planner)
    raise ValueError("build_closed_loop: planner must be a Planner, a planner block with the "
                     f"ports of PLANNER ({PLANNER.describe()}) or None, got "
                     f"{type(planner).__name__}")


def _controller_block(controller, config: ClosedLoopConfig, plant: VehiclePlant) -> System:
    if controller is None:
        return config.make_controller(plant.model)
    if isinstance(controller, System):
        return TRACKER.check(controller)
    if not callable(controller):
        raise ValueError(f"build_closed_loop: controller must be a tracker block, a factory "
                         f"model -> block or None, got {type(controller).__name__}")
    return build_tracker(controller, plant.model)


def build_closed_loop(*, world: World, planner=None, controller=None,
                      config: ClosedLoopConfig = ClosedLoopConfig(),
                      esdf: Esdf | None = None, meshcat: Meshcat | None = None) -> ClosedLoop:
    """Builds the closed loop of the module docstring.

    Args:
        world: the world (registered into a new SceneGraph).
        planner: a :class:`~ikap_drake.planning.Planner` (wrapped in a
            :class:`~ikap_drake.systems.PlannerSystem` at
            ``config.planner_period``), a planner LeafSystem with the same
            ports (e.g. :class:`~ikap_drake.systems.ScriptedPlanner`), or None
            for a straight-line ScriptedPlanner.
        controller: a tracker block with the ports of
            :data:`~ikap_drake.systems.TRACKER`, a factory ``model -> block``
            called with the plant's :class:`~ikap_drake.kinematics.VehicleModel`,
            or None for ``config.controller``.
        config: plant, controller, rates, camera and monitor.
        esdf: the world's ESDF (computed if None).
        meshcat: if given, a MeshcatVisualizer (illustration role) and the
            current plan are drawn there.

    Returns:
        the :class:`ClosedLoop`; ``config.plant`` None drives the planner's
        robot profile (that of a PlannerSystem's network; the default profile
        for a planner without one); the
        blocks are named ``plant``,
        ``controller``, ``planner``, ``monitor``, so swapping the controller
        or the plant changes that block only.
    """
    if not isinstance(config, ClosedLoopConfig):
        raise ValueError(f"build_closed_loop: config must be a ClosedLoopConfig, got "
                         f"{type(config).__name__}")
    esdf = compute_esdf(world) if esdf is None else esdf
    if isinstance(planner, Planner):
        profile = planner.profile
    elif isinstance(planner, PlannerSystem):
        profile = planner.planner.profile
    else:
        profile = DEFAULT_PROFILE
    builder = DiagramBuilder()
    rig = add_world_and_depth_camera(builder, world=world, camera=config.camera,
                                     robot_radius=config.monitor.robot_radius)
    plant = builder.AddNamedSystem("plant", config.plant_for(profile).make_plant())
    controller = builder.AddNamedSystem("controller", _controller_block(controller, config, plant))
    planner = builder.AddNamedSystem("planner", _planner_block(planner, config))
    monitor = builder.AddNamedSystem("monitor", EpisodeMonitor(
        config.monitor, esdf if config.collision_check in ("esdf", "both") else None))
    reference_logger = builder.AddNamedSystem("reference_logger", ReferencePathLogger())

    state = plant.get_state_output_port()
    actuation = controller.GetOutputPort("actuation")
    for port in (rig.get_X_WB_input_port(), controller.GetInputPort("state"),
                 planner.GetInputPort("state"), monitor.get_state_input_port()):
        builder.Connect(state, port)
    builder.Connect(actuation, plant.get_actuation_input_port())
    builder.Connect(rig.get_depth_image_output_port(), planner.GetInputPort("depth_image"))
    reference_path = planner.GetOutputPort("reference_path")
    for port in (controller.GetInputPort("reference_path"),
                 monitor.get_reference_path_input_port(),
                 reference_logger.get_reference_path_input_port()):
        builder.Connect(reference_path, port)
    builder.Connect(planner.GetOutputPort("collision_probability"),
                    reference_logger.get_collision_probability_input_port())
    builder.ExportInput(planner.GetInputPort("goal"), "goal")
    builder.ConnectInput("goal", monitor.get_goal_input_port())
    if config.collision_check in ("scene_graph", "both"):
        builder.Connect(rig.scene_graph.get_query_output_port(),
                        monitor.get_geometry_query_input_port())

    state_logger = LogVectorOutput(state, builder, publish_period=config.log_period)
    state_logger.set_name("state_logger")
    actuation_logger = LogVectorOutput(actuation, builder,
                                       publish_period=update_period(controller)
                                       or config.log_period)
    actuation_logger.set_name("actuation_logger")
    visualizer = None
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, rig.scene_graph, meshcat, MeshcatVisualizerParams(publish_period=1 / 30))
        drawer = builder.AddNamedSystem("reference_path_visualizer", ReferencePathVisualizer(
            meshcat, period=config.planner_period
            or getattr(planner, "reference_dt", DEFAULT_PROFILE.dt)))
        builder.Connect(reference_path, drawer.get_reference_path_input_port())

    builder.ExportOutput(state, "state")
    builder.ExportOutput(actuation, "actuation")
    builder.ExportOutput(reference_path, "reference_path")
    builder.ExportOutput(planner.GetOutputPort("collision_probability"),
                         "collision_probability")
    builder.ExportOutput(monitor.get_outcome_output_port(), "outcome")
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    simulator = Simulator(diagram)
    simulator.set_monitor(monitor.simulator_monitor)
    return ClosedLoop(diagram, config, profile, world, esdf, rig, plant, controller, planner,
                      monitor, reference_logger, state_logger, actuation_logger, simulator, meshcat,
                      visualizer)
