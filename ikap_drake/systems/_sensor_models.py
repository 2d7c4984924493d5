r"""Sensor and estimation models of the closed loop, as Drake systems; each
is off unless configured (:class:`~ikap_drake.diagrams.ClosedLoopConfig`'s
``depth_noise``, ``latency`` and ``odometry_drift``).

- :class:`DepthNoise` (:class:`DepthNoiseConfig`): an Intel RealSense D435i's
  active-stereo depth errors applied to the rendered depth image
  (:func:`add_depth_noise`).
- :class:`SensorDelay` and :class:`PlanDelay` (:class:`LatencyConfig`): the
  planner sees images and poses ``sensor_latency`` seconds old, and each of
  its plans acts ``compute_latency`` seconds after it was made.
- :class:`OdometryDrift` (:class:`OdometryDriftConfig`): the pose the planner
  and the controller see is the true pose plus a random walk in x, y, yaw.

Every random draw is a function of the model's ``seed`` and of simulation
time (a depth frame's time, a drift step's index), never of a process's
history: a reused loop repeats an episode, and a run does not depend on how
many workers share it. :data:`SENSOR_PRESETS` names the standard settings.

**Depth** (:func:`add_depth_noise`, per pixel of Z-depth z; f the camera's
focal length in pixels at its native resolution, b its baseline). A stereo
camera measures the disparity :math:`d = f b / z` with an error of
``subpixel_std_px`` pixels, so the depth error grows as the square of the
distance (Intel's "depth RMS error"),

.. math::

    \sigma_z = \frac{z^2\,\sigma_d}{f\,b},

and it reports disparities in steps of ``disparity_step_px``. In order:

1. pixels of an edge band, where the disparity inside the pixel's 3x3
   neighbourhood jumps by more than ``edge_disparity_px``, become flying
   pixels with probability ``flying_probability``: a value uniformly
   between the neighbourhood's nearest and farthest depth;
2. every valid pixel's disparity takes Gaussian noise of std
   ``subpixel_std_px`` and is rounded to a multiple of ``disparity_step_px``;
3. depth below ``min_range`` reads 0 ("too close"), beyond ``max_range``
   +inf ("no return");
4. edge-band pixels become holes with probability ``hole_probability`` and
   any pixel a dropout with probability ``dropout_probability``: they read
   0, as a RealSense reports a pixel without a stereo match.

Pixels the renderer already reports invalid (0 too close, +inf no return)
keep their value. The planners' preprocessing
(:func:`~ikap_drake.planning.preprocess_depth`) maps 0 and +inf alike to
"no information". The edge band, holes and flying pixels live at the
rendered resolution (one rendered pixel covers several native ones).

**Latency** (:class:`SensorDelay`, :class:`PlanDelay`). Both sample at the
planner's rate, in phase with its planning instants: the planner planning
at :math:`t_k` sees the image rendered and the pose estimated at
:math:`t_k - \text{sensor\_latency}`, and the plan it makes there acts from
:math:`t_k + \text{compute\_latency}`, its pose i then belonging to
:math:`t_k + \text{compute\_latency} + i\,dt` (the plan is held, zero-order,
until the next one acts). Before the first sample is old enough the
planner sees the episode's first one; before the first plan acts, the
controller holds the empty plan (zero actuation).

**Odometry drift** (:class:`OdometryDrift`). Every ``period`` seconds the
error :math:`e = (e_x, e_y, e_\psi)` takes an independent Gaussian step,
of variance :math:`q_s\,\Delta s + q_t\,\Delta t` per component (Δs the
distance travelled in the period, Δt the period), so after travelling s
meters in t seconds

.. math::

    \operatorname{Var} e_x = \operatorname{Var} e_y = \sigma_{p,s}^2\,s + \sigma_{p,t}^2\,t,
    \qquad \operatorname{Var} e_\psi = \sigma_{\psi,s}^2\,s + \sigma_{\psi,t}^2\,t,

with the ``*_per_sqrt_m`` and ``*_per_sqrt_s`` fields as the σ. The estimate
is :math:`\hat X_{WB} = X_{WB} + e`; the camera renders from, and the
episode monitor judges, the true pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special
from pydrake.common.value import Value
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from ikap_drake._compiled_kinematics import compiled
from ikap_drake._validation import check_count, check_non_negative, check_positive, fail
from ikap_drake.configs import Config
from ikap_drake.paths import ReferencePath

__all__ = ["DepthNoise", "DepthNoiseConfig", "LatencyConfig", "OdometryDrift",
           "OdometryDriftConfig", "PlanDelay", "SENSOR_PRESETS", "SensorDelay",
           "add_depth_noise", "depth_frame_key", "preset_names", "sensor_model"]

_TIME_TOLERANCE = 1e-9
"""Seconds by which a sample may miss its instant (event times are
``offset + n * period`` in floating point)."""


def _check_probabilities(owner: str, **values) -> None:
    for name, value in values.items():
        check_non_negative(owner, **{name: value})
        if value > 1:
            fail(owner, f"{name} must be a probability in [0, 1], got {value!r}")


class _Preset:
    """A config that a name of :data:`SENSOR_PRESETS` stands for in files."""

    @classmethod
    def from_dict(cls, data, *, where: str | None = None):
        """The config of plain data, or of a preset's name (a string)."""
        if isinstance(data, str):
            return sensor_model(where or cls.__name__, data, cls)
        return super().from_dict(data, where=where)


