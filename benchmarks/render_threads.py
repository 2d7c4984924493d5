"""Depth rendering speed on Mesa's software rasteriser: llvmpipe's thread
pool against drawing in the calling thread.

Where no GPU is, RenderEngineVtk draws on llvmpipe, which reads
``LP_NUM_THREADS`` once per process: ``cpus`` (the number of CPUs,
llvmpipe's own default) spreads each frame over a pool of rasteriser
threads, ``0`` draws in the calling thread (what ``ikap_drake`` sets unless
the variable is already set). Each setting therefore runs in its own child
process; the children alternate, one per setting per round, so that load on
the machine hits both alike. Each child renders the same poses along a
diagonal through each seeded world (the merged perception meshes the
closed loop uses) and reports its ms per frame and a SHA-256 of all its
images. Medians over rounds are reported with the ratio; "identical" says
whether both settings rendered the same bytes. Prints a table and a final
JSON line.

Example:
    python benchmarks/render_threads.py
    python benchmarks/render_threads.py --worlds forest --rounds 9 --camera 640x360
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import time

from ikap_drake.cli_types import non_negative_int, positive_float, positive_int, resolution
from ikap_drake.worlds import WORLD_FAMILIES

SETTINGS = ("cpus", "0")


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--worlds", nargs="+", default=sorted(WORLD_FAMILIES),
                        choices=sorted(WORLD_FAMILIES), help="world families (default all)")
    parser.add_argument("--world-size", type=positive_float, default=30.0,
                        help="side of the world, meters (default 30)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="world seed (default 0)")
    parser.add_argument("--frames", type=positive_int, default=40,
                        help="poses per world and child (default 40)")
    parser.add_argument("--repeats", type=positive_int, default=3,
                        help="passes over the poses per child; the median is kept (default 3)")
    parser.add_argument("--rounds", type=positive_int, default=5,
                        help="children per setting, alternating; medians are reported "
                             "(default 5)")
    parser.add_argument("--camera", type=resolution, default=(160, 90),
                        help="depth image WIDTHxHEIGHT (default 160x90)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def child(args) -> dict:
    """Renders in this process (LP_NUM_THREADS set by the parent); returns
    ms per frame per world and the SHA-256 of all images."""
    import numpy as np
    from ikap_drake.systems import DepthCameraConfig, DepthRenderer
    from ikap_drake.worlds import make_world

    width, height = args.camera
    camera = DepthCameraConfig(width=width, height=height)
    half = 0.35 * args.world_size
    poses = [np.array([x, 0.3 * x, 0.7 * x]) for x in np.linspace(-half, half, args.frames)]
    digest, ms = hashlib.sha256(), {}
    for family in args.worlds:
        renderer = DepthRenderer(make_world(family, args.seed, size=args.world_size), camera)
        renderer.render(poses[0])  # VTK's first frame is slow
        passes = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            images = [renderer.render(X_WB) for X_WB in poses]
            passes.append(1e3 * (time.perf_counter() - start) / len(poses))
        ms[family] = statistics.median(passes)
        digest.update(np.stack(images).tobytes())
    return {"ms_per_frame": ms, "sha256": digest.hexdigest()}


def run_child(setting: str, argv: list[str]) -> dict:
    env = dict(os.environ, LP_NUM_THREADS=str(os.cpu_count()) if setting == "cpus" else setting)
    done = subprocess.run([sys.executable, __file__, *argv, "--child"], env=env, check=True,
                          capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    if args.child:
        print(json.dumps(child(args)))
        return None
    results = {setting: [] for setting in SETTINGS}
    for round_index in range(args.rounds):
        for setting in SETTINGS:
            results[setting].append(run_child(setting, argv))
        print(f"round {round_index + 1}/{args.rounds} done", file=sys.stderr)
    hashes = {setting: {r["sha256"] for r in runs} for setting, runs in results.items()}
    identical = len(set().union(*hashes.values())) == 1
    rows = {}
    for family in args.worlds:
        rounds = {s: [r["ms_per_frame"][family] for r in results[s]] for s in SETTINGS}
        median = {s: statistics.median(v) for s, v in rounds.items()}
        rows[family] = {"ms_per_frame": median, "ms_per_frame_rounds": rounds,
                        "speedup": median["cpus"] / median["0"]}
    width, height = args.camera
    print(f"\nDepth frame {width}x{height} on llvmpipe, worlds {args.world_size:g} m "
          f"(seed {args.seed}), {args.frames} poses, {args.rounds} alternating rounds of "
          f"one child per setting ({os.cpu_count()} CPUs); medians")
    print(f"| world | pool of {os.cpu_count()} (LP_NUM_THREADS={os.cpu_count()}) ms "
          "| calling thread (LP_NUM_THREADS=0) ms | speedup |")
    print("|---|---|---|---|")
    for family, row in rows.items():
        ms = row["ms_per_frame"]
        print(f"| {family} | {ms['cpus']:.2f} | {ms['0']:.2f} | {row['speedup']:.2f}x |")
    print(f"images identical across settings and rounds: {'yes' if identical else 'no'}")
    summary = {"benchmark": "render_threads", "camera": [width, height],
               "world_size": args.world_size, "seed": args.seed, "frames": args.frames,
               "rounds": args.rounds, "cpus": os.cpu_count(), "identical": identical,
               "rows": rows}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
