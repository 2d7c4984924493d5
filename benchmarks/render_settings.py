"""Depth rendering speed under process-wide render settings: the render
engine (RenderEngineVtk or RenderEngineGl) and the thread count of Mesa's
software rasteriser, llvmpipe.

Both settings hold for a whole process: llvmpipe reads ``LP_NUM_THREADS``
once per process (``cpus``, the number of CPUs, is llvmpipe's own default: a
pool of rasteriser threads; ``0`` draws in the calling thread), and Mesa
aborts a process that mixes the two engines. So each setting, written
``ENGINE:THREADS``, runs in its own child processes; the children alternate,
one per setting per round, so that load on the machine hits all alike. Each
child renders the same poses along a diagonal through each seeded world (the
merged perception meshes the closed loop uses) and reports its ms per frame
(wall and CPU time, the latter over all its threads) and a SHA-256 of all
its images. Medians over rounds are reported with the wall-time speed-up
of each setting over the first; "identical" says whether a setting
rendered the first setting's bytes, and, on the frames where the camera is
outside every obstacle (the diagonal crosses some; inside one the engines
differ by design), the 99th percentile of the depth difference where both
hit and the share of pixels where one hits and the other does not compare
its images with the first's. The ``gl`` engine draws through ``DISPLAY``
or, where it is not set, a private Xvfb per child (Debian package
``xvfb``). Prints a table and a final JSON line.

Example:
    python benchmarks/render_settings.py
    python benchmarks/render_settings.py --settings vtk:0 gl:0 --rounds 9
    python benchmarks/render_settings.py --worlds forest --camera 640x360
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ikap_drake.cli_types import positive_int
from ikap_drake.systems import RENDER_ENGINES, DepthCameraConfig, DepthRenderer
from ikap_drake.worlds import make_world
from render import add_world_arguments, diagonal_poses  # this folder's depth benchmark


def setting(text: str) -> tuple[str, str]:
    """``ENGINE:THREADS`` with ENGINE in RENDER_ENGINES and THREADS ``cpus``
    or a non-negative integer."""
    engine, _, threads = text.partition(":")
    if engine not in RENDER_ENGINES or not (threads == "cpus" or threads.isdigit()):
        raise argparse.ArgumentTypeError(
            f"expected ENGINE:THREADS with ENGINE one of {', '.join(RENDER_ENGINES)} and "
            f"THREADS 'cpus' or a non-negative integer, got {text!r}")
    return engine, threads


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--settings", nargs="+", type=setting,
                        default=[("vtk", "cpus"), ("vtk", "0")],
                        help="ENGINE:THREADS per setting, the first is the baseline "
                             "(default vtk:cpus vtk:0)")
    add_world_arguments(parser, "poses per world and child (default 40)")
    parser.add_argument("--repeats", type=positive_int, default=3,
                        help="passes over the poses per child; the median is kept (default 3)")
    parser.add_argument("--rounds", type=positive_int, default=5,
                        help="children per setting, alternating; medians are reported "
                             "(default 5)")
    parser.add_argument("--child", nargs=2, metavar=("ENGINE", "IMAGES"),
                        help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def outside_obstacles(world, X_WBs, camera: DepthCameraConfig) -> np.ndarray:
    """(frames,) whether the camera is outside every obstacle taller than it
    (inside one, the engines' images differ)."""
    p_W = np.array([X_WB[:2] for X_WB in X_WBs])
    inside = np.zeros(len(p_W), dtype=bool)
    for obstacle in world.obstacles:
        if obstacle.height > camera.mount_height:
            inside |= obstacle.contains(p_W)
    return ~inside


def child(args) -> dict:
    """Renders in this process (LP_NUM_THREADS set by the parent) and saves
    the images; returns ms per frame per world and their SHA-256."""
    engine, images_file = args.child
    width, height = args.camera
    camera = DepthCameraConfig(width=width, height=height, render_engine=engine)
    X_WBs = diagonal_poses(args.world_size, args.frames)
    digest, ms, cpu_ms, all_images = hashlib.sha256(), {}, {}, {}
    for family in args.worlds:
        renderer = DepthRenderer(make_world(family, args.seed, size=args.world_size), camera)
        renderer.render(X_WBs[0])  # the first frame is slow
        passes, cpu_passes = [], []
        for _ in range(args.repeats):
            start, cpu_start = time.perf_counter(), time.process_time()
            images = [renderer.render(X_WB) for X_WB in X_WBs]
            passes.append(1e3 * (time.perf_counter() - start) / len(X_WBs))
            cpu_passes.append(1e3 * (time.process_time() - cpu_start) / len(X_WBs))
        ms[family] = statistics.median(passes)
        cpu_ms[family] = statistics.median(cpu_passes)
        all_images[family] = np.stack(images)
        digest.update(all_images[family].tobytes())
    np.savez(images_file, **all_images)
    return {"ms_per_frame": ms, "cpu_ms_per_frame": cpu_ms, "sha256": digest.hexdigest()}


def run_child(engine: str, threads: str, argv: list[str], images_file: Path) -> dict:
    env = dict(os.environ, LP_NUM_THREADS=str(os.cpu_count()) if threads == "cpus" else threads)
    done = subprocess.run([sys.executable, __file__, *argv, "--child", engine, str(images_file)],
                          env=env, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"render_settings.py: the {engine}:{threads} child failed: "
                 f"{done.stderr.strip()}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def agreement(a: np.ndarray, b: np.ndarray) -> dict:
    """99th percentile of |a - b| where both hit (m) and the share of pixels
    where one hits and the other does not."""
    hit_a, hit_b = np.isfinite(a) & (a > 0), np.isfinite(b) & (b > 0)
    both = hit_a & hit_b
    return {"depth_p99_difference_m": float(np.percentile(np.abs(a[both] - b[both]), 99))
            if both.any() else 0.0, "hit_mismatch_share": float(np.mean(hit_a != hit_b))}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    if args.child:
        try:
            print(json.dumps(child(args)))
        except ValueError as error:  # e.g. a gl setting without a display or Xvfb
            sys.exit(str(error))
        return None
    names = [f"{engine}:{threads}" for engine, threads in args.settings]
    results = {name: [] for name in names}
    with tempfile.TemporaryDirectory() as folder:
        images = {name: Path(folder) / f"{index}.npz" for index, name in enumerate(names)}
        for round_index in range(args.rounds):
            for name, (engine, threads) in zip(names, args.settings):
                results[name].append(run_child(engine, threads, argv, images[name]))
            print(f"round {round_index + 1}/{args.rounds} done", file=sys.stderr)
        last = {name: dict(np.load(path)) for name, path in images.items()}
    baseline = names[0]
    width, height = args.camera
    camera = DepthCameraConfig(width=width, height=height)
    outside = {family: outside_obstacles(make_world(family, args.seed, size=args.world_size),
                                         diagonal_poses(args.world_size, args.frames), camera) for family in args.worlds}
    hashes = {name: {r["sha256"] for r in runs} for name, runs in results.items()}
    rows = {}
    for family in args.worlds:
        rounds = {n: [r["ms_per_frame"][family] for r in results[n]] for n in names}
        median = {n: statistics.median(v) for n, v in rounds.items()}
        cpu = {n: statistics.median(r["cpu_ms_per_frame"][family] for r in results[n])
               for n in names}
        rows[family] = {"ms_per_frame": median, "ms_per_frame_rounds": rounds,
                        "cpu_ms_per_frame": cpu,
                        "speedup": {n: median[baseline] / median[n] for n in names},
                        "frames_outside_obstacles": int(outside[family].sum()),
                        "agreement": {n: agreement(last[baseline][family][outside[family]],
                                                   last[n][family][outside[family]])
                                      for n in names}}
    identical = {n: hashes[n] == hashes[baseline] and len(hashes[n]) == 1 for n in names}
    print(f"\nDepth frame {width}x{height}, worlds {args.world_size:g} m (seed {args.seed}), "
          f"{args.frames} poses, {args.rounds} alternating rounds of one child per setting "
          f"({os.cpu_count()} CPUs; THREADS = LP_NUM_THREADS, cpus = {os.cpu_count()}); "
          f"medians, speed-up over {baseline}")
    print("| world | " + " | ".join(f"{n} ms" for n in names) + " | "
          + " | ".join(f"{n} speed-up" for n in names[1:]) + " | "
          + " | ".join(f"{n} CPU ms" for n in names) + " |")
    print("|---" * (3 * len(names)) + "|")
    for family, row in rows.items():
        print(f"| {family} | " + " | ".join(f"{row['ms_per_frame'][n]:.2f}" for n in names)
              + " | " + " | ".join(f"{row['speedup'][n]:.2f}x" for n in names[1:]) + " | "
              + " | ".join(f"{row['cpu_ms_per_frame'][n]:.2f}" for n in names) + " |")
    print("(ms: wall time per frame; CPU ms: CPU time of all the child's threads per frame)")
    frames = sum(row["frames_outside_obstacles"] for row in rows.values())
    for name in names[1:]:
        p99 = max(r["agreement"][name]["depth_p99_difference_m"] for r in rows.values())
        mismatch = max(r["agreement"][name]["hit_mismatch_share"] for r in rows.values())
        print(f"{name} against {baseline}: images identical in every round: "
              f"{'yes' if identical[name] else 'no'}; on the {frames} frames with the camera "
              f"outside every obstacle, worst world's depth p99 difference {1e3 * p99:.3f} mm "
              f"and hit mismatch {100 * mismatch:.3f} %")
    summary = {"benchmark": "render_settings", "settings": names, "camera": [width, height],
               "world_size": args.world_size, "seed": args.seed, "frames": args.frames,
               "rounds": args.rounds, "cpus": os.cpu_count(), "identical": identical,
               "rows": rows}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
