"""Closed-loop simulation speed: simulated seconds per wall second.

One episode per row in a seeded forest world with the full loop of
``ikap_drake.diagrams.build_closed_loop``: RgbdSensor depth rendered at the
planner rate, the shipped ``cpu`` iKap planner (``--planner``: another
planner file, or ``untrained`` for the cpu network's initial weights) at
10 Hz with the default recovery and its detours (``--no-detours``: without
them; a detour plans to six more goals from the same image, and how often
that happens depends on the network's collision probability, so a trained
planner times the loop as deployed), each controller (PID, MPC) at 50 Hz,
the bicycle plant and the monitors. The end conditions and the collision
check are switched off so that every episode runs the full simulated time
(a planner that collides drives on through the obstacles); each row
reports the simulated seconds it ran. The baseline
row per controller replaces the planner by the network-free
ScriptedPlanner (no rendering, no network), which isolates the cost of the
controller and of Drake. Before and after the rows the same
planner plans alone (a constant depth image, 200 calls, median), so the
network's cost in the loop compares with its cost alone in the same run.

Wall time is split into rendering (evaluating the camera inside the planner
update), network (``Planner.plan``), controller (its updates) and the rest
(integration, monitors, loggers, Drake's event handling). The machine is
shared with other jobs: each row is repeated and the medians are reported.
The ``mpc-newton`` rows run the MPC tracker with the torch solver's exact
Newton warm steps instead of the default compiled Gauss-Newton ones. Prints a
table and a final JSON line.

Example:
    python benchmarks/closed_loop.py
    python benchmarks/closed_loop.py --repeats 5 --duration 30 --camera 640x360
    python benchmarks/closed_loop.py --controllers mpc --planner untrained --no-detours
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys

import numpy as np
import torch
from tqdm import tqdm

from ikap_drake.cli_types import non_negative_int, positive_float, positive_int, resolution
from ikap_drake.diagrams import ClosedLoopConfig, PlantConfig, build_closed_loop, run_episode
from ikap_drake.evaluation import CHECKPOINT_DIR
from ikap_drake.planning import Planner, PlannerNetwork, load_planner, preset
from ikap_drake.systems import (RENDER_ENGINES, DepthCameraConfig, MonitorConfig,
                                MpcTrackerConfig, RecoveryConfig, ScriptedPlanner)
from ikap_drake.worlds import WORLD_FAMILIES, make_world, sample_start_goal
from planner import time_plan  # this folder's planner latency benchmark

PARTS = ("render", "network", "controller", "other")


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", default="forest", choices=sorted(WORLD_FAMILIES),
                        help="world family (default forest)")
    parser.add_argument("--world-size", type=positive_float, default=30.0,
                        help="side of the world, meters (default 30)")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="world, start/goal and network seed (default 0)")
    parser.add_argument("--duration", type=positive_float, default=20.0,
                        help="simulated seconds per episode (default 20)")
    parser.add_argument("--repeats", type=positive_int, default=3,
                        help="episodes per row; medians are reported (default 3)")
    parser.add_argument("--controllers", nargs="+", default=["pid", "mpc", "mpc-newton"],
                        choices=["pid", "mpc", "mpc-newton"],
                        help="controllers to time (default all three)")
    parser.add_argument("--camera", type=resolution, default=(160, 90),
                        help="depth image WIDTHxHEIGHT (default 160x90, the cpu "
                             "preset's input)")
    parser.add_argument("--threads", type=positive_int, default=1,
                        help="torch threads (default 1)")
    parser.add_argument("--planner", default=str(CHECKPOINT_DIR / "ikap_cpu.pt"),
                        help="planner file, or 'untrained' for the cpu network's initial "
                             "weights (default the shipped ikap_cpu.pt)")
    parser.add_argument("--no-detours", action="store_true",
                        help="the recovery without its detours")
    parser.add_argument("--render-engine", choices=RENDER_ENGINES, default="vtk",
                        help="the camera's renderer (default vtk; gl draws through DISPLAY "
                             "or a private Xvfb, Debian package xvfb)")
    return parser.parse_args(argv)


def time_row(loop, start_goal, duration, repeats, label):
    """Runs ``repeats`` episodes; returns per-episode realtime factors and
    per-part wall milliseconds per simulated second, and per-call ms."""
    factors, simulated, parts, calls = [], [], {p: [] for p in PARTS}, {}
    # A short untimed episode first: torch's and VTK's first calls are slow.
    run_episode(loop, X_WB_start=start_goal.X_WS, p_WG=start_goal.p_WG, max_time=1.0)
    for _ in tqdm(range(repeats), desc=label, leave=False):
        result = run_episode(loop, X_WB_start=start_goal.X_WS, p_WG=start_goal.p_WG,
                             max_time=duration)
        factors.append(result.realtime_factor)
        simulated.append(result.time)
        for part in PARTS:
            parts[part].append(1e3 * result.timings[part] / result.time)
        timers = {"render": getattr(loop.planner, "render_timer", None),
                  "network": getattr(loop.planner, "network_timer", None),
                  "controller": loop.controller.timer}
        for name, timer in timers.items():
            if timer is not None and timer.count:
                calls.setdefault(name, []).append(1e3 * timer.seconds / timer.count)
    return {"realtime_factor": statistics.median(factors),
            "realtime_factors": factors,
            "simulated_seconds": simulated,
            "ms_per_simulated_second": {p: statistics.median(v) for p, v in parts.items()},
            "ms_per_call": {name: statistics.median(v) for name, v in calls.items()}}


def planner_alone_ms(planner: Planner, camera: DepthCameraConfig) -> float:
    """Median ms of 200 ``Planner.plan`` calls on a constant 3 m depth image of
    the camera's size, after 20 untimed ones (``planner.py``'s timing)."""
    depth = torch.full((1, camera.height, camera.width), 3.0)
    return statistics.median(time_plan(planner, depth, torch.tensor([[5.0, 1.0]]), 20, 200,
                                       math.inf, torch.device("cpu"), "planner alone"))


def main(argv=None):
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    world = make_world(args.world, args.seed, size=args.world_size)
    start_goal = sample_start_goal(world, np.random.default_rng(args.seed), min_distance=10.0)[0]
    planner = (Planner(PlannerNetwork(preset("cpu"))) if args.planner == "untrained"
               else load_planner(args.planner))
    recovery = RecoveryConfig(detour_angles_deg=()) if args.no_detours else RecoveryConfig()
    width, height = args.camera
    # No end conditions, no collision check: every episode simulates the full duration.
    monitor = MonitorConfig(goal_tolerance=None, deadlock_window=None,
                            untrackable_duration=None)
    camera = DepthCameraConfig(width=width, height=height, render_engine=args.render_engine)
    alone = [planner_alone_ms(planner, camera)]
    rows = {}
    for controller in args.controllers:
        mpc = MpcTrackerConfig(hessian="newton" if controller == "mpc-newton" else "gauss-newton")
        config = ClosedLoopConfig(controller=controller.removesuffix("-newton"),
                                  plant=PlantConfig(), mpc=mpc,
                                  camera=camera,
                                  monitor=monitor, recovery=recovery,
                                  collision_check="none")
        for name, block in ((f"{controller} + scripted planner (baseline)",
                             ScriptedPlanner(path_W=start_goal.path_W)),
                            (f"{controller} + cpu planner + depth", planner)):
            loop = build_closed_loop(world=world, planner=block, config=config)
            rows[name] = time_row(loop, start_goal, args.duration, args.repeats, name)

    print(f"\nClosed loop, {args.world} world {args.world_size:g} m (seed {args.seed}), "
          f"{args.duration:g} s simulated x {args.repeats}, camera {width}x{height}, "
          f"{args.threads} torch thread(s), render engine {args.render_engine}, planner "
          f"{args.planner}, detours {'off' if args.no_detours else 'on'}; medians")
    header = ("| loop | sim s / wall s | render | network | controller | other "
              "| ms per call (render / network / controller) |")
    print(header)
    print("|" + "---|" * 7)
    for name, row in rows.items():
        ms = row["ms_per_simulated_second"]
        per_call = " / ".join(f"{row['ms_per_call'][k]:.2f}" if k in row["ms_per_call"]
                              else "-" for k in ("render", "network", "controller"))
        print(f"| {name} | {row['realtime_factor']:.1f}x | " +
              " | ".join(f"{ms[p]:.1f}" for p in PARTS) + f" | {per_call} |")
    print("(render, network, controller, other: wall ms per simulated second)")
    alone.append(planner_alone_ms(planner, camera))
    print(f"The planner alone, same process: {alone[0]:.2f} ms per plan before the rows, "
          f"{alone[1]:.2f} ms after (median of 200)")
    summary = {"benchmark": "closed_loop", "world": args.world, "world_size": args.world_size,
               "seed": args.seed, "duration": args.duration, "repeats": args.repeats,
               "camera": [width, height], "threads": args.threads,
               "render_engine": args.render_engine, "planner": args.planner,
               "detours": not args.no_detours, "planner_alone_ms": alone, "rows": rows}
    print(json.dumps(summary))


if __name__ == "__main__":
    try:
        main()
    except (ValueError, OSError) as error:  # gl without a display; a missing planner file
        sys.exit(f"closed_loop.py: {error}")
