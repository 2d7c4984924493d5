"""Train an iKap (bi-level, through the differentiable MPC) or iPlanner planner.

With no arguments this runs the embedded default: it generates (once, into the
cache ``$IKAP_DRAKE_CACHE`` or ``~/.cache/ikap_drake``) a small dataset in four
procedural Drake world families, trains the ``cpu`` network preset as iKap and
writes the run into ``runs/ikap__cpu__s0``: ``checkpoint.pt``, ``planner.pt``,
``metrics.csv``, ``loss_curves.png``, ``summary.md``/``summary.json`` and
``config.json``.

Settings come from the TrainConfig defaults, then ``--config FILE`` (a JSON or
YAML object of TrainConfig fields), then the flags, then ``--set FIELD=VALUE``
(any field, e.g. ``--set profile.turning_radius=2.0``; ``--list-fields``
lists them all with their defaults). ``--set profile.model=bicycle`` trains
through the kinematic bicycle's MPC. Interrupt at any time and continue with the same
command plus ``--resume``. Multi-GPU / multi-node: launch with
``torchrun --nproc_per_node N -m ikap_drake.training ...`` (``--batch-size``
is the global batch).

examples:
  python -m ikap_drake.training
  python -m ikap_drake.training --planner iplanner
  python -m ikap_drake.training --preset paper --device cuda --data DIR --epochs 50
  python -m ikap_drake.training --set profile.turning_radius=2.0 --set mpc_state_weight=1,1,0.5
  python -m ikap_drake.training --set profile.model=bicycle --set profile.turning_radius=0.73
  python -m ikap_drake.training --config run.yaml --set profile.max_speed=none
  python -m ikap_drake.training --out runs/mine --resume
  python -m ikap_drake.training --list-fields
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import difflib
import inspect
import json
import re
import shlex
import sys
import textwrap
import typing

from ikap_drake.cli_types import (non_negative_int, parse_value, positive_float, positive_int,
                                  torch_device)
from ikap_drake.configs import Config, parse_data, read_data
from ikap_drake.planning import PRESETS, PlannerConfig
from ikap_drake.profile import RobotProfile
from ikap_drake.training._config import PLANNERS, PROFILE_FIELDS, TrainConfig
from ikap_drake.training._loop import TrainingDiverged, train

__all__ = ["config_from_args", "main"]

# The fields with a dedicated flag, and the flags' argument types (--set
# checks its values with the same types).
_FLAG_FIELDS = ("planner", "preset", "data", "out", "epochs", "max_steps", "batch_size", "lr",
                "seed", "device", "workers", "threads")
_FLAG_TYPES = {"epochs": positive_int, "max_steps": positive_int, "batch_size": int,
               "lr": positive_float, "seed": non_negative_int, "device": torch_device,
               "workers": non_negative_int, "threads": positive_int}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m ikap_drake.training", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    defaults = TrainConfig()

    def flag(name, text, none="none", **kwargs):
        """``--NAME`` for the field NAME; the help ends with the field's default
        (``none``: what None means)."""
        default = getattr(defaults, name)
        parser.add_argument("--" + name.replace("_", "-"), type=_FLAG_TYPES.get(name),
                            help=f"{text} (default: {none if default is None else default})",
                            **kwargs)

    add = parser.add_argument
    flag("planner", "ikap: bi-level, through the Dubins-car MPC; iplanner: the baseline, "
         "no MPC", choices=PLANNERS)
    flag("preset", "network preset", choices=tuple(PRESETS))
    add("--config", metavar="FILE", type=_config,
        help="TrainConfig fields: a .json file, a YAML file or a JSON object inline "
             "(see --list-fields); the flags and --set override it")
    flag("data", "dataset made by `python -m ikap_drake.data generate`",
         none="the embedded default dataset, generated into the cache once", metavar="DIR")
    flag("out", "run directory", none="runs/<planner>__<preset>__s<seed>", metavar="DIR")
    flag("epochs", "passes over the training items")
    flag("max_steps", "stop after this many optimiser steps", none="no limit")
    flag("batch_size", "items per step over all processes, >= 1")
    flag("lr", "peak AdamW learning rate")
    flag("seed", "seed of the initialisation and item order, >= 0")
    flag("device", "torch device, e.g. cpu, cuda, cuda:1")
    flag("workers", "DataLoader worker processes")
    flag("threads", "torch CPU threads", none="torch's choice")
    add("--set", metavar="FIELD=VALUE", type=_assignment, action="append", default=[],
        help="set any TrainConfig field, after the flags (repeatable): numbers, none for "
             "None, true/false, tuples as 1,1,0.1, network as a JSON object or "
             "network.FIELD=VALUE for one PlannerConfig field")
    add("--list-fields", action="store_true",
        help="list every field with its type, default and description, and exit")
    add("--resume", action="store_true",
        help="continue the run in --out from its checkpoint.pt")
    add("--quiet", action="store_true", help="no progress bars")
    return parser


def _show(value) -> str:
    """A value as ``--set`` takes it."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (tuple, list)):
        return ",".join(map(_show, value))
    if isinstance(value, dict):
        return json.dumps(value)
    if isinstance(value, Config):
        return json.dumps(value.to_dict())
    return str(value)


