"""Benchmark: the MPC's two Newton solves, condensed and Riccati, forward + backward.

Times ``TrackingMPC(newton_solve=...)`` for "condensed" (Cholesky of the
2T x 2T system) and "riccati" (a recursion over time) on the same
references, one solve plus the backward pass of a random linear loss, the
two alternating within each round (best of ``--repeats`` per round after a
warm-up call, median over rounds), on the hostile set
(:func:`ikap_drake.hostile.hostile_references`, seed 0; Dubins car, R_min = 1.46 m, dt = 0.1 s, float32, default weights).
Prints the ratio condensed / riccati per (B, T), the largest difference of
the two solutions' inputs and gradients (float32: on samples that do not
converge within the cap, rounding can send the two iterations apart), the
fraction of samples both converged and the largest input difference among
those, and what ``newton_solve="auto"`` picks there.

    python benchmarks/mpc_newton_solve.py [--batch 1 64 256] [--horizon 20 25 50 100]
                                          [--threads 1] [--rounds 3] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics

import torch

from ikap_drake.cli_types import positive_int
from ikap_drake.hostile import hostile_references
from ikap_drake.kinematics import DubinsCar
from ikap_drake.mpc import TrackingMPC
from ikap_drake.profile import DEFAULT_PROFILE
from mpc import timed  # this folder's MPC benchmark

DT = 0.1
SOLVES = ("condensed", "riccati")


def solve_and_differentiate(mpc, reference, w_states, w_inputs):
    """Inputs (B, T, 2), the reference's gradient (B, T+1, 3) and (B,) converged."""
    reference = reference.clone().requires_grad_()
    solution = mpc(reference)
    ((solution.states * w_states).sum() + (solution.inputs * w_inputs).sum()).backward()
    return solution.inputs.detach(), reference.grad, solution.converged


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=positive_int, nargs="+", default=[1, 64, 256])
    parser.add_argument("--horizon", type=positive_int, nargs="+", default=[20, 25, 50, 100])
    parser.add_argument("--threads", type=positive_int, default=1)
    parser.add_argument("--rounds", type=positive_int, default=3)
    parser.add_argument("--repeats", type=positive_int, default=3, help="best of, per round")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model = DubinsCar(turning_radius=DEFAULT_PROFILE.turning_radius)
    mpcs = {solve: TrackingMPC(model, DT, newton_solve=solve) for solve in SOLVES}
    auto = TrackingMPC(model, DT)
    header = (f"{'B':>4} {'T':>4} | {'condensed ms':>12} {'riccati ms':>10} | "
              f"{'ratio':>6} | {'du gap':>8} {'grad gap':>8} | {'conv':>4} "
              f"{'du gap':>8} | auto")
    print(f"threads {args.threads}, {args.rounds} rounds x best of {args.repeats}, float32")
    print(header)
    print("-" * len(header))
    rows = []
    for horizon in args.horizon:
        for batch in args.batch:
            reference = hostile_references(batch, horizon, DT, model.turning_radius)[0]
            generator = torch.Generator().manual_seed(1)
            w_states = torch.randn(reference.shape, generator=generator)
            w_inputs = torch.randn(batch, horizon, 2, generator=generator)
            results = {solve: solve_and_differentiate(mpc, reference, w_states, w_inputs)
                       for solve, mpc in mpcs.items()}
            times = {solve: [] for solve in SOLVES}
            for _ in range(args.rounds):
                for solve, mpc in mpcs.items():
                    times[solve].append(timed(lambda: solve_and_differentiate(
                        mpc, reference, w_states, w_inputs), args.repeats)[0])
            ms = {solve: 1e3 * statistics.median(times[solve]) for solve in SOLVES}
            (u_c, grad_c, conv_c), (u_r, grad_r, conv_r) = (results[solve] for solve in SOLVES)
            both = conv_c & conv_r
            row = {"batch": batch, "horizon": horizon, "condensed_ms": ms["condensed"],
                   "riccati_ms": ms["riccati"], "ratio": ms["condensed"] / ms["riccati"],
                   "max_input_gap": (u_c - u_r).abs().max().item(),
                   "max_gradient_gap": (grad_c - grad_r).abs().max().item(),
                   "both_converged": both.float().mean().item(),
                   "max_input_gap_converged": (u_c - u_r)[both].abs().max().item()
                   if both.any() else math.nan,
                   "auto": "riccati" if auto._uses_riccati(batch, horizon) else "condensed"}
            rows.append(row)
            print(f"{batch:>4} {horizon:>4} | {row['condensed_ms']:12.1f} "
                  f"{row['riccati_ms']:10.1f} | {row['ratio']:6.2f} | "
                  f"{row['max_input_gap']:8.1e} {row['max_gradient_gap']:8.1e} | "
                  f"{row['both_converged']:4.2f} {row['max_input_gap_converged']:8.1e} | "
                  f"{row['auto']}", flush=True)
    print(json.dumps({"threads": args.threads, "rows": rows}))


if __name__ == "__main__":
    main()
