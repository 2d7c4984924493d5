"""Benchmark: one training step of iKap (through the MPC) vs iPlanner (no MPC).

Both steps use the same batch, network initialisation and optimiser: forward
through the network, the upper-level cost (for iKap via the differentiable
MPC), backward and an AdamW step. It reports the median step time, samples/s,
the MPC's share of the iKap step and the ratio (target: iKap <= 1.3x iPlanner).
The batch comes from a small dataset rendered into a temporary directory.

    python benchmarks/training.py [--batch 64] [--threads 1 2] [--repeats 15]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import torch
from torch.utils.data import DataLoader

from ikap_drake.data import NavigationDataset, generate
from ikap_drake.planning import Planner, PlannerNetwork
from ikap_drake.training import TrainConfig, UpperLevelObjective


def step_times(planner_kind: str, batch: dict, repeats: int) -> tuple[list, list]:
    config = TrainConfig(planner=planner_kind)
    torch.manual_seed(0)
    network = PlannerNetwork(config.planner_config)
    planner = Planner(network, num_poses=config.horizon + 1)
    objective = UpperLevelObjective(config)
    optimizer = torch.optim.AdamW(network.parameters(), lr=config.lr)
    steps, lower = [], []
    for _ in range(repeats + 2):  # two warm-up steps
        start = time.perf_counter()
        plan = planner(batch["depth"], batch["goal_B"])
        before_cost = time.perf_counter()
        terms = objective(plan, batch)
        after_cost = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        terms["total"].mean().backward()
        optimizer.step()
        steps.append(time.perf_counter() - start)
        lower.append(after_cost - before_cost)
    return steps[2:], lower[2:]


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    if args.batch < 1 or args.repeats < 1 or min(args.threads) < 1:
        parser.error("--batch, --repeats and --threads must be >= 1")
    with tempfile.TemporaryDirectory() as root:
        generate(f"{root}/data", envs=("forest", "garage", "indoor", "campus"),
                 frames_per_env=max(8, args.batch // 4), worlds_per_env=1, seed=0,
                 progress=False)
        dataset = NavigationDataset(f"{root}/data")
        batch = next(iter(DataLoader(dataset, batch_size=args.batch, shuffle=True,
                                     generator=torch.Generator().manual_seed(0))))
    rows = []
    print(f"{'threads':>7} | {'iplanner ms':>11} {'ikap ms':>8} {'MPC+cost ms':>11} | "
          f"{'ratio':>5} | {'iplanner /s':>11} {'ikap /s':>8}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        baseline, _ = step_times("iplanner", batch, args.repeats)
        bilevel, lower = step_times("ikap", batch, args.repeats)
        t_base, t_bi = statistics.median(baseline), statistics.median(bilevel)
        row = {"threads": threads, "batch": len(batch["goal_B"]),
               "iplanner_step_ms": 1e3 * t_base, "ikap_step_ms": 1e3 * t_bi,
               "ikap_lower_level_forward_ms": 1e3 * statistics.median(lower),
               "ratio": t_bi / t_base, "iplanner_samples_per_s": len(batch["goal_B"]) / t_base,
               "ikap_samples_per_s": len(batch["goal_B"]) / t_bi}
        rows.append(row)
        print(f"{threads:>7} | {row['iplanner_step_ms']:11.1f} {row['ikap_step_ms']:8.1f} "
              f"{row['ikap_lower_level_forward_ms']:11.1f} | {row['ratio']:5.2f} | "
              f"{row['iplanner_samples_per_s']:11.1f} {row['ikap_samples_per_s']:8.1f}",
              flush=True)
    print(json.dumps({"rows": rows, "meets_1.3x": all(r["ratio"] <= 1.3 for r in rows)}))


if __name__ == "__main__":
    main()
