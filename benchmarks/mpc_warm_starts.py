"""Benchmark: first iterates of the tracking MPC on hostile references.

For each candidate first iterate it solves the hostile set
(:func:`ikap_drake.hostile.hostile_references`, B = 64, T = 25, float64,
``TrackingMPC(solver="compiled")`` with the ``--line-search``, default
open-loop) for each ``--seeds`` seed, and reports the fraction of samples
converged within the cap, the mean iterations (all and per kind), and the
quality of the optimum reached: the total cost over the samples that it and
the default start both converge, over the default's. Fewer iterations into worse local optima is no gain.

Candidates:

* ``arcs``: :func:`ikap_drake.mpc.warm_start_inputs`, the default;
* ``arcs-0.7``: the arcs with the turn rate clipped to 0.7 (not 0.99) of
  the turning limit, off the flat of its saturation;
* ``lqr-feedback``: the arcs rolled out in closed loop with half the
  Gauss-Newton LQR feedback gains about the reference;
* ``pursuit``: a pure-pursuit rollout, the arcs' speed and the curvature
  2 sin(alpha) / l toward the reference position 1.2 s ahead;
* ``reference-lqr``: ``TrackingMPC(warm_start="reference-lqr")``'s, the
  arcs improved by one LQR step about the reference states.

    python benchmarks/mpc_warm_starts.py [--seeds 1 2 3 4] [--line-search closed-loop]
"""

from __future__ import annotations

import argparse
import json

import torch

from ikap_drake.cli_types import non_negative_int
from ikap_drake.hostile import HOSTILE_KINDS, hostile_references
from ikap_drake.kinematics import DubinsCar, _unsaturate, wrap_angle
from ikap_drake.mpc import TrackingMPC, _tracking_error, warm_start_inputs
from ikap_drake.profile import DEFAULT_PROFILE

DT = 0.1


def arcs_clipped(model, reference, margin=0.7):
    """The arcs' inputs with the turn rate clipped to ``margin`` of the limit."""
    arcs = warm_start_inputs(model, reference, DT)
    v, omega = model.twist(arcs)
    return torch.stack((arcs[..., 0], _unsaturate(omega, model._max_turn_rate(v)[0], margin)), -1)


def lqr_feedback(mpc, reference, scale=0.5):
    """The arcs in closed loop: u_t = u_arc,t + scale K_t (x_t - x_ref,t)."""
    arcs = warm_start_inputs(mpc.model, reference, DT)
    gains = scale * mpc._gains(reference, arcs)
    x, inputs = torch.zeros_like(reference[:, 0]), []
    for t in range(arcs.shape[1]):
        error = _tracking_error(x, reference[:, t])
        inputs.append(arcs[:, t] + (gains[:, t] @ error.unsqueeze(-1)).squeeze(-1))
        x = mpc.model.step(x, inputs[-1], DT)
    return torch.stack(inputs, 1)


def pursuit(model, reference, lookahead=1.2):
    """Pure pursuit of the reference position ``lookahead`` seconds ahead."""
    N, ahead = reference.shape[1], round(lookahead / DT)
    speed = model.twist(warm_start_inputs(model, reference, DT))[0]
    x, inputs = torch.zeros_like(reference[:, 0]), []
    for t in range(N - 1):
        offset = reference[:, min(t + ahead, N - 1), :2] - x[:, :2]
        bearing = wrap_angle(torch.atan2(offset[:, 1], offset[:, 0]) - x[:, 2])
        omega = 2 * speed[:, t] * torch.sin(bearing) / offset.norm(dim=-1).clamp_min(1e-3)
        inputs.append(model.input_for_twist(speed[:, t], omega))
        x = model.step(x, inputs[-1], DT)
    return torch.stack(inputs, 1)


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=non_negative_int, nargs="+", default=[1, 2, 3, 4],
                        help="hostile-set seeds (default 1-4; the MPC benchmark's is 0)")
    parser.add_argument("--line-search", default="open-loop",
                        choices=["open-loop", "closed-loop"],
                        help="TrackingMPC(line_search=...) of the solves")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = DubinsCar(turning_radius=DEFAULT_PROFILE.turning_radius)
    mpc = TrackingMPC(model, DT, solver="compiled", line_search=args.line_search)
    starts = {"arcs": lambda r: warm_start_inputs(model, r, DT),
              "arcs-0.7": lambda r: arcs_clipped(model, r),
              "lqr-feedback": lambda r: lqr_feedback(mpc, r),
              "pursuit": lambda r: pursuit(model, r),
              "reference-lqr": lambda r: mpc._reference_start(
                  r, torch.zeros_like(r[:, 0]), warm_start_inputs(model, r, DT))}
    solved = {name: [] for name in starts}
    kinds = []
    for seed in args.seeds:
        reference, kind = hostile_references(64, 25, DT, DEFAULT_PROFILE.turning_radius,
                                             seed=seed, dtype=torch.float64)
        kinds.append(kind)
        for name, start in starts.items():
            solved[name].append(mpc(reference, u_init=start(reference)))
    kinds = torch.cat(kinds)
    default = solved["arcs"]
    print(f"hostile set, seeds {args.seeds}, B = 64, T = 25, float64, compiled solver, "
          f"{args.line_search} line search")
    print(f"{'start':>13} | conv  iters | " + " ".join(f"{k:>10}" for k in HOSTILE_KINDS)
          + " | cost over arcs'")
    rows = {}
    for name, solutions in solved.items():
        converged = torch.cat([s.converged for s in solutions])
        iterations = torch.cat([s.iterations for s in solutions]).double()
        ratios = [(s.cost[both].sum() / d.cost[both].sum()).item()
                  for s, d in zip(solutions, default)
                  for both in [s.converged & d.converged]]
        rows[name] = {"converged": converged.double().mean().item(),
                      "mean_iterations": iterations.mean().item(),
                      "mean_iterations_per_kind": {
                          kind: iterations[kinds == k].mean().item()
                          for k, kind in enumerate(HOSTILE_KINDS)},
                      "cost_over_arcs_per_seed": ratios}
        print(f"{name:>13} | {rows[name]['converged']:4.3f} {rows[name]['mean_iterations']:5.2f} | "
              + " ".join(f"{v:10.1f}" for v in rows[name]["mean_iterations_per_kind"].values())
              + " | " + " ".join(f"{r:.2f}" for r in ratios), flush=True)
    print(json.dumps({"benchmark": "mpc_warm_starts", "seeds": args.seeds,
                      "line_search": args.line_search, "rows": rows}))


if __name__ == "__main__":
    main()
