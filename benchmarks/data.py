"""Depth rendering and dataset generation throughput, in frames per second.

    python benchmarks/data.py [--frames 500] [--worlds-per-env 2] [--seed 0]
                              [--repeats 3] [--resolution 160x90]
                              [--full-resolution 640x360]

1. end-to-end: ``ikap_drake.data.generate`` into a temporary directory, one
   process, wall clock (world generation, ESDF, exploration, Diagram builds,
   rendering, encoding, compression, atomic writes; not the interpreter start);
2. pure rendering: the same worlds and poses (read back from that dataset),
   ``DepthRenderer.render`` calls only, after one warm-up render per world,
   at the training resolution and at 640x360;
3. end-to-end with 2 worker processes (both cores), for reference.

The ratio is end-to-end seconds per frame over pure rendering seconds per
frame at the training resolution. The two are measured one
after the other ``--repeats`` times; the table gives median rates and the
ratio is the median of the per-run ratios, in wall clock and in this
process' CPU time (less sensitive to other processes on a shared machine). Prints a Markdown table and a final JSON line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from ikap_drake.cli_types import non_negative_int, positive_int, resolution
from ikap_drake.data import generate, read_manifest
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
from ikap_drake.worlds import load_world, make_world


def _pure_rendering(root: Path, camera: DepthCameraConfig) -> tuple[float, float]:
    """Renders every stored pose of the dataset at ``root``; (wall, CPU) seconds."""
    manifest = read_manifest(root)
    seconds, cpu_seconds = 0.0, 0.0
    for world in manifest["worlds"]:
        renderer = DepthRenderer(load_world(root / world["world_file"]), camera)
        poses = np.concatenate([np.load(root / s["file"])["X_WB"] for s in manifest["shards"]
                                if s["world_id"] == world["world_id"]])
        renderer.render(poses[0])
        start, cpu_start = time.perf_counter(), time.process_time()
        for X_WB in poses:
            renderer.render(X_WB)
        seconds += time.perf_counter() - start
        cpu_seconds += time.process_time() - cpu_start
    return seconds, cpu_seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=positive_int, default=500, help="frames per env (default 500)")
    parser.add_argument("--worlds-per-env", type=positive_int, default=2,
                        help="worlds per env (default 2: 250 frames per world, as the "
                             "default dataset)")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--repeats", type=positive_int, default=3,
                        help="alternating end-to-end / rendering runs; medians are reported")
    parser.add_argument("--resolution", type=resolution, default=(160, 90),
                        help="training resolution WxH (default 160x90)")
    parser.add_argument("--full-resolution", type=resolution, default=(640, 360),
                        help="the paper's resolution WxH (default 640x360)")
    args = parser.parse_args()
    train = DepthCameraConfig(width=args.resolution[0], height=args.resolution[1])
    full = DepthCameraConfig(width=args.full_resolution[0], height=args.full_resolution[1])
    options = dict(frames_per_env=args.frames, worlds_per_env=args.worlds_per_env,
                   seed=args.seed, camera=train, progress=False)
    # Warm up VTK/EGL once so that no measurement pays for it.
    DepthRenderer(make_world("garage", 0, size=10.0), train).render([0.0, 0.0, 0.0])
    e2e, render = [], []  # (wall, CPU) seconds per run
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            root = Path(tmp) / f"run{repeat}"
            start, cpu_start = time.perf_counter(), time.process_time()
            manifest = generate(root, **options)
            e2e.append((time.perf_counter() - start, time.process_time() - cpu_start))
            render.append(_pure_rendering(root, train))
        frames = manifest["num_frames"]
        render_full = _pure_rendering(root, full)[0]
        start = time.perf_counter()
        generate(Path(tmp) / "parallel", workers=2, **options)
        parallel = time.perf_counter() - start
    e2e_seconds, render_seconds = np.median(e2e, 0)[0], np.median(render, 0)[0]
    rows = [
        (f"pure rendering {train.width}x{train.height}", frames / render_seconds),
        (f"pure rendering {full.width}x{full.height}", frames / render_full),
        (f"end-to-end generate {train.width}x{train.height}, 1 process", frames / e2e_seconds),
        (f"end-to-end generate {train.width}x{train.height}, 2 workers", frames / parallel),
    ]
    ratios = [e[0] / r[0] for e, r in zip(e2e, render)]
    ratio = float(np.median(ratios))
    cpu_ratio = float(np.median([e[1] / r[1] for e, r in zip(e2e, render)]))
    print(f"{frames} frames ({args.frames} per env x 4 envs, {args.worlds_per_env} worlds "
          f"per env), seed {args.seed}, medians of {args.repeats} runs\n")
    print("| measurement | frames/s | ms/frame |\n| --- | ---: | ---: |")
    for name, fps in rows:
        print(f"| {name} | {fps:.1f} | {1e3 / fps:.2f} |")
    print(f"\nend-to-end / pure rendering time at {train.width}x{train.height}: {ratio:.2f}x "
          f"wall clock (per run: {', '.join(f'{r:.2f}' for r in ratios)}), {cpu_ratio:.2f}x "
          "CPU time of this process")
    print(json.dumps({
        "frames": frames, "repeats": args.repeats,
        "render_fps_train": frames / render_seconds, "render_fps_full": frames / render_full,
        "e2e_fps_1_process": frames / e2e_seconds, "e2e_fps_2_workers": frames / parallel,
        "e2e_over_render": ratio, "e2e_over_render_per_run": ratios,
        "e2e_over_render_cpu_time": cpu_ratio,
        "train_resolution": [train.width, train.height],
        "full_resolution": [full.width, full.height]}))


if __name__ == "__main__":
    main()
