import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ikap_drake.hostile import HOSTILE_KINDS, hostile_references
from ikap_drake.kinematics import DubinsCar, wrap_angle
from ikap_drake.mpc import TrackingMPC, warm_start_inputs

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "mpc.py"
SOLVE_BENCHMARK = BENCHMARK.with_name("mpc_newton_solve.py")
WARM_START_BENCHMARK = BENCHMARK.with_name("mpc_warm_starts.py")
DT, RADIUS = 0.1, 1.46


def test_hostile_set_is_seeded_and_a_quarter_of_each_kind():
    references, kinds = hostile_references(64, 25, DT, RADIUS, seed=3)
    assert references.shape == (64, 26, 3) and references.dtype == torch.float32
    assert torch.equal(kinds, torch.arange(64) % 4)
    assert torch.bincount(kinds).tolist() == [16] * len(HOSTILE_KINDS)
    again, _ = hostile_references(64, 25, DT, RADIUS, seed=3)
    assert torch.equal(references, again)
    assert not torch.equal(references, hostile_references(64, 25, DT, RADIUS, seed=4)[0])
    assert torch.isfinite(references).all()
    assert (references[:, 0, :2] == 0).all()  # every path starts at the robot
    # the same parameters for another horizon: the arcs are prefixes
    longer, _ = hostile_references(64, 40, DT, RADIUS, seed=3, dtype=torch.float64)
    torch.testing.assert_close(longer[kinds == 0, :26], references[kinds == 0].double(),
                               atol=1e-6, rtol=0)


def test_each_hostile_kind_has_its_shape():
    references, kinds = hostile_references(400, 25, DT, RADIUS, dtype=torch.float64)
    step = references.diff(dim=1)
    speed = step[..., :2].norm(dim=-1) / DT
    turn = wrap_angle(step[..., 2])
    arc, s_curve, polyline, sharp = (kinds == k for k in range(4))
    # arcs: feasible, so the warm start reproduces them
    model = DubinsCar(turning_radius=RADIUS)
    warm = warm_start_inputs(model, references[arc], DT)
    torch.testing.assert_close(model.rollout(torch.zeros(arc.sum(), 3, dtype=torch.float64),
                                             warm, DT), references[arc])
    assert (turn[arc].abs() <= 0.9 / RADIUS * speed[arc] * DT + 1e-9).all()
    # S-curves: beyond the turning limit somewhere
    curvature = turn[s_curve] / (speed[s_curve] * DT)
    assert (curvature.abs().amax(-1) > 1.2 / RADIUS).all()
    # polylines and sharp turns: constant speed between corners, 3 or 1 corners
    for mask, corners in ((polyline, 3), (sharp, 1)):
        assert ((turn[mask] != 0).sum(-1) <= corners).all()
        assert (speed[mask] <= 2.0 + 1e-9).all()
    total = turn[sharp].sum(-1).abs()
    assert (total >= math.radians(45) - 1e-9).all() and (total <= math.radians(145) + 1e-9).all()


def test_hostile_references_reject_bad_sizes():
    with pytest.raises(ValueError, match="integers >= 1"):
        hostile_references(0, 25)


def test_benchmark_runs_on_the_hostile_set_and_ends_with_json():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--sets", "hostile", "--batch", "4",
                             "--horizon", "5", "--threads", "1", "--repeats", "1",
                             "--stock-samples", "1", "--solver", "compiled",
                             "--line-search", "closed-loop", "--warm-start", "reference-lqr"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert lines[0] == ("ours: TrackingMPC(solver='compiled', newton_solve='auto', "
                        "line_search='closed-loop', warm_start='reference-lqr')")
    assert lines[1].split()[-5:] == ["conv", "iters", "max", "|", "floor"]
    summary = json.loads(lines[-1])
    assert (summary["solver"], summary["line_search"], summary["warm_start"]) \
        == ("compiled", "closed-loop", "reference-lqr")
    (row,) = summary["rows"]
    assert (row["set"], row["batch"], row["horizon"]) == ("hostile", 4, 5)
    assert 0 <= row["converged"] <= 1 and row["mean_iterations"] <= row["max_iterations"]
    assert row["over_arithmetic_floor"] \
        == pytest.approx(row["ours_ms"] / row["arithmetic_floor_ms"])
    assert row["arithmetic_floor_ms"] > 0


