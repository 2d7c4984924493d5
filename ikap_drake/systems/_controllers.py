r"""Fixed-rate path trackers: a lookahead PID and a receding-horizon MPC.

Both read the vehicle ``state`` X_WB and the planner's ``reference_path`` (a
:class:`~ikap_drake.systems.ReferencePath` in the world frame) and hold the
plant input ``actuation`` between updates (discrete state, zero-order hold),
so they swap without rewiring and never form an algebraic loop. Both drive
any :class:`~ikap_drake.kinematics.VehicleModel`:

- :class:`PidTracker` computes a desired body twist (speed, curvature) and
  turns it into the plant's input with the model's ``input_for_twist``
  (curvature clipped just inside :math:`1/R_{\min}`), so the same gains drive
  the Dubins car and the bicycle.
- :class:`MpcTracker` optimises the plant model's own inputs with
  :class:`~ikap_drake.mpc.TrackingMPC`, whose model saturates exactly as the
  plant does.

With an empty reference (no plan yet) both output zero actuation. Both are
implementations of the tracker contract (:data:`~ikap_drake.systems.TRACKER`):
a user's block with the same ports replaces them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from ikap_drake._validation import check_choice, check_count, check_non_negative, check_positive
from ikap_drake.configs import Config
from ikap_drake.kinematics import VehicleModel
from ikap_drake.mpc import TrackingMPC
from ikap_drake.paths import ReferencePath, point_at_arc_length, project_onto_path
from ikap_drake.poses import wrap
from ikap_drake.systems._realtime_iteration import (GaussNewtonStep, reference_in_body,
                                                    shifted_inputs)
from ikap_drake.systems._timing import WallTimer

__all__ = ["MpcTracker", "MpcTrackerConfig", "PidTracker", "PidTrackerConfig"]


class _Tracker(LeafSystem):
    """Ports, state and the periodic update shared by the trackers; a
    subclass implements ``_control(time, X_WB, reference, memory)``."""

    def __init__(self, model: VehicleModel, period: float, initial_memory: np.ndarray):
        super().__init__()
        if not isinstance(model, VehicleModel):
            raise ValueError(f"{type(self).__name__} needs a VehicleModel, got "
                             f"{type(model).__name__}")
        self.model, self.period = model, float(period)
        self._initial_memory = np.asarray(initial_memory, dtype=np.float64)
        self._state_port = self.DeclareVectorInputPort("state", 3)
        self._reference_path_port = self.DeclareAbstractInputPort(
            "reference_path", Value(ReferencePath.empty()))
        self._actuation_index = self.DeclareDiscreteState(2)
        self._memory_index = self.DeclareDiscreteState(self._initial_memory)
        self._actuation_port = self.DeclareStateOutputPort("actuation", self._actuation_index)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.timer = WallTimer()
        """Wall time spent in the control updates: profiling on the system,
        not simulation state (cumulative; ``run_episode`` zeroes it)."""

    def reset_profiling(self) -> None:
        """Zeroes the profiling (the profiling hook of ``_contracts``)."""
        self.timer.reset()

    def get_state_input_port(self):
        return self._state_port

    def get_reference_path_input_port(self):
        return self._reference_path_port

    def get_actuation_output_port(self):
        return self._actuation_port

    def _update(self, context, discrete_state):
        with self.timer:
            reference = self._reference_path_port.Eval(context)
            if reference.is_empty:
                actuation, memory = np.zeros(2), self._initial_memory
            else:
                actuation, memory = self._control(
                    context.get_time(), self._state_port.Eval(context), reference,
                    context.get_discrete_state(self._memory_index).value())
            discrete_state.get_mutable_vector(self._actuation_index).SetFromVector(actuation)
            discrete_state.get_mutable_vector(self._memory_index).SetFromVector(memory)

    def _input_for_twist(self, v: float, omega: float) -> np.ndarray:
        with torch.inference_mode():
            return self.model.input_for_twist(torch.tensor(v, dtype=torch.float64),
                                              torch.tensor(omega, dtype=torch.float64)).numpy()


@dataclass(frozen=True)
class PidTrackerConfig(Config):
    """Gains of :class:`PidTracker`.

    Args:
        period: control period, seconds (default 50 Hz).
        lookahead_distance: L, how far along the path the aim point lies, m.
        kp: proportional gain, curvature (1/m) per radian of aim angle;
            ``2 / L`` is pure pursuit for small angles.
        ki: integral gain, 1/m per rad s.
        kd: derivative gain, 1/m per rad/s.
        integral_limit: bound on the integral of the aim angle, rad s
            (anti-windup).
        speed_gain: along-track gain, (m/s) per meter the vehicle lags the
            time-parameterised reference.
        max_speed: speed command bound, m/s; None: the plant model's speed
            limit (unbounded for a model without one).
    """

    period: float = 0.02
    lookahead_distance: float = 1.0
    kp: float = 2.0
    ki: float = 0.1
    kd: float = 0.05
    integral_limit: float = 0.5
    speed_gain: float = 1.0
    max_speed: float | None = None

    def __post_init__(self):
        owner = "PidTrackerConfig"
        check_positive(owner, period=self.period, lookahead_distance=self.lookahead_distance)
        check_positive(owner, optional=True, max_speed=self.max_speed)
        check_non_negative(owner, kp=self.kp, ki=self.ki, kd=self.kd,
                           integral_limit=self.integral_limit, speed_gain=self.speed_gain)


class PidTracker(_Tracker):
    r"""Heading / cross-track PID toward a lookahead point on the reference.

    .. pydrake_system::

        name: PidTracker
        input_ports:
        - state
        - reference_path
        output_ports:
        - actuation

    Every ``period`` seconds, with B the vehicle at p_WB and heading psi:

    1. project p_WB onto the reference polyline: arc length :math:`s^*`;
    2. aim at the point A at arc length :math:`s^* + L` (the path end if
       closer) and take the aim angle
       :math:`\alpha = \angle(p_{WA} - p_{WB}) - \psi` (wrapped). It mixes
       heading and cross-track error: on a straight path
       :math:`\alpha = \Delta\psi - \arctan(d / L)` for a lateral offset d;
    3. curvature :math:`\kappa = k_p\alpha + k_i\int\alpha\,dt + k_d\dot\alpha`
       (integral clamped to ``integral_limit``);
    4. speed :math:`v = \text{clip}(v_{ref}(t) + k_s (s_{ref}(t) - s^*), 0,
       v_{\max})` with :math:`s_{ref}(t)`, :math:`v_{ref}(t)` the arc length
       and speed of the time-parameterised reference at time t, so the
       vehicle keeps to the plan's schedule; it only drives forward;
    5. ``actuation = model.input_for_twist(v, kappa v)``: the model clips the
       curvature just inside its limit and maps the twist to its own input
       (turn rate for the Dubins car, steering angle for the bicycle).

    Args:
        model: the plant's vehicle model.
        config: the gains.

    Attributes:
        max_speed: the speed command bound v_max, m/s: the lower of the
            config's and the model's limits.
    """

    def __init__(self, model: VehicleModel, config: PidTrackerConfig = PidTrackerConfig()):
        # memory: (has previous aim angle, previous aim angle, integral)
        super().__init__(model, config.period, np.zeros(3))
        self.config = config
        limits = [v for v in (config.max_speed, model.max_speed) if v is not None]
        self.max_speed = min(limits) if limits else math.inf

    def _control(self, time, X_WB, reference, memory):
        c = self.config
        points = reference.X_WP[:, :2]
        arc_lengths = reference.arc_lengths()
        projection = project_onto_path(points, X_WB[:2], arc_lengths)
        aim = point_at_arc_length(points, arc_lengths,
                                  projection.arc_length + c.lookahead_distance)
        alpha = wrap(math.atan2(aim[1] - X_WB[1], aim[0] - X_WB[0]) - X_WB[2])
        has_previous, previous, integral = memory
        integral = min(max(integral + alpha * c.period, -c.integral_limit), c.integral_limit)
        derivative = wrap(alpha - previous) / c.period if has_previous else 0.0
        curvature = c.kp * alpha + c.ki * integral + c.kd * derivative
        # The schedule: where and how fast the reference is at this time.
        last = reference.num_poses - 1
        index = min(max((time - reference.start_time) / reference.dt, 0.0), float(last))
        i = min(int(index), max(last - 1, 0))
        if last > 0:
            v_reference = (arc_lengths[i + 1] - arc_lengths[i]) / reference.dt
            s_reference = arc_lengths[i] + (index - i) * (arc_lengths[i + 1] - arc_lengths[i])
        else:
            v_reference, s_reference = 0.0, 0.0
        v = v_reference + c.speed_gain * (s_reference - projection.arc_length)
        v = min(max(v, 0.0), self.max_speed)
        return self._input_for_twist(v, curvature * v), np.array([1.0, alpha, integral])


@dataclass(frozen=True)
class MpcTrackerConfig(Config):
    """Settings of :class:`MpcTracker`.

    Args:
        period: control period, seconds (default 50 Hz).
        dt: MPC step, seconds (the reference's 0.1 s by default).
        horizon: MPC steps T (prediction ``T * dt`` seconds).
        Q, R, Q_terminal: :class:`~ikap_drake.mpc.TrackingMPC` weights on
            (x, y, yaw) errors and on the inputs.
        iterations_per_step: steps per control update (1: real-time
            iteration).
        hessian: the Hessian of those warm-started steps:
            ``"gauss-newton"`` (the real-time iteration's usual choice,
            compiled: :mod:`~ikap_drake.systems._realtime_iteration`) or
            ``"newton"`` (the batched torch solver's exact Newton step);
            the cold first solve is always Newton. Both share the MPC's
            optimum as their fixed point.
        first_solve_iterations: iteration cap of the cold first solve.
        tolerance: the first solve's convergence tolerance, input units.
    """

    period: float = 0.02
    dt: float = 0.1
    horizon: int = 15
    Q: tuple[float, float, float] = (1.0, 1.0, 0.1)
    R: tuple[float, float] = (0.01, 0.01)
    Q_terminal: tuple[float, float, float] | None = None
    iterations_per_step: int = 1
    hessian: str = "gauss-newton"
    first_solve_iterations: int = 20
    tolerance: float = 1e-3

    def __post_init__(self):
        owner = "MpcTrackerConfig"
        check_positive(owner, period=self.period, dt=self.dt, tolerance=self.tolerance)
        check_choice(owner, "hessian", self.hessian, ("newton", "gauss-newton"))
        check_count(owner, horizon=self.horizon, iterations_per_step=self.iterations_per_step,
                    first_solve_iterations=self.first_solve_iterations)
        for name in ("Q", "R", "Q_terminal"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(float(x) for x in value))


class MpcTracker(_Tracker):
    r"""Receding-horizon MPC on the plant's own model, by real-time iteration.

    .. pydrake_system::

        name: MpcTracker
        input_ports:
        - state
        - reference_path
        output_ports:
        - actuation

    Every ``period`` seconds at time t: sample the reference at
    :math:`t + k\,dt`, k = 0..T (held after its last pose), express it in the
    vehicle frame B and improve the inputs :math:`\mathbf{u}_{0:T-1}` of
    :class:`~ikap_drake.mpc.TrackingMPC`'s problem (same model, weights and
    wrapped heading error, :math:`x_0 = 0`); output :math:`\mathbf{u}_0`.

    Real-time iteration (Diehl, Bock and Schloeder 2005): the previous
    solution, shifted by the elapsed time (linear interpolation, last input
    held), warm-starts ``iterations_per_step`` Gauss-Newton steps (compiled,
    one sample: :mod:`~ikap_drake.systems._realtime_iteration`) or Newton
    steps (:class:`~ikap_drake.mpc.TrackingMPC`), each with its line search,
    so the cost never rises. The iterates converge over consecutive updates
    while the reference moves slowly, and their fixed point is the MPC's
    optimum.
    The first update of an episode (and any whose inputs are not finite)
    solves cold, up to ``first_solve_iterations``.

    The inputs are the model's own (unsaturated) inputs; the plant applies
    the same saturation the MPC predicted with, so the speed and
    turning-radius limits hold by construction.

    Args:
        model: the plant's vehicle model.
        config: the settings.

    Attributes:
        cold_solves: how many updates solved cold: profiling on the system,
            not simulation state (cumulative; ``run_episode`` zeroes it).
    """

    def __init__(self, model: VehicleModel, config: MpcTrackerConfig = MpcTrackerConfig()):
        T = config.horizon
        # memory: (time of the last solve, NaN before the first; its T inputs)
        super().__init__(model, config.period, np.concatenate(([math.nan], np.zeros(2 * T))))
        self.config = config
        # (the open-loop search from the arcs, as the shipped evaluation ran)
        weights = dict(Q=config.Q, R=config.R, Q_terminal=config.Q_terminal,
                       tolerance=config.tolerance, line_search="open-loop", warm_start="arcs")
        self.mpc = TrackingMPC(model, config.dt, max_iterations=config.first_solve_iterations,
                               **weights)
        self._warm_mpc = TrackingMPC(model, config.dt, max_iterations=config.iterations_per_step,
                                     hessian=config.hessian, **weights)
        self._gauss_newton_step = GaussNewtonStep(
            model, config.dt, self.mpc.Q.numpy(), self.mpc.R.numpy(),
            self.mpc.Q_terminal.numpy(), T, config.tolerance)
        self._steps = np.arange(T + 1) * config.dt
        self.cold_solves = 0

    def reset_profiling(self) -> None:
        super().reset_profiling()
        self.cold_solves = 0

    def _control(self, time, X_WB, reference, memory):
        T = self.config.horizon
        X_BP = reference_in_body(reference.X_WP, reference.start_time, reference.dt,
                                 time + self._steps, X_WB)
        inputs = None
        if not math.isnan(memory[0]):
            inputs = shifted_inputs(memory[1:].reshape(T, 2), (time - memory[0]) / self.config.dt)
            inputs = self._warm_step(X_BP, inputs)
            if not np.isfinite(inputs).all():
                inputs = None
        if inputs is None:
            self.cold_solves += 1
            with torch.inference_mode():
                inputs = self.mpc(torch.from_numpy(X_BP).unsqueeze(0)).inputs[0].numpy()
        return inputs[0], np.concatenate(([time], inputs.ravel()))

    def _warm_step(self, X_BP: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """``iterations_per_step`` steps from the shifted inputs (T, 2)."""
        if self.config.hessian == "gauss-newton":
            for _ in range(self.config.iterations_per_step):
                inputs = self._gauss_newton_step(X_BP, inputs)
            return inputs
        with torch.inference_mode():
            return self._warm_mpc(torch.from_numpy(X_BP).unsqueeze(0),
                                  u_init=torch.from_numpy(inputs).unsqueeze(0)).inputs[0].numpy()
