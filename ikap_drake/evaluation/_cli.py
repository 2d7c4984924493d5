"""The paper's experiments (iKap, Sec. IV) on evaluation worlds in Drake.

commands:
  tracking     Table I: N depth/goal pairs (default 200, 50 per env); each
               planner plans once per pair and PID and MPC track the plan open
               loop on the kinematic bicycle (the planners' R_min and speed
               limit); mean tracking error
               per controller x planner x env and the relative change of each
               planner against the baseline
  radius       tracking error against the bicycle's minimum turning radius
               (max steering swept, R_min 0.5-3 m), both controllers
  navigation   Table II (protocol v1): closed-loop start/goal episodes with
               rendered depth, the planner at 10 Hz, MPC (and PID with --pid);
               success per env and every failure classified (collision,
               deadlock, untrackable, timeout), SPL; with the controls
               straight, blind:iKap and oracle as rows
  navigation-v2
               Table II (protocol v2): pairs 5-15 m apart stratified in 1 m
               bins, detour <= 1.25x, time limit scaled to the path; success
               per distance bin besides
  transfer     the Dubins-trained planners on the Dubins plant and on the
               bicycle (equal R_min), both controllers: tracking and success
  qualitative  the paper's Fig. 5 cases as top-down PNGs: a star-shaped goal
               sequence, a U-turn, an obstacle course
  all          every command above into OUT/ (the shipped planners of
               training seed 0, or the --planners files); with the shipped
               planners also tracking, navigation and navigation-v2 for each
               other training seed s into OUT/seed<s>/ (--seeds, default
               0,1,2; the straight and oracle episodes run once) and the
               summary over seeds into OUT/seeds/; OUT/report.md with the
               paper comparison and the claims on the mean over seeds
  seeds        the spread over training seeds: Table I and Table II of the
               evaluation folders given with --runs (one per seed, the same
               worlds and pairs) side by side, with means and min-max, into
               OUT/seeds/ (what all writes for its seeds)
  report       the summaries, tables and report.md of an evaluation folder
               computed again from its results.json files (their records and
               the worlds rebuilt from the seeds), running no episode: OUT's
               and its seed<s>/ commands, OUT/seeds/ and OUT/report.md
  freeze       the freeze record of the locked test split into OUT/freeze.json
               and OUT/FREEZE.md: the code's SHA-256, the planners of --seeds,
               the configs of tracking, navigation and navigation-v2 (from the
               same flags as a run), the world draws --draws and the claims
  claims       the frozen claims judged on the test runs --runs LABEL=DIR (one
               folder per draw, as all --split test writes it) into
               OUT/claims.md and OUT/claims.json

The test split is locked: --split test runs only with --freeze FILE, only
the frozen code, planners, commands, configs and draws (all runs the frozen
commands). A freeze record is written once per folder; a changed method gets
a new record, in another folder, on fresh draws.

Each command writes OUT/<command>/ (results.json, table.md, PNGs) and keeps
every finished episode in OUT/episodes.jsonl: the same command again resumes
(and commands and seeds share episodes); --restart runs this command's
episodes again and keeps the others' (one evaluation at a time writes into a
folder: a second one is refused while the first runs). Planners
default to the shipped ikap_drake/checkpoints/{iplanner,ikap}_cpu.pt
(training seed 0; --seeds picks others, *_cpu_seed<s>.pt); --planners takes
NAME=PATH (or PATH) items to evaluate your own. Worlds come from
world_seed(--seed, env, k, split="eval"), disjoint from the training worlds.
--scenes adds one env per scene file (.sdf, .urdf, .dmd.yaml, .yaml; a
folder: each such file in it), named by the file, and without --envs the
scenes are all the envs: a scene env's worlds are the scene itself, each
with its own draws of pairs (their seeds as a family's worlds').
--backend ray runs the episodes as Ray tasks (a local Ray instance, or the
cluster at --address; docs/cluster.md) with the same records, and shares
OUT/episodes.jsonl with the local backend.

examples:
  python -m ikap_drake.evaluation all --out results
  python -m ikap_drake.evaluation all --seeds 0 --out /tmp/eval      # seed 0 only
  python -m ikap_drake.evaluation tracking --quick --out /tmp/eval
  python -m ikap_drake.evaluation navigation --pid --planners mine=runs/x/planner.pt iKap=ikap.pt
  python -m ikap_drake.evaluation navigation-v2 --scenes office.sdf --distance 3,9 --out /tmp/eval
  python -m ikap_drake.evaluation seeds --runs s0=results/evaluation s1=results/evaluation/seed1 \
      --out results/evaluation
  python -m ikap_drake.evaluation report --out results/evaluation
  python -m ikap_drake.evaluation freeze --draws 0,1,2 --out results/test
  python -m ikap_drake.evaluation all --split test --seed 0 --freeze results/test/freeze.json \
      --out results/test/draw0
  python -m ikap_drake.evaluation claims --freeze results/test/freeze.json \
      --runs d0=results/test/draw0 d1=results/test/draw1 d2=results/test/draw2 --out results/test
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import shlex
import subprocess
import sys
import time
from pathlib import Path

import torch

import ikap_drake
from ikap_drake._backends import BACKENDS, import_ray
from ikap_drake._files import FolderInUse, lock_folder, write_atomic
from ikap_drake.cli_types import (env_names, non_negative_int, output_dir, positive_float,
                                  positive_int)
from ikap_drake.diagrams import CONTROLLERS, controller_factory, is_controller_name
from ikap_drake.evaluation import _plots, _report
from ikap_drake.evaluation._config import ENVS, default_configs
from ikap_drake.evaluation._freeze import (FROZEN_COMMANDS, check_frozen, claims_markdown,
                                           freeze_markdown, freeze_record, judge_claims,
                                           load_freeze, read_runs)
from ikap_drake.evaluation._experiments import (choose_baseline, run_navigation,
                                                run_qualitative, run_radius, run_tracking,
                                                run_transfer, summarise_again)
from ikap_drake.evaluation._planners import (SHIPPED_SEEDS, parse_planner_specs,
                                             shipped_planner_specs)
from ikap_drake.evaluation._runner import Runner
from ikap_drake.evaluation._scenarios import SPLITS
from ikap_drake.evaluation._seeds import SEED_COMMANDS, seed_summary, summarise_seeds
from ikap_drake.worlds import SCENE_SUFFIXES, World, load_scene

__all__ = ["COMMANDS", "main"]

COMMANDS = ("tracking", "radius", "navigation", "navigation-v2", "transfer", "qualitative")
WITH_CONTROLS = ("navigation", "navigation-v2")
"""The commands that also run the control planners; the others skip them."""
WITH_SEEDS = ("all", "freeze", *SEED_COMMANDS)
"""The commands that take ``--seeds`` (training seeds of the shipped planners)."""
_RUN = {"tracking": run_tracking, "radius": run_radius, "navigation": run_navigation,
        "navigation-v2": run_navigation, "transfer": run_transfer, "qualitative": run_qualitative}


def _figures(command: str, result: dict) -> dict[str, bytes]:
    if command == "tracking":
        return {"errors.png": _plots.tracking_figure(result),
                "examples.png": _plots.tracking_examples_figure(result)}
    if command == "radius":
        return {"radius.png": _plots.radius_figure(result)}
    if command in ("navigation", "navigation-v2"):
        return {"outcomes.png": _plots.navigation_outcomes_figure(result),
                "paths.png": _plots.navigation_paths_figure(result)}
    if command == "transfer":
        return {"transfer.png": _plots.transfer_figure(result)}
    return {f"{scene['scene']['name']}.png": _plots.scene_figure(scene)
            for scene in result["scenes"]}


def _radii(text: str) -> tuple[float, ...]:
    try:
        return tuple(positive_float(item) for item in text.split(",") if item.strip())
    except argparse.ArgumentTypeError as error:
        raise argparse.ArgumentTypeError(f"turning radii must be comma-separated positive "
                                         f"meters, e.g. 0.5,1.46,3: {error}") from None


def _navigation_pairs(text: str, scenes: tuple[World, ...]) -> dict[str, int]:
    """``--navigation-pairs``: {env: pairs} of the families and ``scenes``."""
    names = (*ENVS, *(scene.family for scene in scenes))
    pairs = {}
    for item in text.split(","):
        env, separator, count = item.strip().partition("=")
        if not separator or env not in names or env in pairs:
            raise ValueError(f"navigation pairs must be ENV=COUNT items with distinct envs "
                             f"among {', '.join(names)}, e.g. forest=17,garage=23; got "
                             f"{text!r}")
        try:
            pairs[env] = positive_int(count)
        except argparse.ArgumentTypeError as error:
            raise ValueError(f"--navigation-pairs {env}: {error}") from None
    return pairs


def _scenes(paths: list[Path]) -> tuple[World, ...]:
    """The worlds of the scene files ``paths`` (files as given, folders'
    scene files sorted by name)."""
    files = []
    for path in paths:
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file()
                           and p.name.endswith(SCENE_SUFFIXES))
            if not found:
                raise ValueError(f"scene folder {path}: holds no scene file "
                                 f"({', '.join(SCENE_SUFFIXES)})")
            files += found
        else:
            files.append(path)
    return tuple(load_scene(path) for path in files)


def _distance(text: str) -> tuple[float, float]:
    """``--distance MIN,MAX``: start-goal distances, meters."""
    try:
        low, high = (positive_float(item) for item in text.split(","))
    except (ValueError, argparse.ArgumentTypeError):
        low = high = math.nan
    if not low <= high:
        raise argparse.ArgumentTypeError(f"the distance must be MIN,MAX positive meters with "
                                         f"MIN <= MAX, e.g. 3,9; got {text!r}")
    return low, high


def _controller(text: str) -> str:
    """``--controllers`` item: a built-in controller or an importable factory."""
    name = text.strip()
    if not is_controller_name(name):
        raise argparse.ArgumentTypeError(f"controllers are {', '.join(CONTROLLERS)} or a tracker "
                                         f"factory's import path package.module:name, got "
                                         f"{text!r}")
    if name not in CONTROLLERS:
        try:
            controller_factory(name)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
    return name


def _max_detour(text: str) -> float | None:
    if text.strip().lower() == "none":
        return None
    value = positive_float(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"the detour cap must be >= 1 (a grid path is never "
                                         f"shorter than the straight line) or 'none', got "
                                         f"{text!r}")
    return value


_UNSET = object()


def _run_folder(text: str) -> tuple[str, Path]:
    """``--runs LABEL=DIR``: one seed's evaluation folder."""
    label, equals, folder = text.partition("=")
    if not equals or not label.strip() or not folder.strip():
        raise argparse.ArgumentTypeError(f"expected LABEL=DIR, e.g. s1=results/evaluation/seed1, "
                                         f"got {text!r}")
    return label.strip(), Path(folder.strip())


