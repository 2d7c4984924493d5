"""The shipped iKap planner driving through a hand-made office scene.

Loads an SDFormat, URDF or model-directives scene with
``ikap_drake.worlds.load_scene`` (default: the shipped office, 10 m x 8 m,
with outer walls, a shelf, a cabinet, three tables whose tops at 0.71-0.75 m
overhang their legs, OBJ chairs and a potted plant), prints what the loader
found, and runs the Drake closed loop (depth camera, the shipped iKap of
training seed 0, its robot profile, the MPC tracker) once from ``--start`` to
``--goal``. The default pair crosses the office from south to north straight
under the conference table, between its legs. Writes ``office.png`` (the
footprints, meshes lighter, plans, executed path) and ``results.json`` into
``--out`` and prints the outcome and how much of the path ran under a
tabletop.

Example:
    python examples/office_scene.py --out runs/office_example
    python examples/office_scene.py --scene my_lab.sdf --start 1 1 0 --goal 6 4
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

from ikap_drake.cli_types import output_dir, positive_float
from ikap_drake.diagrams import (CONTROLLERS, ClosedLoopConfig, build_closed_loop, plot_episode,
                                 run_episode, write_bytes_atomic)
from ikap_drake.evaluation import default_planner_specs
from ikap_drake.worlds import SCENE_DIR, TriangleMesh, compute_esdf, load_scene


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", type=Path, default=SCENE_DIR / "office.sdf",
                        help="scene file (.sdf, .urdf, .dmd.yaml); default the shipped office")
    parser.add_argument("--start", type=float, nargs=3, default=(5.0, 1.0, math.pi / 2),
                        metavar=("X", "Y", "YAW"), help="start pose, meters and radians")
    parser.add_argument("--goal", type=float, nargs=2, default=(5.0, 7.0),
                        metavar=("X", "Y"), help="goal, meters")
    parser.add_argument("--controller", choices=CONTROLLERS, default="mpc")
    parser.add_argument("--max-time", type=positive_float, default=40.0,
                        help="episode time limit, simulated seconds")
    parser.add_argument("--out", type=Path, default=Path("runs/office_example"),
                        help="output folder (created; must be writable)")
    args = parser.parse_args(argv)
    try:
        output_dir(str(args.out))
    except argparse.ArgumentTypeError as error:
        parser.error(f"argument --out: {error}")
    return args


def under_tabletops(world, path_W: np.ndarray) -> np.ndarray:
    """Whether each (x, y) of ``path_W`` (N, 2) lies under a mesh above the
    height band (a tabletop); (N,) bool."""
    above = (world.height_band[1], math.inf)
    under = np.zeros(len(path_W), dtype=bool)
    for obstacle in world.obstacles:
        if isinstance(obstacle, TriangleMesh):
            under |= obstacle.contains(path_W, above) & ~obstacle.contains(path_W,
                                                                            world.height_band)
    return under


def main(argv=None):
    args = parse_args(argv)
    try:
        world = load_scene(args.scene)
    except ValueError as error:
        raise SystemExit(str(error))
    kinds = Counter(f"{type(o).__name__} {o.tag}" for o in world.obstacles)
    print(f"{args.scene}: {len(world.obstacles)} obstacles in bounds {world.bounds}, height "
          f"band {world.height_band} m")
    for kind, count in sorted(kinds.items()):
        print(f"  {count:3d} x {kind}")
    esdf = compute_esdf(world)
    spec = next(s for s in default_planner_specs(controls=False) if s.name == "iKap")
    loop = build_closed_loop(world=world, planner=spec.load(), esdf=esdf,
                             config=ClosedLoopConfig().with_controller(args.controller))
    result = run_episode(loop, X_WB_start=args.start, p_WG=args.goal, max_time=args.max_time)
    plot_episode(result, world, args.out / "office.png")
    under = under_tabletops(world, result.path[:, :2])
    clearance = esdf.distance(result.path[:, :2])
    summary = {**result.summary(), "scene": str(args.scene), "start": list(args.start),
               "goal": list(args.goal), "samples_under_tabletops": int(under.sum()),
               "min_clearance_under_tabletops": (float(clearance[under].min()) if under.any()
                                                 else None)}
    write_bytes_atomic(args.out / "results.json",
                       (json.dumps(summary, indent=1) + "\n").encode())
    print(f"{result.outcome.value} after {result.time:.1f} s: {result.reason}")
    print(f"path {summary['path_length']:.1f} m, {under.mean():.0%} of it under a tabletop"
          + (f" (obstacles there at least {clearance[under].min():.2f} m away)"
             if under.any() else ""))
    print(f"wrote {args.out}/")


if __name__ == "__main__":
    main()
