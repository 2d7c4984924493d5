"""Planner latency: raw depth -> dense reference path, batch 1.

Times ``Planner.plan`` (depth preprocessing and resize, network, key points to
reference spline) for each preset and thread count on random raw depth with
invalid pixels (0, inf), after a warm-up, and prints a table and a final JSON
line with the paper/cpu ratios and, for ``cpu`` on one thread, whether the
median is under 10 ms and no call took over 33 ms (one 30 Hz depth frame).

Example:
    python benchmarks/planner.py
    python benchmarks/planner.py --cpu-raw 640x360 --threads 1
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from torch import nn
from tqdm import tqdm

from ikap_drake.cli_types import (non_negative_int, positive_float, positive_int, resolution,
                                  torch_device)
from ikap_drake.planning import PRESETS, Planner, PlannerNetwork, preset

MEDIAN_LIMIT_MS = 10.0
DEADLINE_MS = 1000.0 / 30.0  # a 30 Hz depth camera's frame period


def multiply_accumulates(network: PlannerNetwork, depth, goal) -> int:
    """Multiply-accumulates of the convolutions and linear layers, one frame."""
    total = 0

    def count(module, _, output):
        nonlocal total
        if isinstance(module, nn.Conv2d):
            kernel = module.kernel_size[0] * module.kernel_size[1]
            total += output.numel() * module.in_channels // module.groups * kernel
        else:
            total += output.numel() * module.in_features

    hooks = [m.register_forward_hook(count) for m in network.modules()
             if isinstance(m, (nn.Conv2d, nn.Linear))]
    with torch.inference_mode():
        network(depth, goal)
    for hook in hooks:
        hook.remove()
    return total // depth.shape[0]


def time_plan(planner, depth, goal, warmup, repeats, max_seconds, device, label):
    """Returns per-call latencies in ms (at least 10 calls, at most ``repeats``,
    stopping early once ``max_seconds`` are spent)."""
    synchronize = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    for _ in range(warmup):
        planner.plan(depth, goal)
    synchronize()
    latencies, start = [], time.perf_counter()
    for _ in tqdm(range(repeats), desc=label, leave=False):
        begin = time.perf_counter()
        planner.plan(depth, goal)
        synchronize()
        latencies.append(1e3 * (time.perf_counter() - begin))
        if len(latencies) >= 10 and time.perf_counter() - start > max_seconds:
            break
    return latencies


def percentile(values, fraction):
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(fraction * (len(ordered) - 1)))]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper"],
                        choices=sorted(PRESETS), help="presets to time")
    parser.add_argument("--threads", nargs="+", type=positive_int, default=[1, 2],
                        help="torch.set_num_threads values (default: 1 2)")
    parser.add_argument("--cpu-raw", type=resolution, default=(160, 90),
                        metavar="WxH", help="raw depth size for cpu (default 160x90)")
    parser.add_argument("--paper-raw", type=resolution, default=(640, 360),
                        metavar="WxH", help="raw depth size for paper (default 640x360)")
    parser.add_argument("--warmup", type=non_negative_int, default=5, help="untimed calls per case")
    parser.add_argument("--repeats", type=positive_int, default=300, help="timed calls per case")
    parser.add_argument("--max-seconds", type=positive_float, default=15.0,
                        help="stop a case after this long (at least 10 calls)")
    parser.add_argument("--device", type=torch_device, default="cpu", help="torch device (cpu, cuda)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="weights and depth seed")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    raw_sizes = {"cpu": args.cpu_raw, "paper": args.paper_raw}

    rows = []
    for name in args.presets:
        torch.manual_seed(args.seed)
        config = preset(name)
        network = PlannerNetwork(config).to(device)
        planner = Planner(network)
        width, height = raw_sizes[name]
        depth = torch.rand(1, 1, height, width, device=device) * 12  # beyond 10 m too
        depth[..., ::7, ::5] = float("inf")
        depth[..., 3::11, ::3] = 0.0
        goal = torch.tensor([[6.0, 1.5]], device=device)
        macs = multiply_accumulates(network, depth, goal)
        parameters = sum(p.numel() for p in network.parameters())
        for threads in args.threads:
            torch.set_num_threads(threads)
            latencies = time_plan(planner, depth, goal, args.warmup, args.repeats,
                                  args.max_seconds, device, f"{name} {threads} thread(s)")
            rows.append({
                "preset": name, "threads": threads, "device": str(device),
                "raw": f"{width}x{height}",
                "input": f"{config.input_width}x{config.input_height}",
                "poses": planner.num_poses,
                "parameters": parameters, "gmac": macs / 1e9,
                "median_ms": statistics.median(latencies),
                "p90_ms": percentile(latencies, 0.9), "max_ms": max(latencies),
                "runs": len(latencies)})

    print(f"\nPlanner latency, raw depth -> dense reference, batch 1, device {device}\n")
    print("| preset | raw | input | poses | params (M) | GMAC | threads | median ms "
          "| p90 ms | max ms | runs |")
    print("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r['preset']} | {r['raw']} | {r['input']} | {r['poses']} "
              f"| {r['parameters'] / 1e6:.2f} "
              f"| {r['gmac']:.3f} | {r['threads']} | {r['median_ms']:.2f} "
              f"| {r['p90_ms']:.2f} | {r['max_ms']:.2f} | {r['runs']} |")

    summary = {"benchmark": "planner", "results": rows}
    by_case = {(r["preset"], r["threads"]): r for r in rows}
    summary["paper_over_cpu_median"] = {
        str(threads): by_case["paper", threads]["median_ms"]
        / by_case["cpu", threads]["median_ms"]
        for threads in args.threads if ("paper", threads) in by_case
        and ("cpu", threads) in by_case}
    if ("cpu", 1) in by_case:
        cpu = by_case["cpu", 1]
        summary["cpu_1_thread"] = {
            "median_ms": cpu["median_ms"], "max_ms": cpu["max_ms"],
            "median_under_10ms": cpu["median_ms"] < MEDIAN_LIMIT_MS,
            "never_over_33ms": cpu["max_ms"] <= DEADLINE_MS}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
