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

With the sensor models of the config (:mod:`ikap_drake.systems`'s
``DepthNoise``, ``SensorDelay``, ``PlanDelay``, ``OdometryDrift``; all off
by default) the depth image passes ``depth_noise`` on its way to the
planner, the planner's image and pose pass ``sensor_delay``, its plan passes
``plan_delay`` on its way to the controller, the monitor and the logger,
and the planner and the controller see the pose of ``odometry_drift``; the
camera, the monitor and the state logger keep the true pose::

    camera --> [depth_noise] --> [sensor_delay] --> planner --> [plan_delay] --> controller
    plant --> [odometry_drift] --> [sensor_delay] --> planner
                               +--> controller

With ``config.people`` a :class:`~ikap_drake.systems.People` system named
``people`` moves walking people in the SceneGraph (the camera sees them)
and feeds their true positions to the monitor; it reads the start pose and
the goal when the simulation initializes::

    plant --state--> [people] <--goal
                        +--geometry_pose--> scene_graph
                        +--p_WP--> monitor

plus a :class:`~ikap_drake.systems.ReferencePathLogger`, ``VectorLogSink``
loggers of the state and the actuation, and optionally Meshcat. Every block
that closes the loop outputs state (plant: continuous; controller: discrete;
planner: abstract), so there is no algebraic loop; the camera renders only
when the planner samples it.

:func:`add_closed_loop` adds all of it to a user's ``DiagramBuilder`` and
:func:`add_camera_and_planner` only the world, the camera and the planner
(for a user's own plant and controller); both export nothing.
:func:`build_closed_loop` is :func:`add_closed_loop` in a Diagram of its own
with the goal input and the loop's outputs exported.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, SceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import (Diagram, DiagramBuilder, InputPort, LeafSystem,
                                       OutputPort, System)
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from ikap_drake.diagrams._config import ClosedLoopConfig, build_tracker
from ikap_drake.planning import Planner
from ikap_drake.profile import DEFAULT_PROFILE, RobotProfile
from ikap_drake.systems import (PLANNER, TRACKER, DepthCameraRig, DepthNoise, EpisodeMonitor,
                                OdometryDrift, People, PlanDelay, PlannerSystem,
                                ReferencePathLogger, ReferencePathVisualizer, ScriptedPlanner,
                                SensorDelay,
                                VehiclePlant, add_people, add_world_and_depth_camera,
                                update_period)
from ikap_drake.worlds import Esdf, World, compute_esdf

__all__ = ["CAMERA_AND_PLANNER_NAMES", "CLOSED_LOOP_NAMES", "ClosedLoop", "ClosedLoopParts",
           "MESHCAT_NAMES", "PEOPLE_NAME", "PlannerParts", "SENSOR_MODEL_NAMES",
           "add_camera_and_planner", "add_closed_loop", "build_closed_loop"]

CAMERA_AND_PLANNER_NAMES = ("scene_graph", "vehicle_pose_source", "vehicle_depth_camera",
                            "planner")
"""The systems :func:`add_camera_and_planner` adds (``scene_graph`` only
where it adds the SceneGraph)."""
CLOSED_LOOP_NAMES = ("scene_graph", "vehicle_pose_source", "vehicle_depth_camera", "plant",
                     "controller", "planner", "monitor", "reference_logger", "state_logger",
                     "actuation_logger")
"""The systems :func:`add_closed_loop` adds, in the order it adds them."""
MESHCAT_NAMES = ("meshcat_visualizer(visualizer)", "reference_path_visualizer")
"""The systems :func:`add_closed_loop` adds besides, given a Meshcat."""
SENSOR_MODEL_NAMES = ("depth_noise", "sensor_delay", "plan_delay", "odometry_drift")
"""The systems :func:`add_closed_loop` adds besides for the sensor models
its config turns on (:func:`add_camera_and_planner`: ``depth_noise``)."""
PEOPLE_NAME = "people"
"""The system :func:`add_closed_loop` adds besides with ``config.people``."""


