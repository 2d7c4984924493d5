r"""Continuous-time vehicle plants on the shared kinematics.

A plant integrates the vector field of a
:class:`~ikap_drake.kinematics.VehicleModel`,

.. math::

    \dot x = v\cos\psi,\qquad \dot y = v\sin\psi,\qquad \dot\psi = \omega,
    \qquad (v, \omega) = \text{model.twist}(u),

so the plant, the MPC and the training pipeline share one motion model and
one input saturation. The saturation is the model's smooth one (see
:mod:`ikap_drake.kinematics`): the Dubins car's turn rate is
:math:`\omega_{\max}\tanh(u_\omega/\omega_{\max})` with
:math:`\omega_{\max} = \sqrt{v^2+\epsilon^2}/R_{\min}`; the bicycle's steering
is :math:`\delta_{\max}\tanh(u_\delta/\delta_{\max})`, so
:math:`R_{\min} = L/\tan\delta_{\max}`; an optional speed limit is
:math:`v_{\max}\tanh(u_v/v_{\max})`. Any input is accepted and no path ever
curves tighter than :math:`R_{\min}`.

The plant evaluates the twist with the compiled formulas of
:mod:`~ikap_drake._compiled_kinematics` at every derivative evaluation, the
twist and the pose rates in one compiled call for the Dubins car and the
bicycle (the model's torch code for other models).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from ikap_drake._compiled_kinematics import compiled, compiled_model, model_twists, twists
from ikap_drake.kinematics import DubinsCar, KinematicBicycle, VehicleModel

__all__ = ["BicyclePlant", "DubinsPlant", "VehiclePlant"]


@compiled
def _pose_rates(kind: int, parameters: np.ndarray, u: np.ndarray, yaw: float) -> np.ndarray:
    """(x', y', yaw') (3,) of input u (2,) at heading yaw for a
    :func:`~ikap_drake._compiled_kinematics.compiled_model`, in one compiled
    call with the Python expressions' operations."""
    v, omega, _ = model_twists(kind, parameters, u.reshape(1, 2))
    return np.array([v[0] * math.cos(yaw), v[0] * math.sin(yaw), omega[0]])


class VehiclePlant(LeafSystem):
    """A planar vehicle: continuous state X_WB = (x, y, yaw), input ``actuation``.

    .. pydrake_system::

        name: VehiclePlant
        input_ports:
        - actuation
        output_ports:
        - state

    ``actuation`` (2) is the model's input: (v in m/s, turn rate in rad/s)
    for :class:`DubinsPlant`, (v in m/s, steering angle in rad) for
    :class:`BicyclePlant`; it is saturated by the model (module docstring).
    ``state`` (3) is the pose (x, y, yaw) of the vehicle frame B in the world
    W, meters and radians, yaw continuous (unwrapped). The output is the
    state itself (no direct feedthrough), so it can close any loop.

    Args:
        model: the vehicle model; its ``twist`` is the plant's input map.
    """

    def __init__(self, model: VehicleModel):
        super().__init__()
        if not isinstance(model, VehicleModel):
            raise ValueError(f"VehiclePlant needs a VehicleModel, got {type(model).__name__}")
        self.model = model
        self._compiled_model = compiled_model(model)
        self._actuation_port = self.DeclareVectorInputPort("actuation", 2)
        state_index = self.DeclareContinuousState(3)
        self._state_port = self.DeclareStateOutputPort("state", state_index)

    def get_actuation_input_port(self):
        return self._actuation_port

    def get_state_output_port(self):
        return self._state_port

    @property
    def min_turning_radius(self) -> float | None:
        """The model's minimum turning radius, meters (None: no limit)."""
        return self.model.min_turning_radius

    def set_pose(self, context, X_WB) -> None:
        """Sets the plant's state in its ``context`` to the pose (x, y, yaw)."""
        X_WB = np.asarray(X_WB, dtype=np.float64)
        if X_WB.shape != (3,) or not np.isfinite(X_WB).all():
            raise ValueError(f"{type(self).__name__}.set_pose: X_WB must be a finite "
                             f"(x, y, yaw), got {X_WB!r}")
        context.SetContinuousState(X_WB)

    def twist(self, u) -> tuple[float, float]:
        """(v, omega) in m/s and rad/s produced by the input ``u`` (2,)
        (:func:`~ikap_drake._compiled_kinematics.twists`)."""
        v, omega, _ = twists(self.model, np.asarray(u, dtype=np.float64))
        return float(v), float(omega)

    def DoCalcTimeDerivatives(self, context, derivatives):
        u = self._actuation_port.Eval(context)
        yaw = context.get_continuous_state_vector().GetAtIndex(2)
        if self._compiled_model is not None:
            derivatives.get_mutable_vector().SetFromVector(
                _pose_rates(*self._compiled_model, np.ascontiguousarray(u, dtype=np.float64),
                            yaw))
            return
        v, omega = self.twist(u)
        derivatives.get_mutable_vector().SetFromVector(
            np.array([v * math.cos(yaw), v * math.sin(yaw), omega]))


class DubinsPlant(VehiclePlant):
    """The Dubins car (:class:`~ikap_drake.kinematics.DubinsCar`) as a plant:
    ``actuation`` = (v in m/s, turn rate in rad/s). See :class:`VehiclePlant`.

    .. pydrake_system::

        name: DubinsPlant
        input_ports:
        - actuation
        output_ports:
        - state

    Args:
        turning_radius: R_min in meters (None: none, it may turn in place).
        max_speed: optional speed limit, m/s.
    """

    def __init__(self, turning_radius: float | None = None, max_speed: float | None = None):
        super().__init__(DubinsCar(turning_radius=turning_radius, max_speed=max_speed))


class BicyclePlant(VehiclePlant):
    """The kinematic bicycle (:class:`~ikap_drake.kinematics.KinematicBicycle`)
    as a plant: ``actuation`` = (v in m/s, front steering angle in rad), and
    ``R_min = wheelbase / tan(max_steering)``. See :class:`VehiclePlant`.

    .. pydrake_system::

        name: BicyclePlant
        input_ports:
        - actuation
        output_ports:
        - state

    Args:
        wheelbase: L in meters.
        max_steering: delta_max in radians, in (0, pi/2).
        max_speed: optional speed limit, m/s.
    """

    def __init__(self, wheelbase: float = KinematicBicycle.wheelbase,
                 max_steering: float = KinematicBicycle.max_steering,
                 max_speed: float | None = None):
        super().__init__(KinematicBicycle(wheelbase, max_steering, max_speed))

    @classmethod
    def from_turning_radius(cls, turning_radius: float, wheelbase: float = 0.5,
                            max_speed: float | None = None) -> "BicyclePlant":
        """The bicycle plant whose minimum turning radius is ``turning_radius`` (m)."""
        model = KinematicBicycle.from_turning_radius(turning_radius, wheelbase, max_speed)
        return cls(model.wheelbase, model.max_steering, model.max_speed)