def _fields() -> dict:
    """``--set`` name -> type: TrainConfig's fields, ``network.<PlannerConfig
    field>``, ``profile.<RobotProfile field>`` and the older names of the
    profile's fields (:data:`~ikap_drake.training.PROFILE_FIELDS`)."""
    profile = typing.get_type_hints(RobotProfile)
    return {**typing.get_type_hints(TrainConfig),
            **{f"network.{name}": hint
               for name, hint in typing.get_type_hints(PlannerConfig).items()},
            **{f"profile.{name}": hint for name, hint in profile.items()},
            **{old: profile[new] for old, new in PROFILE_FIELDS.items()}}


def _assignment(text: str) -> tuple[str, object]:
    """``--set FIELD=VALUE`` -> (FIELD, value)."""
    name, equals, value_text = text.partition("=")
    if not equals:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, e.g. profile.turning_radius=2, "
                                         f"got {text!r}")
    name, fields = name.strip(), _fields()
    if name not in fields:
        close = difflib.get_close_matches(name, fields, n=3, cutoff=0.6)
        valid = (f"did you mean {' or '.join(close)}?" if close else
                 f"valid fields: {', '.join(typing.get_type_hints(TrainConfig))}, "
                 f"network.<PlannerConfig field>, profile.<RobotProfile field>")
        raise argparse.ArgumentTypeError(f"unknown field {name!r}; {valid} (--list-fields "
                                         f"lists them)")
    try:
        value = parse_value(value_text, fields[name])
        if value is not None and name in _FLAG_TYPES:
            value = _FLAG_TYPES[name](value_text)
    except argparse.ArgumentTypeError as error:
        raise argparse.ArgumentTypeError(f"{name}: {error}") from None
    # The network overrides are JSON data, as in a config file.
    return name, list(value) if isinstance(value, tuple) and "." in name else value


def _config(text: str) -> TrainConfig:
    """``--config``: a JSON or YAML file, or a JSON object given inline."""
    inline = text.lstrip().startswith("{")
    try:
        data = parse_data(text, "the inline config", json_only=True) if inline else read_data(text)
        if isinstance(data, dict) and not isinstance(data.get("network", {}), dict):
            raise ValueError(f"network must be an object of PlannerConfig fields, got "
                             f"{data['network']!r}")
        return TrainConfig.from_dict(data)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"{error} (expected a JSON or YAML object of "
                                         f"TrainConfig fields, e.g. '{{\"network\": "
                                         f"{{\"num_keypoints\": 4}}}}')") from None


