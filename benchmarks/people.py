"""The walking people's cost in the closed loop: episode wall time of a
static world and of the same world with people.

Two rows, each the full loop of ``ikap_drake.diagrams.build_closed_loop``
in a seeded forest world with the shipped ``cpu`` iKap planner at 10 Hz and
the MPC at 50 Hz: ``static`` and ``people`` (``ClosedLoopConfig.people``:
``--people`` of them, the first crossing the start-goal segment). The end
conditions and the collision check are off, so every episode simulates the
full duration (the robot's path differs: the planner sees the people). The
rows alternate episode by episode (the machine is shared: each row is
repeated and the medians are reported), and their ratio comes from the
same run. Prints a table and a final JSON line.

Example:
    python benchmarks/people.py
    python benchmarks/people.py --repeats 5 --duration 20 --people 5
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np
import torch

from ikap_drake.cli_types import non_negative_int, positive_float, positive_int, resolution
from ikap_drake.diagrams import ClosedLoopConfig, PlantConfig, build_closed_loop, run_episode
from ikap_drake.evaluation import CHECKPOINT_DIR
from ikap_drake.planning import load_planner
from ikap_drake.systems import DepthCameraConfig, MonitorConfig, PeopleConfig
from ikap_drake.worlds import compute_esdf, make_world, sample_start_goal


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--people", type=positive_int, default=3,
                        help="people in the 'people' row (default 3)")
    parser.add_argument("--world-size", type=positive_float, default=30.0,
                        help="side of the forest world, meters (default 30)")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="world, start/goal and people seed (default 0)")
    parser.add_argument("--duration", type=positive_float, default=10.0,
                        help="simulated seconds per episode (default 10)")
    parser.add_argument("--repeats", type=positive_int, default=3,
                        help="episodes per row; medians are reported (default 3)")
    parser.add_argument("--camera", type=resolution, default=(160, 90),
                        help="depth image WIDTHxHEIGHT (default 160x90, the cpu preset's input)")
    parser.add_argument("--planner", default=str(CHECKPOINT_DIR / "ikap_cpu.pt"),
                        help="planner file (default the shipped ikap_cpu.pt)")
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    torch.set_num_threads(1)
    planner = load_planner(args.planner)
    world = make_world("forest", args.seed, size=args.world_size)
    start_goal = sample_start_goal(world, np.random.default_rng(args.seed), min_distance=5.0)[0]
    width, height = args.camera
    base = ClosedLoopConfig(plant=PlantConfig(), camera=DepthCameraConfig(width=width,
                                                                          height=height),
                            monitor=MonitorConfig(goal_tolerance=None, deadlock_window=None,
                                                  untrackable_duration=None),
                            collision_check="none")
    people = PeopleConfig(count=args.people, crossing=1, seed=args.seed)
    esdf = compute_esdf(world)
    loops = {name: build_closed_loop(world=world, planner=planner, esdf=esdf, config=config)
             for name, config in (("static", base), ("people", base.replace(people=people)))}

    def episode(loop, duration):
        return run_episode(loop, X_WB_start=start_goal.X_WS, p_WG=start_goal.p_WG,
                           max_time=duration).wall_time

    for loop in loops.values():  # untimed: torch's and VTK's first calls are slow
        episode(loop, min(0.5, args.duration))
    walls = {name: [] for name in loops}
    for _ in range(args.repeats):
        for name, loop in loops.items():
            walls[name].append(episode(loop, args.duration))
    medians = {name: statistics.median(values) for name, values in walls.items()}
    ratio = medians["people"] / medians["static"]
    print(f"\nWalking people in the closed loop: forest {args.world_size:g} m (seed {args.seed}), "
          f"{args.duration:g} s simulated x {args.repeats}, camera {width}x{height}, MPC, "
          f"planner {Path(args.planner).name}; medians")
    print("| loop | episode wall s | / static |")
    print("|---|---|---|")
    for name, wall in medians.items():
        label = name if name == "static" else f"{args.people} people (1 crossing)"
        print(f"| {label} | {wall:.2f} | {wall / medians['static']:.3f} |")
    print(json.dumps({"people": args.people, "duration_s": args.duration,
                      "repeats": args.repeats, "camera": [width, height],
                      "wall_s": walls, "median_wall_s": medians, "ratio": ratio}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