@dataclass(frozen=True)
class DepthNoiseConfig(_Preset, Config):
    """Active-stereo depth errors (module docstring); the defaults are an
    Intel RealSense D435i (docs/sensors.md gives the sources).

    Args:
        baseline: stereo baseline b, meters (D435i: 50 mm).
        focal_length_px: focal length f at the camera's native depth
            resolution, pixels (1280x720 at 87 deg HFOV: 674.4 px), not the
            rendered image's.
        subpixel_std_px: disparity error std sigma_d, pixels (Intel: 0.08
            typical).
        disparity_step_px: disparity quantisation step, pixels (1/32); 0:
            none.
        min_range: nearest valid depth, meters (D435i: 0.28 m at
            1280x720); nearer reads 0.
        max_range: farthest valid depth, meters; farther reads +inf.
        edge_disparity_px: disparity jump inside a 3x3 neighbourhood above
            which a pixel is in the edge band, native pixels.
        hole_probability: probability that an edge-band pixel is a hole.
        flying_probability: probability that an edge-band pixel is a
            flying pixel.
        dropout_probability: probability that any pixel drops out.
        seed: the noise of the frame at time t is a function of (seed, t)
            (:func:`depth_frame_key`).
    """

    baseline: float = 0.050
    focal_length_px: float = 640.0 / math.tan(math.radians(87.0) / 2)
    subpixel_std_px: float = 0.08
    disparity_step_px: float = 1.0 / 32.0
    min_range: float = 0.28
    max_range: float = 10.0
    edge_disparity_px: float = 4.0
    hole_probability: float = 0.5
    flying_probability: float = 0.3
    dropout_probability: float = 0.005
    seed: int = 0

    def __post_init__(self):
        owner = "DepthNoiseConfig"
        check_positive(owner, baseline=self.baseline, focal_length_px=self.focal_length_px,
                       min_range=self.min_range, max_range=self.max_range,
                       edge_disparity_px=self.edge_disparity_px)
        check_non_negative(owner, subpixel_std_px=self.subpixel_std_px,
                           disparity_step_px=self.disparity_step_px)
        if self.min_range >= self.max_range:
            fail(owner, f"need min_range < max_range, got {self.min_range!r}, "
                        f"{self.max_range!r}")
        _check_probabilities(owner, hole_probability=self.hole_probability,
                             flying_probability=self.flying_probability,
                             dropout_probability=self.dropout_probability)
        check_count(owner, minimum=0, seed=self.seed)

    def depth_std(self, z):
        """sigma_z = z^2 sigma_d / (f b) at depth ``z`` (meters), meters."""
        return np.square(z) * self.subpixel_std_px / (self.focal_length_px * self.baseline)


@dataclass(frozen=True)
class LatencyConfig(_Preset, Config):
    """Delays of the planner's inputs and of its plans (module docstring).

    Args:
        sensor_latency: age of the images and poses the planner sees,
            seconds (0: none).
        compute_latency: time from a planning instant to its plan acting,
            seconds (0: none).
    """

    sensor_latency: float = 0.05
    compute_latency: float = 0.05

    def __post_init__(self):
        check_non_negative("LatencyConfig", sensor_latency=self.sensor_latency,
                           compute_latency=self.compute_latency)


