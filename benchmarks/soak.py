"""Soak: many consecutive closed-loop episodes in one process; memory growth.

Builds one closed loop with ``ikap_drake.diagrams.build_closed_loop`` (the
shipped iKap planner at 10 Hz on rendered depth, the controller at 50 Hz, the
planner's robot: the kinematic bicycle, and the episode monitor; the default
``ClosedLoopConfig``) in a seeded world and runs ``--episodes`` episodes on
it with ``run_episode``, each from another of ``--pairs`` start/goal pairs
(2.5-8 m apart) drawn once, for at most ``--duration`` simulated seconds (the
monitor ends an episode earlier at the goal, in a collision or a deadlock).

The resident set size (RSS, /proc/self/statm, after ``gc.collect()``) is
sampled after the ``--warmup`` episodes (the first calls of torch, VTK and
Drake allocate their caches), then every ``--every`` episodes and after the
last one. It reports the growth from after the warm-up to the end, in % and
in KiB per episode (a least-squares line through the samples), with the
Python objects the garbage collector tracks. Prints a line per sample, a
table and a final JSON line.

    python benchmarks/soak.py                    # 1,000 episodes of <= 1 s, ~15 min
    python benchmarks/soak.py --episodes 200 --duration 5 --controller pid
"""

from __future__ import annotations

import argparse
import collections
import gc
import json
import os
import resource
import time
from pathlib import Path

import numpy as np
import torch

import ikap_drake
from ikap_drake.cli_types import float_in, int_in, non_negative_int
from ikap_drake.diagrams import ClosedLoopConfig, build_closed_loop, run_episode
from ikap_drake.planning import load_planner
from ikap_drake.worlds import WORLD_FAMILIES, compute_esdf, make_world, sample_start_goal

SHIPPED = Path(ikap_drake.__file__).parent / "checkpoints" / "ikap_cpu.pt"
PAGE = os.sysconf("SC_PAGE_SIZE")


def _rss_mib() -> float:
    gc.collect()
    with open("/proc/self/statm") as file:
        return int(file.read().split()[1]) * PAGE / 2 ** 20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int_in(1, 1_000_000), default=1000,
                        help="episodes after the warm-up (default 1000)")
    parser.add_argument("--warmup", type=int_in(1, 10_000), default=20,
                        help="episodes before the first sample (default 20)")
    parser.add_argument("--every", type=int_in(1, 100_000), default=50,
                        help="episodes between samples (default 50)")
    parser.add_argument("--duration", type=float_in(0.1, 600), default=1.0,
                        help="time limit per episode, simulated seconds (default 1: "
                             "~0.9 s wall with the MPC on the shared 2-core machine)")
    parser.add_argument("--pairs", type=int_in(1, 10_000), default=100,
                        help="distinct start/goal pairs, used in turn (default 100)")
    parser.add_argument("--controller", choices=("mpc", "pid"), default="mpc",
                        help="controller (default mpc)")
    parser.add_argument("--world", choices=sorted(WORLD_FAMILIES), default="forest",
                        help="world family (default forest)")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="world and start/goal seed (default 0)")
    parser.add_argument("--threads", type=int_in(1, 256), default=1,
                        help="torch threads (default 1)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    world = make_world(args.world, args.seed, size=30.0)
    esdf = compute_esdf(world)
    pairs = sample_start_goal(world, np.random.default_rng(args.seed), num_pairs=args.pairs,
                              min_distance=2.5, max_distance=8.0)
    planner = load_planner(SHIPPED)
    loop = build_closed_loop(world=world, planner=planner,
                             config=ClosedLoopConfig(controller=args.controller), esdf=esdf)

    total = args.warmup + args.episodes
    samples, outcomes = [], collections.Counter()
    simulated = wall = 0.0
    start = time.perf_counter()
    for index in range(total):
        pair = pairs[index % len(pairs)]
        result = run_episode(loop, X_WB_start=pair.X_WS, p_WG=pair.p_WG,
                             max_time=args.duration, torch_threads=args.threads)
        outcomes[result.outcome.value] += 1
        simulated, wall = simulated + result.time, wall + result.wall_time
        done = index + 1
        if done == args.warmup or (done > args.warmup
                                   and ((done - args.warmup) % args.every == 0 or done == total)):
            rss = _rss_mib()
            samples.append({"episode": done, "rss_mib": rss, "gc_objects": len(gc.get_objects()),
                            "seconds": time.perf_counter() - start})
            growth = 100 * (rss / samples[0]["rss_mib"] - 1)
            print(f"episode {done}/{total}: RSS {rss:.1f} MiB ({growth:+.2f} % since the "
                  f"warm-up), {samples[-1]['gc_objects']} Python objects, "
                  f"{samples[-1]['seconds']:.0f} s", flush=True)
    seconds = time.perf_counter() - start

    first, last = samples[0], samples[-1]
    growth = 100 * (last["rss_mib"] / first["rss_mib"] - 1)
    episodes = np.array([s["episode"] for s in samples], dtype=float)
    rss = np.array([s["rss_mib"] for s in samples])
    slope = float(np.polyfit(episodes, rss, 1)[0] * 1024) if len(samples) > 1 else 0.0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\nSoak: {args.episodes} episodes after {args.warmup} warm-up, {args.controller}, "
          f"{args.world} world (seed {args.seed}), <= {args.duration:g} s simulated each, "
          f"{len(pairs)} start/goal pairs, {args.threads} torch thread(s); {seconds:.0f} s, "
          f"{wall / total:.2f} s wall per episode, {simulated / total:.2f} s simulated")
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))
    print("| after episode | RSS (MiB) | change since the warm-up | Python objects |")
    print("| ---: | ---: | ---: | ---: |")
    for sample in samples:
        print(f"| {sample['episode']} | {sample['rss_mib']:.1f} | "
              f"{100 * (sample['rss_mib'] / first['rss_mib'] - 1):+.2f} % | "
              f"{sample['gc_objects']} |")
    print(f"RSS growth from after the warm-up to the end: {growth:+.2f} % "
          f"({last['rss_mib'] - first['rss_mib']:+.1f} MiB; fitted {slope:+.2f} KiB per "
          f"episode); peak RSS {peak:.1f} MiB")
    print(json.dumps({"benchmark": "soak", "episodes": args.episodes, "warmup": args.warmup,
                      "every": args.every, "duration": args.duration, "pairs": len(pairs),
                      "controller": args.controller, "world": args.world, "seed": args.seed,
                      "threads": args.threads, "seconds": round(seconds, 1),
                      "wall_per_episode_s": wall / total,
                      "simulated_per_episode_s": simulated / total,
                      "outcomes": dict(outcomes), "rss_growth_percent": growth,
                      "rss_kib_per_episode": slope, "peak_rss_mib": peak,
                      "samples": samples}))


if __name__ == "__main__":
    main()
