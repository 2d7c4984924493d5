"""Drake LeafSystems and builder helpers of the simulation side.

- :class:`VehiclePoseSource`: planar pose (x, y, yaw) -> SceneGraph frame pose.
- :class:`DepthCameraConfig`, :func:`add_world_and_depth_camera`
  (:class:`DepthCameraRig` handles) and :class:`DepthRenderer`: a headless
  RenderEngineVtk depth camera on the vehicle.
- :class:`DubinsPlant`, :class:`BicyclePlant` (:class:`VehiclePlant`): the
  shared kinematics as continuous-time plants.
- :class:`PlannerSystem` (a trained network), :class:`ScriptedPlanner` (a
  straight line or a given path), :class:`OraclePlanner` (the cheapest
  grid path on the map) and :class:`KinematicOraclePlanner` (the shortest
  path of bounded curvature on the map): fixed-rate planners writing a
  :class:`ReferencePath` in the world frame.
- :class:`PidTracker`, :class:`MpcTracker`: fixed-rate trackers with the
  same ports.
- :data:`PLANNER`, :data:`TRACKER` (:class:`PortContract`): the ports a
  planner and a tracker block must have; :func:`update_period`.
- :class:`EpisodeMonitor` (:class:`MonitorConfig`, :class:`Outcome`) and
  :class:`ReferencePathLogger` (its :class:`ReferencePathLog` lives in the
  Context): how an episode ends and what it planned;
  :class:`ReferencePathVisualizer` draws the current plan in Meshcat.
- :class:`DepthNoise`, :class:`SensorDelay`, :class:`PlanDelay`,
  :class:`OdometryDrift` (:class:`DepthNoiseConfig`, :class:`LatencyConfig`,
  :class:`OdometryDriftConfig`, :data:`SENSOR_PRESETS`): seeded sensor and
  estimation models, off unless configured.
- :class:`People` (:class:`PeopleConfig`, :func:`add_people`,
  :func:`walk_people`): walking people, seen by the cameras and checked by
  the monitor.

``compose_poses`` and ``relative_poses`` are :func:`ikap_drake.poses.compose`
and :func:`ikap_drake.poses.relative` under their former names.
"""

from ikap_drake.paths import PathProjection, ReferencePath, point_at_arc_length, project_onto_path
from ikap_drake.poses import compose as compose_poses
from ikap_drake.poses import relative as relative_poses
from ikap_drake.systems._camera import (RENDER_ENGINES, SMALL_FRAME_PIXELS, DepthCameraConfig,
                                        DepthCameraRig, DepthRenderer, add_world_and_depth_camera)
from ikap_drake.systems._contracts import PLANNER, TRACKER, PortContract, update_period
from ikap_drake.systems._controllers import (MpcTracker, MpcTrackerConfig, PidTracker,
                                             PidTrackerConfig)
from ikap_drake.systems._kinematic_oracle import KinematicOraclePlanner
from ikap_drake.systems._monitors import EpisodeMonitor, MonitorConfig, Outcome
from ikap_drake.systems._people import (PERSON_LABEL, People, PeopleConfig, Walks, add_people,
                                        walk_people)
from ikap_drake.systems._planner_system import (OraclePlanner, PlannerSystem, RecoveryConfig,
                                                ScriptedPlanner, reverse_arc)
from ikap_drake.systems._plants import BicyclePlant, DubinsPlant, VehiclePlant
from ikap_drake.systems._pose_source import VehiclePoseSource, planar_to_rigid_transform
from ikap_drake.systems._sensor_models import (SENSOR_PRESETS, DepthNoise, DepthNoiseConfig,
                                               LatencyConfig, OdometryDrift,
                                               OdometryDriftConfig, PlanDelay, SensorDelay,
                                               add_depth_noise, depth_frame_key, preset_names,
                                               sensor_model)
from ikap_drake.systems._recording import ReferencePathLog, ReferencePathLogger
from ikap_drake.systems._timing import WallTimer
from ikap_drake.systems._visualization import ReferencePathVisualizer

__all__ = [
    "DepthCameraConfig",
    "DepthCameraRig",
    "DepthRenderer",
    "RENDER_ENGINES",
    "SMALL_FRAME_PIXELS",
    "VehiclePoseSource",
    "add_world_and_depth_camera",
    "planar_to_rigid_transform",
    "reverse_arc",
    # closed loop
    "BicyclePlant",
    "DubinsPlant",
    "EpisodeMonitor",
    "KinematicOraclePlanner",
    "MonitorConfig",
    "MpcTracker",
    "MpcTrackerConfig",
    "OraclePlanner",
    "Outcome",
    "PLANNER",
    "PathProjection",
    "PidTracker",
    "PidTrackerConfig",
    "PlannerSystem",
    "PortContract",
    "RecoveryConfig",
    "ReferencePath",
    "ReferencePathLog",
    "ReferencePathLogger",
    "ReferencePathVisualizer",
    "ScriptedPlanner",
    "TRACKER",
    "VehiclePlant",
    "WallTimer",
    # sensor and estimation models
    "DepthNoise",
    "DepthNoiseConfig",
    "LatencyConfig",
    "OdometryDrift",
    "OdometryDriftConfig",
    "PlanDelay",
    "SENSOR_PRESETS",
    "SensorDelay",
    "add_depth_noise",
    "depth_frame_key",
    "preset_names",
    "sensor_model",
    # walking people
    "PERSON_LABEL",
    "People",
    "PeopleConfig",
    "Walks",
    "add_people",
    "walk_people",
    "compose_poses",
    "point_at_arc_length",
    "project_onto_path",
    "relative_poses",
    "update_period",
]