@dataclass(frozen=True)
class PlannerParts:
    """What :func:`add_camera_and_planner` added to a builder.

    Args:
        profile: the planner's robot profile (the default one for a
            scripted planner).
        world: the world registered in the rig's SceneGraph.
        rig: the camera rig (SceneGraph, pose source, sensor).
        planner: the planner block (named ``planner``).
    """

    profile: RobotProfile
    world: World
    rig: DepthCameraRig
    planner: System

    def get_X_WB_input_port(self) -> InputPort:
        """The camera's vehicle pose X_WB (3: x, y, yaw in m, rad), to connect."""
        return self.rig.get_X_WB_input_port()

    def get_state_input_port(self) -> InputPort:
        """The planner's vehicle pose X_WB (3), to connect."""
        return self.planner.GetInputPort("state")

    def get_goal_input_port(self) -> InputPort:
        """The planner's goal p_WG (2, meters), to connect or export."""
        return self.planner.GetInputPort("goal")

    def get_reference_path_output_port(self) -> OutputPort:
        """The plan (abstract :class:`~ikap_drake.paths.ReferencePath`, world frame)."""
        return self.planner.GetOutputPort("reference_path")

    def get_collision_probability_output_port(self) -> OutputPort:
        """The plan's predicted collision probability (1)."""
        return self.planner.GetOutputPort("collision_probability")


@dataclass(frozen=True)
class ClosedLoopParts:
    """What :func:`add_closed_loop` added to a builder, and the ports a user
    connects or exports.

    Args:
        config: what it was built from.
        profile: the planner's robot profile (the default one for a
            scripted planner).
        world, esdf: the world and its signed distance field.
        rig: the camera rig (SceneGraph, sensor, pose source).
        plant, controller, planner, monitor: the blocks.
        reference_logger, state_logger, actuation_logger: the recordings.
        meshcat, visualizer: Meshcat and its visualizer, or None.
        sensor_models: {name: block} of the sensor models added (names of
            :data:`SENSOR_MODEL_NAMES`; empty with them off).
        people: the :class:`~ikap_drake.systems.People` system, or None.

    A Simulator of the Diagram ends episodes as :func:`build_closed_loop`'s
    does with ``simulator.set_monitor(parts.monitor.simulator_monitor)``;
    ``parts.plant.set_pose(context, X_WB)`` sets the start pose.
    """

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
    meshcat: Meshcat | None = None
    visualizer: MeshcatVisualizer | None = None
    sensor_models: dict[str, System] = field(default_factory=dict)
    people: People | None = None

    def get_goal_input_ports(self) -> tuple[InputPort, ...]:
        """The goal p_WG (2, meters) inputs of the planner, the monitor and
        (with people) the people, to connect to one source (or
        :meth:`export_goal`)."""
        people = () if self.people is None else (self.people.get_goal_input_port(),)
        return self.planner.GetInputPort("goal"), self.monitor.get_goal_input_port(), *people

    def export_goal(self, builder: DiagramBuilder, name: str = "goal"):
        """Exports the planner's goal input as the Diagram input ``name``
        and feeds the others' from it; returns the input's index."""
        planner_goal, *others = self.get_goal_input_ports()
        index = builder.ExportInput(planner_goal, name)
        for port in others:
            builder.ConnectInput(name, port)
        return index

    def output_ports(self) -> dict[str, OutputPort]:
        """{name: port} of what :func:`build_closed_loop` exports: ``state``
        (3: X_WB), ``actuation`` (2), ``reference_path`` (abstract),
        ``collision_probability`` (1) and ``outcome`` (2)."""
        return {"state": self.plant.get_state_output_port(),
                "actuation": self.controller.GetOutputPort("actuation"),
                "reference_path": self.planner.GetOutputPort("reference_path"),
                "collision_probability": self.planner.GetOutputPort("collision_probability"),
                "outcome": self.monitor.get_outcome_output_port()}


@dataclass(frozen=True, kw_only=True)
class ClosedLoop(ClosedLoopParts):
    """A built closed loop: its parts (:class:`ClosedLoopParts`: config,
    profile, world, esdf, rig, the blocks, the loggers, Meshcat), the
    Diagram and its Simulator.

    Args:
        diagram: the Diagram (input ``goal``; outputs ``state``,
            ``actuation``, ``reference_path``, ``collision_probability``,
            ``outcome``).
        simulator: the Simulator (its monitor is the EpisodeMonitor's) that
            :func:`~ikap_drake.diagrams.run_episode` reuses for every episode.
    """

    diagram: Diagram
    simulator: Simulator

    def get_goal_input_port(self):
        return self.diagram.GetInputPort("goal")