def _seed_list(text: str) -> tuple[int, ...]:
    """``--seeds 0,1,2``: distinct training seeds of the shipped planners, sorted."""
    try:
        seeds = [non_negative_int(item.strip()) for item in text.split(",")]
    except argparse.ArgumentTypeError:
        seeds = []
    if not seeds or len(set(seeds)) != len(seeds) or not set(seeds) <= set(SHIPPED_SEEDS):
        raise argparse.ArgumentTypeError(
            f"training seeds must be distinct comma-separated seeds of the shipped planners, "
            f"among {','.join(map(str, SHIPPED_SEEDS))}, e.g. 0,1; got {text!r}")
    return tuple(sorted(seeds))


def _draw_list(text: str) -> tuple[int, ...]:
    """``--draws 0,1,2``: distinct world draws, sorted."""
    try:
        draws = [non_negative_int(item.strip()) for item in text.split(",")]
    except argparse.ArgumentTypeError:
        draws = []
    if not draws or len(set(draws)) != len(draws):
        raise argparse.ArgumentTypeError(f"world draws must be distinct comma-separated "
                                         f"non-negative integers, e.g. 0,1,2; got {text!r}")
    return tuple(sorted(draws))


def _claims(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``claims``: the frozen claims judged on the ``--runs`` draws."""
    if args.freeze is None or not args.runs:
        parser.error("claims needs --freeze FILE and --runs LABEL=DIR for the test draws")
    try:
        record = load_freeze(args.freeze)
        runs = read_runs([folder for _, folder in args.runs], record)
        rows = judge_claims(record, runs)
        _check_out(args.out)
    except ValueError as error:
        parser.error(str(error))
    try:
        with lock_folder(args.out, "evaluation"):
            _write_json(args.out / "claims.json", {"freeze": str(args.freeze),
                                                   "runs": [str(f) for _, f in args.runs],
                                                   "claims": rows})
            write_atomic(args.out / "claims.md", claims_markdown(rows, len(runs)).encode())
    except FolderInUse as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    print(claims_markdown(rows, len(runs)), end="")
    return 0


def _test_split(args: argparse.Namespace, evaluations: list[tuple], configs: dict) -> None:
    """Writes the freeze record (``freeze``) or checks a ``--split test`` run
    against it.

    Raises:
        ValueError: for a test run that is not the frozen one, in one line.
    """
    if any(label is None for label, *_ in evaluations):
        raise ValueError("the test split evaluates the shipped planners of --seeds, not "
                         "--planners files")
    planners = {int(label[1:]): specs for label, _, _, specs, *_ in evaluations}
    if args.command == "freeze":
        if args.draws is None:
            raise ValueError("freeze needs --draws, the world draws of the test split, e.g. "
                             "0,1,2")
        if (args.out / "freeze.json").exists():
            raise ValueError(f"{args.out / 'freeze.json'} exists: a freeze record is written "
                             f"once; a changed method gets a new folder and fresh --draws")
        record = freeze_record(planners, configs, args.draws, _git_commit())
        with lock_folder(args.out, "evaluation"):
            _write_json(args.out / "freeze.json", record)
            write_atomic(args.out / "FREEZE.md", freeze_markdown(record).encode())
        print(json.dumps({"out": str(args.out / "freeze.json"), "draws": record["draws"],
                          "code_sha256": record["code_sha256"]}))
        return
    if args.freeze is None:
        raise ValueError("the test split is locked: give --freeze FILE, the record that "
                         "'python -m ikap_drake.evaluation freeze' wrote")
    commands = {command for _, _, chosen, *_ in evaluations for command in chosen}
    check_frozen(load_freeze(args.freeze), planners, configs, sorted(commands), args.seed)


def _seeds(parser: argparse.ArgumentParser, args: argparse.Namespace, command_line: str) -> int:
    """``seeds``: the summary over seeds of the ``--runs`` folders."""
    runs = dict(args.runs or ())
    if len(runs) < 2 or len(runs) != len(args.runs or ()):
        parser.error("seeds needs --runs LABEL=DIR for two or more evaluation folders, with "
                     "distinct labels")
    try:
        summary = {"command": "seeds", "command_line": command_line, **seed_summary(runs)}
        _check_out(args.out)
    except ValueError as error:
        parser.error(str(error))
    folder = args.out / "seeds"
    try:
        with lock_folder(args.out, "evaluation"):
            _write_json(folder / "results.json", summary)
            write_atomic(folder / "table.md", _report.seeds_markdown(summary).encode())
    except FolderInUse as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    print(json.dumps({"out": str(folder), "runs": list(runs)}))
    return 0


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"cannot read {path}: {error}") from None


def _report_again(out: Path, command_line: str) -> list[Path]:
    """``report``: OUT's results, tables, summary over seeds and report.md
    computed again from its results.json files; returns the folders written."""
    folders = [out, *sorted(path for path in out.glob("seed[0-9]*") if path.is_dir())]
    written, results = [], {}
    for folder in folders:
        for command in COMMANDS:
            path = folder / command / "results.json"
            if not path.is_file():
                continue
            result = summarise_again(command, _read_json(path))
            _write_json(path, result)
            write_atomic(path.parent / "table.md", _report.markdown(command, result).encode())
            results.setdefault(folder.resolve(), {})[command] = result
            written.append(path.parent)
    seeds = None
    if (out / "seeds" / "results.json").is_file():
        old = _read_json(out / "seeds" / "results.json")
        runs = old["runs"]
        chosen = {label: {command: result for command, result in
                          results.get(Path(folder).resolve(), {}).items()
                          if command in SEED_COMMANDS} for label, folder in runs.items()}
        seeds = {"command": "seeds", "command_line": old["command_line"],
                 **summarise_seeds(chosen, runs)}
        _write_json(out / "seeds" / "results.json", seeds)
        write_atomic(out / "seeds" / "table.md", _report.seeds_markdown(seeds).encode())
        written.append(out / "seeds")
    if (out / "summary.json").is_file() and results.get(out.resolve()):
        summary = _read_json(out / "summary.json")
        write_atomic(out / "report.md", _report.report(
            results[out.resolve()], command_line=summary["command_line"],
            timings=summary["timings"], seeds=seeds, summarised_by=command_line).encode())
        written.append(out / "report.md")
    return written


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m ikap_drake.evaluation", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add = parser.add_argument
    add("command", choices=[*COMMANDS, "all", "seeds", "report", "freeze", "claims"],
        help="the experiment (see above)")
    add("--out", type=Path, default=Path("runs/evaluation"),
        help="output folder (default runs/evaluation)")
    add("--planners", nargs="+", metavar="NAME=PATH",
        help="planner files to compare (NAME=PATH or PATH) and controls for the navigation "
             "tables: 'straight', 'oracle', 'grid-oracle', 'blind:NAME' or 'blind:PATH' "
             "(default: the shipped iPlanner and iKap, straight, blind:iKap, oracle)")
    add("--baseline", metavar="NAME",
        help="the planner the others are compared with (default: the one of kind "
             "'iplanner', else the first)")
    add("--seed", type=non_negative_int, default=0,
        help="draws the evaluation worlds and pairs (default 0; the planners' training seeds "
             "are --seeds)")
    add("--seeds", type=_seed_list, metavar="TRAINING_SEEDS",
        help="the training seeds of the shipped planners to evaluate on the same worlds, "
             "e.g. 0,1,2 (all, tracking, navigation, navigation-v2; default: every shipped "
             "seed for all, 0 for the others; not with --planners): seed 0 writes OUT/, seed "
             "s OUT/seed<s>/, two or more the summary OUT/seeds/")
    add("--split", choices=SPLITS, default="eval",
        help="'eval' (default): the evaluation worlds, the development record; 'dev': a "
             "third set of worlds for developing a protocol without looking at the "
             "evaluation worlds; 'test': the locked split (needs --freeze)")
    add("--freeze", type=Path, metavar="FILE",
        help="the freeze record (freeze.json) a --split test run or claims checks against")
    add("--draws", type=_draw_list, metavar="SEEDS",
        help="freeze: the world draws (--seed values) of the test split, e.g. 0,1,2")
    add("--quick", action="store_true", help="the small CI version (seconds to a minute each)")
    add("--workers", type=positive_int, default=2,
        help="processes, each building its own Diagrams, or Ray tasks at once (default 2)")
    add("--backend", choices=BACKENDS, default="local",
        help="where the episodes run: this machine's processes (default) or Ray tasks "
             "(pip install -e \".[ray]\")")
    add("--address", help="with --backend ray: the Ray cluster to join (default: a local "
                          "Ray instance on 127.0.0.1)")
    add("--envs", type=env_names,
        help="comma-separated subset of the four envs (default: all four; none with --scenes)")
    add("--scenes", type=Path, nargs="+", default=[], metavar="FILE_OR_FOLDER",
        help="scene files (.sdf, .urdf, .dmd.yaml, .yaml) or folders of them, one env each, "
             "named by the file")
    add("--pairs", type=positive_int,
        help="tracking pairs in total, dealt equally to the envs (default 50 per env; quick "
             "1)")
    add("--radii", type=_radii, help="R_min values of the radius sweep, meters (default "
                                     "0.5,0.75,1,R_min,2,3 with the planners' R_min)")
    add("--navigation-pairs", metavar="ENV=COUNT,...",
        help="pairs per env, e.g. forest=17,garage=23,indoor=31,campus=29 (the default; a "
             "scene 25)")
    add("--max-time", type=positive_float,
        help="navigation time limit per episode, simulated seconds (default 40)")
    add("--distance", type=_distance, metavar="MIN,MAX",
        help="navigation and navigation-v2: straight-line start-goal distances, meters "
             "(default 6,12; v2 5,15; quick 2.5,5)")
    add("--v2-pairs", type=positive_int,
        help="navigation-v2: pairs per env (default 25)")
    add("--max-detour", type=_max_detour, default=_UNSET,
        help="navigation-v2: the cap on grid path / straight line, >= 1 or 'none' "
             "(default 1.25)")
    add("--people", type=non_negative_int, default=0, metavar="N",
        help="navigation and navigation-v2: N walking people in every episode, the first "
             "crossing the start-goal segment, on the same pairs (default 0: static)")
    add("--pid", action="store_true", help="navigation: also run the PID")
    add("--controllers", nargs="+", type=_controller, metavar="CONTROLLER",
        help="the controllers of every experiment: pid, mpc or a tracker factory's import "
             "path, e.g. mypkg.trackers:PurePursuit (a LeafSystem class taking the plant's "
             "VehicleModel; see docs/systems-and-diagrams.md) (default: pid and mpc, "
             "navigation mpc and with --pid also pid)")
    add("--no-recovery", action="store_true",
        help="closed-loop experiments without the planners' collision-aware recovery "
             "(and its detours)")
    add("--restart", action="store_true",
        help="run this command's episodes again (of the planners and seeds given), though "
             "OUT/episodes.jsonl holds them; the other cached episodes are kept")
    add("--runs", nargs="+", type=_run_folder, metavar="LABEL=DIR",
        help="seeds: the evaluation folders of the seeds, e.g. s0=results/evaluation; "
             "claims: the test draws' folders, e.g. d0=results/test/draw0")
    add("--quiet", action="store_true", help="no progress bars")
    return parser


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True, cwd=Path(ikap_drake.__file__).parent,
                              timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def _json_safe(value):
    """NaN and inf -> None, so the files are strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(item) for item in value]
    return value