def _resolve(parser: argparse.ArgumentParser, args: argparse.Namespace) -> TrainConfig:
    """The config of parsed arguments: defaults < --config < flags < --set."""
    config = args.config or TrainConfig()
    changes = {name: getattr(args, name) for name in _FLAG_FIELDS
               if getattr(args, name) is not None}
    for name, value in args.set:
        field, _, key = name.partition(".")
        if field == "network" and key:
            changes["network"] = {**changes.get("network", config.network), key: value}
        elif field == "profile" and not key:
            changes["profile"] = value.to_dict()
        elif key or field in PROFILE_FIELDS:
            key = key or PROFILE_FIELDS[field]
            changes["profile"] = {**changes.get("profile", {}), key: value}
        else:
            changes[field] = value
    try:
        if "profile" in changes:
            changes["profile"] = RobotProfile.from_dict(
                {**config.profile.to_dict(), **changes["profile"]})
        return config.replace(**changes)
    except (TypeError, ValueError) as error:
        parser.error(str(error))


def config_from_args(argv: list[str]) -> TrainConfig:
    """The TrainConfig that ``python -m ikap_drake.training ARGV`` trains with;
    bad arguments exit with status 2 and a message."""
    parser = _parser()
    return _resolve(parser, parser.parse_args(argv))


def _field_docs(cls) -> dict[str, str]:
    """Field -> the first paragraph of its attribute docstring (the string under
    it in the class body) or of its entry under ``Args:`` in the class
    docstring, on one line, without reStructuredText markup."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = inspect.cleandoc(after.value.value).split("\n\n")[0]
    arguments = inspect.getdoc(cls).partition("Args:\n")[2].split("\n\n")[0]
    for entry in re.split(r"\n(?=    \S)", arguments):
        names, _, text = entry.strip().partition(": ")
        for name in names.split(", "):
            docs.setdefault(name, text)
    return {name: " ".join(re.sub(r":\w+:`~?|`", "", text).split())
            for name, text in docs.items()}


def _field_list() -> str:
    """``--list-fields``: every field with its type, default and description."""
    defaults = TrainConfig()
    sections = (("TrainConfig fields (--set FIELD=VALUE):", TrainConfig, "", defaults),
                ("RobotProfile fields (--set profile.FIELD=VALUE):", RobotProfile, "profile.",
                 defaults.profile),
                (f"PlannerConfig fields over the {defaults.preset} preset (--set "
                 f"network.FIELD=VALUE; num_poses is profile.horizon + 1):", PlannerConfig,
                 "network.", defaults.planner_config))
    blocks = []
    for title, cls, prefix, values in sections:
        docs, lines = _field_docs(cls), [title]
        for field in dataclasses.fields(cls):
            lines.append(f"  {prefix}{field.name}: {field.type} = "
                         f"{_show(getattr(values, field.name))}")
            lines += textwrap.wrap(docs.get(field.name, ""), 79, initial_indent=" " * 6,
                                   subsequent_indent=" " * 6)
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def _how_to_continue(config: TrainConfig, resumed: bool, command: str) -> str:
    """What to run after an interrupt: ``--resume`` once a checkpoint exists."""
    if not (config.run_dir / "checkpoint.pt").is_file():
        return f"no checkpoint was written yet; start again with: {command}"
    return f"continue with: {command}{'' if resumed else ' --resume'}"


def main(argv: list[str] | None = None) -> None:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.list_fields:
        print(_field_list())
        return
    config = _resolve(parser, args)
    command = shlex.join(["python", "-m", "ikap_drake.training",
                          *(sys.argv[1:] if argv is None else argv)])
    try:
        summary = train(config, resume=args.resume, progress=not args.quiet, command=command)
    except TrainingDiverged as error:
        sys.exit(f"error: training diverged: {error}")
    except ValueError as error:
        sys.exit(f"error: {error}")
    except KeyboardInterrupt:
        print(f"interrupted; {_how_to_continue(config, args.resume, command)}", file=sys.stderr)
        sys.exit(130)
    final = summary["final"]
    if final is None:
        print(f"stopped after {summary['steps']} steps, before the first epoch ended; "
              f"continue with --resume")
        return
    print(f"{summary['steps']} steps in {summary['seconds'] / 60:.1f} min; validation: "
          f"U {final['val_total']:.3f}, reference collisions "
          f"{final['val_reference_collision_rate']:.1%}, tracked collisions "
          f"{final['val_tracked_collision_rate']:.1%}, tracking residual "
          f"{final['val_tracking_residual']:.3f} m -> {config.run_dir}")
