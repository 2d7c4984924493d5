"""Self-supervised navigation data rendered in Drake, and its torch Dataset.

- :func:`generate` (and ``python -m ikap_drake.data generate``): worlds ->
  Dubins-car exploration -> RgbdSensor depth -> manifest + shards.
- :class:`NavigationDataset`: items of depth, robot-frame goal, pose and a
  local ESDF crop; :func:`split_by_world` for train/validation.
- The format: :func:`encode_depth` / :func:`decode_depth` (uint16 mm with
  :data:`DEPTH_TOO_CLOSE` and :data:`DEPTH_NO_RETURN`), :func:`world_seed`,
  :func:`read_manifest`, :class:`DatasetError`.
- :class:`ExplorationConfig`, :func:`plan_frames`, :func:`drive_paths`: where
  frames and goals are taken.
"""

from ikap_drake.data._cli import main
from ikap_drake.data._dataset import NavigationDataset, split_by_world
from ikap_drake.data._exploration import (GOAL_FREE_SPACE, GOAL_TRAJECTORY, ExplorationConfig,
                                          FramePlan, drive_paths, plan_frames)
from ikap_drake.data._format import (DEPTH_NO_RETURN, DEPTH_TOO_CLOSE, DatasetError,
                                     decode_depth, encode_depth, world_seed)
from ikap_drake.data._generate import DEFAULT_ENVS, GenerationSettings, generate
from ikap_drake.data._manifest import read_manifest

__all__ = [
    "DEFAULT_ENVS", "DEPTH_NO_RETURN", "DEPTH_TOO_CLOSE", "DatasetError", "ExplorationConfig",
    "FramePlan", "GOAL_FREE_SPACE", "GOAL_TRAJECTORY", "GenerationSettings",
    "NavigationDataset", "decode_depth", "drive_paths", "encode_depth", "generate", "main",
    "plan_frames", "read_manifest", "split_by_world", "world_seed",
]