def _write_json(path: Path, data: dict) -> None:
    write_atomic(path, (json.dumps(_json_safe(data), indent=1, allow_nan=False) + "\n").encode())


def _check_out(out: Path) -> None:
    try:
        output_dir(str(out))
    except argparse.ArgumentTypeError as error:
        raise ValueError(f"--out: {error}") from None
    cache = out / "episodes.jsonl"
    if cache.exists() and not cache.is_file():
        raise ValueError(f"--out: {cache} is not a file; remove it or give another folder")


def _training_seeds(args: argparse.Namespace) -> tuple[int, ...] | None:
    """The shipped planners' training seeds to run (None: the --planners files).

    Raises:
        ValueError: --seeds with another command, with --planners, or
            (``all``) without seed 0.
    """
    if args.seeds is None:
        return None if args.planners else SHIPPED_SEEDS if args.command in ("all", "freeze") \
            else (0,)
    if args.command not in WITH_SEEDS:
        raise ValueError(f"--seeds (training seeds of the shipped planners) runs with "
                         f"{', '.join(WITH_SEEDS)}, not {args.command}")
    if args.planners:
        raise ValueError("--seeds picks the training seeds of the shipped planners, and "
                         "--planners names other planner files: give one of them (--seed "
                         "draws the evaluation worlds)")
    if args.command in ("all", "freeze") and 0 not in args.seeds:
        raise ValueError(f"{args.command} --seeds must include 0: seed 0 runs every command into OUT/, "
                         f"each other seed {', '.join(SEED_COMMANDS)} into OUT/seed<s>/")
    return args.seeds


