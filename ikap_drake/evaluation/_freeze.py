"""The locked test split: a freeze record written before its run, the checks
that the run is the frozen one, and the claims judged on its results.

``python -m ikap_drake.evaluation freeze --out DIR --seeds 0,1,2 --draws
0,1,2`` writes ``DIR/freeze.json`` (and ``DIR/FREEZE.md``): the code's
fingerprint, the planners' SHA-256s, every frozen command's config, the
world draws (``--seed`` values) and the claims with their thresholds. A run
with ``--split test`` must name that record (``--freeze DIR/freeze.json``)
and is refused unless its code, library versions, planners, commands,
configs and world draw are the frozen ones. ``python -m
ikap_drake.evaluation claims --freeze DIR/freeze.json --runs DRAW_DIR ...``
judges every claim on the runs (each draw's folder, with its training
seeds' subfolders) and writes ``DIR/claims.md`` and ``DIR/claims.json``.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import ikap_drake

__all__ = ["CLAIMS", "Claim", "FROZEN_COMMANDS", "check_frozen", "claims_markdown",
           "freeze_markdown", "freeze_record", "judge_claims", "load_freeze", "package_digest",
           "read_runs"]

FROZEN_COMMANDS = ("tracking", "navigation", "navigation-v2")
"""The commands a test split runs (those of every training seed)."""
_PACKAGE = Path(ikap_drake.__file__).resolve().parent
_FORMAT = 1


def package_digest(root: Path = _PACKAGE) -> str:
    """SHA-256 over the package's files (relative path and bytes, sorted),
    leaving out ``__pycache__`` and the shipped planner files (the record
    lists those by their own SHA-256)."""
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        relative = path.relative_to(root)
        if "__pycache__" in relative.parts or relative.parts[0] == "checkpoints":
            continue
        digest.update(relative.as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


@dataclass(frozen=True)
class Claim:
    """A claim on the test runs: ``value(runs)`` against ``threshold``.

    Args:
        name: identifier in the record.
        text: what is claimed, in words.
        compare: ``">="``, ``"<="`` or ``"<"``.
        threshold: the number compared with.
        value: (list of runs' results by command) -> (value, per-run values).
    """

    name: str
    text: str
    compare: str
    threshold: float
    value: Callable[[list[dict]], tuple[float, list[float]]]

    def holds(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        return {">=": value >= self.threshold, "<=": value <= self.threshold,
                "<": value < self.threshold}[self.compare]

    def to_dict(self) -> dict:
        return {"name": self.name, "text": self.text, "compare": self.compare,
                "threshold": self.threshold}


def _success(run: dict, planner: str, env: str = "overall") -> float:
    return run["navigation-v2"]["success"]["mpc"][planner][env]["success_rate"]


def _mean_over_runs(per_run: list[float]) -> tuple[float, list[float]]:
    return float(np.mean(per_run)), per_run


def _rate(planner: str):
    return lambda runs: _mean_over_runs([_success(run, planner) for run in runs])


def _every_env(planner: str):
    def value(runs):
        envs = runs[0]["navigation-v2"]["envs"]
        per_env = [float(np.mean([_success(run, planner, env) for run in runs])) for env in envs]
        return min(per_env), per_env
    return value


def _margin(planner: str, other: str):
    return lambda runs: _mean_over_runs([_success(run, planner) - _success(run, other)
                                         for run in runs])


def _table1(measure: str):
    """The largest (least negative) mean-over-runs change of iKap's overall
    error against iPlanner's over the controllers, percent."""
    def value(runs):
        controllers = list(runs[0]["tracking"]["mean_error"][measure])
        changes = []
        for controller in controllers:
            changes.append(float(np.mean([
                100.0 * (run["tracking"]["mean_error"][measure][controller]["iKap"]["overall"]
                         / run["tracking"]["mean_error"][measure][controller]["iPlanner"]
                         ["overall"] - 1.0) for run in runs])))
        return max(changes), changes
    return value


CLAIMS = (
    Claim("v2_success", "iKap's navigation-v2 success rate, mean over the runs", ">=", 0.90,
          _rate("iKap")),
    Claim("v2_every_env", "iKap's navigation-v2 success rate in every env (the lowest env's "
          "mean over the runs)", ">=", 0.80, _every_env("iKap")),
    Claim("v2_near_oracle", "oracle minus iKap, navigation-v2 success rate, mean over the runs",
          "<=", 0.10, _margin("oracle", "iKap")),
    Claim("v2_above_straight", "iKap minus straight, navigation-v2 success rate, mean over the "
          "runs", ">=", 0.40, _margin("iKap", "straight")),
    Claim("v2_above_blind", "iKap minus blind-iKap, navigation-v2 success rate, mean over the "
          "runs", ">=", 0.40, _margin("iKap", "blind-iKap")),
    Claim("v2_above_iplanner", "iKap minus iPlanner, navigation-v2 success rate, mean over the "
          "runs", ">=", 0.0, _margin("iKap", "iPlanner")),
    Claim("table1_time", "Table I: iKap's overall mean e_time against iPlanner's, percent "
          "(the largest over the controllers of the mean over the runs)", "<", 0.0,
          _table1("time")),
    Claim("table1_rms", "Table I: iKap's overall e_rms against iPlanner's, percent (the "
          "largest over the controllers of the mean over the runs)", "<", 0.0, _table1("rms")),
)
"""The claims a test split is judged by, frozen with their thresholds."""


def _library_versions() -> dict:
    import importlib.metadata

    import torch
    return {"ikap_drake": ikap_drake.__version__, "torch": torch.__version__,
            "drake": importlib.metadata.version("drake")}


def freeze_record(planners_by_seed: dict[int, list], configs: dict, draws: tuple[int, ...],
                  git_commit: str | None) -> dict:
    """The freeze record of a test split (module docstring).

    Args:
        planners_by_seed: {training seed: [PlannerSpec, ...]} evaluated.
        configs: {command: experiment config} of :data:`FROZEN_COMMANDS`.
        draws: the world draws (``--seed`` values) to run.
        git_commit: the commit the record is made at, if known.
    """
    return {"format": _FORMAT, "split": "test",
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "git_commit": git_commit, "code_sha256": package_digest(),
            "libraries": _library_versions(), "draws": list(draws),
            "training_seeds": sorted(planners_by_seed),
            "planners": {str(seed): [{"name": spec.name, "path": spec.path,
                                      "sha256": spec.sha256} for spec in specs]
                         for seed, specs in sorted(planners_by_seed.items())},
            "commands": list(FROZEN_COMMANDS),
            "configs": {command: configs[command].to_dict() for command in FROZEN_COMMANDS},
            "claims": [claim.to_dict() for claim in CLAIMS]}


def load_freeze(path: Path) -> dict:
    """The freeze record at ``path``.

    Raises:
        ValueError: if it is missing or not a freeze record, in one line.
    """
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"--freeze {path}: not a readable freeze record ({error}); write one "
                         f"with: python -m ikap_drake.evaluation freeze --out DIR") from None
    keys = {"format", "split", "code_sha256", "libraries", "draws", "planners", "commands",
            "configs", "claims"}
    if not isinstance(record, dict) or not keys <= set(record) or record["format"] != _FORMAT:
        raise ValueError(f"--freeze {path}: not a freeze record of format {_FORMAT} (needs "
                         f"{', '.join(sorted(keys))})")
    return record


