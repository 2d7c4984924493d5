"""Benchmark: differentiable tracking MPC, forward + backward, against PyPose.

Problem: the training MPC (Dubins car, R_min = 1.46 m, dt = 0.1 s, float32,
default weights). Reference sets, all (B, T+1, 3) in the robot frame:

* ``ikap`` / ``iplanner``: the key points the shipped cpu planners predict on
  frames rendered from fresh worlds (a small dataset made in a temporary
  directory), splined to T+1 poses: the references the MPC meets in training;
* ``synthetic``: splines through random key points 1.5-5 m ahead whose
  curvature exceeds the turning limit in ~80 % of the samples (a stress test);
* ``hostile``: :func:`ikap_drake.hostile.hostile_references` (seed 0), a
  quarter each of feasible arcs, S-curves beyond the turning limit, random
  key-point polylines and sharp 45-145 degree turns.

For each set, B, T and thread count it times one solve plus the backward
pass of a random linear loss for

* ours: ``TrackingMPC`` (Newton, tolerance 1e-3, cap 20; ``--solver``
        picks the torch solver, ``batched``, or the same solver compiled,
        ``compiled``; ``--newton-solve`` the torch solver's step solve,
        default ``auto``; ``--line-search`` and ``--warm-start`` its search
        and first iterate, default the class's, ``open-loop`` and ``arcs``;
        training's are ``closed-loop`` and ``reference-lqr``);
* (b):  stock ``pypose.module.LQR`` with analytic Jacobians (``solver="pypose"``),
        batched, a fixed 10 iterations, then PyPose's differentiable pass;
* (a):  stock ``pypose.module.MPC`` as shipped (autograd Jacobians, B = 1)
        looped over the batch, 10 iterations: timed on ``--stock-samples``
        samples per (set, T, threads) and scaled to B (the loop is linear in B).

and reports the ratios, how far apart the solutions' inputs are (PyPose's
full steps need not converge near the turning limit), and for ours the
fraction of samples converged within the cap and the mean and largest
number of iterations, and ours over the arithmetic floor: the time of as
many batched products and Cholesky solves of the condensed Newton system
(B, 2T x 2T, from the rollout Jacobian (B, 3T x 2T)) as ours takes steps,
mean iterations + 1 (+ 1 more for the ``reference-lqr`` start's LQR pass)
at the full batch, plus the backward pass's solve.

    python benchmarks/mpc.py [--sets ikap iplanner synthetic hostile] [--batch 1 64 256]
                             [--horizon 20 25 50] [--threads 1 2]
                             [--solver batched|compiled]
                             [--newton-solve auto|condensed|riccati]
                             [--line-search open-loop|closed-loop]
                             [--warm-start arcs|reference-lqr]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

import ikap_drake
from ikap_drake.cli_types import positive_int
from ikap_drake.data import NavigationDataset, generate
from ikap_drake.hostile import hostile_references
from ikap_drake.kinematics import DubinsCar
from ikap_drake.mpc import TrackingMPC, stock_pypose_mpc
from ikap_drake.planning import keypoints_to_reference, load_planner
from ikap_drake.profile import DEFAULT_PROFILE

DT = 0.1
CHECKPOINTS = Path(ikap_drake.__file__).parent / "checkpoints"


def synthetic_keypoints(batch: int, seed: int = 0) -> torch.Tensor:
    """(B, 5, 2) key points over 1.5-5 m ahead with random lateral drift."""
    generator = torch.Generator().manual_seed(seed)
    length = 1.5 + 3.5 * torch.rand(batch, 1, generator=generator)
    forward = length * torch.linspace(0.2, 1.0, 5)
    lateral = torch.cumsum(0.35 * torch.randn(batch, 5, generator=generator), dim=1)
    return torch.stack((forward, lateral * length / 5), dim=-1)


def planner_keypoints(batch: int) -> dict[str, torch.Tensor]:
    """Key points (B, 5, 2) of the shipped planners on freshly rendered frames."""
    with tempfile.TemporaryDirectory() as root:
        generate(f"{root}/data", frames_per_env=max(8, batch // 8), worlds_per_env=1,
                 seed=12345, progress=False)
        dataset = NavigationDataset(f"{root}/data")
        items = next(iter(DataLoader(dataset, batch_size=batch, shuffle=True,
                                     generator=torch.Generator().manual_seed(0))))
    return {kind: load_planner(CHECKPOINTS / f"{kind}_cpu.pt").plan(
        items["depth"], items["goal_B"]).keypoints for kind in ("ikap", "iplanner")}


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


def solution_tensors(mpc):
    def solve(reference):
        solution = mpc(reference)
        return solution.states, solution.inputs
    return solve


def arithmetic_floor(batch, horizon, steps, repeats):
    """Seconds of ``steps`` (B, 2T, 2T) Gauss-Newton products S^T Q S with
    their Cholesky factor and solve, plus one more solve (the backward)."""
    generator = torch.Generator().manual_seed(2)
    S = torch.randn(batch, 3 * horizon, 2 * horizon, generator=generator)
    weights = torch.rand(3 * horizon, 1, generator=generator) + 0.1
    g = torch.randn(batch, 2 * horizon, 1, generator=generator)
    identity = torch.eye(2 * horizon)

    def step():
        factor = torch.linalg.cholesky(S.mT @ (weights * S) + identity)
        return torch.cholesky_solve(g, factor), factor

    t_step, (_, factor) = timed(step, repeats)
    t_solve, _ = timed(lambda: torch.cholesky_solve(g, factor), repeats)
    return steps * t_step + t_solve


def spline_set(keypoints):
    """The set's references (n, T+1, 3) for (n, T): splines through ``keypoints``."""
    return lambda n, horizon: keypoints_to_reference(keypoints[:n], horizon + 1)