def _evaluations(args: argparse.Namespace, seeds: tuple[int, ...] | None) -> list[tuple]:
    """(label, folder, commands, planners) of each evaluation: the --planners
    files into OUT/ (label None), or each training seed's shipped planners
    (label ``s<seed>``): seed 0 into OUT/, seed s into OUT/seed<s>/ (only
    :data:`SEED_COMMANDS`)."""
    if args.command == "freeze" or (args.command == "all" and args.split == "test"):
        commands = FROZEN_COMMANDS
    else:
        commands = COMMANDS if args.command == "all" else (args.command,)
    if seeds is None:
        return [(None, args.out, commands, parse_planner_specs(args.planners))]
    evaluations = []
    for seed in seeds:
        folder, chosen = (args.out, commands) if seed == 0 else (
            args.out / f"seed{seed}", tuple(c for c in commands if c in SEED_COMMANDS))
        evaluations.append((f"s{seed}", folder, chosen, shipped_planner_specs(seed)))
    return evaluations


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    command_line = "python -m ikap_drake.evaluation " + shlex.join(
        sys.argv[1:] if argv is None else argv)
    try:
        seeds = _training_seeds(args)
    except ValueError as error:
        parser.error(str(error))
    if args.command == "seeds":
        return _seeds(parser, args, command_line)
    if args.command == "claims":
        return _claims(parser, args)
    if args.command == "report":
        try:
            with lock_folder(args.out, "evaluation"):
                written = _report_again(args.out, command_line)
        except (FolderInUse, ValueError) as error:
            print(f"error: {error}", file=sys.stderr)
            return 1
        print(json.dumps({"out": str(args.out), "written": [str(path) for path in written]}))
        return 0
    try:
        evaluations = []
        for label, folder, commands, planners in _evaluations(args, seeds):
            learned = [spec for spec in planners if spec.is_learned]
            needs_files = [command for command in commands if command not in WITH_CONTROLS]
            if needs_files and not learned:
                raise ValueError(f"{', '.join(needs_files)} compare planner files; --planners "
                                 f"names only controls (they run in {', '.join(WITH_CONTROLS)})")
            baseline = choose_baseline(learned, args.baseline)
            evaluations.append((label, folder, commands, planners, learned, baseline))
        _, _, _, planners, learned, baseline = evaluations[0]
        robot = next((spec for spec in learned if spec.name == baseline),
                     (learned or planners)[0])
        scenes = _scenes(args.scenes)
        envs = args.envs if args.envs is not None else () if scenes else ENVS
        navigation_pairs = args.navigation_pairs and _navigation_pairs(args.navigation_pairs,
                                                                       scenes)
        configs = default_configs(quick=args.quick, envs=envs, tracking_pairs=args.pairs,
                                  turning_radii=args.radii, scenes=scenes,
                                  distance=args.distance, navigation_pairs=navigation_pairs,
                                  max_time=args.max_time, navigation_pid=args.pid,
                                  controllers=args.controllers,
                                  recovery=not args.no_recovery,
                                  profile=robot.robot_profile, v2_pairs=args.v2_pairs,
                                  people=args.people,
                                  **({} if args.max_detour is _UNSET else
                                     {"max_detour": args.max_detour}))
        running = {command for _, _, commands, *_ in evaluations for command in commands}
        for command in running & {"navigation", "navigation-v2", "transfer"}:
            configs["navigation" if command == "transfer" else command].check_scenes()
        _check_out(args.out)
        if args.backend == "ray":
            import_ray()
        elif args.address is not None:
            raise ValueError(f"--address {args.address} is for --backend ray")
        if args.command == "freeze" or args.split == "test":
            _test_split(args, evaluations, configs)
    except ValueError as error:  # also a FolderInUse of freeze
        parser.error(str(error))
    if args.command == "freeze":
        return 0
    try:
        with lock_folder(args.out, "evaluation"):
            return _evaluate(args, evaluations, configs, command_line)
    except FolderInUse as error:
        print(f"error: {error}", file=sys.stderr)
        return 1


