"""The evaluation's measures on hand-made cases with known answers."""

import math

import numpy as np
import pytest

from ikap_drake.evaluation import (mcnemar, paired_bootstrap_interval, relative_change,
                                   tracking_error, wilson_interval)
from ikap_drake.systems import ReferencePath

T, DT = 25, 0.1


def _straight_plan(speed=1.0, start_time=0.0):
    s = speed * DT * np.arange(T + 1)
    return ReferencePath(np.column_stack((s, np.zeros_like(s), np.zeros_like(s))),
                         start_time, DT)


def _log(function, start=0.0, end=T * DT):
    """An executed path sampled every 20 ms (as the loop logs it)."""
    times = np.linspace(start, end, int(round((end - start) / 0.02)) + 1)
    return times, np.array([function(t) for t in times])


def test_a_plan_tracked_exactly_has_zero_error():
    error = tracking_error(_straight_plan(), *_log(lambda t: (t, 0.0, 0.0)))
    assert error.time == pytest.approx(0.0, abs=1e-12)
    assert error.rms == pytest.approx(0.0, abs=1e-12)
    assert error.closest == pytest.approx(0.0, abs=1e-12)
    assert error.max == pytest.approx(0.0, abs=1e-12)


def test_a_lateral_offset_gives_the_offset():
    error = tracking_error(_straight_plan(), *_log(lambda t: (t, 0.2, 0.0)))
    for value in (error.time, error.rms, error.closest, error.max):
        assert value == pytest.approx(0.2, abs=1e-12)


def test_a_lag_along_the_path_counts_in_time_not_in_closest_point():
    lag = 0.3  # the vehicle waits 0.3 s, then drives the plan's line at its speed
    error = tracking_error(_straight_plan(), *_log(lambda t: (max(0.0, t - lag), 0.0)))
    # At t_i = 0.1, 0.2 the vehicle still stands at the start: t_i behind; then 0.3.
    distances = np.array([0.1, 0.2] + [lag] * (T - 2))
    assert error.time == pytest.approx(distances.mean(), abs=1e-9)
    assert error.rms == pytest.approx(math.sqrt((distances ** 2).mean()), abs=1e-9)
    assert error.max == pytest.approx(lag, abs=1e-9)
    assert error.closest == pytest.approx(0.0, abs=1e-12)  # it is on the plan's line


def test_a_wider_arc_gives_the_radial_offset():
    radius, offset = 2.0, 0.1
    angles = 0.4 * DT * np.arange(T + 1)  # 0.4 rad/s
    plan = ReferencePath(np.column_stack((radius * np.sin(angles), radius * (1 - np.cos(angles)),
                                          angles)), 0.0, DT)
    wider = radius + offset

    def executed(t):  # same angle at the same time, offset radially outward
        return (wider * math.sin(0.4 * t), radius - wider * math.cos(0.4 * t))

    error = tracking_error(plan, *_log(executed))
    assert error.time == pytest.approx(offset, abs=1e-4)
    # Outside a convex polyline, radially out from a vertex, the vertex is nearest.
    assert error.closest == pytest.approx(offset, abs=1e-4)


def test_the_plan_start_time_is_respected():
    plan = _straight_plan(start_time=1.0)
    times, path = _log(lambda t: (t - 1.0, 0.1), start=0.0, end=1.0 + T * DT)
    assert tracking_error(plan, times, path).time == pytest.approx(0.1, abs=1e-12)


def test_tracking_error_rejects_bad_input():
    plan = _straight_plan()
    times, path = _log(lambda t: (t, 0.0), end=1.0)
    with pytest.raises(ValueError, match="does not cover the plan"):
        tracking_error(plan, times, path)
    times, path = _log(lambda t: (t, 0.0))
    with pytest.raises(ValueError, match=r"path must be \(N, 2\+\)"):
        tracking_error(plan, times, path[:, :1])
    with pytest.raises(ValueError, match="at least 2 poses"):
        tracking_error(ReferencePath(np.zeros((1, 3))), times, path)


