"""The paper's experiments (Sec. IV) as commands: ``python -m ikap_drake.evaluation``.

- Configs, one per experiment: :class:`TrackingConfig`
  (:class:`TrackingPairsConfig`), :class:`RadiusConfig`,
  :class:`NavigationConfig`, :class:`TransferConfig`,
  :class:`QualitativeConfig`; :func:`default_configs` (paper size or quick).
- Planners: :class:`PlannerSpec`, :func:`parse_planner_specs` (``NAME=PATH``),
  :func:`default_planner_specs` (the shipped checkpoints in
  :data:`CHECKPOINT_DIR`, training seed 0), :func:`shipped_planner_specs`
  (those of each training seed in :data:`SHIPPED_SEEDS`).
- What runs: :func:`tracking_pairs`, :func:`navigation_pairs`,
  :func:`qualitative_scenes` on evaluation worlds (:class:`WorldSpec`);
  :class:`Runner` runs :class:`Episode` lists (a world, a planner, a loop and
  a :class:`TrackTask`, :class:`NavigateTask` or :class:`SequenceTask`) over
  worker processes with a resumable cache, giving a :class:`TrackRecord`,
  :class:`NavigateRecord` or :class:`SequenceRecord` (of :class:`Leg`) each.
- The experiments: :func:`run_tracking`, :func:`run_radius`,
  :func:`run_navigation`, :func:`run_transfer`, :func:`run_qualitative`, each
  returning a JSON-able result.
- Measures: :func:`tracking_error` (:class:`TrackingError`),
  :func:`relative_change`, :func:`paired_bootstrap_interval` (clustered by
  world), :func:`mcnemar`, :func:`wilson_interval`.
- :func:`seed_summary`: the spread over training seeds of several
  evaluations (the ``seeds`` command).
- :func:`main`: the command line.
"""

from ikap_drake.evaluation._cli import COMMANDS, main
from ikap_drake.evaluation._config import (ENVS, NavigationConfig,
                                           QualitativeConfig, RadiusConfig, TrackingConfig,
                                           TrackingPairsConfig, TransferConfig,
                                           default_configs)
from ikap_drake.evaluation._experiments import (OUTCOMES, PERSON_OUTCOMES, choose_baseline,
                                                run_navigation, run_qualitative, run_radius,
                                                run_tracking, run_transfer)
from ikap_drake.evaluation._metrics import (TrackingError, mcnemar, paired_bootstrap_interval,
                                            relative_change, tracking_error, wilson_interval)
from ikap_drake.evaluation._planners import (CHECKPOINT_DIR, SHIPPED_SEEDS, PlannerSpec,
                                             default_planner_specs, parse_planner_specs,
                                             planner_spec, shipped_planner_specs)
from ikap_drake.evaluation._runner import Episode, Runner
from ikap_drake.evaluation._scenarios import (NavigationPair, Scene, TrackingPair, WorldSpec,
                                              navigation_pairs, qualitative_scenes,
                                              tracking_pairs)
from ikap_drake.evaluation._seeds import SEED_COMMANDS, seed_summary
from ikap_drake.evaluation._tasks import (Leg, NavigateRecord, NavigateTask, SequenceRecord,
                                          SequenceTask, TrackRecord, TrackTask)

__all__ = [
    "CHECKPOINT_DIR", "COMMANDS", "ENVS", "Episode", "Leg", "NavigateRecord", "NavigateTask",
    "NavigationConfig", "NavigationPair", "OUTCOMES", "PERSON_OUTCOMES", "PlannerSpec",
    "QualitativeConfig",
    "RadiusConfig", "Runner", "SEED_COMMANDS", "SHIPPED_SEEDS", "Scene", "SequenceRecord",
    "SequenceTask", "TrackRecord", "TrackTask", "TrackingConfig", "TrackingError", "TrackingPair",
    "TrackingPairsConfig", "TransferConfig", "WorldSpec", "choose_baseline", "default_configs",
    "default_planner_specs", "main", "mcnemar", "navigation_pairs", "paired_bootstrap_interval",
    "parse_planner_specs", "planner_spec", "qualitative_scenes", "relative_change",
    "run_navigation", "run_qualitative", "run_radius", "run_tracking", "run_transfer",
    "seed_summary", "shipped_planner_specs", "tracking_error", "tracking_pairs",
    "wilson_interval",
]
