"""Benchmark: one training step of iKap (through the MPC) vs iPlanner (no MPC).

Both steps use the same batch, network weights and optimiser: forward
through the network, the upper-level cost (for iKap via the differentiable
MPC), backward and an AdamW step; the two alternate, so both see the same
machine load. It reports median step times, samples/s, the cost's share of
the iKap step and the ratio iKap / iPlanner, for the network
at initialisation (the start of training, where the references are hardest
for the MPC) and with the shipped iKap weights (trained references). The
iKap step runs its MPC on one thread (``TrainConfig.mpc_threads``, the
default); a third step, interleaved with the two, runs it on the network's
threads (``mpc_threads=None``) for comparison. The batch comes from a small
dataset rendered into a temporary directory. ``--load N`` keeps N
busy-looping processes running while it times, the machine that another job
shares. ``--mpc-compile`` interleaves a fourth step, iKap with
``TrainConfig.mpc_compile`` (the MPC's linearisation through
``torch.compile``; compiled in the warm-up rounds), and reports its ratio to
iPlanner and its speed-up over the eager iKap step. The iKap steps take the
default ``TrainConfig.mpc_solver`` (``compiled``); ``--mpc-batched``
interleaves one more, iKap with the torch solver (``mpc_solver="batched"``),
and reports its ratio to iPlanner and how much slower it is; the
``--mpc-compile`` step is of that solver, and its speed-up is over it.
``--mpc-open-loop`` interleaves iKap with the MPC's open-loop line search
from the arcs (``mpc_line_search="open-loop"``, ``mpc_warm_start="arcs"``)
in place of training's closed-loop search from the reference LQR start.

    python benchmarks/training.py [--batch 64] [--threads 1 2] [--repeats 15] [--load 1]
                                  [--mpc-batched] [--mpc-compile] [--mpc-open-loop]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

import ikap_drake
from ikap_drake.cli_types import non_negative_int, positive_int
from ikap_drake.data import NavigationDataset, generate
from ikap_drake.planning import Planner, PlannerNetwork
from ikap_drake.training import TrainConfig, UpperLevelObjective

CHECKPOINTS = Path(ikap_drake.__file__).parent / "checkpoints"


class _Step:
    """One optimiser step of a planner kind on a fixed batch."""

    def __init__(self, planner_kind: str, weights: dict | None, **config):
        self.config = TrainConfig(planner=planner_kind, **config)
        torch.manual_seed(0)
        self.network = PlannerNetwork(self.config.planner_config)
        if weights is not None:
            self.network.load_state_dict(weights)
        self.planner = Planner(self.network, num_poses=self.config.profile.num_poses)
        self.objective = UpperLevelObjective(self.config)
        self.optimizer = torch.optim.AdamW(self.network.parameters(), lr=self.config.lr)

    def __call__(self, batch: dict) -> tuple[float, float]:
        """Returns (step seconds, seconds in the upper-level cost incl. the MPC)."""
        start = time.perf_counter()
        plan = self.planner(batch["depth"], batch["goal_B"])
        before_cost = time.perf_counter()
        terms = self.objective(plan, batch)
        after_cost = time.perf_counter()
        self.optimizer.zero_grad(set_to_none=True)
        terms["total"].mean().backward()
        self.optimizer.step()
        return time.perf_counter() - start, after_cost - before_cost


def interleaved(batch: dict, weights: dict | None, repeats: int, mpc_batched: bool = False,
                mpc_compile: bool = False, mpc_open_loop: bool = False):
    """Alternates iPlanner and iKap steps (so all see the same machine load)."""
    steps = {"iplanner": _Step("iplanner", weights), "ikap": _Step("ikap", weights),
             "ikap_shared": _Step("ikap", weights, mpc_threads=None)}
    if mpc_batched or mpc_compile:
        steps["ikap_batched"] = _Step("ikap", weights, mpc_solver="batched")
    if mpc_open_loop:
        steps["ikap_open_loop"] = _Step("ikap", weights, mpc_line_search="open-loop",
                                        mpc_warm_start="arcs")
    if mpc_compile:
        steps["ikap_compiled"] = _Step("ikap", weights, mpc_solver="batched",
                                       mpc_compile=True)
    times = {}
    for repeat in range(repeats + 2):  # two warm-up rounds
        for name, step in steps.items():
            t_step, t_lower = step(batch)
            if repeat >= 2:
                times.setdefault(name, []).append(t_step)
                times.setdefault(f"{name}_lower", []).append(t_lower)
    return {k: statistics.median(v) for k, v in times.items()}


def _spin() -> None:
    """A CPU-bound process: another job on the machine."""
    while True:
        pass


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=positive_int, default=64)
    parser.add_argument("--threads", type=positive_int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=positive_int, default=15)
    parser.add_argument("--load", type=non_negative_int, default=0,
                        help="busy-looping processes running while timing (default 0)")
    parser.add_argument("--mpc-batched", action="store_true",
                        help="also time iKap with the torch MPC solver")
    parser.add_argument("--mpc-compile", action="store_true",
                        help="also time iKap with the torch MPC solver's linearisation "
                             "compiled (and the torch solver)")
    parser.add_argument("--mpc-open-loop", action="store_true",
                        help="also time iKap with the MPC's open-loop search from the arcs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as root:
        generate(f"{root}/data", envs=("forest", "garage", "indoor", "campus"),
                 frames_per_env=max(8, args.batch // 4), worlds_per_env=1, seed=0,
                 progress=False)
        dataset = NavigationDataset(f"{root}/data")
        batch = next(iter(DataLoader(dataset, batch_size=args.batch, shuffle=True,
                                     generator=torch.Generator().manual_seed(0))))
    shipped = torch.load(CHECKPOINTS / "ikap_cpu.pt", weights_only=True)["state_dict"]
    load = [multiprocessing.get_context("spawn").Process(target=_spin, daemon=True)
            for _ in range(args.load)]
    for process in load:
        process.start()
    try:
        rows = _time_rows(batch, shipped, args)
    finally:
        for process in load:
            process.terminate()
    print(json.dumps({"load": args.load, "rows": rows,
                      "max_ratio": max(r["ratio"] for r in rows)}))


def _time_rows(batch: dict, shipped: dict, args) -> list[dict]:
    rows = []
    print(f"{'network':>11} {'threads':>7} | {'iplanner ms':>11} {'ikap ms':>8} "
          f"{'MPC+cost ms':>11} | {'ratio':>5} | {'iplanner /s':>11} {'ikap /s':>8} | "
          f"{'MPC on network threads: ikap ms':>31} {'MPC+cost ms':>11} {'ratio':>5}")
    for network, weights in (("initial", None), ("shipped", shipped)):
        for threads in args.threads:
            torch.set_num_threads(threads)
            t = interleaved(batch, weights, args.repeats, args.mpc_batched, args.mpc_compile,
                            args.mpc_open_loop)
            n = len(batch["goal_B"])
            row = {"network": network, "threads": threads, "batch": n,
                   "iplanner_step_ms": 1e3 * t["iplanner"], "ikap_step_ms": 1e3 * t["ikap"],
                   "ikap_lower_level_forward_ms": 1e3 * t["ikap_lower"],
                   "ratio": t["ikap"] / t["iplanner"],
                   "iplanner_samples_per_s": n / t["iplanner"],
                   "ikap_samples_per_s": n / t["ikap"],
                   "ikap_shared_threads_step_ms": 1e3 * t["ikap_shared"],
                   "ikap_shared_threads_lower_level_forward_ms": 1e3 * t["ikap_shared_lower"],
                   "shared_threads_ratio": t["ikap_shared"] / t["iplanner"]}
            if "ikap_batched" in t:
                row |= {"ikap_batched_step_ms": 1e3 * t["ikap_batched"],
                        "ikap_batched_lower_level_forward_ms": 1e3 * t["ikap_batched_lower"],
                        "batched_ratio": t["ikap_batched"] / t["iplanner"],
                        "batched_slowdown": t["ikap_batched"] / t["ikap"]}
            if args.mpc_open_loop:
                row |= {"ikap_open_loop_step_ms": 1e3 * t["ikap_open_loop"],
                        "ikap_open_loop_lower_level_forward_ms": 1e3 * t["ikap_open_loop_lower"],
                        "open_loop_ratio": t["ikap_open_loop"] / t["iplanner"]}
            if args.mpc_compile:
                row |= {"ikap_compiled_step_ms": 1e3 * t["ikap_compiled"],
                        "ikap_compiled_lower_level_forward_ms": 1e3 * t["ikap_compiled_lower"],
                        "compiled_ratio": t["ikap_compiled"] / t["iplanner"],
                        "compiled_speedup": t["ikap_batched"] / t["ikap_compiled"]}
            rows.append(row)
            print(f"{network:>11} {threads:>7} | {row['iplanner_step_ms']:11.1f} "
                  f"{row['ikap_step_ms']:8.1f} {row['ikap_lower_level_forward_ms']:11.1f} | "
                  f"{row['ratio']:5.2f} | {row['iplanner_samples_per_s']:11.1f} "
                  f"{row['ikap_samples_per_s']:8.1f} | "
                  f"{row['ikap_shared_threads_step_ms']:31.1f} "
                  f"{row['ikap_shared_threads_lower_level_forward_ms']:11.1f} "
                  f"{row['shared_threads_ratio']:5.2f}"
                  + (f" | torch MPC solver: ikap ms {row['ikap_batched_step_ms']:.1f}, MPC+cost "
                     f"ms {row['ikap_batched_lower_level_forward_ms']:.1f}, ratio "
                     f"{row['batched_ratio']:.2f}, {row['batched_slowdown']:.2f}x slower"
                     if "ikap_batched" in t else "")
                  + (f" | open-loop MPC search: ikap ms {row['ikap_open_loop_step_ms']:.1f}, "
                     f"MPC+cost ms {row['ikap_open_loop_lower_level_forward_ms']:.1f}, ratio "
                     f"{row['open_loop_ratio']:.2f}" if args.mpc_open_loop else "")
                  + (f" | compiled MPC: ikap ms {row['ikap_compiled_step_ms']:.1f}, MPC+cost ms "
                     f"{row['ikap_compiled_lower_level_forward_ms']:.1f}, ratio "
                     f"{row['compiled_ratio']:.2f}, {row['compiled_speedup']:.2f}x faster"
                     if args.mpc_compile else ""), flush=True)
    return rows


if __name__ == "__main__":
    main()