def _planner_block(planner, config: ClosedLoopConfig, owner: str) -> LeafSystem:
    if planner is None:
        return ScriptedPlanner(period=config.planner_period,
                               reference_dt=config.reference_dt or DEFAULT_PROFILE.dt)
    if isinstance(planner, Planner):
        return PlannerSystem(planner, period=config.planner_period,
                             reference_dt=config.reference_dt, recovery=config.recovery)
    if isinstance(planner, System):
        return PLANNER.check(planner)
    raise ValueError(f"{owner}: planner must be a Planner, a planner block with the "
                     f"ports of PLANNER ({PLANNER.describe()}) or None, got "
                     f"{type(planner).__name__}")


def _controller_block(controller, config: ClosedLoopConfig, plant: VehiclePlant) -> System:
    if controller is None:
        return config.make_controller(plant.model)
    if isinstance(controller, System):
        return TRACKER.check(controller)
    if not callable(controller):
        raise ValueError(f"add_closed_loop: controller must be a tracker block, a factory "
                         f"model -> block or None, got {type(controller).__name__}")
    return build_tracker(controller, plant.model)


def _profile(planner) -> RobotProfile:
    """The robot profile of a planner argument (the default one without a network)."""
    if isinstance(planner, Planner):
        return planner.profile
    if isinstance(planner, PlannerSystem):
        return planner.planner.profile
    return DEFAULT_PROFILE


def _check_config(config, owner: str) -> None:
    if not isinstance(config, ClosedLoopConfig):
        raise ValueError(f"{owner}: config must be a ClosedLoopConfig, got "
                         f"{type(config).__name__}")


def _check_names_free(builder: DiagramBuilder, names, owner: str) -> None:
    """ValueError if ``builder`` already holds a system of one of ``names``."""
    taken = sorted(set(names) & {system.get_name() for system in builder.GetSystems()})
    if taken:
        raise ValueError(f"{owner}: the builder already has systems named {', '.join(taken)}; "
                         f"it adds systems named {', '.join(names)}: rename yours")


def _sensor_model_names(config: ClosedLoopConfig) -> tuple[str, ...]:
    """The names of :data:`SENSOR_MODEL_NAMES` that ``config`` turns on."""
    latency = config.latency
    on = {"depth_noise": config.depth_noise is not None,
          "sensor_delay": latency is not None and latency.sensor_latency > 0,
          "plan_delay": latency is not None and latency.compute_latency > 0,
          "odometry_drift": config.odometry_drift is not None}
    return tuple(name for name in SENSOR_MODEL_NAMES if on[name])


def _add_planner(builder: DiagramBuilder, rig: DepthCameraRig, block: System,
                 config: ClosedLoopConfig, models: dict) -> tuple[System, InputPort]:
    """Adds the planner, fed by the camera through ``depth_noise`` and
    ``sensor_delay`` where ``config`` turns them on (added to ``models``);
    returns it and the input its pose estimate X_WB goes to."""
    planner = builder.AddNamedSystem("planner", block)
    depth, pose = rig.get_depth_image_output_port(), planner.GetInputPort("state")
    names = _sensor_model_names(config)
    if "depth_noise" in names:
        noise = models["depth_noise"] = builder.AddNamedSystem(
            "depth_noise", DepthNoise(config.depth_noise))
        builder.Connect(depth, noise.GetInputPort("depth_image"))
        depth = noise.GetOutputPort("depth_image")
    if "sensor_delay" in names:
        delay = models["sensor_delay"] = builder.AddNamedSystem("sensor_delay", SensorDelay(
            config.latency.sensor_latency, getattr(block, "period", config.planner_period)))
        builder.Connect(depth, delay.GetInputPort("depth_image"))
        builder.Connect(delay.GetOutputPort("X_WB"), pose)
        depth, pose = delay.GetOutputPort("depth_image"), delay.GetInputPort("X_WB")
    builder.Connect(depth, planner.GetInputPort("depth_image"))
    return planner, pose


