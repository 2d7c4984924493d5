"""Run a scenario file: one closed-loop episode described by one YAML document.

commands:
  run SCENARIO.yaml  builds the scenario's world, planner, controller and loop,
                     runs its episode and writes into --out episode.png (top
                     down), episode.json (the scenario, the planner file and the
                     episode's summary) and episode.html (the Meshcat replay);
                     prints one line per file and the outcome
  print-scenario     prints the default scenario as YAML, every field with its
                     default, to start a file from

A scenario holds world (family, seed, size, or file), planner (ikap, iplanner,
a planner file or null for a straight line), closed_loop (the
ClosedLoopConfig: controller pid, mpc or package.module:name; plant, rates,
camera, monitor, sensor models), episode (start [x, y, yaw] and goal [x, y], or sample: true
with a seed; max_time) and python_path (folders searched first for a
controller's module). Relative paths are taken from the scenario file's
folder. --set FIELD=VALUE changes any field after the file is read, with a
dotted name for nested ones (numbers, none for null, true/false, lists as
1,2,0.5, a nested config as a JSON object or, for a sensor model, a preset's
name: realsense_d435i, latency_100ms, vio_drift).

examples:
  python -m ikap_drake.diagrams run examples/scenarios/forest_mpc.yaml --out runs/forest_mpc
  python -m ikap_drake.diagrams run examples/scenarios/forest_mpc.yaml \\
      --set closed_loop.controller=pid --set episode.seed=3 --set world.size=20
  python -m ikap_drake.diagrams run examples/scenarios/forest_mpc.yaml \\
      --set closed_loop.depth_noise=realsense_d435i --set closed_loop.latency=latency_100ms
  python -m ikap_drake.diagrams print-scenario > my_scenario.yaml
"""

from __future__ import annotations

import argparse
import difflib
import sys
import typing
from pathlib import Path

import yaml

from ikap_drake.cli_types import output_dir, parse_value
from ikap_drake.configs import Config, read_data
from ikap_drake.diagrams._scenario import Scenario, run_scenario
from ikap_drake.systems import preset_names

__all__ = ["main"]


def _assignment(text: str) -> tuple[tuple[str, ...], object]:
    """``--set FIELD=VALUE`` -> (the field's dotted name split, its value)."""
    name, equals, value_text = text.partition("=")
    if not equals or not name.strip():
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, e.g. episode.max_time=20, "
                                         f"got {text!r}")
    keys, cls, hint = tuple(name.strip().split(".")), Scenario, None
    for depth, key in enumerate(keys):
        if cls is None:
            raise argparse.ArgumentTypeError(f"{'.'.join(keys[:depth])} has no fields, "
                                             f"got {name.strip()!r}")
        hints = typing.get_type_hints(cls)
        if key not in hints:
            close = difflib.get_close_matches(key, hints, n=3, cutoff=0.6)
            valid = f"did you mean {' or '.join(close)}?" if close else \
                f"valid: {', '.join(hints)}"
            raise argparse.ArgumentTypeError(f"unknown field {'.'.join(keys[:depth + 1])!r} "
                                             f"of {cls.__name__}; {valid}")
        hint = hints[key]
        cls = next((member for member in (hint, *typing.get_args(hint))
                    if isinstance(member, type) and issubclass(member, Config)), None)
    try:
        if cls is None:
            value = parse_value(value_text, hint)
        elif value_text.strip() in preset_names(cls):  # a sensor model's preset
            value = value_text.strip()
        else:  # a nested config: a JSON object (or null where it may be None)
            value = parse_value(value_text, dict | None if type(None) in typing.get_args(hint)
                                else dict)
    except argparse.ArgumentTypeError as error:
        raise argparse.ArgumentTypeError(f"{name.strip()}: {error}") from None
    return keys, list(value) if isinstance(value, tuple) else value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m ikap_drake.diagrams", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    run = commands.add_parser("run", help="run a scenario file's episode",
                              description="Runs the episode of SCENARIO (see python -m "
                                          "ikap_drake.diagrams --help).")
    run.add_argument("scenario", type=Path, metavar="SCENARIO",
                     help="a scenario file (YAML, or JSON named .json)")
    run.add_argument("--out", metavar="DIR",
                     help="output folder (default runs/<the scenario file's name>)")
    run.add_argument("--set", metavar="FIELD=VALUE", type=_assignment, action="append",
                     default=[], help="set a field after the file is read (repeatable), e.g. "
                                      "episode.max_time=20 or closed_loop.camera.width=80")
    run.add_argument("--no-replay", action="store_true",
                     help="no Meshcat and no episode.html")
    commands.add_parser("print-scenario", help="print the default scenario as YAML")
    return parser


def _load(args: argparse.Namespace) -> Scenario:
    """The scenario file with the --set changes; ValueError naming the file."""
    data = read_data(args.scenario)  # its errors name the file
    try:
        data = Scenario.from_dict(data, where="Scenario").to_dict()
        for keys, value in args.set:
            node = data
            for key in keys[:-1]:
                if not isinstance(node.get(key), dict):  # a null config: from its defaults
                    node[key] = {}
                node = node[key]
            node[keys[-1]] = value
        return Scenario.from_dict(data, where="Scenario")
    except ValueError as error:
        raise ValueError(f"{args.scenario}: {error}") from None


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "print-scenario":
        print(yaml.safe_dump(Scenario().to_dict(), sort_keys=False), end="")
        return 0
    try:
        scenario = _load(args)
        out = output_dir(args.out or str(Path("runs") / args.scenario.stem))
    except argparse.ArgumentTypeError as error:
        parser.error(f"--out: {error}")
    except ValueError as error:
        parser.error(str(error))
    try:
        run = run_scenario(scenario, folder=args.scenario.parent, replay=not args.no_replay)
    except ValueError as error:
        parser.error(f"{args.scenario}: {error}")
    except KeyboardInterrupt:
        print("interrupted; nothing was written", file=sys.stderr)
        return 130
    for path in run.write(out):
        print(f"wrote {path}")
    result = run.result
    print(f"{result.reason}; {result.time:.1f} s simulated in {result.wall_time:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
