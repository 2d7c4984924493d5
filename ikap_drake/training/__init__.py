"""Self-supervised bi-level training of iKap and iPlanner planners.

- :class:`TrainConfig`: one run's settings (JSON round trip).
- :class:`UpperLevelObjective`: planner output -> (differentiable MPC) ->
  the upper-level cost terms of the paper (Eq. 6-9) and validation metrics.
- :func:`train`: the loop (checkpoints, resume, logs, DDP under torchrun);
  :func:`load_checkpoint`; ``python -m ikap_drake.training`` is its CLI.
"""

from ikap_drake.training._config import PLANNERS, TrainConfig, default_data_dir
from ikap_drake.training._loop import (CheckpointError, TrainingDiverged, load_checkpoint,
                                       train)
from ikap_drake.training._objective import TERMS, VALIDATION_METRICS, UpperLevelObjective

__all__ = [
    "CheckpointError", "PLANNERS", "TERMS", "TrainConfig", "TrainingDiverged",
    "UpperLevelObjective", "VALIDATION_METRICS", "default_data_dir", "load_checkpoint",
    "train",
]
