"""One closed-loop episode per controller in a forest world, as top-down PNGs.

Builds a seeded forest world (``ikap_drake.worlds.make_world``), draws a
start/goal pair joined by a collision-free path, and runs the Drake loop of
``ikap_drake.diagrams`` (depth camera, planner at 10 Hz, controller at 50 Hz,
kinematic bicycle with R_min = 1.46 m) once with the PID and once with the
MPC tracker. Writes ``<controller>.png`` (footprints, plans, executed path),
``results.json`` (config, seed, every episode's summary) and ``results.md``
into ``--out``; with ``--meshcat`` it also serves the run live on localhost
and writes ``<controller>.html``, a self-contained replay.

Planners (``--planner``):
    scripted   the start/goal pair's grid path (no network; the default)
    untrained  the ``cpu`` network with random weights (exercises rendering
               and the network; it does not navigate)
    PATH       a planner file written by ``ikap_drake.planning.save_planner``

Example:
    python examples/forest_closed_loop.py --out runs/forest_example
    python examples/forest_closed_loop.py --planner runs/ikap/planner.pt --meshcat
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ikap_drake.cli_types import non_negative_int, output_dir, positive_float, positive_int
from ikap_drake.diagrams import (CONTROLLERS, PLANTS, ClosedLoopConfig, PlantConfig,
                                 build_closed_loop, plot_episode, run_episode,
                                 save_meshcat_replay, write_bytes_atomic)
from ikap_drake.planning import Planner, PlannerFileError, PlannerNetwork, load_planner, preset
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems import ScriptedPlanner
from ikap_drake.worlds import make_world, sample_start_goal


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--planner", default="scripted",
                        help="'scripted' (default), 'untrained' or a planner file")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="world and start/goal seed")
    parser.add_argument("--world-size", type=positive_float, default=30.0,
                        help="side of the square world, meters (>= 8; default 30)")
    parser.add_argument("--plant", choices=PLANTS, default="bicycle", help="vehicle model")
    parser.add_argument("--turning-radius", type=positive_float,
                        default=DEFAULT_PROFILE.turning_radius,
                        help="minimum turning radius R_min, meters (default: the robot "
                             "profile's, %(default)s)")
    parser.add_argument("--controllers", nargs="+", choices=CONTROLLERS,
                        default=list(CONTROLLERS), help="controllers to run")
    parser.add_argument("--max-time", type=positive_float, default=60.0,
                        help="episode time limit, simulated seconds")
    parser.add_argument("--min-distance", type=positive_float, default=10.0,
                        help="straight-line start-goal distance, meters (default 10)")
    parser.add_argument("--out", type=Path, default=Path("runs/forest_example"),
                        help="output folder (created; must be writable)")
    parser.add_argument("--meshcat", action="store_true",
                        help="show the run in Meshcat (localhost) and write HTML replays")
    parser.add_argument("--threads", type=positive_int, default=1,
                        help="torch threads (default 1)")
    args = parser.parse_args(argv)
    if not 8 <= args.world_size <= 200:
        parser.error(f"--world-size must be 8 to 200 m, got {args.world_size}")
    if args.planner not in ("scripted", "untrained"):
        valid = "'scripted', 'untrained' or a planner file"
        if not Path(args.planner).is_file():
            parser.error(f"--planner must be {valid}, got {args.planner!r}")
        try:
            load_planner(args.planner)
        except (OSError, PlannerFileError) as error:
            parser.error(f"--planner must be {valid}; {args.planner!r} is not readable: "
                         f"{error}")
    try:
        output_dir(str(args.out))
    except argparse.ArgumentTypeError as error:
        parser.error(f"argument --out: {error}")
    return args


def make_planner(name: str, start_goal):
    if name == "scripted":
        return ScriptedPlanner(path_W=start_goal.path_W)
    if name == "untrained":
        return Planner(PlannerNetwork(preset("cpu")))
    return load_planner(name)


def main(argv=None):
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    world = make_world("forest", args.seed, size=args.world_size)
    start_goal = sample_start_goal(world, np.random.default_rng(args.seed),
                                   min_distance=args.min_distance)[0]
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat
        meshcat = StartMeshcat()
    results = {"seed": args.seed, "world": world.to_dict(), "planner": args.planner,
               "start": start_goal.X_WS.tolist(), "goal": start_goal.p_WG.tolist(),
               "episodes": {}}
    rows = []
    base = ClosedLoopConfig(plant=PlantConfig.from_profile(
        DEFAULT_PROFILE, args.plant, turning_radius=args.turning_radius))
    for controller in tqdm(args.controllers, desc="episodes"):
        config = base.with_controller(controller)
        loop = build_closed_loop(world=world, planner=make_planner(args.planner, start_goal),
                                 config=config, meshcat=meshcat)
        result = run_episode(loop, X_WB_start=start_goal.X_WS, p_WG=start_goal.p_WG,
                             max_time=args.max_time, record=meshcat is not None)
        plot_episode(result, world, args.out / f"{controller}.png",
                     title=f"{controller.upper()} on the {args.plant} "
                           f"(R_min {args.turning_radius} m): {result.outcome.value} "
                           f"after {result.time:.1f} s")
        if meshcat is not None:
            save_meshcat_replay(loop, result, args.out / f"{controller}.html")
        summary = result.summary()
        results["episodes"][controller] = {"summary": summary, "config": config.to_dict()}
        deviation = summary.get("first_plan_deviation", {}).get("mean", math.nan)
        rows.append(f"| {controller} | {summary['outcome']} | {summary['time']:.1f} | "
                    f"{summary['path_length']:.1f} | {summary['goal_distance']:.2f} | "
                    f"{deviation:.3f} | {summary['realtime_factor']:.1f}x |")
    table = "\n".join(["| controller | outcome | time (s) | path (m) | goal distance (m) "
                       "| first-plan deviation (m) | sim s / wall s |",
                       "|---|---|---|---|---|---|---|", *rows])
    write_bytes_atomic(args.out / "results.json",
                       (json.dumps(results, indent=1) + "\n").encode())
    write_bytes_atomic(args.out / "results.md", (table + "\n").encode())
    print(table)
    print(f"wrote {args.out}/")


if __name__ == "__main__":
    main()