def add_camera_and_planner(builder: DiagramBuilder, *, world: World, planner=None,
                           config: ClosedLoopConfig = ClosedLoopConfig(),
                           scene_graph: SceneGraph | None = None) -> PlannerParts:
    """Adds the world, the depth camera rig and the planner to ``builder``,
    for a user's own plant and controller; exports nothing.

    The camera's depth image feeds the planner; the camera's ``X_WB`` and the
    planner's ``state`` and ``goal`` inputs are left for the user to connect,
    and its ``reference_path`` output to use (:class:`PlannerParts`). The
    systems are named as in :data:`CAMERA_AND_PLANNER_NAMES`.

    Args:
        builder: the user's DiagramBuilder.
        world: the world (registered into ``scene_graph``).
        planner: as for :func:`add_closed_loop`.
        config: the camera, its ``depth_noise`` (a system named
            ``depth_noise`` between the camera and the planner), the planning
            rate, ``reference_dt``, the recovery and ``monitor.robot_radius``
            (the vehicle's body); ``latency``, ``odometry_drift`` and
            ``people`` are :func:`add_closed_loop`'s (for people with a
            user's own plant, see :func:`~ikap_drake.systems.add_people`).
        scene_graph: a SceneGraph in ``builder`` (e.g. a MultibodyPlant's);
            None adds one named ``scene_graph``.

    Raises:
        ValueError: for a bad planner or config, or a name already taken.
    """
    owner = "add_camera_and_planner"
    _check_config(config, owner)
    if config.latency is not None or config.odometry_drift is not None:
        raise ValueError(f"{owner}: config.latency and config.odometry_drift act on the "
                         f"plant and controller that add_closed_loop wires; set them to None "
                         f"here (depth_noise is supported)")
    if config.people is not None:
        raise ValueError(f"{owner}: config.people is add_closed_loop's; set it to None here "
                         f"and add people with ikap_drake.systems.add_people")
    _check_names_free(builder, CAMERA_AND_PLANNER_NAMES[scene_graph is not None:]
                      + _sensor_model_names(config), owner)
    block = _planner_block(planner, config, owner)
    rig = add_world_and_depth_camera(builder, world=world, camera=config.camera,
                                     scene_graph=scene_graph,
                                     robot_radius=config.monitor.robot_radius)
    block, _ = _add_planner(builder, rig, block, config, {})
    return PlannerParts(_profile(planner), world, rig, block)