def test_relative_change_and_its_paired_bootstrap_interval():
    assert relative_change(0.9, 1.0) == pytest.approx(-10.0)
    assert math.isnan(relative_change(1.0, 0.0))
    rng = np.random.default_rng(0)
    baseline = rng.uniform(0.1, 0.5, size=40)
    groups = np.repeat(["forest", "garage"], 20)
    worlds = np.tile(np.arange(4), 10)
    # Exactly half the error everywhere: every resample gives -50 %.
    low, high = paired_bootstrap_interval(baseline, 0.5 * baseline, groups, worlds, rng)
    assert low == pytest.approx(-50.0) and high == pytest.approx(-50.0)
    low, high = paired_bootstrap_interval(baseline, baseline + 0.1, groups, worlds, rng,
                                          change="difference")
    assert low == pytest.approx(0.1) and high == pytest.approx(0.1)
    noisy = 0.8 * baseline + rng.normal(0.0, 0.05, size=40)
    point = relative_change(np.mean([noisy[groups == g].mean() for g in ("forest", "garage")]),
                            np.mean([baseline[groups == g].mean() for g in ("forest", "garage")]))
    low, high = paired_bootstrap_interval(baseline, noisy, groups, worlds, rng)
    assert low < point < high and high - low < 30.0
    with pytest.raises(ValueError, match="equal-length"):
        paired_bootstrap_interval(baseline, noisy[:3], groups, worlds, rng)
    with pytest.raises(ValueError, match="change must be"):
        paired_bootstrap_interval(baseline, noisy, groups, worlds, rng, change="ratio")


def _clustered_case(rng, mean=0.2, envs=2, worlds=10, pairs=5):
    """Paired values whose difference has a world-level effect (sd 0.15)
    besides the pair's own (sd 0.05): the true mean difference is ``mean``."""
    n = envs * worlds * pairs
    env = np.repeat(np.arange(envs), worlds * pairs)
    world = np.tile(np.repeat(np.arange(worlds), pairs), envs)
    effect = rng.normal(0.0, 0.15, size=(envs, worlds))[env, world]
    baseline = rng.normal(1.0, 0.1, size=n)
    return baseline, baseline + mean + effect + rng.normal(0.0, 0.05, size=n), env, world


def test_the_clustered_bootstrap_is_wider_than_pairs_alone_and_covers_the_true_value():
    rng = np.random.default_rng(1)
    covered = {"clustered": 0, "pairs": 0}
    wider = 0
    runs = 120
    for _ in range(runs):
        baseline, candidate, env, world = _clustered_case(rng)
        intervals = {"clustered": paired_bootstrap_interval(
            baseline, candidate, env, world, rng, change="difference", weights="pairs",
            resamples=400),
            "pairs": paired_bootstrap_interval(  # every pair its own world
                baseline, candidate, env, np.arange(len(env)), rng, change="difference",
                weights="pairs", resamples=400)}
        for name, (low, high) in intervals.items():
            covered[name] += low <= 0.2 <= high
        widths = [high - low for low, high in intervals.values()]
        wider += widths[0] > widths[1]
    assert wider == runs
    assert covered["clustered"] / runs >= 0.88  # nominal 0.95, few clusters
    assert covered["pairs"] / runs <= 0.75  # overstated precision


def test_mcnemar_is_the_exact_binomial_test_on_the_discordant_pairs():
    scipy_stats = pytest.importorskip("scipy.stats")
    # By hand: b = 1, c = 6: P(X <= 1 | n = 7, 1/2) = 8 / 128, two-sided 0.125.
    baseline = np.array([1, 1, 0, 0, 0, 0, 0, 0, 1, 0], bool)
    candidate = np.array([0, 1, 1, 1, 1, 1, 1, 1, 1, 0], bool)
    assert mcnemar(baseline, candidate) == {"b": 1, "c": 6, "p": pytest.approx(0.125)}
    assert mcnemar(baseline, baseline) == {"b": 0, "c": 0, "p": 1.0}
    rng = np.random.default_rng(2)
    for _ in range(30):
        n = int(rng.integers(5, 120))
        baseline, candidate = rng.random(n) < rng.random(), rng.random(n) < rng.random()
        test = mcnemar(baseline, candidate)
        assert test["b"] + test["c"] == int(np.sum(baseline != candidate))
        if test["b"] + test["c"]:
            expected = scipy_stats.binomtest(test["b"], test["b"] + test["c"], 0.5).pvalue
            assert test["p"] == pytest.approx(expected, rel=1e-9)
    with pytest.raises(ValueError, match="equal-length"):
        mcnemar(baseline, candidate[:-1])


def test_wilson_interval_matches_known_values():
    # Newcombe (1998), Statistics in Medicine 17:857, example 81/263: 0.2553-0.3662.
    low, high = wilson_interval(81, 263)
    assert low == pytest.approx(0.2553, abs=1e-4) and high == pytest.approx(0.3662, abs=1e-4)
    z2 = 1.959964 ** 2
    assert wilson_interval(0, 10) == pytest.approx((0.0, z2 / (10 + z2)))
    assert wilson_interval(10, 10) == pytest.approx((10 / (10 + z2), 1.0))
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
