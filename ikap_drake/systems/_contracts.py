"""The port contracts of the closed loop's blocks.

A block is any Drake System with its role's named ports; the package's own
blocks are implementations, and a user's block with the same ports plugs in
(:func:`~ikap_drake.diagrams.build_closed_loop` checks it when the loop is
built):

- :data:`PLANNER`: inputs ``depth_image`` (abstract, an ``ImageDepth32F``),
  ``state`` (3: X_WB as x, y, yaw in m, rad) and ``goal`` (2: p_WG, m);
  outputs ``reference_path`` (abstract, a
  :class:`~ikap_drake.paths.ReferencePath` in the world frame) and
  ``collision_probability`` (1).
- :data:`TRACKER`: inputs ``state`` (3) and ``reference_path`` (abstract);
  output ``actuation`` (2: the plant model's input, speed in m/s and turn
  rate in rad/s for the Dubins car or steering angle in rad for the
  bicycle). Its period is that of its periodic discrete update, if it
  declares one (:func:`update_period`); ``actuation`` may also depend
  directly on ``state`` and ``reference_path`` (the plant and the planner
  output state, so the loop has no algebraic loop).

Profiling hook (optional): a block's ``reset_profiling()`` is called before
each episode, and a tracker's ``timer`` (a
:class:`~ikap_drake.systems.WallTimer`) gives the episode's ``controller``
timing.
"""

from __future__ import annotations

from dataclasses import dataclass

from pydrake.systems.framework import PortDataType, System

__all__ = ["PLANNER", "TRACKER", "PortContract", "update_period"]


@dataclass(frozen=True)
class PortContract:
    """The named ports a block of ``role`` must have.

    Args:
        role: e.g. ``"tracker"``.
        inputs, outputs: {port name: vector size, or None for an abstract port}.
    """

    role: str
    inputs: dict
    outputs: dict

    def describe(self) -> str:
        """The ports as a phrase, e.g. ``inputs state (3), reference_path
        (abstract); output actuation (2)``."""
        def ports(items):
            return ", ".join(f"{name} ({'abstract' if size is None else size})"
                             for name, size in items.items())
        return (f"inputs {ports(self.inputs)}; output{'s' if len(self.outputs) > 1 else ''} "
                f"{ports(self.outputs)}")

    def check(self, system, name: str | None = None) -> System:
        """Returns ``system`` if it is a Drake System with these ports;
        ValueError naming the first missing or mismatched port otherwise."""
        what = f"the {self.role}" + (f" {name!r}" if name else "")
        if not isinstance(system, System):
            raise ValueError(f"{what} must be a Drake System (e.g. a LeafSystem) with "
                             f"{self.describe()}, got {type(system).__name__}")
        for direction, wanted in (("input", self.inputs), ("output", self.outputs)):
            has = system.HasInputPort if direction == "input" else system.HasOutputPort
            get = system.GetInputPort if direction == "input" else system.GetOutputPort
            for port_name, size in wanted.items():
                if not has(port_name):
                    raise ValueError(f"{what} {system.get_name() or type(system).__name__!r} "
                                     f"lacks the {direction} port {port_name!r}; a {self.role} "
                                     f"has {self.describe()}")
                port = get(port_name)
                vector = port.get_data_type() == PortDataType.kVectorValued
                if (size is None) == vector or (vector and port.size() != size):
                    found = f"a vector of {port.size()}" if vector else "abstract"
                    raise ValueError(f"{what}'s {direction} port {port_name!r} is {found}; a "
                                     f"{self.role} has {self.describe()}")
        return system


PLANNER = PortContract("planner", {"depth_image": None, "state": 3, "goal": 2},
                       {"reference_path": None, "collision_probability": 1})
"""The planner's ports (see the module docstring)."""
TRACKER = PortContract("tracker", {"state": 3, "reference_path": None}, {"actuation": 2})
"""The tracker's (controller's) ports (see the module docstring)."""


def update_period(system: System) -> float | None:
    """The period of ``system``'s unique periodic discrete update, seconds
    (None: it has none)."""
    event = system.GetUniquePeriodicDiscreteUpdateAttribute()
    return None if event is None else event.period_sec()