@dataclass(frozen=True)
class OdometryDriftConfig(_Preset, Config):
    """A random walk of the estimated pose (module docstring); the defaults
    are a visual-inertial odometry error budget (docs/sensors.md).

    Args:
        position_per_sqrt_m, yaw_per_sqrt_m_deg: std of the x and y error
            (meters) and of the yaw error (degrees) after one meter
            travelled; variances grow linearly with distance.
        position_per_sqrt_s, yaw_per_sqrt_s_deg: the same per second elapsed.
        period: time between steps of the walk, seconds.
        seed: step n of the walk is a function of (seed, n).
    """

    position_per_sqrt_m: float = 0.1 / math.sqrt(10.0)
    yaw_per_sqrt_m_deg: float = 3.0 / math.sqrt(10.0)
    position_per_sqrt_s: float = 0.002
    yaw_per_sqrt_s_deg: float = 0.02
    period: float = 0.1
    seed: int = 0

    def __post_init__(self):
        owner = "OdometryDriftConfig"
        check_non_negative(owner, position_per_sqrt_m=self.position_per_sqrt_m,
                           yaw_per_sqrt_m_deg=self.yaw_per_sqrt_m_deg,
                           position_per_sqrt_s=self.position_per_sqrt_s,
                           yaw_per_sqrt_s_deg=self.yaw_per_sqrt_s_deg)
        check_positive(owner, period=self.period)
        check_count(owner, minimum=0, seed=self.seed)

    def variance(self, distance, time) -> np.ndarray:
        """(..., 3) variance of (e_x, e_y, e_yaw) after ``distance`` meters
        travelled in ``time`` seconds (m^2, m^2, rad^2)."""
        position = self.position_per_sqrt_m ** 2 * np.asarray(distance) \
            + self.position_per_sqrt_s ** 2 * np.asarray(time)
        yaw = math.radians(self.yaw_per_sqrt_m_deg) ** 2 * np.asarray(distance) \
            + math.radians(self.yaw_per_sqrt_s_deg) ** 2 * np.asarray(time)
        return np.stack(np.broadcast_arrays(position, position, yaw), axis=-1)


SENSOR_PRESETS = {
    "realsense_d435i": DepthNoiseConfig(),
    "latency_100ms": LatencyConfig(sensor_latency=0.05, compute_latency=0.05),
    "vio_drift": OdometryDriftConfig(),
}
"""The named sensor models: an Intel RealSense D435i's depth noise, 100 ms
from exposure to action (50 ms to the planner, 50 ms of computing), and a
visual-inertial odometry's drift (docs/sensors.md)."""


def sensor_model(owner: str, value, kind: type):
    """``value`` as a config of class ``kind``: itself, or the preset of
    :data:`SENSOR_PRESETS` it names; ValueError naming ``owner`` and the
    valid presets otherwise."""
    if isinstance(value, kind):
        return value
    names = preset_names(kind)
    if isinstance(value, str) and value in names:
        return SENSOR_PRESETS[value]
    fail(owner, f"expected a {kind.__name__} (a mapping of its fields) or a preset name "
                f"({', '.join(names)}), got {value!r}")


def preset_names(kind: type) -> tuple[str, ...]:
    """The names of :data:`SENSOR_PRESETS` of the config class ``kind``."""
    return tuple(name for name, preset in SENSOR_PRESETS.items() if isinstance(preset, kind))


_MASK64 = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15


def _mix64(x: int) -> int:
    """SplitMix64's output function of ``x + golden ratio`` (64-bit ints)."""
    x = (x + _GOLDEN) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return x ^ (x >> 31)


def depth_frame_key(seed: int, time: float) -> int:
    """The 64-bit key of the depth noise of the frame rendered at ``time``
    seconds: a function of (seed, the time in microseconds)."""
    return _mix64(_mix64(seed) ^ (round(time * 1e6) & _MASK64))


@compiled
def _hash(key, counter):
    """SplitMix64 of ``key + counter * golden ratio`` (uint64): 64 random bits."""
    x = key + (counter + np.uint64(1)) * np.uint64(_GOLDEN)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@compiled