def check_frozen(record: dict, planners_by_seed: dict[int, list], configs: dict,
                 commands, draw: int) -> None:
    """Refuses a test run that is not the frozen one.

    Raises:
        ValueError: naming the first difference (code, libraries, draw,
            command, planner or config).
    """
    if record["code_sha256"] != package_digest():
        raise ValueError("the package's code differs from the freeze record's (code_sha256): "
                         "a changed method is evaluated on a fresh draw under a new freeze "
                         "record")
    if record["libraries"] != _library_versions():
        raise ValueError(f"the libraries differ from the freeze record's: "
                         f"{record['libraries']} frozen, {_library_versions()} here")
    if draw not in record["draws"]:
        raise ValueError(f"--seed {draw} is not a frozen draw of the test split (frozen: "
                         f"{record['draws']})")
    for command in commands:
        if command not in record["commands"]:
            raise ValueError(f"{command} is not a frozen command of the test split (frozen: "
                             f"{', '.join(record['commands'])})")
        if configs[command].to_dict() != record["configs"][command]:
            raise ValueError(f"the {command} config differs from the freeze record's: the "
                             f"test split runs with the frozen flags")
    for seed, specs in planners_by_seed.items():
        frozen = record["planners"].get(str(seed))
        if frozen is None or [(p["name"], p["sha256"]) for p in frozen] \
                != [(spec.name, spec.sha256) for spec in specs]:
            raise ValueError(f"the planners of training seed {seed} differ from the freeze "
                             f"record's")


