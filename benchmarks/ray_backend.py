"""The local worker pool against Ray: episodes and shards per second on 1 and
2 workers, Ray's overhead per task, and (``--scale-out``) what that makes of
``evaluation all`` and a 100,000-frame dataset on 8 and 64 workers.

Each row is one command, run as a child process and timed by its own JSON
line (its work, not the interpreter's start): ``python -m ikap_drake.evaluation
navigation --quick --split dev --envs forest`` with the shipped iKap on
``--pairs`` pairs (jobs of 2 episodes), and ``python -m ikap_drake.data
generate`` of 2 envs x ``--worlds`` worlds x ``--frames`` frames per world
(shards of ``--shard-size``; one task per world), with ``--backend local``
and ``--backend ray``. The Ray rows join one local Ray instance (2 CPUs,
127.0.0.1) that this script starts first (its start is timed on its own;
``--address``: a running cluster instead), so each pays its workers' start
and imports as the local pool does, not the instance's start. The rows of a
command must agree (episode records without wall times; the dataset's
manifest). Ray's overhead per task is (Ray wall - pool wall) / tasks at each
worker count.

``--scale-out`` adds the estimate, from the committed
``results/evaluation/summary.json`` (the episodes and wall time of each
command of ``evaluation all``, run on 2 workers) and this run's figures:
each command's worker-seconds (2 x its wall time) are split over its jobs
(10 tracking, 2 navigation or 1 sequence episodes each), and on N workers a
command takes ceil(jobs / N) rounds of one job plus Ray's overhead per task
(the commands run one after the other, the jobs of one in parallel, each
independent: perfect scaling but for the last round), plus the driver's
appends of the episode cache (measured here per job) and Ray's start. The
dataset: 100,000 frames at 250 frames per world (the default density,
1,000 frames per env over 4 worlds), 400 world tasks whose time is this
run's local 1-worker seconds per world (at the default ``--frames``; other
sizes are scaled by frames), plus the driver's writes (each
shard file and a manifest rewrite after each of the 1,200 files, measured
here on the 100,000-frame manifest, counted one after the other: an
overestimate where they overlap the tasks). Each node receives a planner file
(6 MB) once through the object store: at 1 Gbit/s, 0.05 s per file and node.

    python benchmarks/ray_backend.py [--pairs 8] [--worlds 4] [--frames 250] [--scale-out]
    python benchmarks/ray_backend.py --quick             # the smallest size (smoke test)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from ikap_drake._backends import RayBackend, import_ray
from ikap_drake.cli_types import positive_int
from ikap_drake.data._exploration import ExplorationConfig
from ikap_drake.data._format import write_file, write_manifest
from ikap_drake.data._manifest import GenerationSettings, plan_manifest
from ikap_drake.evaluation._planners import CHECKPOINT_DIR
from ikap_drake.systems import DepthCameraConfig

ROOT = Path(__file__).resolve().parents[1]
SUMMARY = ROOT / "results" / "evaluation" / "summary.json"
CHUNK = {"track": 10, "navigate": 2, "sequence": 1}  # the runner's episodes per job
# The kind of each command's episodes (transfer: both; counted as navigation jobs).
KIND = {"tracking": "track", "radius": "track", "navigation": "navigate",
        "navigation-v2": "navigate", "transfer": "navigate", "qualitative": "sequence"}
SCALE_WORKERS = (8, 64)
DATASET_FRAMES, FRAMES_PER_WORLD = 100_000, 250


def _run(command: list[str]) -> dict:
    """The final JSON line of a command run in a child process."""
    result = subprocess.run([sys.executable, "-m", *command], cwd=ROOT, capture_output=True,
                            text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    if result.returncode != 0:
        raise SystemExit(f"ray_backend.py: {' '.join(command[:2])} failed: "
                         f"{result.stderr.strip().splitlines()[-1:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def _records(cache: Path) -> dict:
    rows = {}
    for line in cache.read_text().splitlines():
        entry = json.loads(line)
        rows[entry["key"]] = {k: v for k, v in entry["record"].items()
                              if k not in ("wall_time", "timings")}
    return rows


def _measure(args, backend: str, workers: int, address: str, folder: Path) -> dict:
    ray = ["--backend", "ray", "--address", address] if backend == "ray" else []
    row = {}
    if "evaluation" in args.jobs:
        out = folder / f"eval_{backend}_{workers}"
        episodes = _run(["ikap_drake.evaluation", "navigation", "--quick", "--split", "dev",
                         "--envs", "forest", "--navigation-pairs", f"forest={args.pairs}",
                         "--planners", f"iKap={CHECKPOINT_DIR / 'ikap_cpu.pt'}",
                         "--workers", str(workers), "--out", str(out), "--quiet", *ray])
        row.update(episodes=episodes["episodes_run"], episode_wall_s=episodes["wall_time_s"],
                   episode_tasks=math.ceil(episodes["episodes_run"] / CHUNK["navigate"]),
                   records=_records(out / "episodes.jsonl"))
    if "data" in args.jobs:
        data = folder / f"data_{backend}_{workers}"
        dataset = _run(["ikap_drake.data", "generate", "--envs", "forest,garage",
                        "--frames", str(args.frames * args.worlds), "--worlds-per-env",
                        str(args.worlds), "--shard-size", str(args.shard_size),
                        "--workers", str(workers), "--out", str(data), "--quiet", *ray])
        row.update(shards=len(list((data / "shards").iterdir())),
                   shard_wall_s=dataset["seconds"], shard_tasks=2 * args.worlds,
                   manifest=(data / "manifest.json").read_bytes())
    return row


def _driver_writes(folder: Path) -> dict:
    """Seconds the driver spends per episode-cache append (one job's lines,
    fsynced) and per dataset file written with the manifest rewritten (the
    100,000-frame dataset's manifest)."""
    line = json.dumps({"key": "0" * 64, "record": {"path": [[0.0, 0.0]] * 200}}) + "\n"
    cache, start = folder / "cache.jsonl", time.perf_counter()
    for _ in range(50):
        with cache.open("a") as file:
            file.write(line * 2)
            file.flush()
            os.fsync(file.fileno())
    append = (time.perf_counter() - start) / 50
    settings = GenerationSettings(("forest", "garage", "indoor", "campus"),
                                  DATASET_FRAMES // 4, 0, DATASET_FRAMES // 4 // FRAMES_PER_WORLD,
                                  30.0, 256, 0.05, DepthCameraConfig(), ExplorationConfig(), ())
    manifest, shard = plan_manifest(settings), os.urandom(2_000_000)
    start = time.perf_counter()
    for k in range(10):
        write_file(folder / "shards" / f"{k}.npz", shard)
        write_manifest(folder, manifest)
    return {"cache_append_s": append, "file_write_s": (time.perf_counter() - start) / 10,
            "files": len(manifest["worlds"]) * 2 + len(manifest["shards"])}


def _scale_out(rows: dict, writes: dict, ray_start: float, workers: int) -> list[dict]:
    """The estimates (module docstring), one row per job and worker count."""
    overhead_episode = max(0.0, (rows["ray", workers]["episode_wall_s"]
                                 - rows["local", workers]["episode_wall_s"])
                           / rows["ray", workers]["episode_tasks"])
    overhead_world = max(0.0, (rows["ray", workers]["shard_wall_s"]
                               - rows["local", workers]["shard_wall_s"])
                         / rows["ray", workers]["shard_tasks"])
    timings = json.loads(SUMMARY.read_text())["timings"]
    commands = [(name.rsplit("/", 1)[-1], t) for name, t in timings.items() if name != "all"]
    local = rows["local", 1]
    world_seconds = local["shard_wall_s"] / local["shard_tasks"]
    out = []
    for n in SCALE_WORKERS:
        evaluation = ray_start
        for command, t in commands:
            jobs = math.ceil(t["episodes_run"] / CHUNK[KIND[command]])
            if jobs:
                per_job = 2 * t["wall_time_s"] / jobs
                evaluation += math.ceil(jobs / n) * (per_job + overhead_episode)
                evaluation += jobs * writes["cache_append_s"]
        worlds = DATASET_FRAMES // FRAMES_PER_WORLD
        task = world_seconds * FRAMES_PER_WORLD / rows["frames_per_world"] + overhead_world
        dataset = (ray_start + math.ceil(worlds / n) * task
                   + writes["files"] * writes["file_write_s"])
        out.append({"workers": n, "evaluation_all_s": evaluation, "dataset_100k_s": dataset,
                    "episodes": sum(t["episodes_run"] for _, t in commands),
                    "worlds": worlds, "driver_writes_s": writes["files"] * writes["file_write_s"]})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=positive_int, default=8,
                        help="navigation pairs (default 8: 4 jobs)")
    parser.add_argument("--worlds", type=positive_int, default=4,
                        help="worlds per env, 2 envs (default 4: 8 tasks)")
    parser.add_argument("--frames", type=positive_int, default=250,
                        help="frames per world (default 250, the default dataset's)")
    parser.add_argument("--shard-size", type=positive_int, default=50,
                        help="frames per shard (default 50)")
    parser.add_argument("--workers", type=positive_int, nargs="+", default=[1, 2],
                        help="worker counts (default 1 2)")
    parser.add_argument("--jobs", nargs="+", choices=("evaluation", "data"),
                        default=["evaluation", "data"], help="what to measure (default both)")
    parser.add_argument("--address", help="a running Ray cluster (default: start a local one)")
    parser.add_argument("--quick", action="store_true",
                        help="the smallest size: 2 pairs, 1 world per env of 4 frames")
    parser.add_argument("--scale-out", action="store_true",
                        help="also the estimate for 8 and 64 workers (needs 1 and 2 workers)")
    args = parser.parse_args()
    if args.quick:
        args.pairs, args.worlds, args.frames, args.shard_size = 2, 1, 4, 4
    if args.scale_out and not ({1, 2} <= set(args.workers) and len(args.jobs) == 2):
        parser.error("--scale-out needs --workers 1 2 and both --jobs")
    torch.set_num_threads(1)
    start = time.perf_counter()
    ray = RayBackend(2, address=args.address)
    ray.start()
    ray_start = time.perf_counter() - start
    address = import_ray().get_runtime_context().gcs_address
    rows = {"frames_per_world": args.frames}
    try:
        with tempfile.TemporaryDirectory() as folder:
            for workers in args.workers:
                for backend in ("local", "ray"):
                    rows[backend, workers] = _measure(args, backend, workers, address,
                                                      Path(folder))
            writes = _driver_writes(Path(folder))
    finally:
        ray.close()
    same = [rows[key] for key in rows if isinstance(key, tuple)]
    same_records = all(row.get("records") == same[0].get("records") for row in same)
    same_manifest = all(row.get("manifest") == same[0].get("manifest") for row in same)
    first = same[0]
    print(f"Ray start: {ray_start:.1f} s; {first.get('episodes', 0)} navigation episodes "
          f"({first.get('episode_tasks', 0)} tasks), {first.get('shards', 0)} shards "
          f"({first.get('shard_tasks', 0)} world tasks of {args.frames} frames)\n")
    print("| backend | workers | episodes/s | episode wall (s) | shards/s | dataset wall (s) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    table, overhead = {}, {}
    for workers in args.workers:
        for backend in ("local", "ray"):
            row = rows[backend, workers]
            entry = table[f"{backend}_{workers}"] = {}
            if "episodes" in row:
                entry.update(episodes_per_s=row["episodes"] / row["episode_wall_s"],
                             episode_wall_s=row["episode_wall_s"])
            if "shards" in row:
                entry.update(shards_per_s=row["shards"] / row["shard_wall_s"],
                             dataset_wall_s=row["shard_wall_s"])
            print(f"| {backend} | {workers} | {entry.get('episodes_per_s', math.nan):.3f} | "
                  f"{entry.get('episode_wall_s', math.nan):.1f} | "
                  f"{entry.get('shards_per_s', math.nan):.2f} | "
                  f"{entry.get('dataset_wall_s', math.nan):.1f} |")
        ray_row, pool = rows["ray", workers], rows["local", workers]
        entry = overhead[str(workers)] = {}
        if "episodes" in pool:
            entry.update(episode_task_s=(ray_row["episode_wall_s"] - pool["episode_wall_s"])
                         / ray_row["episode_tasks"],
                         episode_ratio=ray_row["episode_wall_s"] / pool["episode_wall_s"])
        if "shards" in pool:
            entry.update(world_task_s=(ray_row["shard_wall_s"] - pool["shard_wall_s"])
                         / ray_row["shard_tasks"],
                         dataset_ratio=ray_row["shard_wall_s"] / pool["shard_wall_s"])
    print("\n| workers | Ray overhead per episode task (s) | per world task (s) | "
          "Ray / pool wall, episodes | Ray / pool wall, dataset |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for workers, o in overhead.items():
        print(f"| {workers} | {o.get('episode_task_s', math.nan):.2f} | "
              f"{o.get('world_task_s', math.nan):.2f} | {o.get('episode_ratio', math.nan):.2f} | "
              f"{o.get('dataset_ratio', math.nan):.2f} |")
    print(f"\nsame records on every row: {same_records}; same manifest: {same_manifest}")
    summary = {"benchmark": "ray_backend", "pairs": args.pairs, "worlds_per_env": args.worlds,
               "frames_per_world": args.frames, "jobs": args.jobs, "ray_start_s": ray_start,
               "rows": table, "overhead": overhead, "same_records": same_records,
               "same_manifest": same_manifest, "driver_writes": writes}
    if args.scale_out:
        estimate = _scale_out(rows, writes, ray_start, 2)
        print(f"\nScale-out estimate ({estimate[0]['episodes']} episodes of evaluation all, "
              f"{DATASET_FRAMES:,} frames in {estimate[0]['worlds']} worlds; "
              f"driver writes {estimate[0]['driver_writes_s']:.0f} s):\n")
        print("| workers | evaluation all (min) | 100,000-frame dataset (min) |")
        print("| ---: | ---: | ---: |")
        for row in estimate:
            print(f"| {row['workers']} | {row['evaluation_all_s'] / 60:.1f} | "
                  f"{row['dataset_100k_s'] / 60:.1f} |")
        summary["scale_out"] = estimate
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
