"""Choose MPC weights on dev worlds from references no learned planner made.

``python -m ikap_drake.evaluation.tune_mpc --out DIR`` tracks the plans of
the ``straight`` control and the ``grid-oracle``, planned once at each of
Table I's dev pairs, open loop on the bicycle of the default profile, with
MPC weights Q = (1, 1, q_yaw), R = (r, r) over a grid of (q_yaw, r), and
picks the weights of the lowest objective: the mean over the references of
the overall (env-averaged) mean ``e_time``. A tie within 0.5 % goes to the
larger r. ``DIR`` gets ``results.json`` (every candidate's per-env ``e_time``
and ``e_rms`` per reference, the per-pair errors, the choice) and
``table.md``; its ``episodes.jsonl`` caches the episodes, so a run resumes.
Only dev worlds are read: the choice stays independent of the evaluation
and test worlds.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from ikap_drake._files import FolderInUse, lock_folder, write_atomic
from ikap_drake.cli_types import non_negative_int, output_dir, positive_int
from ikap_drake.evaluation._config import ENVS, TrackingConfig, TrackingPairsConfig
from ikap_drake.evaluation._experiments import (_per_pair, _run_grouped, _tracking_episodes,
                                                tracking_summary)
from ikap_drake.evaluation._planners import control_spec
from ikap_drake.evaluation._runner import Runner
from ikap_drake.evaluation._scenarios import tracking_pairs

__all__ = ["Q_YAW", "R_INPUT", "TIE_TOLERANCE", "candidate_label", "choose", "main", "run"]

Q_YAW = (0.01, 0.1, 1.0)
"""Yaw weights tried: Q = (1, 1, q_yaw)."""
R_INPUT = (0.001, 0.01, 0.1, 1.0)
"""Input weights tried: R = (r, r)."""
TIE_TOLERANCE = 0.005
"""Objectives within this fraction of the lowest tie; the larger r wins."""
REFERENCES = ("straight", "grid-oracle")
"""The reference planners (controls, no learned planner)."""


def candidate_label(q_yaw: float, r: float) -> str:
    return f"q_yaw={q_yaw:g},r={r:g}"


def choose(objectives: dict[tuple[float, float], float]) -> tuple[float, float]:
    """The (q_yaw, r) of the lowest objective; ties within
    :data:`TIE_TOLERANCE` go to the larger r, then the larger q_yaw."""
    best = min(objectives.values())
    tied = [key for key, value in objectives.items() if value <= best * (1 + TIE_TOLERANCE)]
    return max(tied, key=lambda key: (key[1], key[0]))


def run(runner: Runner, pairs_per_env: int, seed: int = 0, envs: tuple[str, ...] = ENVS) -> dict:
    """Tracks the references' plans with every candidate (module docstring)
    on ``pairs_per_env`` dev pairs of each of ``envs``."""
    base = TrackingConfig(pairs=TrackingPairsConfig(envs=envs, pairs_per_env=pairs_per_env),
                          controllers=("mpc",))
    pairs = tracking_pairs(base.pairs, seed, "dev")
    candidates = {(q, r): replace(base.mpc, Q=(1.0, 1.0, q), R=(r, r))
                  for q in Q_YAW for r in R_INPUT}
    loops = {candidate_label(*key): replace(base, mpc=mpc).loop("mpc")
             for key, mpc in candidates.items()}
    references = [control_spec(name, base.profile) for name in REFERENCES]
    records = _run_grouped(runner, _tracking_episodes(pairs, references, loops), "tune-mpc")
    summary = tracking_summary(pairs, records, list(REFERENCES), list(loops), None, seed)
    error = summary["mean_error"]
    objectives = {key: sum(error["time"][candidate_label(*key)][name]["overall"]
                           for name in REFERENCES) / len(REFERENCES) for key in candidates}
    chosen = choose(objectives)
    return {"seed": seed, "split": "dev", "config": base.to_dict(),
            "references": list(REFERENCES),
            "candidates": [{"label": candidate_label(*key), "Q": list(mpc.Q), "R": list(mpc.R),
                            "objective": objectives[key],
                            "e_time": {name: error["time"][candidate_label(*key)][name]
                                       for name in REFERENCES},
                            "e_rms": {name: error["rms"][candidate_label(*key)][name]
                                      for name in REFERENCES}}
                           for key, mpc in candidates.items()],
            "chosen": {"label": candidate_label(*chosen), "Q": list(candidates[chosen].Q),
                       "R": list(candidates[chosen].R)},
            "pairs": [pair.to_dict() for pair in pairs], "per_pair": _per_pair(pairs, records)}


def markdown(result: dict) -> str:
    """The candidates' table, lowest objective first."""
    lines = [f"# MPC weights on dev references ({', '.join(result['references'])})", "",
             f"Dev pairs: world seed {result['seed']}, "
             f"{result['config']['pairs']['pairs_per_env']} per env. Objective: the mean over "
             f"the references of the overall mean e_time (m). Chosen: "
             f"**{result['chosen']['label']}** (Q = {result['chosen']['Q']}, "
             f"R = {result['chosen']['R']}).", "",
             "| candidate | objective | " + " | ".join(
                 f"{name} e_time | {name} e_rms" for name in result["references"]) + " |",
             "| --- | ---: | " + " | ".join("---: | ---:" for _ in result["references"]) + " |"]
    for row in sorted(result["candidates"], key=lambda row: row["objective"]):
        cells = [f"{row['e_time'][name]['overall']:.4f} | {row['e_rms'][name]['overall']:.4f}"
                 for name in result["references"]]
        lines.append(f"| {row['label']} | {row['objective']:.4f} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m ikap_drake.evaluation.tune_mpc",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=output_dir, required=True, help="output folder")
    parser.add_argument("--split", choices=("dev",), default="dev",
                        help="the worlds tuned on (dev only)")
    parser.add_argument("--pairs", type=positive_int, default=25, help="dev pairs per env")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="world seed of the dev pairs")
    parser.add_argument("--workers", type=positive_int, default=2, help="worker processes")
    parser.add_argument("--restart", action="store_true", help="ignore the episode cache")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    out = Path(args.out)
    try:
        with lock_folder(out, "tune_mpc"):
            with Runner(workers=args.workers, cache=out / "episodes.jsonl",
                        restart=args.restart, progress=not args.quiet) as runner:
                result = run(runner, args.pairs, args.seed)
            write_atomic(out / "results.json",
                         (json.dumps(result, indent=1, allow_nan=False) + "\n").encode())
            write_atomic(out / "table.md", markdown(result).encode())
    except (FolderInUse, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    print(markdown(result), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