def _row_extremes(depth, fb, min_range):
    """(disparity, its minimum and maximum over each pixel's row neighbours)
    (H, W) float32, pixels: ``fb / z``, too close counting as ``min_range``
    and no return as disparity 0."""
    height, width = depth.shape
    disparity = np.empty((height, width), np.float32)
    for row in range(height):
        for col in range(width):
            z = depth[row, col]
            disparity[row, col] = fb / min_range if z <= 0 else (fb / z if z < np.inf else 0.0)
    low, high = disparity.copy(), disparity.copy()
    for row in range(height):
        for col in range(width - 1):
            a, b = disparity[row, col], disparity[row, col + 1]
            low[row, col], high[row, col] = min(low[row, col], b), max(high[row, col], b)
            low[row, col + 1], high[row, col + 1] = min(low[row, col + 1], a), \
                max(high[row, col + 1], a)
    return disparity, low, high


@compiled
def _noise_kernel(depth, out, key, quantiles, fb, sigma, step, min_range, max_range,
                  edge_px, hole, flying, dropout):
    """:func:`add_depth_noise` into ``out``; the thresholds ``hole``,
    ``flying``, ``dropout`` (uint64) are probabilities times 2^16."""
    height, width = depth.shape
    disparity, low, high = _row_extremes(depth, fb, min_range)
    low16 = np.uint64(0xFFFF)
    for row in range(height):
        first, last = max(row - 1, 0), min(row + 1, height - 1)
        for col in range(width):
            z = depth[row, col]
            if not (z > 0 and z < np.inf):  # reported invalid: kept
                out[row, col] = z
                continue
            d_near = max(max(high[first, col], high[row, col]), high[last, col])
            d_far = min(min(low[first, col], low[row, col]), low[last, col])
            edge = d_near - d_far > edge_px
            pixel = np.uint64(2 * (row * width + col))
            bits = _hash(key, pixel)
            d = np.float64(disparity[row, col])
            if edge and (bits >> np.uint64(48)) < flying:
                blend = np.float64(_hash(key, pixel + np.uint64(1)) >> np.uint64(11)) \
                    * 2.0 ** -53
                near, far = fb / d_near, (fb / d_far if d_far > 0 else np.inf)
                d = fb / (near + blend * (min(far, max_range) - near))
            d += sigma * quantiles[bits & low16]
            if step > 0:
                d = np.floor(d / step + 0.5) * step
            measured = fb / d if d > 0 else np.inf
            if measured < min_range:
                measured = 0.0
            elif measured > max_range:
                measured = np.inf
            if (edge and ((bits >> np.uint64(32)) & low16) < hole) \
                    or ((bits >> np.uint64(16)) & low16) < dropout:
                measured = 0.0
            out[row, col] = measured


def add_depth_noise(depth: np.ndarray, config: DepthNoiseConfig, key: int) -> np.ndarray:
    """The depth image (H, W) float32 meters as the camera of ``config``
    would report it (module docstring), its randomness drawn from ``key``.

    Pixel i's draws come from SplitMix64 of (key, 2i) and (key, 2i + 1):
    16 bits each pick the hole, the flying pixel and the dropout, and the
    Gaussian deviate is the normal quantile of 16 more (65,536 levels,
    scaled to unit variance, cut at 4.3 sigma).

    Args:
        depth: clean Z-depth (H, W), meters: 0 too close, +inf no return.
        config: the noise model.
        key: the frame's key (:func:`depth_frame_key`).
    """
    c = config
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    out = np.empty_like(depth)
    thresholds = [np.uint64(math.ceil(p * (1 << 16))) for p in (
        c.hole_probability, c.flying_probability, c.dropout_probability)]
    _noise_kernel(depth, out, np.uint64(key & _MASK64), _NORMAL_QUANTILES,
                  c.focal_length_px * c.baseline, float(c.subpixel_std_px),
                  float(c.disparity_step_px), float(c.min_range), float(c.max_range),
                  float(c.edge_disparity_px), *thresholds)
    return out


def _normal_quantiles() -> np.ndarray:
    """The 65,536 standard normal quantiles at (i + 1/2) / 65,536, scaled to
    unit variance: a standard normal deviate per 16 random bits."""
    quantiles = special.ndtri((np.arange(1 << 16) + 0.5) / (1 << 16))
    return quantiles / quantiles.std()


_NORMAL_QUANTILES = _normal_quantiles()