def freeze_markdown(record: dict) -> str:
    lines = ["# Freeze record of the test split", "",
             f"Written {record['created']} at commit `{record['git_commit']}`; code SHA-256 "
             f"`{record['code_sha256']}`; {', '.join(f'{k} {v}' for k, v in record['libraries'].items())}.",
             "", f"World draws (`--seed`): {record['draws']}; training seeds: "
             f"{record['training_seeds']}; commands: {', '.join(record['commands'])}.", "",
             "| training seed | planner | SHA-256 |", "| --- | --- | --- |"]
    for seed, specs in record["planners"].items():
        lines += [f"| {seed} | {spec['name']} | `{spec['sha256']}` |" for spec in specs]
    lines += ["", "Claims, each judged once on the test runs:", "",
              "| claim | measure | holds if |", "| --- | --- | --- |"]
    lines += [f"| {c['name']} | {c['text']} | {c['compare']} {c['threshold']:g} |"
              for c in record["claims"]]
    return "\n".join(lines) + "\n"


def read_runs(folders: list[Path], record: dict) -> list[dict]:
    """Every run of the draws' ``folders``: ``{command: results}`` for each
    training seed (seed 0 in the folder, seed s in ``seed<s>/``).

    Raises:
        ValueError: for a missing results file or a run not on the test split.
    """
    runs = []
    for folder in folders:
        for seed in record["training_seeds"]:
            root = Path(folder) if seed == 0 else Path(folder) / f"seed{seed}"
            run = {}
            for command in record["commands"]:
                path = root / command / "results.json"
                try:
                    run[command] = json.loads(path.read_text())
                except (OSError, json.JSONDecodeError) as error:
                    raise ValueError(f"{path}: cannot read ({error})") from None
                if run[command].get("split") != "test" \
                        or run[command].get("seed") not in record["draws"]:
                    raise ValueError(f"{path}: not a run of a frozen test draw")
            runs.append(run)
    return runs


def judge_claims(record: dict, runs: list[dict]) -> list[dict]:
    """Each frozen claim's value on ``runs``, its per-run (or per-env, per-
    controller) values and whether it holds."""
    by_name = {claim.name: claim for claim in CLAIMS}
    rows = []
    for frozen in record["claims"]:
        claim = by_name[frozen["name"]]
        claim = Claim(claim.name, frozen["text"], frozen["compare"], frozen["threshold"],
                      claim.value)
        value, parts = claim.value(runs)
        rows.append({**claim.to_dict(), "value": value, "parts": parts,
                     "holds": claim.holds(value)})
    return rows


def claims_markdown(rows: list[dict], runs: int) -> str:
    lines = [f"# Claims on the test split ({runs} runs: world draws x training seeds)", "",
             "| claim | measure | value | holds if | verdict |", "| --- | --- | ---: | --- | --- |"]
    for row in rows:
        lines.append(f"| {row['name']} | {row['text']} | {row['value']:.4g} | "
                     f"{row['compare']} {row['threshold']:g} | "
                     f"{'holds' if row['holds'] else 'does not hold'} |")
    return "\n".join(lines) + "\n"
