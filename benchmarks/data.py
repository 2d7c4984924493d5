"""Depth rendering and dataset generation throughput, in frames per second.

    python benchmarks/data.py [--frames 250] [--worlds-per-env 2] [--seed 0]
                              [--resolution 160x90] [--full-resolution 640x360]

1. end-to-end: ``ikap_drake.data.generate`` into a temporary directory, one
   process, wall clock (world generation, ESDF, exploration, Diagram builds,
   rendering, encoding, compression, atomic writes; not the interpreter start);
2. pure rendering: the same worlds and poses (read back from that dataset),
   ``DepthRenderer.render`` calls only, after one warm-up render per world,
   at the training resolution and at 640x360;
3. end-to-end with 2 worker processes (both cores), for reference.

The ratio is end-to-end seconds per frame over pure rendering seconds per
frame at the training resolution, in the same run (target: <= 2). Prints a
Markdown table and a final JSON line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from ikap_drake.data import generate, read_manifest
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
from ikap_drake.worlds import load_world, make_world


def _resolution(text: str) -> tuple[int, int]:
    width, height = text.lower().split("x")
    return int(width), int(height)


def _pure_rendering(root: Path, camera: DepthCameraConfig) -> tuple[int, float]:
    """Renders every stored pose of the dataset at ``root``; (frames, seconds)."""
    manifest = read_manifest(root)
    frames, seconds = 0, 0.0
    for world in manifest["worlds"]:
        renderer = DepthRenderer(load_world(root / world["world_file"]), camera)
        poses = np.concatenate([np.load(root / s["file"])["X_WB"] for s in manifest["shards"]
                                if s["world_id"] == world["world_id"]])
        renderer.render(poses[0])
        start = time.perf_counter()
        for X_WB in poses:
            renderer.render(X_WB)
        seconds += time.perf_counter() - start
        frames += len(poses)
    return frames, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=250, help="frames per env (default 250)")
    parser.add_argument("--worlds-per-env", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resolution", type=_resolution, default=(160, 90),
                        help="training resolution WxH (default 160x90)")
    parser.add_argument("--full-resolution", type=_resolution, default=(640, 360),
                        help="the paper's resolution WxH (default 640x360)")
    args = parser.parse_args()
    train = DepthCameraConfig(width=args.resolution[0], height=args.resolution[1])
    full = DepthCameraConfig(width=args.full_resolution[0], height=args.full_resolution[1])
    options = dict(frames_per_env=args.frames, worlds_per_env=args.worlds_per_env,
                   seed=args.seed, camera=train, progress=False)
    # Warm up VTK/EGL once so that no measurement pays for it.
    DepthRenderer(make_world("garage", 0, size=10.0), train).render([0.0, 0.0, 0.0])
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "single"
        start = time.perf_counter()
        manifest = generate(root, **options)
        e2e_seconds = time.perf_counter() - start
        frames = manifest["num_frames"]
        _, render_train = _pure_rendering(root, train)
        _, render_full = _pure_rendering(root, full)
        start = time.perf_counter()
        generate(Path(tmp) / "parallel", workers=2, **options)
        parallel_seconds = time.perf_counter() - start
    rows = [
        (f"pure rendering {train.width}x{train.height}", frames / render_train),
        (f"pure rendering {full.width}x{full.height}", frames / render_full),
        (f"end-to-end generate {train.width}x{train.height}, 1 process", frames / e2e_seconds),
        (f"end-to-end generate {train.width}x{train.height}, 2 workers",
         frames / parallel_seconds),
    ]
    ratio = e2e_seconds / render_train
    print(f"{frames} frames ({args.frames} per env x 4 envs, {args.worlds_per_env} worlds "
          f"per env), seed {args.seed}\n")
    print("| measurement | frames/s | ms/frame |\n| --- | ---: | ---: |")
    for name, fps in rows:
        print(f"| {name} | {fps:.1f} | {1e3 / fps:.2f} |")
    print(f"\nend-to-end / pure rendering time at {train.width}x{train.height}: {ratio:.2f}x "
          f"(target <= 2)")
    print(json.dumps({
        "frames": frames, "render_fps_train": frames / render_train,
        "render_fps_full": frames / render_full, "e2e_fps_1_process": frames / e2e_seconds,
        "e2e_fps_2_workers": frames / parallel_seconds, "e2e_over_render": ratio,
        "train_resolution": [train.width, train.height],
        "full_resolution": [full.width, full.height]}))


if __name__ == "__main__":
    main()
