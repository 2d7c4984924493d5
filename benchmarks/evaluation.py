"""Wall time of the evaluation's closed-loop episodes, 1 worker vs K.

Runs the same navigation episodes (Table II's protocol: rendered depth, the
planner at 10 Hz, MPC, bicycle R_min 1.46 m) on ``--pairs`` start/goal pairs
per env of the *dev* worlds (never the evaluation worlds) with the shipped
planners (or ``--planners``), once in one process (the baseline) and once
over ``--workers`` spawned workers, each with a fresh episode cache. Prints
a table and a final JSON line; the episodes' outcomes must agree.

    python benchmarks/evaluation.py [--pairs 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from ikap_drake.cli_types import positive_int
from ikap_drake.evaluation import (Runner, default_configs, parse_planner_specs,
                                   run_navigation)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=positive_int, default=3, help="pairs per env (default 3)")
    parser.add_argument("--workers", type=positive_int, default=2, help="workers to compare (default 2)")
    parser.add_argument("--planners", nargs="+", help="NAME=PATH items (default: shipped)")
    args = parser.parse_args()
    planners = parse_planner_specs(args.planners)
    config = default_configs(navigation_pairs={env: args.pairs for env in
                                               ("forest", "garage", "indoor", "campus")})
    rows = {}
    for workers in (1, args.workers):
        with tempfile.TemporaryDirectory() as folder, \
                Runner(workers=workers, cache=Path(folder) / "episodes.jsonl",
                       progress=False) as runner:
            start = time.perf_counter()
            result = run_navigation(runner, planners, config["navigation"], seed=0,
                                    split="dev")
            wall = time.perf_counter() - start
        rows[workers] = {"wall_time_s": wall, "episodes": len(result["episodes"]),
                         "per_episode_s": result["episode_wall_time_s"]["mean"],
                         "realtime_factor": result["episode_wall_time_s"]["realtime_factor"],
                         "outcomes": [e["outcome"] for e in result["episodes"]]}
    base = rows[1]["wall_time_s"]
    print("| workers | episodes | wall time (s) | speed-up vs 1 worker | sim wall per episode "
          "(s) | sim s / wall s |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for workers, row in rows.items():
        print(f"| {workers} | {row['episodes']} | {row['wall_time_s']:.1f} | "
              f"{base / row['wall_time_s']:.2f}x | {row['per_episode_s']:.2f} | "
              f"{row['realtime_factor']:.1f}x |")
    same = rows[1]["outcomes"] == rows[args.workers]["outcomes"]
    print(json.dumps({"benchmark": "evaluation_navigation", "pairs_per_env": args.pairs,
                      "workers": args.workers, "same_outcomes": same,
                      **{f"wall_time_s_{w}": round(r["wall_time_s"], 2) for w, r in rows.items()},
                      "speedup": round(base / rows[args.workers]["wall_time_s"], 3),
                      "per_episode_s_1": round(rows[1]["per_episode_s"], 3)}))


if __name__ == "__main__":
    main()
