"""Seeded fuzz of the tracking MPC, the planner and the vehicle models at scale.

Runs ``ikap_drake._fuzz.run_case`` for each target and counts the outcomes:
clean rejections (ValueError), finite results, and the failures: crashes
(any other exception), NaN/inf outputs, NaN/inf gradients and hangs (a case
slower than --time-limit). Prints a table, the first failures and a final
JSON line. One thread, so that it measures the code and not the machine.

    python benchmarks/fuzz.py                      # 12,000 cases, a few minutes
    python benchmarks/fuzz.py --mpc 500 --planner 500 --kinematics 2000 --seed 1
"""

from __future__ import annotations

import argparse
import collections
import json
import time
import warnings

import torch

from ikap_drake._fuzz import OUTCOMES, TARGETS, run_case
from ikap_drake.cli_types import non_negative_int, positive_float

FAILURES = ("crash", "nonfinite", "nan_gradient", "hang")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mpc", type=non_negative_int, default=3000, help="MPC cases")
    parser.add_argument("--planner", type=non_negative_int, default=3000, help="planner cases")
    parser.add_argument("--kinematics", type=non_negative_int, default=6000,
                        help="vehicle model cases")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="fuzz seed")
    parser.add_argument("--time-limit", type=positive_float, default=10.0,
                        help="seconds after which a case counts as a hang")
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")  # the fuzz provokes torch's warnings on purpose
    counts = {target: collections.Counter() for target in TARGETS}
    seconds, examples = {}, []
    for target in TARGETS:
        started = time.perf_counter()
        for index in range(getattr(args, target)):
            result = run_case(target, args.seed, index, args.time_limit)
            counts[target][result.outcome] += 1
            if result.outcome in FAILURES and len(examples) < 20:
                examples.append(f"{target} #{index}: {result.outcome} {result.detail}")
        seconds[target] = time.perf_counter() - started
    print("| target | cases | " + " | ".join(OUTCOMES) + " | seconds |")
    print("| --- | ---: | " + " | ".join("---:" for _ in OUTCOMES) + " | ---: |")
    for target in TARGETS:
        row = " | ".join(str(counts[target][outcome]) for outcome in OUTCOMES)
        print(f"| {target} | {sum(counts[target].values())} | {row} | {seconds[target]:.1f} |")
    for line in examples:
        print(line)
    total = sum((counts[target] for target in TARGETS), collections.Counter())
    print(json.dumps({"seed": args.seed, "cases": sum(total.values()),
                      "failures": sum(total[outcome] for outcome in FAILURES),
                      **{outcome: total[outcome] for outcome in OUTCOMES},
                      "by_target": {target: dict(counts[target]) for target in TARGETS},
                      "seconds": {target: round(value, 1) for target, value in seconds.items()}}))


if __name__ == "__main__":
    main()
