"""Closed-loop Diagrams: build, run an episode, look at it.

- :class:`ClosedLoopConfig` (:class:`PlantConfig`): plant, controller (a
  built-in one of :data:`CONTROLLERS` or a tracker factory's import path,
  :func:`is_controller_name`, :func:`controller_label`), rates, camera and end conditions of a loop,
  JSON round-trippable.
- :func:`build_closed_loop` -> :class:`ClosedLoop`: world + camera + planner
  + controller + plant + monitor + loggers (+ Meshcat); the planner and the
  controller may be a user's blocks with the ports of
  :data:`~ikap_drake.systems.PLANNER` and :data:`~ikap_drake.systems.TRACKER`.
- :func:`add_closed_loop` -> :class:`ClosedLoopParts` and
  :func:`add_camera_and_planner` -> :class:`PlannerParts`: the same loop, or
  its world + camera + planner, added to a user's own ``DiagramBuilder``
  (system names: :data:`CLOSED_LOOP_NAMES`, :data:`CAMERA_AND_PLANNER_NAMES`,
  :data:`MESHCAT_NAMES`, :data:`SENSOR_MODEL_NAMES`, :data:`PEOPLE_NAME`).
- :func:`run_episode` -> :class:`EpisodeResult` (outcome, time, path, plans,
  inputs, timings); :func:`plan_deviation` for tracking errors.
- :func:`plot_episode` (top-down PNG, drawn with :func:`draw_world`) and
  :func:`save_meshcat_replay` (self-contained HTML).
- :class:`Scenario` (:class:`ScenarioWorld`, :class:`ScenarioEpisode`): one
  episode in one YAML file; :func:`run_scenario` -> :class:`ScenarioRun`
  (``write``: PNG, JSON, HTML); ``python -m ikap_drake.diagrams run`` is its CLI.
"""

from ikap_drake.diagrams._closed_loop import (CAMERA_AND_PLANNER_NAMES, CLOSED_LOOP_NAMES,
                                              MESHCAT_NAMES, PEOPLE_NAME, ClosedLoop,
                                              ClosedLoopParts,
                                              PlannerParts, SENSOR_MODEL_NAMES,
                                              add_camera_and_planner,
                                              add_closed_loop, build_closed_loop)
from ikap_drake.diagrams._config import (CONTROLLERS, PLANTS, ClosedLoopConfig, PlantConfig,
                                        controller_factory, controller_label,
                                        is_controller_name)
from ikap_drake.diagrams._episode import EpisodeResult, plan_deviation, run_episode
from ikap_drake.diagrams._output import (draw_world, plot_episode, replay_camera,
                                         save_meshcat_replay, write_bytes_atomic)
from ikap_drake.diagrams._scenario import (SCENARIO_FILES, Scenario, ScenarioEpisode, ScenarioRun,
                                           ScenarioWorld, run_scenario)

__all__ = [
    "CAMERA_AND_PLANNER_NAMES",
    "CLOSED_LOOP_NAMES",
    "CONTROLLERS",
    "ClosedLoop",
    "ClosedLoopConfig",
    "ClosedLoopParts",
    "EpisodeResult",
    "MESHCAT_NAMES",
    "PEOPLE_NAME",
    "SENSOR_MODEL_NAMES",
    "PLANTS",
    "PlannerParts",
    "PlantConfig",
    "SCENARIO_FILES",
    "Scenario",
    "ScenarioEpisode",
    "ScenarioRun",
    "ScenarioWorld",
    "add_camera_and_planner",
    "add_closed_loop",
    "build_closed_loop",
    "controller_factory",
    "controller_label",
    "draw_world",
    "is_controller_name",
    "plan_deviation",
    "plot_episode",
    "run_episode",
    "run_scenario",
    "replay_camera",
    "save_meshcat_replay",
    "write_bytes_atomic",
]