class DepthNoise(LeafSystem):
    """Applies :func:`add_depth_noise` to a depth image.

    .. pydrake_system::

        name: DepthNoise
        input_ports:
        - depth_image
        output_ports:
        - depth_image

    Both ports are ``ImageDepth32F`` in meters (connect RgbdSensor's
    ``depth_image_32f``); the output is a function of the input, the seed
    and the time (:func:`depth_frame_key`), so the camera renders only when
    the output is evaluated.
    """

    def __init__(self, config: DepthNoiseConfig = DepthNoiseConfig()):
        super().__init__()
        self.config = sensor_model("DepthNoise", config, DepthNoiseConfig)
        self._input = self.DeclareAbstractInputPort("depth_image", Value(ImageDepth32F()))
        self.DeclareAbstractOutputPort("depth_image", lambda: Value(ImageDepth32F()), self._calc,
                                       {self.time_ticket(), self._input.ticket()})

    def _calc(self, context, output):
        image = self._input.Eval(context)
        noisy = add_depth_noise(image.data[:, :, 0], self.config,
                                depth_frame_key(self.config.seed, context.get_time()))
        _write_image(output, noisy)


def _write_image(output, depth: np.ndarray) -> None:
    """Writes the (H, W) ``depth`` into the ``ImageDepth32F`` of ``output``."""
    image = output.get_mutable_value()
    if (image.height(), image.width()) != depth.shape:
        image.resize(depth.shape[1], depth.shape[0])
    image.mutable_data[:, :, 0] = depth


def _sample_phase(period: float, offset: float) -> float:
    """``offset`` modulo ``period``, in [0, period)."""
    phase = math.fmod(offset, period)
    return phase + period if phase < 0 else phase


class SensorDelay(LeafSystem):
    """A delay line on the planner's depth image and pose.

    .. pydrake_system::

        name: SensorDelay
        input_ports:
        - depth_image
        - X_WB
        output_ports:
        - depth_image
        - X_WB

    Samples both inputs every ``period`` seconds at the instants
    ``t_k - delay`` (t_k = k period, the planning instants) and at
    initialization; outputs, at time t, the newest sample at least ``delay``
    seconds old (before there is one, the initial sample). The samples live
    in the Context (abstract state).

    Args:
        delay: the age of what the outputs show, seconds (> 0).
        period: the planner's period, seconds (None: ``delay``).
    """

    def __init__(self, delay: float, period: float | None = None):
        super().__init__()
        check_positive("SensorDelay", delay=delay)
        check_positive("SensorDelay", optional=True, period=period)
        self.delay, self.period = float(delay), float(period or delay)
        self._image_input = self.DeclareAbstractInputPort("depth_image", Value(ImageDepth32F()))
        self._pose_input = self.DeclareVectorInputPort("X_WB", 3)
        self._samples_index = self.DeclareAbstractState(Value(()))
        prerequisites = {self.time_ticket(), self.abstract_state_ticket(self._samples_index)}
        self.DeclareAbstractOutputPort("depth_image", lambda: Value(ImageDepth32F()),
                                       self._calc_image, prerequisites)
        self.DeclareVectorOutputPort("X_WB", 3, self._calc_pose, prerequisites)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            self.period, _sample_phase(self.period, -self.delay), self._sample)

    def _take(self, context, time: float) -> tuple:
        depth = np.array(self._image_input.Eval(context).data[:, :, 0])
        return time, depth, np.array(self._pose_input.Eval(context))

    def _initialize(self, context, state):
        state.get_mutable_abstract_state(self._samples_index).set_value(
            (self._take(context, -math.inf),))

    def _sample(self, context, state):
        t = context.get_time()
        samples = context.get_abstract_state(self._samples_index).get_value()
        samples = samples + (self._take(context, t),)
        first = 0  # keep the newest sample old enough now, and newer ones
        while first + 1 < len(samples) and samples[first + 1][0] <= t - self.delay \
                + _TIME_TOLERANCE:
            first += 1
        state.get_mutable_abstract_state(self._samples_index).set_value(samples[first:])

    def _current(self, context) -> tuple:
        cutoff = context.get_time() - self.delay + _TIME_TOLERANCE
        samples = context.get_abstract_state(self._samples_index).get_value()
        return next((s for s in reversed(samples) if s[0] <= cutoff), samples[0])

    def _calc_image(self, context, output):
        _write_image(output, self._current(context)[1])

    def _calc_pose(self, context, output: BasicVector):
        output.SetFromVector(self._current(context)[2])