def test_newton_solve_benchmark_compares_both_solves_and_ends_with_json():
    result = subprocess.run([sys.executable, str(SOLVE_BENCHMARK), "--batch", "3",
                             "--horizon", "6", "--rounds", "1", "--repeats", "1"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    (row,) = json.loads(result.stdout.strip().splitlines()[-1])["rows"]
    assert (row["batch"], row["horizon"], row["auto"]) == (3, 6, "condensed")
    assert row["condensed_ms"] > 0 and row["riccati_ms"] > 0
    assert row["max_input_gap_converged"] < 1e-3  # the same optimum where both converge


def test_benchmark_takes_the_newton_solve_option():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--sets", "hostile", "--batch", "2",
                             "--horizon", "4", "--threads", "1", "--repeats", "1",
                             "--stock-samples", "1", "--newton-solve", "riccati"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    bad = subprocess.run([sys.executable, str(BENCHMARK), "--newton-solve", "banded"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "invalid choice: 'banded'" in bad.stderr


@pytest.mark.parametrize("line_search", ["open-loop", "closed-loop"])
def test_solver_converges_on_the_hostile_set(line_search):
    """float32, cap 20, this set, from the arcs: measured 100 % converged with
    a mean of 7.1 accepted steps (closed-loop), 96.9 % with 8.3 (open-loop,
    the default)."""
    references, _ = hostile_references(64, 25, DT, RADIUS)
    mpc = TrackingMPC(DubinsCar(turning_radius=RADIUS), DT, line_search=line_search)
    with torch.no_grad():
        solution = mpc(references)
    assert solution.converged.float().mean() \
        >= {"open-loop": 0.95, "closed-loop": 0.99}[line_search]
    assert solution.iterations.float().mean() <= {"open-loop": 9, "closed-loop": 8}[line_search]


def test_training_settings_converge_on_the_hostile_set_in_fewer_iterations():
    """Training's MPC (compiled, closed-loop search from the reference LQR
    start) against the open-loop search from the arcs, float32, on seed 1:
    measured 100 % converged with a mean of 5.9 iterations and 9 % less cost
    in all, against 93.8 % with 9.2."""
    references, _ = hostile_references(64, 25, DT, RADIUS, seed=1)
    model = DubinsCar(turning_radius=RADIUS)
    with torch.no_grad():
        training, plain = (TrackingMPC(model, DT, solver="compiled", line_search=search,
                                       warm_start=start)(references)
                           for search, start in (("closed-loop", "reference-lqr"),
                                                 ("open-loop", "arcs")))
    assert training.converged.float().mean() >= 0.99
    assert training.iterations.float().mean() <= 6.5
    assert training.iterations.float().mean() < plain.iterations.float().mean() - 2
    assert training.cost.sum() < 0.95 * plain.cost.sum()


def test_line_searches_share_their_fixed_points():
    """The closed-loop line search changes the path, not the fixed points:
    started at the open-loop search's solution it stays there, and where
    the two reach an optimum of the same cost it is the same solution. On
    these references several optima exist: measured, the closed-loop search
    reaches lower ones on 3 of 8 and a higher one on none."""
    model = DubinsCar(turning_radius=RADIUS)
    references, _ = hostile_references(8, 20, DT, 3 * RADIUS, seed=5, dtype=torch.float64)
    closed, opened = (TrackingMPC(model, DT, tolerance=1e-10, max_iterations=60,
                                  line_search=line_search)
                      for line_search in ("closed-loop", "open-loop"))
    solutions = [closed(references), opened(references)]
    assert all(solution.converged.all() for solution in solutions)
    assert (solutions[0].cost <= solutions[1].cost * (1 + 1e-9)).all()
    same = (solutions[0].cost - solutions[1].cost).abs() <= 1e-9 * solutions[1].cost
    assert same.sum() >= 4
    torch.testing.assert_close(solutions[0].inputs[same], solutions[1].inputs[same],
                               atol=1e-8, rtol=0)
    restarted = closed(references, u_init=solutions[1].inputs)
    assert restarted.converged.all() and (restarted.iterations <= 1).all()
    torch.testing.assert_close(restarted.inputs, solutions[1].inputs, atol=1e-8, rtol=0)


def test_bad_line_search_raises():
    with pytest.raises(ValueError, match="line_search must be 'closed-loop' or 'open-loop'"):
        TrackingMPC(DubinsCar(), DT, line_search="wolfe")


def test_warm_start_benchmark_compares_the_starts_and_ends_with_json():
    result = subprocess.run([sys.executable, str(WARM_START_BENCHMARK), "--seeds", "1",
                             "--line-search", "closed-loop"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["line_search"] == "closed-loop"
    rows = summary["rows"]
    assert set(rows) == {"arcs", "arcs-0.7", "lqr-feedback", "pursuit", "reference-lqr"}
    assert rows["arcs"]["cost_over_arcs_per_seed"] == [1.0]
    for row in rows.values():
        assert 0 < row["converged"] <= 1 and set(row["mean_iterations_per_kind"]) \
            == set(HOSTILE_KINDS)
