"""Closed-loop Diagrams: build, run an episode, look at it.

- :class:`ClosedLoopConfig` (:class:`PlantConfig`): plant, controller, rates,
  camera and end conditions of a loop, JSON round-trippable.
- :func:`build_closed_loop` -> :class:`ClosedLoop`: world + camera + planner
  + controller + plant + monitor + loggers (+ Meshcat).
- :func:`run_episode` -> :class:`EpisodeResult` (outcome, time, path, plans,
  inputs, timings); :func:`plan_deviation` for tracking errors.
- :func:`plot_episode` (top-down PNG, drawn with :func:`draw_world`) and
  :func:`save_meshcat_replay` (self-contained HTML).
"""

from ikap_drake.diagrams._closed_loop import ClosedLoop, build_closed_loop
from ikap_drake.diagrams._config import CONTROLLERS, PLANTS, ClosedLoopConfig, PlantConfig
from ikap_drake.diagrams._episode import EpisodeResult, plan_deviation, run_episode
from ikap_drake.diagrams._output import (draw_world, plot_episode, replay_camera,
                                         save_meshcat_replay, write_bytes_atomic)

__all__ = [
    "CONTROLLERS",
    "ClosedLoop",
    "ClosedLoopConfig",
    "EpisodeResult",
    "PLANTS",
    "PlantConfig",
    "build_closed_loop",
    "draw_world",
    "plan_deviation",
    "plot_episode",
    "run_episode",
    "replay_camera",
    "save_meshcat_replay",
    "write_bytes_atomic",
]
