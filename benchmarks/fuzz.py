"""Seeded fuzz of the tracking MPC, the planner and the vehicle models at scale.

Runs ``ikap_drake._fuzz.run_case`` for each entry point and counts the outcomes:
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

from ikap_drake._fuzz import OUTCOMES, SUBJECTS, run_case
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
    counts = {subject: collections.Counter() for subject in SUBJECTS}
    seconds, examples = {}, []
    for subject in SUBJECTS:
        started = time.perf_counter()
        for index in range(getattr(args, subject)):
            result = run_case(subject, args.seed, index, args.time_limit)
            counts[subject][result.outcome] += 1
            if result.outcome in FAILURES and len(examples) < 20:
                examples.append(f"{subject} #{index}: {result.outcome} {result.detail}")
        seconds[subject] = time.perf_counter() - started
    print("| subject | cases | " + " | ".join(OUTCOMES) + " | seconds |")
    print("| --- | ---: | " + " | ".join("---:" for _ in OUTCOMES) + " | ---: |")
    for subject in SUBJECTS:
        row = " | ".join(str(counts[subject][outcome]) for outcome in OUTCOMES)
        print(f"| {subject} | {sum(counts[subject].values())} | {row} | {seconds[subject]:.1f} |")
    for line in examples:
        print(line)
    total = sum((counts[subject] for subject in SUBJECTS), collections.Counter())
    print(json.dumps({"seed": args.seed, "cases": sum(total.values()),
                      "failures": sum(total[outcome] for outcome in FAILURES),
                      **{outcome: total[outcome] for outcome in OUTCOMES},
                      "by_subject": {subject: dict(counts[subject]) for subject in SUBJECTS},
                      "seconds": {subject: round(value, 1) for subject, value in seconds.items()}}))


if __name__ == "__main__":
    main()
