"""Depth rendering speed: a world's obstacles as Drake primitives against
the merged perception meshes the project registers.

For each world family, two ``DepthRenderer`` s see the same seeded world: one
with the obstacles registered as they are for cameras (one prism mesh per
obstacle tag, ``ikap_drake.worlds.perception_instances``), one with one Drake
``Box`` / ``Cylinder`` per obstacle (``DepthRenderer(merge_obstacles=False)``). Both render the same poses
along a diagonal through the world, interleaved in rounds so that load on
the machine hits both alike; medians over rounds are reported with the
ratio, the ground-only frame as the floor, and the depth agreement of the
two (99th percentile of |difference| where both hit, and the share of
pixels where one hits and the other does not). A third renderer sees the
same meshes moved out of the camera's range (along x by the world's width
plus twice the range): every triangle is still sent to the renderer, none
lands in the image (its frames must equal the ground-only
ones), which separates the cost of the triangles in view from that of the
triangles registered. Prints a table and a final JSON line.

Example:
    python benchmarks/render.py
    python benchmarks/render.py --worlds forest --camera 640x360 --rounds 9
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time

import numpy as np
from ikap_drake.cli_types import non_negative_int, positive_float, positive_int, resolution
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
from ikap_drake.worlds import WORLD_FAMILIES, World, make_world


def add_world_arguments(parser: argparse.ArgumentParser, frames_help: str) -> None:
    """--worlds, --world-size, --seed, --frames and --camera, as the render
    benchmarks share them."""
    parser.add_argument("--worlds", nargs="+", default=sorted(WORLD_FAMILIES),
                        choices=sorted(WORLD_FAMILIES), help="world families (default all)")
    parser.add_argument("--world-size", type=positive_float, default=30.0,
                        help="side of the world, meters (default 30)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="world seed (default 0)")
    parser.add_argument("--frames", type=positive_int, default=40, help=frames_help)
    parser.add_argument("--camera", type=resolution, default=(160, 90),
                        help="depth image WIDTHxHEIGHT (default 160x90)")


def diagonal_poses(world_size: float, frames: int) -> list[np.ndarray]:
    """``frames`` vehicle poses X_WB (x, y, yaw) along a diagonal through a
    world of side ``world_size`` meters."""
    half = 0.35 * world_size
    return [np.array([x, 0.3 * x, 0.7 * x]) for x in np.linspace(-half, half, frames)]


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_world_arguments(parser, "poses per round (default 40)")
    parser.add_argument("--rounds", type=positive_int, default=5,
                        help="interleaved rounds; medians are reported (default 5)")
    return parser.parse_args(argv)


def moved_away(world: World, depth_max: float) -> World:
    """``world`` with every obstacle moved along x by the world's width plus
    twice ``depth_max`` (m): out of range from every pose in the world."""
    x_min, _, x_max, _ = world.bounds
    distance = x_max - x_min + 2 * depth_max
    return dataclasses.replace(world, obstacles=tuple(
        dataclasses.replace(o, center=(o.center[0] + distance, o.center[1]))
        for o in world.obstacles))


def ms_per_frame(renderer: DepthRenderer, poses) -> tuple[float, np.ndarray]:
    start = time.perf_counter()
    images = [renderer.render(X_WB) for X_WB in poses]
    return 1e3 * (time.perf_counter() - start) / len(poses), np.stack(images)


def time_world(family: str, args, camera: DepthCameraConfig) -> dict:
    world = make_world(family, args.seed, size=args.world_size)
    renderers = {"meshes": DepthRenderer(world, camera),
                 "primitives": DepthRenderer(world, camera, merge_obstacles=False),
                 "ground": DepthRenderer(None, camera),
                 "beyond range": DepthRenderer(moved_away(world, camera.depth_max), camera)}
    poses = diagonal_poses(args.world_size, args.frames)
    for renderer in renderers.values():  # VTK's first frames are slow
        renderer.render(poses[0])
    times = {name: [] for name in renderers}
    images = {}
    for _ in range(args.rounds):
        for name, renderer in renderers.items():
            ms, images[name] = ms_per_frame(renderer, poses)
            times[name].append(ms)
    a, b = images["meshes"], images["primitives"]
    hit_a, hit_b = np.isfinite(a) & (a > 0), np.isfinite(b) & (b > 0)
    both = hit_a & hit_b
    median = {name: statistics.median(values) for name, values in times.items()}
    return {"obstacles": len(world.obstacles),
            "perception_geometries": len({o.tag for o in world.obstacles}),
            "ms_per_frame": median, "ms_per_frame_rounds": times,
            "speedup": median["primitives"] / median["meshes"],
            "depth_p99_difference_m": float(np.percentile(np.abs(a[both] - b[both]), 99))
            if both.any() else 0.0,
            "hit_mismatch_share": float((hit_a != hit_b).mean()),
            "beyond_range_is_ground": images["beyond range"].tobytes()
            == images["ground"].tobytes()}


def main(argv=None):
    args = parse_args(argv)
    width, height = args.camera
    camera = DepthCameraConfig(width=width, height=height)
    rows = {family: time_world(family, args, camera) for family in args.worlds}
    print(f"\nDepth frame {width}x{height}, worlds {args.world_size:g} m (seed {args.seed}), "
          f"{args.frames} poses x {args.rounds} interleaved rounds; medians")
    print("| world | obstacles | primitives ms | meshes ms | speedup | ground only ms "
          "| meshes beyond range ms | depth p99 diff | hit mismatch |")
    print("|" + "---|" * 9)
    for family, row in rows.items():
        ms = row["ms_per_frame"]
        print(f"| {family} | {row['obstacles']} | {ms['primitives']:.2f} | {ms['meshes']:.2f} "
              f"| {row['speedup']:.2f}x | {ms['ground']:.2f} | {ms['beyond range']:.2f}"
              f"{'' if row['beyond_range_is_ground'] else ' (not the ground image)'} "
              f"| {1e3 * row['depth_p99_difference_m']:.1f} mm "
              f"| {100 * row['hit_mismatch_share']:.3f} % |")
    print(json.dumps({"benchmark": "render", "camera": [width, height],
                      "world_size": args.world_size, "seed": args.seed, "frames": args.frames,
                      "rounds": args.rounds, "rows": rows}))


if __name__ == "__main__":
    main()
