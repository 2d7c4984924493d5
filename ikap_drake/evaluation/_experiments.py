"""The experiments: each turns a config into episodes, runs them and
summarises the records into one JSON-able result dict.

Every result holds the config, the seed and split, the planners (file,
SHA-256, training settings), every world seed and pair, the per-item
numbers and the aggregates the tables and figures are drawn from.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict

import numpy as np

from ikap_drake.evaluation._config import (NavigationConfig, QualitativeConfig, RadiusConfig,
                                           TrackingConfig, TransferConfig)
from ikap_drake.evaluation._metrics import (mcnemar, paired_bootstrap_interval,
                                            relative_change, wilson_interval)
from ikap_drake.evaluation._planners import PlannerSpec
from ikap_drake.evaluation._runner import Episode, Runner
from ikap_drake.evaluation._scenarios import (NavigationPair, TrackingPair, WorldSpec,
                                              navigation_pairs, qualitative_scenes,
                                              recorded_pairs, tracking_pairs, with_shortest_paths)
from ikap_drake.evaluation._tasks import (NavigateRecord, NavigateTask, SequenceTask,
                                          TrackRecord, TrackTask, _lists)
from ikap_drake.profile import RobotProfile

__all__ = ["DETOUR_BINS", "OUTCOMES", "PERSON_OUTCOMES", "choose_baseline", "navigation_paired",
           "reference_length", "reference_time", "run_navigation", "run_qualitative",
           "run_radius", "run_tracking", "run_transfer", "sct", "spl", "success_by_detour",
           "success_by_distance", "summarise_again"]

TrackRecords = dict[tuple, list[TrackRecord]]  # {(planner, loop label): [record per pair]}
NavigateRecords = dict[tuple, list[NavigateRecord]]

OUTCOMES = ("reached_goal", "collision", "deadlock", "untrackable", "timeout")
PERSON_OUTCOMES = ("reached_goal", "collision", "collision_person", "deadlock", "untrackable",
                   "timeout")
"""The outcome classes of navigation runs with walking people (``OUTCOMES``: without)."""
ERROR_MEASURES = ("time", "closest", "rms")
_BOOTSTRAP_RESAMPLES = 2000


def choose_baseline(planners: list[PlannerSpec], requested: str | None = None) -> str | None:
    """The planner the others are compared with: ``requested``, else the
    first of kind ``"iplanner"``, else the first listed; None for one planner.

    Raises:
        ValueError: if ``requested`` names no planner.
    """
    names = [spec.name for spec in planners]
    if requested is not None:
        if requested not in names:
            raise ValueError(f"--baseline {requested!r} is not among the planners {names}")
        return requested
    if len(planners) < 2:
        return None
    return next((spec.name for spec in planners if spec.kind == "iplanner"), names[0])


def plant_mismatches(planners: list[PlannerSpec], loops: dict) -> list[dict]:
    """Where a loop's plant is not the robot a planner was trained for:
    ``[{"planner", "loop", "differences": {field: [plant's, profile's]}}]``
    for loops {label: ClosedLoopConfig}."""
    rows = []
    for spec in planners:
        profile = spec.robot_profile
        for label, loop in loops.items():
            differences = loop.plant_for(profile).differences(profile)
            if differences:
                rows.append({"planner": spec.name, "loop": label,
                             "differences": {k: list(v) for k, v in differences.items()}})
    return rows


def _header(planners, seed: int, split: str, config, baseline, loops: dict) -> dict:
    return {"seed": seed, "split": split, "config": config.to_dict(),
            "planners": [spec.to_dict() for spec in planners], "baseline": baseline,
            "plant_mismatches": plant_mismatches(planners, loops)}


def _worlds(pairs) -> list[dict]:
    seen = {}
    for pair in pairs:
        seen.setdefault((pair.env, pair.world_index), pair.world.seed)
    return [{"env": env, "index": index, "seed": seed} for (env, index), seed in seen.items()]


def _tracking_episodes(pairs: list[TrackingPair], planners, loops: dict) -> dict:
    """{(planner, label): [Episode per pair]} for loops {label: config}."""
    return {(spec.name, label): [Episode(pair.world, spec, loop, TrackTask(pair.X_WB, pair.p_WG))
                                 for pair in pairs]
            for spec in planners for label, loop in loops.items()}


def _run_grouped(runner: Runner, grouped: dict, description: str) -> dict:
    """Runs every episode list of ``grouped`` in one batch; same keys, records."""
    flat = [episode for episodes in grouped.values() for episode in episodes]
    records = iter(runner.run(flat, description))
    return {label: [next(records) for _ in episodes] for label, episodes in grouped.items()}


def _mean_by_env(values: np.ndarray, envs: np.ndarray, order) -> dict:
    """{env: mean, ..., "overall": mean of the env means} (the paper's overall)."""
    means = {env: float(values[envs == env].mean()) for env in order}
    means["overall"] = float(np.mean(list(means.values())))
    return means


def _reduction_intervals(reduction: dict, errors: dict, envs, worlds, baseline: str,
                         seed: int) -> None:
    """Sets each ``reduction[label][planner]["overall_ci95"]``: the paired
    bootstrap interval of the overall change against the baseline, clustered
    by world (:func:`~ikap_drake.evaluation.paired_bootstrap_interval`), from
    the errors {(planner, label): (n,) per pair} and each pair's env and
    world index."""
    rng = np.random.default_rng([seed, 7])
    for label, planners in reduction.items():
        for planner, row in planners.items():
            row["overall_ci95"] = list(paired_bootstrap_interval(
                errors[baseline, label], errors[planner, label], envs, worlds, rng,
                resamples=_BOOTSTRAP_RESAMPLES))


def tracking_summary(pairs: list[TrackingPair], records: TrackRecords, planners: list[str],
                     labels: list[str], baseline: str | None, seed: int) -> dict:
    """Aggregates of open-loop records {(planner, label): [record per pair]}.

    Returns:
        ``mean_error[measure][label][planner][env | "overall"]`` (meters),
        ``reduction[label][planner][env | "overall" | "overall_ci95" |
        "pairs_lower"]`` (percent against the baseline; pairs_lower: the
        share of pairs where the planner's error is lower; overall_ci95: the
        paired bootstrap interval clustered by world), ``plan_clearance``
        and ``executed_clearance`` shares below the robot radius.
    """
    envs = np.array([pair.env for pair in pairs])
    order = list(dict.fromkeys(envs.tolist()))
    errors = {(planner, label): {measure: np.array([getattr(r.error, measure) for r in rows])
                                 for measure in ERROR_MEASURES}
              for (planner, label), rows in records.items()}
    mean_error = {measure: {label: {planner: _mean_by_env(errors[planner, label][measure],
                                                          envs, order)
                                    for planner in planners}
                            for label in labels}
                  for measure in ERROR_MEASURES}
    reduction = {}
    if baseline is not None:
        for label in labels:
            reduction[label] = {}
            for planner in planners:
                if planner == baseline:
                    continue
                row = {env: relative_change(mean_error["time"][label][planner][env],
                                            mean_error["time"][label][baseline][env])
                       for env in [*order, "overall"]}
                row["pairs_lower"] = float(np.mean(errors[planner, label]["time"]
                                                   < errors[baseline, label]["time"]))
                reduction[label][planner] = row
        _reduction_intervals(reduction, {key: value["time"] for key, value in errors.items()},
                             envs, [pair.world_index for pair in pairs], baseline, seed)
    clearance = {label: {planner: {
        "plan_collides": float(np.mean([r.plan_clearance < 0.3
                                        for r in records[planner, label]])),
        "executed_collides": float(np.mean([r.executed_clearance < 0.3
                                            for r in records[planner, label]])),
        "plan_length": float(np.mean([r.plan_length for r in records[planner, label]])),
        "peak_speed": float(np.max([r.peak_speed for r in records[planner, label]]))}
        for planner in planners} for label in labels}
    return {"envs": order, "mean_error": mean_error, "reduction": reduction,
            "paths": clearance}


def _per_pair(pairs, records: TrackRecords) -> list[dict]:
    rows = []
    for (planner, label), items in records.items():
        for pair, record in zip(pairs, items):
            rows.append({"pair": pair.id, "env": pair.env, "planner": planner, "loop": label,
                         **{f"error_{m}": round(getattr(record.error, m), 5)
                            for m in ERROR_MEASURES},
                         "plan_length": round(record.plan_length, 4),
                         "plan_clearance": round(record.plan_clearance, 4)})
    return rows


def _examples(pairs: list[TrackingPair], records: TrackRecords, planners,
              labels) -> list[dict]:
    """The first pair of each env: its plans and executed paths, for a figure."""
    examples = []
    for env in dict.fromkeys(pair.env for pair in pairs):
        index = next(i for i, pair in enumerate(pairs) if pair.env == env)
        pair = pairs[index]
        runs = [(planner, label, records[planner, label][index])
                for planner in planners for label in labels]
        examples.append({"pair": pair.to_dict(), "world": pair.world.to_dict(), "runs": [
            {"planner": planner, "loop": label, "plan": _lists(record.plan),
             "executed": _lists(record.executed), "error": record.error.time}
            for planner, label, record in runs]})
    return examples


def run_tracking(runner: Runner, planners: list[PlannerSpec], config: TrackingConfig, *,
                 seed: int, split: str = "eval", baseline: str | None = None) -> dict:
    """Table I: each planner's single plan per pair, tracked open loop by
    each controller on the bicycle of ``config.profile``."""
    pairs = tracking_pairs(config.pairs, seed, split)
    loops = config.loops()
    records = _run_grouped(runner, _tracking_episodes(pairs, planners, loops), "tracking")
    names = [spec.name for spec in planners]
    return {**_header(planners, seed, split, config, baseline, loops),
            "worlds": _worlds(pairs), "pairs": [pair.to_dict() for pair in pairs],
            **tracking_summary(pairs, records, names, list(loops), baseline, seed),
            "per_pair": _per_pair(pairs, records),
            "examples": _examples(pairs, records, names, list(loops))}


def run_radius(runner: Runner, planners: list[PlannerSpec], config: RadiusConfig, *,
               seed: int, split: str = "eval", baseline: str | None = None) -> dict:
    """Tracking error against the bicycle's R_min (max steering swept), on
    the first ``config.pairs_per_env`` Table I pairs of each env."""
    tracking = config.tracking
    pairs = tracking_pairs(tracking.pairs, seed, split)
    if config.pairs_per_env is not None:
        pairs = _first_per_env(pairs, config.pairs_per_env)
    loops = {f"{controller}@{radius:g}": tracking.loop(controller, turning_radius=radius)
             for radius in config.turning_radii for controller in tracking.controllers}
    records = _run_grouped(runner, _tracking_episodes(pairs, planners, loops), "radius")
    names = [spec.name for spec in planners]
    summary = tracking_summary(pairs, records, names, list(loops), baseline, seed)
    curves = {controller: {planner: {env: [summary["mean_error"]["time"][
        f"{controller}@{radius:g}"][planner][env] for radius in config.turning_radii]
        for env in [*summary["envs"], "overall"]} for planner in names}
        for controller in tracking.controllers}
    reductions = {}
    if baseline is not None:
        reductions = {controller: {planner: {env: [summary["reduction"][
            f"{controller}@{radius:g}"][planner][env] for radius in config.turning_radii]
            for env in [*summary["envs"], "overall"]}
            for planner in names if planner != baseline} for controller in tracking.controllers}
    max_steering = [math.degrees(math.atan(tracking.profile.wheelbase / r))
                    for r in config.turning_radii]
    return {**_header(planners, seed, split, config, baseline, loops),
            "worlds": _worlds(pairs), "pairs": [pair.to_dict() for pair in pairs],
            "envs": summary["envs"], "turning_radii": list(config.turning_radii),
            "max_steering_deg": max_steering, "controllers": list(tracking.controllers),
            "curves": curves, "reductions": reductions,
            "closest_curves": {controller: {planner: [summary["mean_error"]["closest"][
                f"{controller}@{radius:g}"][planner]["overall"]
                for radius in config.turning_radii] for planner in names}
                for controller in tracking.controllers}}


def _navigation_episodes(pairs: list[NavigationPair], planners, loops: dict,
                         config: NavigationConfig) -> dict:
    return {(spec.name, label): [Episode(pair.world, spec, loop, NavigateTask(
        pair.X_WS, pair.p_WG, config.time_limit(pair.path_length))) for pair in pairs]
            for spec in planners for label, loop in loops.items()}


def reference_length(pair: NavigationPair, goal_tolerance: float | None) -> float:
    """SPL's shortest path length l: the geodesic start-goal distance in the
    robot's free space (``pair.geodesic_length``) less the goal tolerance, so
    the shortest path into the success region, the disc of that radius around
    the goal (exact when the free space within the tolerance is in the
    goal's sight), meters."""
    return max(pair.geodesic_length - (goal_tolerance or 0.0), 0.0)


def reference_time(pair: NavigationPair, profile: RobotProfile,
                   goal_tolerance: float | None) -> float:
    """SCT's reference time t_ref, seconds: the kinematic oracle's path
    (``pair.kinematic_length``, the ``oracle`` control's shortest forward path
    of curvature at most 1/R_min) less the goal tolerance, at the speed
    limit; where it found none (or was not computed), the lower bound
    :func:`reference_length` / ``max_speed``; NaN without a speed limit."""
    if profile.max_speed is None:
        return math.nan
    if pair.kinematic_length is None:
        return reference_length(pair, goal_tolerance) / profile.max_speed
    return max(pair.kinematic_length - (goal_tolerance or 0.0), 0.0) / profile.max_speed


def _weighted(successes, reference, measured) -> float:
    """The mean of ``S * r / max(m, r)`` (1 where both are 0); NaN if empty."""
    if not len(successes):
        return math.nan
    return float(np.mean([s * (1.0 if max(m, r) == 0 else r / max(m, r))
                          for s, r, m in zip(successes, reference, measured)]))


def spl(lengths, rows: list[NavigateRecord]) -> float:
    """Success weighted by path length (Anderson et al. 2018, "On Evaluation
    of Embodied Navigation Agents"): the mean over episodes of
    ``S * l / max(p, l)``, with S the success (0/1), l the shortest path
    length (:func:`reference_length`, meters per episode in ``lengths``) and
    p the driven length."""
    return _weighted([r.outcome == "reached_goal" for r in rows], lengths,
                     [r.path_length for r in rows])


def sct(times, rows: list[NavigateRecord]) -> float:
    """Success weighted by completion time (Yokoyama et al. 2021, "Success
    Weighted by Completion Time", Habitat's SCT): the mean over episodes of
    ``S * t_ref / max(t, t_ref)``, with t_ref the reference time
    (:func:`reference_time`, seconds per episode in ``times``) and t the
    episode's simulated time."""
    return _weighted([r.outcome == "reached_goal" for r in rows], times, [r.time for r in rows])


def success_by_distance(pairs: list[NavigationPair], records: NavigateRecords) -> dict:
    """v2: successes per straight-line distance bin, per (planner, loop)."""
    names = sorted({pair.distance_bin for pair in pairs})
    summary = {}
    for (planner, label), rows in records.items():
        summary.setdefault(label, {})[planner] = {
            f"{low:g}-{high:g}": {
                "episodes": sum(pair.distance_bin == (low, high) for pair in pairs),
                "successes": sum(pair.distance_bin == (low, high)
                                 and r.outcome == "reached_goal"
                                 for pair, r in zip(pairs, rows))}
            for low, high in names}
    return summary


DETOUR_BINS = (1.0, 1.25, 1.5, math.inf)
"""Bins of a pair's detour (grid path length / straight-line distance): a
goal in plain view vs one around walls, which a mapless local planner
cannot know the way to."""


def success_by_detour(pairs: list[NavigationPair], records: NavigateRecords) -> dict:
    """Successes per detour bin (:data:`DETOUR_BINS`), per (planner, loop)."""
    detours = np.array([pair.path_length / pair.distance for pair in pairs])
    bins = np.digitize(detours, DETOUR_BINS[1:-1])
    labels = [f"{low:g}-{high:g}" for low, high in zip(DETOUR_BINS[:-1], DETOUR_BINS[1:])]
    summary = {}
    for (planner, label), rows in records.items():
        success = np.array([r.outcome == "reached_goal" for r in rows])
        summary.setdefault(label, {})[planner] = {
            name: {"episodes": int((bins == k).sum()), "successes": int(success[bins == k].sum())}
            for k, name in enumerate(labels)}
    return summary


def navigation_summary(pairs: list[NavigationPair], records: NavigateRecords,
                       profile: RobotProfile, tolerances: dict[str, float | None],
                       outcomes: tuple[str, ...] = OUTCOMES) -> dict:
    """Success counts and the failure classes ``outcomes`` per env and
    overall, per (planner, loop), with SPL and SCT (:func:`spl`, :func:`sct`;
    ``pairs`` with their shortest paths, ``tolerances`` {loop label: goal
    tolerance, m} and the robot ``profile``), the collision rate (with the
    world or a person), ``driven_over_shortest`` (the mean driven length /
    SPL's l of the successes) and ``driven_over_grid`` (the same against the
    grid path)."""
    order = list(dict.fromkeys(pair.env for pair in pairs))
    summary = {}
    for (planner, label), rows in records.items():
        table = {}
        lengths = [reference_length(pair, tolerances[label]) for pair in pairs]
        times = [reference_time(pair, profile, tolerances[label]) for pair in pairs]
        for env in [*order, "overall"]:
            members = [k for k, pair in enumerate(pairs) if env in ("overall", pair.env)]
            chosen = [rows[k] for k in members]
            won = [k for k in members if rows[k].outcome == "reached_goal"]
            counts = Counter(r.outcome for r in chosen)
            successes = counts["reached_goal"]
            table[env] = {"episodes": len(chosen), "successes": successes,
                          "success_rate": successes / len(chosen) if chosen else math.nan,
                          "success_ci95": list(wilson_interval(successes, len(chosen))),
                          "spl": spl([lengths[k] for k in members], chosen),
                          "sct": sct([times[k] for k in members], chosen),
                          "driven_over_shortest": float(np.mean(
                              [rows[k].path_length / lengths[k] for k in won]))
                          if won else math.nan,
                          "driven_over_grid": float(np.mean(
                              [rows[k].path_length / pairs[k].path_length for k in won]))
                          if won else math.nan,
                          "collision_rate": (counts["collision"] + counts["collision_person"])
                          / len(chosen) if chosen else math.nan,
                          "outcomes": {outcome: counts[outcome] for outcome in outcomes},
                          "mean_time_success": float(np.mean(
                              [r.time for r in chosen if r.outcome == "reached_goal"]))
                          if successes else math.nan,
                          "peak_speed_max": max((r.peak_speed for r in chosen),
                                                default=math.nan),
                          "peak_speed_median": float(np.median(
                              [r.peak_speed for r in chosen])) if chosen else math.nan,
                          "mean_speed": float(np.mean([r.mean_speed for r in chosen]))
                          if chosen else math.nan,
                          "recoveries": int(sum(r.recoveries for r in chosen))}
        summary.setdefault(label, {})[planner] = table
    return summary


def navigation_paired(pairs: list[NavigationPair], records: NavigateRecords,
                      baseline: str | None, seed: int) -> dict:
    """Each planner against the baseline on the same pairs, per loop:
    ``{label: {planner: {"b", "c", "p", "difference", "difference_ci95"}}}``
    with the exact McNemar test of the successes (b: pairs only the baseline
    reaches, c: only the planner; :func:`~ikap_drake.evaluation.mcnemar`) and
    the overall success-rate difference (planner - baseline, a fraction)
    with its paired bootstrap interval clustered by world; empty without a
    baseline."""
    if baseline is None:
        return {}
    envs = np.array([pair.env for pair in pairs])
    worlds = np.array([pair.world_index for pair in pairs])
    rng = np.random.default_rng([seed, 11])
    success = {key: np.array([r.outcome == "reached_goal" for r in rows])
               for key, rows in records.items()}
    paired = {}
    for (planner, label), wins in success.items():
        if planner == baseline or (baseline, label) not in success:
            continue
        base = success[baseline, label]
        paired.setdefault(label, {})[planner] = {
            **mcnemar(base, wins), "difference": float(wins.mean() - base.mean()),
            "difference_ci95": list(paired_bootstrap_interval(
                base, wins, envs, worlds, rng, change="difference", weights="pairs",
                resamples=_BOOTSTRAP_RESAMPLES))}
    return paired


def _episode_rows(pairs, records: NavigateRecords) -> list[dict]:
    rows = []
    for (planner, label), items in records.items():
        for pair, record in zip(pairs, items):
            rows.append({"pair": pair.id, "env": pair.env, "planner": planner, "loop": label,
                         **{key: getattr(record, key) for key in
                            ("outcome", "reason", "time", "wall_time", "path_length",
                             "goal_distance", "num_plans", "peak_speed", "mean_speed",
                             "recoveries")}, "path": _lists(record.path)})
    return rows


def _tolerances(loops: dict) -> dict[str, float | None]:
    """{label: goal tolerance, m} of loops {label: ClosedLoopConfig}."""
    return {label: loop.monitor.goal_tolerance for label, loop in loops.items()}


def run_navigation(runner: Runner, planners: list[PlannerSpec], config: NavigationConfig, *,
                   seed: int, split: str = "eval", baseline: str | None = None) -> dict:
    """Table II: closed-loop episodes with rendered depth and replanning."""
    loops = {controller: config.loop(controller) for controller in config.controllers}
    pairs = navigation_pairs(config, seed, split)
    records = _run_grouped(runner, _navigation_episodes(pairs, planners, loops, config),
                           f"navigation {config.protocol}")
    pairs = with_shortest_paths(pairs, config.profile)
    walls = [r.wall_time for rows in records.values() for r in rows]
    times = [r.time for rows in records.values() for r in rows]
    return {**_header(planners, seed, split, config, baseline, loops),
            "worlds": _worlds(pairs), "pairs": [pair.to_dict() for pair in pairs],
            "envs": config.envs, "controllers": list(config.controllers),
            "success": navigation_summary(pairs, records, config.profile, _tolerances(loops),
                                          PERSON_OUTCOMES if config.people else OUTCOMES),
            "paired": navigation_paired(pairs, records, baseline, seed),
            "success_by_detour": success_by_detour(pairs, records),
            **({"success_by_distance": success_by_distance(pairs, records)}
               if config.protocol == "v2" else {}),
            "episode_wall_time_s": {"mean": float(np.mean(walls)),
                                    "median": float(np.median(walls)),
                                    "max": float(np.max(walls)),
                                    "simulated_s_mean": float(np.mean(times)),
                                    "realtime_factor": float(np.sum(times) / np.sum(walls))},
            "episodes": _episode_rows(pairs, records)}


def _first_per_env(pairs, count: int) -> list:
    taken = Counter()
    chosen = []
    for pair in pairs:
        if taken[pair.env] < count:
            taken[pair.env] += 1
            chosen.append(pair)
    return chosen


def run_transfer(runner: Runner, planners: list[PlannerSpec], config: TransferConfig, *,
                 seed: int, split: str = "eval", baseline: str | None = None) -> dict:
    """The planners on the Dubins plant and on the bicycle (equal R_min),
    both controllers: open-loop tracking error and closed-loop success."""
    track_pairs = _first_per_env(tracking_pairs(config.tracking.pairs, seed, split),
                                 config.tracking_pairs_per_env)
    nav_pairs = _first_per_env(navigation_pairs(config.navigation, seed, split),
                               config.navigation_pairs_per_env)
    labels = [f"{plant}/{controller}" for plant in config.plants
              for controller in config.controllers]
    track_loops = {label: config.tracking.loop(label.split("/")[1], plant=label.split("/")[0])
                   for label in labels}
    nav_loops = {label: config.navigation.loop(label.split("/")[1], plant=label.split("/")[0])
                 for label in labels}
    grouped = {("track", key): episodes for key, episodes in
               _tracking_episodes(track_pairs, planners, track_loops).items()}
    grouped.update({("navigate", key): episodes for key, episodes in _navigation_episodes(
        nav_pairs, planners, nav_loops, config.navigation).items()})
    records = _run_grouped(runner, grouped, "transfer")
    names = [spec.name for spec in planners]
    tracking = tracking_summary(track_pairs, {key: rows for (kind, key), rows in records.items()
                                              if kind == "track"}, names, labels, baseline, seed)
    nav_pairs = with_shortest_paths(nav_pairs, config.navigation.profile)
    success = navigation_summary(nav_pairs, {key: rows for (kind, key), rows in records.items()
                                             if kind == "navigate"},
                                 config.navigation.profile, _tolerances(nav_loops))
    rows = []
    for planner in names:
        for label in labels:
            plant, controller = label.split("/")
            rows.append({"planner": planner, "plant": plant, "controller": controller,
                         "tracking_error": tracking["mean_error"]["time"][label][planner],
                         "tracking_error_closest":
                             tracking["mean_error"]["closest"][label][planner]["overall"],
                         "success": success[label][planner]["overall"]})
    return {**_header(planners, seed, split, config, baseline, {**track_loops, **nav_loops}),
            "tracking_pairs": [pair.to_dict() for pair in track_pairs],
            "navigation_pairs": [pair.to_dict() for pair in nav_pairs],
            "worlds": _worlds([*track_pairs, *nav_pairs]), "envs": tracking["envs"],
            "rows": rows, "tracking": tracking, "success": success,
            "planner_training_radius": {spec.name: spec.training_summary().get("turning_radius")
                                        for spec in planners}}


def run_qualitative(runner: Runner, planners: list[PlannerSpec], config: QualitativeConfig, *,
                    seed: int, split: str = "eval", baseline: str | None = None) -> dict:
    """The star, U-turn and obstacle-course scenes (fixed, hand-made worlds;
    ``seed`` and ``split`` are recorded but draw nothing)."""
    scenes = qualitative_scenes(config)
    grouped = {(scene.name, spec.name, controller): [Episode(
        WorldSpec.of(scene.world), spec, config.loop(controller),
        SequenceTask(scene.X_WB_start, scene.goals, config.max_time))]
        for scene in scenes for spec in planners for controller in config.controllers}
    records = _run_grouped(runner, grouped, "qualitative")
    results = []
    legs = defaultdict(lambda: [0, 0])
    for scene in scenes:
        runs = []
        for (name, planner, controller), (record,) in records.items():
            if name == scene.name:
                runs.append({"planner": planner, "controller": controller, **record.to_dict()})
                tally = legs[f"{planner}/{controller}"]
                tally[0] += record.reached
                tally[1] += len(record.legs)
        results.append({"scene": scene.to_dict(), "runs": runs})
    loops = {controller: config.loop(controller) for controller in config.controllers}
    return {**_header(planners, seed, split, config, baseline, loops), "scenes": results,
            "legs_reached": {key: {"reached": a, "legs": b} for key, (a, b) in legs.items()}}


def _recorded_navigation(result: dict) -> tuple[list[NavigationPair], NavigateRecords]:
    """A navigation result's pairs and records, from its ``pairs`` and
    ``episodes`` (the records without their timings)."""
    config = NavigationConfig.from_dict(result["config"])
    pairs = recorded_pairs(config, result["seed"], result["split"], result["pairs"])
    index = {pair.id: k for k, pair in enumerate(pairs)}
    records = {}
    for row in result["episodes"]:
        rows = records.setdefault((row["planner"], row["loop"]), [None] * len(pairs))
        rows[index[row["pair"]]] = NavigateRecord(
            **{key: row[key] for key in NavigateRecord.FIELDS if key not in ("timings", "path")},
            timings={}, path=tuple(map(tuple, row["path"])))
    return pairs, records


def summarise_again(command: str, result: dict) -> dict:
    """``result`` (a ``tracking``, ``navigation`` or ``navigation-v2`` result
    as written) with its summaries computed again from its own records: the
    tracking intervals from ``per_pair``; the navigation pairs' geodesic
    lengths (their worlds rebuilt from the seeds), ``success`` and
    ``paired`` from ``pairs`` and ``episodes``. Other commands come back as
    they are.

    Raises:
        ValueError: if a navigation count computed again differs from the
            result's.
    """
    result = dict(result)
    if command == "tracking" and result["baseline"] is not None:
        errors = defaultdict(list)
        for row in result["per_pair"]:
            errors[row["planner"], row["loop"]].append(row["error_time"])
        reduction = {label: {planner: dict(row) for planner, row in planners.items()}
                     for label, planners in result["reduction"].items()}
        _reduction_intervals(reduction, {key: np.array(v) for key, v in errors.items()},
                             [row["env"] for row in result["pairs"]],
                             [row["world_index"] for row in result["pairs"]],
                             result["baseline"], result["seed"])
        result["reduction"] = reduction
    elif command in ("navigation", "navigation-v2"):
        config = NavigationConfig.from_dict(result["config"])
        pairs, records = _recorded_navigation(result)
        pairs = with_shortest_paths(pairs, config.profile)
        loops = {controller: config.loop(controller) for controller in result["controllers"]}
        success = navigation_summary(pairs, records, config.profile, _tolerances(loops),
                                     PERSON_OUTCOMES if config.people else OUTCOMES)
        counts = ("episodes", "successes", "outcomes", "recoveries")
        for label, planners in result["success"].items():
            for planner, table in planners.items():
                for env, cell in table.items():
                    fresh = success[label][planner][env]
                    if any(fresh[key] != cell[key] for key in counts):
                        raise ValueError(f"{command}: the counts of {planner} ({label}, "
                                         f"{env}) computed again differ from the result's")
        result.update(pairs=[pair.to_dict() for pair in pairs], success=success,
                      paired=navigation_paired(pairs, records, result["baseline"],
                                               result["seed"]))
    return result