class PlanDelay(LeafSystem):
    """A delay line on the planner's plan.

    .. pydrake_system::

        name: PlanDelay
        input_ports:
        - reference_path
        output_ports:
        - reference_path

    Samples the input every ``period`` seconds at the instants ``t_k +
    delay``; a plan made at t_k acts from ``t_k + delay`` with its times
    shifted by ``delay``, until the next one acts; before the first, the
    output is the empty plan. The plans live in the Context (abstract state).

    Args:
        delay: time from a plan's making to its acting, seconds (> 0).
        period: the planner's period, seconds (None: ``delay``).
    """

    def __init__(self, delay: float, period: float | None = None):
        super().__init__()
        check_positive("PlanDelay", delay=delay)
        check_positive("PlanDelay", optional=True, period=period)
        self.delay, self.period = float(delay), float(period or delay)
        self._input = self.DeclareAbstractInputPort("reference_path",
                                                    Value(ReferencePath.empty()))
        # (start time of the newest plan received, the plans to act, shifted)
        self._plans_index = self.DeclareAbstractState(Value((-math.inf, ())))
        self.DeclareAbstractOutputPort(
            "reference_path", lambda: Value(ReferencePath.empty()), self._calc,
            {self.time_ticket(), self.abstract_state_ticket(self._plans_index)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            self.period, _sample_phase(self.period, self.delay), self._sample)

    def _sample(self, context, state):
        t = context.get_time()
        newest, plans = context.get_abstract_state(self._plans_index).get_value()
        plan = self._input.Eval(context)
        if not plan.is_empty and plan.start_time > newest:
            newest = plan.start_time
            plans = plans + (ReferencePath(plan.X_WP, plan.start_time + self.delay, plan.dt),)
        first = 0  # keep the plan acting now, and later ones
        while first + 1 < len(plans) and plans[first + 1].start_time <= t + _TIME_TOLERANCE:
            first += 1
        state.get_mutable_abstract_state(self._plans_index).set_value((newest, plans[first:]))

    def _calc(self, context, output):
        cutoff = context.get_time() + _TIME_TOLERANCE
        _, plans = context.get_abstract_state(self._plans_index).get_value()
        output.set_value(next((p for p in reversed(plans) if p.start_time <= cutoff),
                              ReferencePath.empty()))


class OdometryDrift(LeafSystem):
    """The estimated pose: the true pose plus a seeded random walk
    (module docstring).

    .. pydrake_system::

        name: OdometryDrift
        input_ports:
        - state
        output_ports:
        - state

    ``state`` in is the true X_WB (3: x, y, yaw in m, rad); out, the
    estimate. The error, the last position and the step count are discrete
    state; step n, at time ``(n + 1) period``, draws from
    ``default_rng([seed, n])``.
    """

    def __init__(self, config: OdometryDriftConfig = OdometryDriftConfig()):
        super().__init__()
        self.config = sensor_model("OdometryDrift", config, OdometryDriftConfig)
        self._input = self.DeclareVectorInputPort("state", 3)
        # (e_x, e_y, e_yaw, last x, last y, steps so far)
        self._drift_index = self.DeclareDiscreteState(6)
        self.DeclareVectorOutputPort("state", 3, self._calc, {
            self._input.ticket(), self.discrete_state_ticket(self._drift_index)})
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        period = self.config.period
        self.DeclarePeriodicDiscreteUpdateEvent(period, period, self._step)

    def error(self, context) -> np.ndarray:
        """The error (e_x, e_y, e_yaw) in ``context`` (m, m, rad)."""
        return context.get_discrete_state(self._drift_index).value()[:3].copy()

    def steps(self, context) -> int:
        """The steps the walk has taken in ``context`` (one per period)."""
        return int(context.get_discrete_state(self._drift_index).value()[5])

    def _initialize(self, context, discrete_state):
        x, y, _ = self._input.Eval(context)
        discrete_state.set_value(self._drift_index, [0.0, 0.0, 0.0, x, y, 0.0])

    def _step(self, context, discrete_state):
        c = self.config
        drift = context.get_discrete_state(self._drift_index).value()
        x, y, _ = self._input.Eval(context)
        distance = math.hypot(x - drift[3], y - drift[4])
        std = np.sqrt(c.variance(distance, c.period))
        step = std * np.random.default_rng([c.seed, int(drift[5])]).standard_normal(3)
        discrete_state.set_value(self._drift_index,
                                 [*(drift[:3] + step), x, y, drift[5] + 1.0])

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(self._input.Eval(context)
                             + context.get_discrete_state(self._drift_index).value()[:3])
