"""Generate and inspect self-supervised navigation datasets rendered in Drake.

  python -m ikap_drake.data generate --envs forest,garage,indoor,campus \\
      --frames 1000 --seed 0 --out data/ikap [--workers 2] [--worlds-per-env 4] \\
      [--resolution 160x90] [--scenes office.sdf scenes/] [--backend ray [--address ADDR]]
  python -m ikap_drake.data info data/ikap [--json]

`generate` builds --worlds-per-env seeded worlds of each env, drives a Dubins
car (turning radius 1 m, 1 m/s) through each, renders a depth frame every
0.5 m with a Drake RgbdSensor and stores frames, poses, goals, world files and
ESDF maps (format: docs/worlds-and-data.md, "On disk"). --scenes adds one env per
scene file (.sdf, .urdf, .dmd.yaml; a folder: each such file in it), named by
the file, and without --envs the scenes are all the envs. --frames counts frames PER ENV. An
interrupted run resumes when the same command is run again: finished files
are kept, and missing, corrupted or foreign ones are made again. --backend ray
runs the worlds as Ray tasks (a local Ray instance, or the cluster at
--address; docs/cluster.md) and gives the same bytes; a run resumes on either
backend.

`info` checks every file against the manifest (present, SHA-256, identity),
lists each one that is not finished and verified, and exits with status 0
for a complete dataset, 1 for an incomplete or damaged one and 2 for a
manifest it cannot use.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

from ikap_drake._backends import BACKENDS
from ikap_drake.cli_types import (env_names, float_in, int_in, non_negative_int, positive_int,
                                  resolution)
from ikap_drake.data._generate import DEFAULT_ENVS, MAX_FRAMES_PER_ENV, generate
from ikap_drake.data._manifest import (file_problem, file_records, open_manifest,
                                       settings_digest, unverifiable_warning)
from ikap_drake.systems import DepthCameraConfig
from ikap_drake.worlds import DEFAULT_WORLD_SIZE, MAX_WORLD_SIZE, SCENE_SUFFIXES, load_scene


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m ikap_drake.data", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    gen = commands.add_parser("generate", help="generate or resume a dataset")
    gen.add_argument("--envs", type=env_names, default=None,
                     help="comma-separated env names (default: all four; none with --scenes)")
    gen.add_argument("--scenes", type=Path, nargs="+", default=[],
                     help="scene files or folders of them, one env each")
    gen.add_argument("--frames", type=int_in(1, MAX_FRAMES_PER_ENV), default=1000,
                     help=f"frames PER ENV, at most {MAX_FRAMES_PER_ENV:,} (default 1000)")
    gen.add_argument("--seed", type=non_negative_int, default=0,
                     help="base seed of the worlds (default 0)")
    gen.add_argument("--out", type=Path, required=True, help="dataset directory")
    gen.add_argument("--workers", type=positive_int, default=1,
                     help="processes, each with its own Drake Diagram (default 1)")
    gen.add_argument("--worlds-per-env", type=positive_int, default=4,
                     help="distinct worlds per env (default 4)")
    gen.add_argument("--resolution", type=resolution, default=(160, 90),
                     help="depth image WIDTHxHEIGHT (default 160x90; the paper: 640x360)")
    gen.add_argument("--world-size", type=float_in(8.0, MAX_WORLD_SIZE),
                     default=DEFAULT_WORLD_SIZE,
                     help=f"side of each square world in meters, 8 to {MAX_WORLD_SIZE:g} "
                          f"(default {DEFAULT_WORLD_SIZE:g})")
    gen.add_argument("--shard-size", type=positive_int, default=256,
                     help="frames per shard (default 256)")
    gen.add_argument("--backend", choices=BACKENDS, default="local",
                     help="where the worlds run: this machine's processes (default) or Ray "
                          "tasks (pip install -e \".[ray]\")")
    gen.add_argument("--address", help="with --backend ray: the Ray cluster to join "
                                       "(default: a local Ray instance on 127.0.0.1)")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    info = commands.add_parser("info", help="summarise a dataset")
    info.add_argument("dir", type=Path, help="dataset directory")
    info.add_argument("--json", action="store_true", help="print JSON only")
    return parser


def _scene_files(paths: list[Path]) -> list[Path]:
    """The scene files of ``paths``: files as given, folders' scene files sorted."""
    files = []
    for path in paths:
        files += (sorted(p for p in path.iterdir()
                         if p.is_file() and p.name.endswith(SCENE_SUFFIXES))
                  if path.is_dir() else [path])
    return files


