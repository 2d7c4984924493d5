"""Train an iKap (bi-level, through the differentiable MPC) or iPlanner planner.

With no arguments this runs the embedded default: it generates (once, into the
cache ``$IKAP_DRAKE_CACHE`` or ``~/.cache/ikap_drake``) a small dataset in four
procedural Drake world families, trains the ``cpu`` network preset as iKap and
writes the run into ``runs/ikap__cpu__s0``: ``checkpoint.pt``, ``planner.pt``,
``metrics.csv``, ``loss_curves.png``, ``summary.md``/``summary.json`` and
``config.json``.

Settings come from the defaults, then ``--config FILE`` (a JSON object of
TrainConfig fields), then the flags. Interrupt at any time and continue with
the same command plus ``--resume``. Multi-GPU / multi-node: launch with
``torchrun --nproc_per_node N -m ikap_drake.training ...`` (``--batch-size``
is the global batch).

examples:
  python -m ikap_drake.training
  python -m ikap_drake.training --planner iplanner
  python -m ikap_drake.training --preset paper --device cuda --data DIR --epochs 50
  python -m ikap_drake.training --out runs/mine --resume
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from ikap_drake.cli_types import (non_negative_int, positive_float, positive_int,
                                  torch_device)
from ikap_drake.planning import PRESETS
from ikap_drake.training._config import PLANNERS, TrainConfig
from ikap_drake.training._loop import TrainingDiverged, train

__all__ = ["main"]

# The fields with a dedicated flag, and the flags' argument types.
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
        help="JSON object of TrainConfig fields, a file or inline "
             "(see ikap_drake/training/_config.py); flags override it")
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
    add("--resume", action="store_true",
        help="continue the run in --out from its checkpoint.pt")
    add("--quiet", action="store_true", help="no progress bars")
    return parser


def _config(text: str) -> TrainConfig:
    """``--config``: a JSON file, or a JSON object given inline."""
    inline = text.lstrip().startswith("{")
    source = "the inline config" if inline else f"config file {text}"
    try:
        try:
            raw = text if inline else Path(text).read_text()
        except (OSError, UnicodeDecodeError) as error:
            raise ValueError(f"cannot read {source}: "
                             f"{getattr(error, 'strerror', None) or error}") from None
        try:
            data = json.loads(raw)
        except json.JSONDecodeError as error:
            raise ValueError(f"{source} is not valid JSON: {error}") from None
        if isinstance(data, dict) and not isinstance(data.get("network", {}), dict):
            raise ValueError(f"network must be an object of PlannerConfig fields, got "
                             f"{data['network']!r}")
        return TrainConfig.from_dict(data)
    except (TypeError, ValueError) as error:  # a field of the wrong type: TypeError
        raise argparse.ArgumentTypeError(f"{error} (expected a JSON object of TrainConfig "
                                         f"fields, e.g. '{{\"network\": "
                                         f"{{\"num_keypoints\": 4}}}}')") from None


def main(argv: list[str] | None = None) -> None:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        config = args.config or TrainConfig()
        changes = {name: getattr(args, name) for name in _FLAG_FIELDS
                   if getattr(args, name) is not None}
        config = config.replace(**changes)
    except (TypeError, ValueError) as error:
        parser.error(str(error))
    command = shlex.join(["python", "-m", "ikap_drake.training",
                          *(sys.argv[1:] if argv is None else argv)])
    try:
        summary = train(config, resume=args.resume, progress=not args.quiet, command=command)
    except TrainingDiverged as error:
        sys.exit(f"error: training diverged: {error}")
    except ValueError as error:
        sys.exit(f"error: {error}")
    except KeyboardInterrupt:
        sys.exit(f"interrupted; continue with: {command} --resume")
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
