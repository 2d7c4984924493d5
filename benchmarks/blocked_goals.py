"""How often plans cross obstacles when the straight way to the goal is blocked.

On the validation worlds of a dataset (the training run's held-out split,
never the evaluation worlds), every item's local goal is classed as
*blocked* (the segment from the robot to it comes closer than the robot
radius to an obstacle) or *clear*, and each planner's reference and its
Dubins-MPC-tracked path are checked for collision (ESDF below the robot
radius). Prints one row per planner and a final JSON line.

    python benchmarks/blocked_goals.py [--planners NAME=PATH ...] [--items 1024]
"""

from __future__ import annotations

import argparse
import json
import warnings

import torch
from torch.utils.data import DataLoader, Subset

from ikap_drake.cli_types import positive_int
from ikap_drake.data import NavigationDataset, split_by_world
from ikap_drake.evaluation import parse_planner_specs
from ikap_drake.evaluation._metrics import wilson_interval
from ikap_drake.training import TrainConfig, UpperLevelObjective, default_data_dir


def measure(planner, dataset, items, batch_size: int = 64) -> dict:
    config = TrainConfig(turning_radius=planner.profile.turning_radius,
                         max_speed=planner.profile.max_speed, horizon=planner.profile.horizon,
                         dt=planner.profile.dt, robot_radius=planner.profile.radius)
    objective = UpperLevelObjective(config)
    rows = {"blocked": [], "reference": [], "tracked": []}
    for batch in DataLoader(Subset(dataset, items), batch_size=batch_size):
        with torch.no_grad():
            plan = planner(batch["depth"], batch["goal_B"])
            metrics = objective.metrics(plan, batch)
        rows["blocked"].append(metrics["goal_blocked"])
        rows["reference"].append(metrics["reference_collision_rate"])
        rows["tracked"].append(metrics["tracked_collision_rate"])
    blocked, reference, tracked = (torch.cat(rows[k]).numpy().astype(bool) for k in rows)
    result = {"items": int(blocked.size), "blocked_items": int(blocked.sum())}
    for name, mask in (("blocked", blocked), ("clear", ~blocked)):
        for path, collides in (("reference", reference), ("tracked", tracked)):
            hits, total = int(collides[mask].sum()), int(mask.sum())
            low, high = wilson_interval(hits, total) if total else (float("nan"),) * 2
            result[f"{name}_{path}_collides"] = {"rate": hits / max(total, 1), "hits": hits,
                                                 "of": total, "ci95": [low, high]}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--planners", nargs="*", help="NAME=PATH planner files "
                        "(default: the shipped iPlanner and iKap)")
    parser.add_argument("--data", help="dataset directory (default: the training default)")
    parser.add_argument("--items", type=positive_int, default=1024,
                        help="validation items (default: 1024, as in training)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = TrainConfig()
    dataset = NavigationDataset(args.data or default_data_dir(config))
    _, val = split_by_world(dataset, val_fraction=config.val_fraction, seed=config.data_seed)
    order = torch.randperm(len(val), generator=torch.Generator().manual_seed(config.data_seed))
    items = val[order[:args.items].numpy()].tolist()  # the training run's validation items
    results = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # version-1 files: their profile is printed
        specs = parse_planner_specs(args.planners)
        for spec in specs:
            planner = spec.load().eval()
            results[spec.name] = {"profile": planner.profile.to_dict(),
                                  **measure(planner, dataset, items)}
    print(f"{'planner':>10} {'blocked goals':>14} | collides: blocked ref / tracked  "
          f"| clear ref / tracked")
    for name, r in results.items():
        print(f"{name:>10} {r['blocked_items']:>6} of {r['items']:<5} | "
              f"{r['blocked_reference_collides']['rate']:>12.1%} / "
              f"{r['blocked_tracked_collides']['rate']:<8.1%} | "
              f"{r['clear_reference_collides']['rate']:>8.1%} / "
              f"{r['clear_tracked_collides']['rate']:.1%}")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