def _problems(root: Path, manifest: dict, settings) -> dict[str, str]:
    """{file: problem} of every file that is not finished and verified."""
    digest = settings_digest(settings)
    problems = {record.file: file_problem(root, manifest, record, digest)
                for record in file_records(manifest)}
    return {file: problem for file, problem in problems.items() if problem}


def _summary(root: Path, manifest: dict, problems: dict[str, str]) -> dict:
    settings = manifest["settings"]
    worlds = Counter(w["env"] for w in manifest["worlds"])
    frames = Counter()
    done = Counter()
    for shard in manifest["shards"]:
        env = manifest["worlds"][shard["world_id"]]["env"]
        frames[env] += shard["num_frames"]
        done[env] += 0 if shard["file"] in problems else shard["num_frames"]
    size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    camera = settings["camera"]
    return {"dir": str(root), "complete": not problems,
            "frames": manifest["num_frames"], "frames_done": sum(done.values()),
            "bytes": size, "resolution": f"{camera['width']}x{camera['height']}",
            "seed": settings["seed"],
            "envs": {env: {"worlds": worlds[env], "frames": frames[env],
                           "frames_done": done[env]} for env in worlds},
            "problems": problems}


def _print_summary(summary: dict) -> None:
    print(f"{summary['dir']}: {summary['frames_done']}/{summary['frames']} frames, "
          f"{summary['resolution']} depth, seed {summary['seed']}, "
          f"{summary['bytes'] / 1e6:.1f} MB, {'complete' if summary['complete'] else 'INCOMPLETE'}")
    print("| env | worlds | frames | done |\n| --- | ---: | ---: | ---: |")
    for env, row in summary["envs"].items():
        print(f"| {env} | {row['worlds']} | {row['frames']} | {row['frames_done']} |")
    for file, problem in summary["problems"].items():
        print(f"{file}: {problem}")


def summarize(root: Path) -> dict:
    """What ``data info`` reports: the dataset at ``root`` with every file
    checked (``summary["problems"]``: {file: "unfinished" | "missing" |
    "corrupted" | "foreign"}); DatasetError for a manifest it cannot use."""
    manifest, settings = open_manifest(root)
    warning = unverifiable_warning(root, manifest)
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    return _summary(root, manifest, _problems(root, manifest, settings))


def _info(root: Path, json_only: bool) -> int:
    summary = summarize(root)
    if not json_only:
        _print_summary(summary)
    print(json.dumps(summary))
    problems = summary["problems"]
    if not problems:
        return 0
    listed = ", ".join(f"{file} {problem}" for file, problem in list(problems.items())[:3])
    print(f"{root}: {len(problems)} file(s) not finished and verified ({listed}"
          f"{', ...' if len(problems) > 3 else ''}); re-run the same `python -m ikap_drake.data "
          "generate` command to make them", file=sys.stderr)
    return 1


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            return _info(args.dir, args.json)
        width, height = args.resolution
        scenes = tuple(load_scene(path) for path in _scene_files(args.scenes))
        envs = args.envs if args.envs is not None else () if scenes else DEFAULT_ENVS
        start = time.perf_counter()
        manifest = generate(args.out, envs=envs, scenes=scenes, frames_per_env=args.frames,
                            seed=args.seed, workers=args.workers,
                            worlds_per_env=args.worlds_per_env,
                            camera=DepthCameraConfig(width=width, height=height),
                            world_size=args.world_size, shard_size=args.shard_size,
                            progress=not args.quiet, backend=args.backend,
                            address=args.address)
    except ValueError as error:
        parser.error(str(error))
    except KeyboardInterrupt:
        print("interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    seconds = time.perf_counter() - start
    summary = _summary(args.out, manifest, {})
    summary["seconds"] = round(seconds, 3)
    _print_summary(summary)
    print(json.dumps(summary))
    return 0
