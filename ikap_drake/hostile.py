"""A seeded set of hard tracking references for the MPC.

What an untrained planner early in training hands the MPC, in four kinds,
sample ``i`` being of kind ``HOSTILE_KINDS[i % 4]``:

* ``arc``: a feasible constant-twist arc (curvature within 0.9 / R_min);
* ``s-curve``: ``y = A sin(2 pi x / wavelength)`` (wavelength 1-3 m), its
  peak curvature 1.5-4 times the turning limit, starting at an angle to the
  robot;
* ``polyline``: straight segments through 4 random key points, the heading
  turning by N(0, 0.8 rad) at each corner;
* ``sharp-turn``: a straight line that turns on the spot by 45-145 degrees
  (either way) after 25-60 % of its length.

Every reference starts at the robot (the origin) and runs at a constant
speed of 0.6-2 m/s (along x for the S-curves), so it covers ``speed * T *
dt`` meters; polyline headings are the segments' (they jump at the
corners). The number of random draws depends on ``batch`` only, so a seed
gives the same parameters for every horizon.
"""

from __future__ import annotations

import math

import torch

from ikap_drake.kinematics import se2_rollout

__all__ = ["HOSTILE_KINDS", "hostile_references"]

HOSTILE_KINDS = ("arc", "s-curve", "polyline", "sharp-turn")
_CORNERS = 4  # key points of a polyline


def _polyline(headings, lengths, arclength):
    """Poses (B, N, 3) at arc lengths (B, N) along polylines from the origin
    whose K segments have headings (B, K) (radians) and lengths (B, K) (m);
    the last segment is extended beyond its end."""
    ends = torch.cumsum(lengths, -1)
    segment = torch.searchsorted(ends[:, :-1].contiguous(), arclength.contiguous(), right=True)
    starts = torch.cat((torch.zeros_like(ends[:, :1]), ends[:, :-1]), -1)
    step = torch.stack((torch.cos(headings), torch.sin(headings)), -1) * lengths[..., None]
    corners = torch.cat((torch.zeros_like(step[:, :1]), torch.cumsum(step, 1)[:, :-1]), 1)
    heading = torch.gather(headings, 1, segment)
    along = arclength - torch.gather(starts, 1, segment)
    xy = torch.gather(corners, 1, segment[..., None].expand(-1, -1, 2)) + along[..., None] \
        * torch.stack((torch.cos(heading), torch.sin(heading)), -1)
    return torch.cat((xy, heading[..., None]), -1)


def hostile_references(batch: int, horizon: int, dt: float = 0.1,
                       turning_radius: float = 1.46, seed: int = 0,
                       dtype: torch.dtype = torch.float32):
    """The hostile set (see the module docstring).

    Args:
        batch: B, the number of references.
        horizon: T, steps per reference.
        dt: time between poses, seconds.
        turning_radius: the vehicle's R_min, meters.
        seed: the generator's seed.
        dtype: of the result (the paths are computed in float64).

    Returns:
        ``(references, kinds)``: poses (B, T+1, 3) (x, y, yaw) in the robot
        frame (meters, radians), and (B,) the index into
        :data:`HOSTILE_KINDS` of each sample.
    """
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1 \
            or isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"hostile_references: batch and horizon must be integers >= 1, "
                         f"got {batch!r}, {horizon!r}")
    generator = torch.Generator().manual_seed(seed)

    def uniform(low, high, *shape):
        return low + (high - low) * torch.rand(batch, *shape, generator=generator,
                                               dtype=torch.float64)

    speed = uniform(0.6, 2.0)
    sign = torch.where(torch.rand(batch, generator=generator) < 0.5, -1.0, 1.0).double()
    arc_curvature = uniform(-0.9, 0.9) / turning_radius
    s_peak, s_wavelength = uniform(1.5, 4.0) / turning_radius, uniform(1.0, 3.0)
    turns = 0.8 * torch.randn(batch, _CORNERS - 1, generator=generator, dtype=torch.float64)
    shares = uniform(0.5, 1.5, _CORNERS)
    corner_angle, corner_at = uniform(math.radians(45), math.radians(145)), uniform(0.25, 0.6)

    t = torch.arange(horizon + 1, dtype=torch.float64) * dt
    arclength = speed[:, None] * t  # (B, T+1)
    length = arclength[:, -1:]
    arc = se2_rollout(torch.zeros(batch, 3, dtype=torch.float64),
                      speed[:, None].expand(-1, horizon),
                      (speed * arc_curvature)[:, None].expand(-1, horizon), dt)
    k = 2 * math.pi / s_wavelength[:, None]
    amplitude = sign[:, None] * s_peak[:, None] / (k * k)
    s_curve = torch.stack((arclength, amplitude * torch.sin(k * arclength),
                           torch.atan(amplitude * k * torch.cos(k * arclength))), -1)
    polyline = _polyline(torch.cat((torch.zeros_like(turns[:, :1]), torch.cumsum(turns, 1)), 1),
                         shares / shares.sum(-1, keepdim=True) * length, arclength)
    first = corner_at[:, None] * length
    sharp = _polyline(torch.stack((torch.zeros_like(corner_angle), sign * corner_angle), -1),
                      torch.cat((first, length - first), -1), arclength)
    kinds = torch.arange(batch) % len(HOSTILE_KINDS)
    references = torch.stack((arc, s_curve, polyline, sharp))[kinds, torch.arange(batch)]
    return references.to(dtype), kinds
