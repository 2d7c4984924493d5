"""Perception and planning networks: raw depth + goal -> key points -> reference.

- :class:`PlannerConfig`, :func:`preset` (``"paper"``, ``"cpu"``): the layout.
- :func:`preprocess_depth`: raw Drake depth (meters, 0/inf/NaN invalid) to
  network input; the first step of :class:`PlannerNetwork`.
- :class:`PlannerNetwork`: depth and goal to key points and collision logit.
- :func:`keypoints_to_reference`: key points to dense (x, y, yaw) poses.
- :class:`Planner`, :func:`save_planner`, :func:`load_planner`: the deployable
  planner and its file format.
"""

from ikap_drake.planning._config import PRESETS, PlannerConfig, preset
from ikap_drake.planning._depth import preprocess_depth
from ikap_drake.planning._networks import (NetworkOutput, PerceptionNetwork,
                                           PlannerNetwork, PlanningHead)
from ikap_drake.planning._planner import (FILE_FORMAT, FILE_VERSION, PlanResult,
                                          Planner, PlannerFileError, load_planner,
                                          save_planner)
from ikap_drake.planning._reference import keypoints_to_reference

__all__ = [
    "FILE_FORMAT",
    "FILE_VERSION",
    "NetworkOutput",
    "PRESETS",
    "PerceptionNetwork",
    "PlanResult",
    "Planner",
    "PlannerConfig",
    "PlannerFileError",
    "PlannerNetwork",
    "PlanningHead",
    "keypoints_to_reference",
    "load_planner",
    "preprocess_depth",
    "preset",
    "save_planner",
]
