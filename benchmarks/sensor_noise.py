"""The sensor models' cost in the closed loop: episode wall time with clean
depth, with the RealSense D435i depth noise, and with every model on.

Three rows, each the full loop of ``ikap_drake.diagrams.build_closed_loop``
in a seeded forest world with the shipped ``cpu`` iKap planner at 10 Hz and
the MPC at 50 Hz: ``clean`` (perfect depth, pose and timing),
``realsense_d435i`` (``ClosedLoopConfig.depth_noise``) and ``all models``
(the D435i noise, ``latency_100ms`` and ``vio_drift``). The end conditions
and the collision check are off, so every episode simulates the full
duration. The rows alternate episode by episode (the machine is shared:
each row is repeated and the medians are reported), and their ratios to
``clean`` come from the same run. ``render`` is the wall time per plan of
evaluating the planner's depth input: the camera, and the noise where it
is on (with the sensor delay on, the camera renders in the delay line's
samples instead, so that row reports no render time). Prints a table and a
final JSON line.

Example:
    python benchmarks/sensor_noise.py
    python benchmarks/sensor_noise.py --repeats 5 --duration 20 --camera 640x360
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np
import torch

from ikap_drake.cli_types import non_negative_int, positive_float, positive_int, resolution
from ikap_drake.diagrams import ClosedLoopConfig, PlantConfig, build_closed_loop, run_episode
from ikap_drake.evaluation import CHECKPOINT_DIR
from ikap_drake.planning import load_planner
from ikap_drake.systems import DepthCameraConfig, MonitorConfig
from ikap_drake.worlds import compute_esdf, make_world, sample_start_goal

ROWS = {"clean": {},
        "realsense_d435i": {"depth_noise": "realsense_d435i"},
        "all models": {"depth_noise": "realsense_d435i", "latency": "latency_100ms",
                       "odometry_drift": "vio_drift"}}


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world-size", type=positive_float, default=30.0,
                        help="side of the forest world, meters (default 30)")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="world and start/goal seed (default 0)")
    parser.add_argument("--duration", type=positive_float, default=10.0,
                        help="simulated seconds per episode (default 10)")
    parser.add_argument("--repeats", type=positive_int, default=3,
                        help="episodes per row; medians are reported (default 3)")
    parser.add_argument("--camera", type=resolution, default=(160, 90),
                        help="depth image WIDTHxHEIGHT (default 160x90, the cpu preset's input)")
    parser.add_argument("--threads", type=positive_int, default=1,
                        help="torch threads (default 1)")
    parser.add_argument("--planner", default=str(CHECKPOINT_DIR / "ikap_cpu.pt"),
                        help="planner file (default the shipped ikap_cpu.pt)")
    return parser.parse_args(argv)


def episode(loop, start_goal, duration) -> dict:
    """One episode's wall seconds and render ms per plan (None: not timed)."""
    result = run_episode(loop, X_WB_start=start_goal.X_WS, p_WG=start_goal.p_WG,
                         max_time=duration)
    timer = loop.planner.render_timer
    render = 1e3 * timer.seconds / timer.count if timer.count else None
    return {"wall_s": result.wall_time, "simulated_s": result.time,
            "render_ms": None if "sensor_delay" in loop.sensor_models else render}


def main(argv=None):
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    planner = load_planner(args.planner)
    world = make_world("forest", args.seed, size=args.world_size)
    start_goal = sample_start_goal(world, np.random.default_rng(args.seed), min_distance=5.0)[0]
    width, height = args.camera
    base = ClosedLoopConfig(plant=PlantConfig(), camera=DepthCameraConfig(width=width,
                                                                          height=height),
                            monitor=MonitorConfig(goal_tolerance=None, deadlock_window=None,
                                                  untrackable_duration=None),
                            collision_check="none")
    esdf = compute_esdf(world)
    loops = {name: build_closed_loop(world=world, planner=planner, esdf=esdf,
                                     config=base.replace(**models))
             for name, models in ROWS.items()}
    for loop in loops.values():  # untimed: torch's and VTK's first calls are slow
        episode(loop, start_goal, min(0.5, args.duration))
    runs = {name: [] for name in ROWS}
    for _ in range(args.repeats):
        for name, loop in loops.items():
            runs[name].append(episode(loop, start_goal, args.duration))
    rows = {}
    for name, episodes in runs.items():
        renders = [e["render_ms"] for e in episodes if e["render_ms"] is not None]
        rows[name] = {"wall_s": statistics.median(e["wall_s"] for e in episodes),
                      "wall_s_all": [e["wall_s"] for e in episodes],
                      "simulated_s": [e["simulated_s"] for e in episodes],
                      "render_ms": statistics.median(renders) if renders else None}
    clean = rows["clean"]
    for row in rows.values():
        row["wall_ratio"] = row["wall_s"] / clean["wall_s"]
        row["render_ratio"] = (row["render_ms"] / clean["render_ms"]
                               if row["render_ms"] is not None else None)

    print(f"\nSensor models in the closed loop: forest {args.world_size:g} m (seed {args.seed}), "
          f"{args.duration:g} s simulated x {args.repeats}, camera {width}x{height}, MPC, "
          f"{args.threads} torch thread(s), planner {Path(args.planner).name}; medians")
    print("| loop | episode wall s | / clean | render (+ noise) ms per plan | / clean |")
    print("|" + "---|" * 5)
    for name, row in rows.items():
        render = ("-", "-") if row["render_ms"] is None else (
            f"{row['render_ms']:.2f}", f"{row['render_ratio']:.3f}")
        print(f"| {name} | {row['wall_s']:.2f} | {row['wall_ratio']:.3f} | {render[0]} "
              f"| {render[1]} |")
    summary = {"benchmark": "sensor_noise", "world": "forest", "world_size": args.world_size,
               "seed": args.seed, "duration": args.duration, "repeats": args.repeats,
               "camera": [width, height], "threads": args.threads,
               "planner": Path(args.planner).name,
               "rows": rows}
    print(json.dumps(summary))


if __name__ == "__main__":
    try:
        main()
    except (ValueError, OSError) as error:  # a missing planner file
        sys.exit(f"sensor_noise.py: {error}")
