"""The walking people's cost in the closed loop: episode wall time of a
static world and of the same world with people.

Two rows, each the full loop of ``ikap_drake.diagrams.build_closed_loop``
in a seeded forest world with the shipped ``cpu`` iKap planner at 10 Hz and
the MPC at 50 Hz: ``static`` and ``people`` (``ClosedLoopConfig.people``:
``--people`` of them, the first crossing the start-goal segment). The end
conditions and the collision check are off, so every episode simulates the
full duration. The planner sees the people, so the robot's path, and with
it the MPC's work, differ between the rows; ``render`` (the wall time per
plan of evaluating the planner's depth input, the people's poses
included) and ``walk`` (drawing the paths as an episode initializes,
:func:`~ikap_drake.systems.walk_people`) are the people's own costs. The
rows alternate episode by episode (the machine is shared: each row is
repeated and the medians are reported), and their ratios come from the
same run. Prints a table and a final JSON line.

Example:
    python benchmarks/people.py
    python benchmarks/people.py --repeats 5 --duration 20 --people 5
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from ikap_drake.cli_types import non_negative_int, positive_float, positive_int, resolution
from ikap_drake.diagrams import ClosedLoopConfig, PlantConfig, build_closed_loop, run_episode
from ikap_drake.evaluation import CHECKPOINT_DIR
from ikap_drake.planning import load_planner
from ikap_drake.systems import DepthCameraConfig, MonitorConfig, PeopleConfig, walk_people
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
        wall = run_episode(loop, X_WB_start=start_goal.X_WS, p_WG=start_goal.p_WG,
                           max_time=duration).wall_time
        timer = loop.planner.render_timer
        return wall, 1e3 * timer.seconds / max(timer.count, 1)

    def walk():
        began = time.perf_counter()
        walk_people(people, world, esdf, start=start_goal.X_WS, goal=start_goal.p_WG,
                    max_speed=base.plant.profile.max_speed)
        return 1e3 * (time.perf_counter() - began)

    for loop in loops.values():  # untimed: torch's and VTK's first calls are slow
        episode(loop, min(0.5, args.duration))
    runs = {name: [] for name in loops}
    walks = []
    for _ in range(args.repeats):
        for name, loop in loops.items():
            runs[name].append(episode(loop, args.duration))
        walks.append(walk())
    walls = {name: [wall for wall, _ in values] for name, values in runs.items()}
    renders = {name: [render for _, render in values] for name, values in runs.items()}
    wall = {name: statistics.median(values) for name, values in walls.items()}
    render = {name: statistics.median(values) for name, values in renders.items()}
    print(f"\nWalking people in the closed loop: forest {args.world_size:g} m (seed {args.seed}), "
          f"{args.duration:g} s simulated x {args.repeats}, camera {width}x{height}, MPC, "
          f"planner {Path(args.planner).name}; medians")
    print("| loop | episode wall s | / static | render ms per plan | / static |")
    print("|---|---|---|---|---|")
    for name in loops:
        label = name if name == "static" else f"{args.people} people (1 crossing)"
        print(f"| {label} | {wall[name]:.2f} | {wall[name] / wall['static']:.3f} | "
              f"{render[name]:.2f} | {render[name] / render['static']:.3f} |")
    print(f"walk_people at initialization: {statistics.median(walks):.1f} ms per episode")
    print(json.dumps({"people": args.people, "duration_s": args.duration,
                      "repeats": args.repeats, "camera": [width, height],
                      "wall_s": walls, "render_ms": renders, "walk_ms": walks,
                      "wall_ratio": wall["people"] / wall["static"],
                      "render_ratio": render["people"] / render["static"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