def _evaluate(args: argparse.Namespace, evaluations: list[tuple], configs: dict,
              command_line: str) -> int:
    """Runs the evaluations into ``args.out`` (whose lock the caller holds)."""
    environment = {"ikap_drake": ikap_drake.__version__, "git_commit": _git_commit(),
                   "torch": torch.__version__, "drake": importlib.metadata.version("drake"),
                   "python": sys.version.split()[0]}
    results = {label: {} for label, *_ in evaluations}
    timings, seed_timings = {}, {}
    start = time.perf_counter()
    try:
        with Runner(workers=args.workers, cache=args.out / "episodes.jsonl",
                    restart=args.restart, progress=not args.quiet, backend=args.backend,
                    address=args.address) as runner:
            for label, root, commands, planners, learned, baseline in evaluations:
                seed_began, seed_run = time.perf_counter(), runner.stats.run
                seed_cached = runner.stats.cached
                for command in commands:
                    began, run, cached = (time.perf_counter(), runner.stats.run,
                                          runner.stats.cached)
                    chosen = planners if command in WITH_CONTROLS else learned
                    result = _RUN[command](runner, chosen, configs[command], seed=args.seed,
                                           split=args.split, baseline=baseline)
                    folder = root / command
                    name = folder.relative_to(args.out).as_posix()  # tracking, seed1/tracking
                    timings[name] = {"wall_time_s": time.perf_counter() - began,
                                     "episodes_run": runner.stats.run - run,
                                     "episodes_cached": runner.stats.cached - cached}
                    result = {"command": command, "command_line": command_line,
                              "quick": args.quick, "workers": args.workers,
                              "environment": environment, **result, "timing": timings[name]}
                    _write_json(folder / "results.json", result)
                    write_atomic(folder / "table.md", _report.markdown(command, result).encode())
                    for figure, png in _figures(command, result).items():
                        write_atomic(folder / figure, png)
                    results[label][command] = result
                    if not args.quiet:
                        print(f"{name}: {timings[name]['wall_time_s']:.1f} s -> {folder}",
                              file=sys.stderr)
                if label is not None:
                    seed_timings[label] = {"wall_time_s": time.perf_counter() - seed_began,
                                           "episodes_run": runner.stats.run - seed_run,
                                           "episodes_cached": runner.stats.cached - seed_cached}
            stats = runner.stats.to_dict()
    except KeyboardInterrupt:
        print(f"interrupted; the finished episodes are in {args.out / 'episodes.jsonl'}: run "
              f"the same command again to resume", file=sys.stderr)
        return 130
    except ValueError as error:  # pairs that cannot be drawn in a world
        print(f"error: {error}", file=sys.stderr)
        return 2
    total = time.perf_counter() - start
    ran = list(timings)
    summary = None
    if len(evaluations) >= 2:
        summary = {"command": "seeds", "command_line": command_line, **summarise_seeds(
            results, {label: folder for label, folder, *_ in evaluations})}
        _write_json(args.out / "seeds" / "results.json", summary)
        write_atomic(args.out / "seeds" / "table.md", _report.seeds_markdown(summary).encode())
    if args.command == "all":
        timings["all"] = {"wall_time_s": total, "episodes_run": stats["episodes_run"],
                          "episodes_cached": stats["episodes_cached"]}
        write_atomic(args.out / "report.md", _report.report(
            results[evaluations[0][0]], command_line=command_line, timings=timings,
            seeds=summary).encode())
        _write_json(args.out / "summary.json", {
            "command_line": command_line, "environment": environment, "timings": timings,
            **({"seeds": seed_timings} if summary else {}), "runner": stats})
    print(json.dumps(_json_safe({"out": str(args.out), "commands": ran,
                                 **({"seeds": list(seed_timings)} if summary else {}),
                                 "wall_time_s": round(total, 2), **stats})))
    return 0
