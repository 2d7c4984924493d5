"""The spread over training seeds: one evaluation per seed of the planners
(the same worlds, pairs and loops), summarised side by side.

:func:`seed_summary` reads each seed's evaluation folder (``tracking/``,
``navigation/`` and ``navigation-v2/``; those present in every folder),
:func:`summarise_seeds` takes the results themselves (``all --seeds``); both
give, per planner (matched by name):

- Table II, each protocol: each seed's successes and the mean and the
  spread (min, max) of the success rate over seeds; per env the same. A
  planner whose episodes are the same in every run (the same ``sha256`` in
  every run's ``planners`` and the same successes in every env: the
  ``straight`` and ``oracle`` controls, which have no training seed) is
  marked ``"same_in_every_run": true``;
- Table I, each controller: each seed's overall error change against the
  baseline, in percent, its mean and spread, and in how many envs it is
  negative for every seed.

A few training seeds on the same pairs are not independent samples of
anything: the spread is each seed's value, the mean and the min-max, never
an interval; the episodes of all seeds are not pooled (they share their
pairs and worlds).

The folders must hold the same evaluation (world seed, split and pairs):
otherwise a ValueError names the difference.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["SEED_COMMANDS", "seed_summary", "summarise_seeds"]

SEED_COMMANDS = ("tracking", "navigation", "navigation-v2")
"""The commands whose results are summarised over seeds."""


def _load(folder: Path, command: str) -> dict | None:
    path = Path(folder) / command / "results.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"cannot read {path}: {error}") from None


def _check_same(command: str, results: dict[str, dict]) -> None:
    (first, reference), *others = results.items()
    for label, result in others:
        for name in ("seed", "split", "envs", "pairs"):
            if result.get(name) != reference.get(name):
                raise ValueError(f"{command}: the {name} of run {label!r} differ from those "
                                 f"of run {first!r}; the seeds must share one evaluation")


def _spread(values: list[float]) -> dict:
    return {"mean": float(np.mean(values)), "min": float(min(values)),
            "max": float(max(values))}


def _digests(result: dict) -> dict[str, str]:
    """{planner name: sha256} of a result's ``planners`` (empty if absent)."""
    return {p["name"]: p.get("sha256") for p in result.get("planners", ())}


def _same_in_every_run(results: dict[str, dict], controller: str, planner: str) -> bool:
    """Whether ``planner``'s episodes are those of one run repeated: the same
    sha256 in every run and the same successes and episodes in every env."""
    digests = {_digests(r).get(planner) for r in results.values()}
    if len(digests) != 1 or None in digests:
        return False
    tables = [r["success"][controller][planner] for r in results.values()]
    return all({env: (cell["successes"], cell["episodes"]) for env, cell in table.items()}
               == {env: (cell["successes"], cell["episodes"]) for env, cell in tables[0].items()}
               for table in tables)


def _success(results: dict[str, dict]) -> dict:
    """{controller: {planner: {env: per seed, mean and spread}}}."""
    first = next(iter(results.values()))
    table = {}
    for controller, planners in first["success"].items():
        for planner, envs in planners.items():
            if not all(planner in r["success"].get(controller, {}) for r in results.values()):
                continue
            same = _same_in_every_run(results, controller, planner)
            for env in envs:
                cells = {label: r["success"][controller][planner][env]
                         for label, r in results.items()}
                rates = [cell["successes"] / cell["episodes"] for cell in cells.values()]
                table.setdefault(controller, {}).setdefault(planner, {})[env] = {
                    "per_seed": {label: [cell["successes"], cell["episodes"]]
                                 for label, cell in cells.items()},
                    "rate": _spread(rates), "same_in_every_run": same}
    return table


def _reduction(results: dict[str, dict]) -> dict:
    """{controller: {planner: overall change per seed, mean, spread, envs lower}}."""
    first = next(iter(results.values()))
    table = {}
    for controller, planners in first["reduction"].items():
        for planner in planners:
            if not all(planner in r["reduction"].get(controller, {}) for r in results.values()):
                continue
            cells = {label: r["reduction"][controller][planner] for label, r in results.items()}
            envs = first["envs"]
            lower = sum(all(cell[env] < 0 for cell in cells.values()) for env in envs)
            table.setdefault(controller, {})[planner] = {
                "per_seed": {label: cell["overall"] for label, cell in cells.items()},
                "overall": _spread([cell["overall"] for cell in cells.values()]),
                "envs_lower_every_seed": lower, "envs": len(envs),
                "baseline": {label: r["baseline"] for label, r in results.items()}}
    return table


def seed_summary(runs: dict[str, str | Path]) -> dict:
    """The summary over seeds of evaluation folders ``runs`` ({label: OUT}).

    Raises:
        ValueError: fewer than two runs, a folder without any of
            :data:`SEED_COMMANDS`, or runs of different evaluations.
    """
    results = {label: {command: result for command in SEED_COMMANDS
                       if (result := _load(folder, command)) is not None}
               for label, folder in runs.items()}
    return summarise_seeds(results, runs)


def summarise_seeds(results: dict[str, dict[str, dict]], runs: dict[str, str | Path]) -> dict:
    """The summary over seeds of ``results`` ({label: {command: result}},
    e.g. one ``all`` run's seeds) written to the folders ``runs``
    ({label: OUT}, recorded); :func:`seed_summary` reads them from the folders.

    Raises:
        ValueError: fewer than two runs, none of :data:`SEED_COMMANDS` in
            every run, or runs of different evaluations.
    """
    if len(runs) < 2:
        raise ValueError(f"a summary over seeds needs at least two runs, got {len(runs)}")
    summary = {"runs": {label: str(folder) for label, folder in runs.items()}}
    for command in SEED_COMMANDS:
        if not all(command in results[label] for label in runs):
            continue
        by_run = {label: results[label][command] for label in runs}
        _check_same(command, by_run)
        summary[command] = _reduction(by_run) if command == "tracking" else _success(by_run)
    if len(summary) == 1:
        raise ValueError(f"none of {', '.join(SEED_COMMANDS)} is in every run folder "
                         f"({', '.join(map(str, runs.values()))})")
    return summary