def hostile_set(largest):
    """The hostile set's first n of ``largest`` references for (n, T)."""
    return lambda n, horizon: hostile_references(
        largest, horizon, DT, DEFAULT_PROFILE.turning_radius)[0][:n]


def run(name, references, batch, horizon, threads, repeats, stock_samples, stock_cache,
        newton_solve="auto", solver="batched", line_search="open-loop", warm_start="arcs"):
    torch.set_num_threads(threads)
    reference = references(batch, horizon)
    generator = torch.Generator().manual_seed(1)
    w_states = torch.randn(reference.shape, generator=generator)
    w_inputs = torch.randn(batch, horizon, 2, generator=generator)
    model = DubinsCar(turning_radius=DEFAULT_PROFILE.turning_radius)
    ours = TrackingMPC(model, DT, newton_solve=newton_solve, solver=solver,
                       line_search=line_search, warm_start=warm_start)
    pypose_lqr = TrackingMPC(model, DT, max_iterations=10, tolerance=0.0, solver="pypose")
    t_ours, u_ours = timed(lambda: forward_backward(solution_tensors(ours), reference,
                                                    w_states, w_inputs), repeats)
    with torch.no_grad():
        status = ours(reference)
    mean_iterations = status.iterations.float().mean().item()
    passes = mean_iterations + 1 + (warm_start == "reference-lqr")
    t_floor = arithmetic_floor(batch, horizon, passes, repeats)
    t_b, u_b = timed(lambda: forward_backward(solution_tensors(pypose_lqr), reference,
                                              w_states, w_inputs), max(1, repeats // 3))
    key = (name, horizon, threads)
    if key not in stock_cache:  # per-sample cost of the looped stock MPC
        n = stock_samples
        stock_reference = references(n, horizon)

        def solve_stock():
            return torch.cat([forward_backward(
                lambda r: stock_pypose_mpc(ours, r, iterations=10), stock_reference[i:i + 1],
                w_states[:1], w_inputs[:1]) for i in range(n)])

        t_a, u_a = timed(solve_stock, 1)
        stock_cache[key] = (t_a / n, u_a)
    per_sample, u_a = stock_cache[key]
    t_a = per_sample * batch
    n = min(batch, len(u_a))
    return {
        "set": name, "batch": batch, "horizon": horizon, "threads": threads,
        "ours_ms": 1e3 * t_ours, "pypose_lqr_ms": 1e3 * t_b, "stock_mpc_ms": 1e3 * t_a,
        "speedup_vs_pypose_lqr": t_b / t_ours, "speedup_vs_stock_mpc": t_a / t_ours,
        "max_input_gap_vs_pypose_lqr": (u_ours - u_b).abs().max().item(),
        "max_input_gap_vs_stock_mpc": (u_ours[:n] - u_a[:n]).abs().max().item(),
        "converged": status.converged.float().mean().item(),
        "mean_iterations": mean_iterations,
        "arithmetic_floor_ms": 1e3 * t_floor, "over_arithmetic_floor": t_ours / t_floor,
        "max_iterations": status.iterations.max().item(),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sets", nargs="+", default=["ikap", "iplanner", "synthetic"],
                        choices=["ikap", "iplanner", "synthetic", "hostile"])
    parser.add_argument("--batch", type=positive_int, nargs="+", default=[1, 64, 256])
    parser.add_argument("--horizon", type=positive_int, nargs="+", default=[20, 25, 50])
    parser.add_argument("--threads", type=positive_int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=positive_int, default=5, help="timed repeats (best of)")
    parser.add_argument("--solver", default="batched", choices=["batched", "compiled"],
                        help="TrackingMPC(solver=...) for ours")
    parser.add_argument("--newton-solve", default="auto",
                        choices=["auto", "condensed", "riccati"],
                        help="TrackingMPC(newton_solve=...) for ours")
    parser.add_argument("--line-search", default="open-loop",
                        choices=["open-loop", "closed-loop"],
                        help="TrackingMPC(line_search=...) for ours")
    parser.add_argument("--warm-start", default="arcs", choices=["arcs", "reference-lqr"],
                        help="TrackingMPC(warm_start=...) for ours")
    parser.add_argument("--stock-samples", type=positive_int, default=2,
                        help="samples timed for the looped stock MPC, scaled to B")
    args = parser.parse_args()
    largest = max(args.batch)
    sets = {"synthetic": spline_set(synthetic_keypoints(largest)),
            "hostile": hostile_set(largest)}
    if {"ikap", "iplanner"} & set(args.sets):
        sets.update({kind: spline_set(keypoints)
                     for kind, keypoints in planner_keypoints(largest).items()})
    rows, stock_cache = [], {}
    header = (f"{'set':>9} {'B':>4} {'T':>3} {'thr':>3} | {'ours ms':>8} {'(b) ms':>8} "
              f"{'(a) ms':>9} | {'x(b)':>6} {'x(a)':>7} | {'du(b)':>7} {'du(a)':>7} | "
              f"conv  iters max | floor")
    print(f"ours: TrackingMPC(solver={args.solver!r}, newton_solve={args.newton_solve!r}, "
          f"line_search={args.line_search!r}, warm_start={args.warm_start!r})")
    print(header)
    print("-" * len(header))
    for name in args.sets:
        for threads in args.threads:
            for horizon in args.horizon:
                for batch in args.batch:
                    r = run(name, sets[name], batch, horizon, threads, args.repeats,
                            args.stock_samples, stock_cache, args.newton_solve,
                            args.solver, args.line_search, args.warm_start)
                    rows.append(r)
                    print(f"{name:>9} {batch:>4} {horizon:>3} {threads:>3} | "
                          f"{r['ours_ms']:8.1f} {r['pypose_lqr_ms']:8.1f} "
                          f"{r['stock_mpc_ms']:9.0f} | {r['speedup_vs_pypose_lqr']:6.1f} "
                          f"{r['speedup_vs_stock_mpc']:7.0f} | "
                          f"{r['max_input_gap_vs_pypose_lqr']:7.1e} "
                          f"{r['max_input_gap_vs_stock_mpc']:7.1e} | {r['converged']:4.2f} "
                          f"{r['mean_iterations']:5.1f} {r['max_iterations']:3d} | "
                          f"{r['over_arithmetic_floor']:5.1f}", flush=True)
    summary = {"solver": args.solver, "line_search": args.line_search,
               "warm_start": args.warm_start, "rows": rows, "B64_T25_1thread": {}}
    for r in rows:
        if (r["batch"], r["horizon"], r["threads"]) == (64, 25, 1):
            summary["B64_T25_1thread"][r["set"]] = {
                key: r[key] for key in ("ours_ms", "speedup_vs_pypose_lqr",
                                        "speedup_vs_stock_mpc", "converged",
                                        "mean_iterations", "max_iterations",
                                        "over_arithmetic_floor")}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
