"""Benchmark: differentiable tracking MPC, forward + backward, against PyPose.

For each batch size B, horizon T and thread count, on the same planner-like
references (splines through random key points ahead of the robot, Dubins car
with a 1 m turning radius, float32), it times one solve plus the backward pass
of a random linear loss for

* ours:  ``TrackingMPC(solver="batched")`` (defaults: tolerance 1e-3, cap 20);
* (b):   stock ``pypose.module.LQR`` with analytic Jacobians, batched, a
         fixed 10 iterations, then PyPose's differentiable pass;
* (a):   stock ``pypose.module.MPC`` as shipped (autograd Jacobians, B = 1),
         looped over the batch, 10 iterations. It is timed on the first
         ``--stock-samples`` samples and scaled linearly to B (the loop is
         linear in B).

and reports the time ratios and how far apart the solutions' inputs are.

    python benchmarks/mpc.py [--batch 1 64 256] [--horizon 20 25 50] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from ikap_drake.kinematics import DubinsCar
from ikap_drake.mpc import TrackingMPC, stock_pypose_mpc
from ikap_drake.planning import keypoints_to_reference

DT = 0.1


def planner_like_references(batch: int, horizon: int, seed: int = 0) -> torch.Tensor:
    """(B, T+1, 3) splines through 5 key points spread over 1.5-5 m ahead."""
    generator = torch.Generator().manual_seed(seed)
    length = 1.5 + 3.5 * torch.rand(batch, 1, generator=generator)
    forward = length * torch.linspace(0.2, 1.0, 5)
    lateral = torch.cumsum(0.35 * torch.randn(batch, 5, generator=generator), dim=1)
    keypoints = torch.stack((forward, lateral * length / 5), dim=-1)
    return keypoints_to_reference(keypoints, horizon + 1)


def timed(function, repeats: int) -> tuple[float, object]:
    """Best wall time (s) of ``repeats`` calls after one warm-up call."""
    result = function()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def forward_backward(solve, reference, w_states, w_inputs):
    reference = reference.clone().requires_grad_()
    states, inputs = solve(reference)
    ((states * w_states).sum() + (inputs * w_inputs).sum()).backward()
    return inputs.detach()


def run(batch: int, horizon: int, threads: int, repeats: int, stock_samples: int) -> dict:
    torch.set_num_threads(threads)
    reference = planner_like_references(batch, horizon)
    generator = torch.Generator().manual_seed(1)
    w_states = torch.randn(reference.shape, generator=generator)
    w_inputs = torch.randn(batch, horizon, 2, generator=generator)
    model = DubinsCar(turning_radius=1.0)
    ours = TrackingMPC(model, DT)
    pypose_lqr = TrackingMPC(model, DT, max_iterations=10, tolerance=0.0, solver="pypose")

    def solve_ours(r):
        solution = ours(r)
        return solution.states, solution.inputs

    def solve_pypose_lqr(r):
        solution = pypose_lqr(r)
        return solution.states, solution.inputs

    t_ours, u_ours = timed(lambda: forward_backward(solve_ours, reference, w_states,
                                                    w_inputs), repeats)
    with torch.no_grad():
        status = ours(reference)
    t_b, u_b = timed(lambda: forward_backward(solve_pypose_lqr, reference, w_states,
                                              w_inputs), max(1, repeats // 3))
    n = min(batch, stock_samples)

    def solve_stock():
        return torch.cat([forward_backward(
            lambda r: stock_pypose_mpc(ours, r, iterations=10), reference[i:i + 1],
            w_states[i:i + 1], w_inputs[i:i + 1]) for i in range(n)])

    t_a, u_a = timed(solve_stock, 1)
    t_a *= batch / n
    return {
        "batch": batch, "horizon": horizon, "threads": threads,
        "ours_ms": 1e3 * t_ours, "pypose_lqr_ms": 1e3 * t_b, "stock_mpc_ms": 1e3 * t_a,
        "speedup_vs_pypose_lqr": t_b / t_ours, "speedup_vs_stock_mpc": t_a / t_ours,
        "max_input_gap_vs_pypose_lqr": (u_ours - u_b).abs().max().item(),
        "max_input_gap_vs_stock_mpc": (u_ours[:n] - u_a).abs().max().item(),
        "converged": status.converged.float().mean().item(),
        "mean_iterations": status.iterations.float().mean().item(),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 64, 256])
    parser.add_argument("--horizon", type=int, nargs="+", default=[20, 25, 50])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats (best of)")
    parser.add_argument("--stock-samples", type=int, default=2,
                        help="samples timed for the looped stock MPC, scaled to B")
    args = parser.parse_args()
    if min(args.batch + args.horizon + args.threads) < 1 or args.repeats < 1 \
            or args.stock_samples < 1:
        parser.error("batch sizes, horizons, threads, repeats and stock samples must be >= 1")
    rows = []
    header = (f"{'B':>4} {'T':>3} {'thr':>3} | {'ours ms':>8} {'(b) ms':>8} {'(a) ms':>9} | "
              f"{'x(b)':>6} {'x(a)':>7} | {'du(b)':>7} {'du(a)':>7} | conv  iters")
    print(header)
    print("-" * len(header))
    for threads in args.threads:
        for horizon in args.horizon:
            for batch in args.batch:
                r = run(batch, horizon, threads, args.repeats, args.stock_samples)
                rows.append(r)
                print(f"{batch:>4} {horizon:>3} {threads:>3} | {r['ours_ms']:8.1f} "
                      f"{r['pypose_lqr_ms']:8.1f} {r['stock_mpc_ms']:9.0f} | "
                      f"{r['speedup_vs_pypose_lqr']:6.1f} {r['speedup_vs_stock_mpc']:7.0f} | "
                      f"{r['max_input_gap_vs_pypose_lqr']:7.1e} "
                      f"{r['max_input_gap_vs_stock_mpc']:7.1e} | {r['converged']:4.2f} "
                      f"{r['mean_iterations']:5.1f}", flush=True)
    target = [r for r in rows if (r["batch"], r["horizon"], r["threads"]) == (64, 25, 1)]
    summary = {"rows": rows}
    if target:
        t = target[0]
        summary["target_B64_T25_1thread"] = {
            "ours_ms": t["ours_ms"], "meets_30ms": t["ours_ms"] <= 30.0,
            "speedup_vs_pypose_lqr": t["speedup_vs_pypose_lqr"],
            "meets_10x": t["speedup_vs_pypose_lqr"] >= 10,
            "speedup_vs_stock_mpc": t["speedup_vs_stock_mpc"],
            "meets_100x": t["speedup_vs_stock_mpc"] >= 100}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