def add_closed_loop(builder: DiagramBuilder, *, world: World, planner=None, controller=None,
                    config: ClosedLoopConfig = ClosedLoopConfig(), esdf: Esdf | None = None,
                    meshcat: Meshcat | None = None) -> ClosedLoopParts:
    """Adds the closed loop of the module docstring to a user's ``builder``,
    as Drake's ``MeshcatVisualizer.AddToBuilder`` adds a visualizer; exports
    nothing.

    Everything inside the loop is connected; the goal inputs of the planner
    and the monitor are left for the user to connect (or
    :meth:`ClosedLoopParts.export_goal`), and every output stays available
    (:meth:`ClosedLoopParts.output_ports`). The systems are named as in
    :data:`CLOSED_LOOP_NAMES` (and :data:`MESHCAT_NAMES` with Meshcat,
    those of :data:`SENSOR_MODEL_NAMES` the config turns on and
    :data:`PEOPLE_NAME` with people), so swapping
    the controller or the plant changes that block only.

    Args:
        builder: the user's DiagramBuilder.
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
        config: plant, controller, rates, camera, monitor, sensor
            models and people (module docstring); ``config.plant``
            None drives the planner's robot profile (that of a PlannerSystem's
            network; the default profile for a planner without one).
        esdf: the world's ESDF (computed if None).
        meshcat: if given, a MeshcatVisualizer (illustration role) and the
            current plan are drawn there.

    Raises:
        ValueError: for a bad planner, controller or config, or a name
            already taken in ``builder``.
    """
    owner = "add_closed_loop"
    _check_config(config, owner)
    names = CLOSED_LOOP_NAMES + (MESHCAT_NAMES if meshcat is not None else ()) \
        + _sensor_model_names(config) + ((PEOPLE_NAME,) if config.people is not None else ())
    _check_names_free(builder, names, owner)
    esdf = compute_esdf(world) if esdf is None else esdf
    profile = _profile(planner)
    rig = add_world_and_depth_camera(builder, world=world, camera=config.camera,
                                     robot_radius=config.monitor.robot_radius)
    plant_config = config.plant_for(profile)
    plant = builder.AddNamedSystem("plant", plant_config.make_plant())
    controller = builder.AddNamedSystem("controller", _controller_block(controller, config, plant))
    models = {}
    block = _planner_block(planner, config, owner)
    planner, planner_pose = _add_planner(builder, rig, block, config, models)
    monitor = builder.AddNamedSystem("monitor", EpisodeMonitor(
        config.monitor, esdf if config.collision_check in ("esdf", "both") else None,
        people=config.people))
    reference_logger = builder.AddNamedSystem("reference_logger", ReferencePathLogger())

    state = plant.get_state_output_port()
    estimate, reference_path = state, planner.GetOutputPort("reference_path")
    if "plan_delay" in names:
        delay = models["plan_delay"] = builder.AddNamedSystem("plan_delay", PlanDelay(
            config.latency.compute_latency, getattr(block, "period", config.planner_period)))
        builder.Connect(reference_path, delay.GetInputPort("reference_path"))
        reference_path = delay.GetOutputPort("reference_path")
    if "odometry_drift" in names:
        drift = models["odometry_drift"] = builder.AddNamedSystem(
            "odometry_drift", OdometryDrift(config.odometry_drift))
        builder.Connect(state, drift.GetInputPort("state"))
        estimate = drift.GetOutputPort("state")
    actuation = controller.GetOutputPort("actuation")
    for port in (rig.get_X_WB_input_port(), monitor.get_state_input_port()):
        builder.Connect(state, port)
    for port in (controller.GetInputPort("state"), planner_pose):
        builder.Connect(estimate, port)
    builder.Connect(actuation, plant.get_actuation_input_port())
    for port in (controller.GetInputPort("reference_path"),
                 monitor.get_reference_path_input_port(),
                 reference_logger.get_reference_path_input_port()):
        builder.Connect(reference_path, port)
    builder.Connect(planner.GetOutputPort("collision_probability"),
                    reference_logger.get_collision_probability_input_port())
    people = None
    if config.people is not None:
        people = add_people(builder, rig.scene_graph, config.people, world, esdf,
                            max_speed=plant_config.profile.max_speed, name=PEOPLE_NAME)
        builder.Connect(state, people.get_state_input_port())
        builder.Connect(people.get_positions_output_port(), monitor.get_people_input_port())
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
    return ClosedLoopParts(config, profile, world, esdf, rig, plant, controller, planner,
                           monitor, reference_logger, state_logger, actuation_logger, meshcat,
                           visualizer, models, people)


def build_closed_loop(*, world: World, planner=None, controller=None,
                      config: ClosedLoopConfig = ClosedLoopConfig(),
                      esdf: Esdf | None = None, meshcat: Meshcat | None = None) -> ClosedLoop:
    """Builds the closed loop of the module docstring: :func:`add_closed_loop`
    (same arguments) in a new DiagramBuilder, the goal input exported as
    ``goal`` and :meth:`ClosedLoopParts.output_ports` as the Diagram's
    outputs, and a Simulator that the EpisodeMonitor ends.

    Returns:
        the :class:`ClosedLoop` (the Diagram is named ``closed_loop``).
    """
    builder = DiagramBuilder()
    parts = add_closed_loop(builder, world=world, planner=planner, controller=controller,
                            config=config, esdf=esdf, meshcat=meshcat)
    parts.export_goal(builder)
    for name, port in parts.output_ports().items():
        builder.ExportOutput(port, name)
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    simulator = Simulator(diagram)
    simulator.set_monitor(parts.monitor.simulator_monitor)
    return ClosedLoop(diagram=diagram, simulator=simulator, **{
        field.name: getattr(parts, field.name) for field in fields(parts)})
