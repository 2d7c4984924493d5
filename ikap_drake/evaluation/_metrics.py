r"""The evaluation's measures: tracking error, relative change, paired tests
and intervals.

**Tracking error** of one plan (the paper's Table I measure, made precise).
A plan made at :math:`t_0` holds poses :math:`p_i` (positions, meters) for
the instants :math:`t_i = t_0 + i\,dt`, :math:`i = 0..T`; the vehicle's
executed positions are logged every 20 ms and linearly interpolated to
:math:`p_{exec}(t_i)`. Pose 0 is the vehicle itself (zero error by
construction), so the means run over :math:`i = 1..T`:

.. math::

    e_{time} = \frac1T\sum_{i=1}^{T}\|p_{exec}(t_i) - p_i\|,\qquad
    e_{rms} = \Big(\frac1T\sum_{i=1}^{T}\|p_{exec}(t_i) - p_i\|^2\Big)^{1/2},

    e_{closest} = \frac1T\sum_{i=1}^{T} d\big(p_{exec}(t_i), \text{polyline}(p_0..p_T)\big).

:math:`e_{time}` (meters) is the headline: where the vehicle is against
where the plan said it would be at that instant; :math:`e_{closest}` ignores
timing (where the vehicle went against where the plan went);
:math:`e_{rms}` is the root of the paper's "mean squared error".
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ikap_drake.paths import ReferencePath, project_onto_path

__all__ = ["TrackingError", "mcnemar", "paired_bootstrap_interval", "relative_change",
           "tracking_error", "wilson_interval"]


@dataclass(frozen=True)
class TrackingError:
    """The measures of the module docstring for one plan, meters."""

    time: float
    rms: float
    closest: float
    max: float

    def to_dict(self) -> dict:
        return asdict(self)


def tracking_error(plan: ReferencePath, times, path) -> TrackingError:
    """Tracking error of ``plan`` against an executed path (module docstring).

    Args:
        plan: the plan (at least two poses).
        times: (N,) increasing sample times of the executed path, seconds;
            they must cover the plan's span.
        path: (N, 2+) executed positions (x, y, ...) at ``times``, meters.

    Raises:
        ValueError: for mismatched shapes or a path that does not cover the plan.
    """
    times = np.asarray(times, dtype=np.float64)
    path = np.asarray(path, dtype=np.float64)
    if plan.num_poses < 2:
        raise ValueError(f"tracking_error: the plan needs at least 2 poses, got "
                         f"{plan.num_poses}")
    if times.ndim != 1 or path.ndim != 2 or path.shape[0] != times.shape[0] \
            or path.shape[1] < 2:
        raise ValueError(f"tracking_error: path must be (N, 2+) with N = len(times), got "
                         f"times {times.shape} and path {path.shape}")
    tolerance = 1e-6
    if len(times) < 2 or times[0] > plan.start_time + tolerance \
            or times[-1] < plan.end_time - tolerance:
        span = (f"{times[0]:.3f}-{times[-1]:.3f} s" if len(times) else "nothing")
        raise ValueError(f"tracking_error: the executed path ({span}) does not cover the "
                         f"plan ({plan.start_time:.3f}-{plan.end_time:.3f} s)")
    t = plan.times()[1:]
    executed = np.stack([np.interp(t, times, path[:, k]) for k in range(2)], axis=-1)
    distances = np.linalg.norm(executed - plan.X_WP[1:, :2], axis=1)
    points, arc_lengths = plan.X_WP[:, :2], plan.arc_lengths()
    closest = [np.linalg.norm(q - project_onto_path(points, q, arc_lengths).point)
               for q in executed]
    return TrackingError(float(distances.mean()), float(math.sqrt((distances ** 2).mean())),
                         float(np.mean(closest)), float(distances.max()))


def relative_change(candidate: float, baseline: float) -> float:
    """``(candidate - baseline) / baseline`` in percent (negative: lower)."""
    if not baseline > 0:
        return math.nan
    return 100.0 * (candidate - baseline) / baseline


def paired_bootstrap_interval(baseline, candidate, envs, worlds, rng: np.random.Generator, *,
                              change: str = "relative", weights: str = "envs",
                              resamples: int = 2000, level: float = 0.95
                              ) -> tuple[float, float]:
    """Percentile bootstrap interval of the change of the candidate's mean
    against the baseline's on the same pairs, clustered by world: each
    resample draws, within each env, its worlds with replacement and then,
    within each drawn world, as many of its pairs with replacement (pairs in
    one world share its layout, so they are not independent).

    Args:
        baseline, candidate: (n,) paired values (the same pairs).
        envs: (n,) each pair's env; worlds: (n,) its world within the env.
        rng: the random generator (advanced).
        change: ``"relative"`` (percent of the baseline's mean) or
            ``"difference"`` (candidate - baseline, the values' units).
        weights: ``"envs"`` (the mean of the env means) or ``"pairs"``
            (every pair the same).
        resamples: bootstrap draws.
        level: coverage of the interval.

    Returns:
        (low, high).
    """
    baseline, candidate = np.asarray(baseline, float), np.asarray(candidate, float)
    envs, worlds = np.asarray(envs), np.asarray(worlds)
    if not (baseline.shape == candidate.shape == envs.shape == worlds.shape
            and baseline.ndim == 1 and len(baseline)):
        raise ValueError(f"paired_bootstrap_interval: baseline, candidate, envs and worlds must "
                         f"be equal-length non-empty vectors, got {baseline.shape}, "
                         f"{candidate.shape}, {envs.shape}, {worlds.shape}")
    if change not in ("relative", "difference") or weights not in ("envs", "pairs"):
        raise ValueError(f"paired_bootstrap_interval: change must be 'relative' or "
                         f"'difference' and weights 'envs' or 'pairs', got {change!r}, "
                         f"{weights!r}")
    values = np.stack([baseline, candidate])
    means = np.zeros((2, resamples))
    for env in dict.fromkeys(envs.tolist()):
        members = [np.flatnonzero((envs == env) & (worlds == world))
                   for world in dict.fromkeys(worlds[envs == env].tolist())]
        sizes = np.array([len(index) for index in members])
        padded = np.zeros((len(members), sizes.max()), dtype=np.int64)
        for k, index in enumerate(members):
            padded[k, :len(index)] = index
        chosen = rng.integers(len(members), size=(resamples, len(members)))
        drawn = sizes[chosen][..., None]  # (resamples, worlds, 1) pairs of each drawn world
        local = np.floor(rng.random((*chosen.shape, sizes.max())) * drawn).astype(np.int64)
        valid = np.arange(sizes.max()) < drawn
        picks = padded[chosen[..., None], local]
        sums = (values[:, picks] * valid).sum(axis=(2, 3))
        if weights == "envs":
            means += sums / valid.sum(axis=(1, 2)) / len(set(envs.tolist()))
        else:
            means += sums / len(envs)
    with np.errstate(divide="ignore", invalid="ignore"):
        changes = (100.0 * (means[1] - means[0]) / means[0] if change == "relative"
                   else means[1] - means[0])
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.nanpercentile(changes, [tail, 100.0 - tail])
    return float(low), float(high)


def mcnemar(baseline, candidate) -> dict:
    """Exact McNemar test of paired successes (two-sided binomial test on the
    discordant pairs, success probability 1/2).

    Args:
        baseline, candidate: (n,) bool successes on the same pairs.

    Returns:
        ``{"b": baseline only, "c": candidate only, "p": p-value}``.
    """
    baseline, candidate = np.asarray(baseline, bool), np.asarray(candidate, bool)
    if baseline.shape != candidate.shape or baseline.ndim != 1:
        raise ValueError(f"mcnemar: baseline and candidate must be equal-length vectors, got "
                         f"{baseline.shape} and {candidate.shape}")
    b, c = int(np.sum(baseline & ~candidate)), int(np.sum(~baseline & candidate))
    n = b + c
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1)) / 2 ** n
    return {"b": b, "c": c, "p": min(1.0, 2.0 * tail)}


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a success rate (default 95 %), as fractions."""
    if trials <= 0:
        return (math.nan, math.nan)
    p = successes / trials
    denominator = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))
