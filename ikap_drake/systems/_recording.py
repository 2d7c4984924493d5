"""Recording of the planner's outputs over an episode."""

from __future__ import annotations

from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from ikap_drake.paths import ReferencePath

__all__ = ["ReferencePathLogger"]


class ReferencePathLogger(LeafSystem):
    """Keeps every distinct plan seen on its input, in order.

    .. pydrake_system::

        name: ReferencePathLogger
        input_ports:
        - reference_path
        - collision_probability

    At every simulator step (a per-step publish) a plan whose start time is
    newer than the last one logged is appended to :attr:`plans`, with its
    collision probability in :attr:`collision_probabilities`. The log lives
    on the system (as ``VectorLogSink``'s per-system log does): call
    :meth:`clear` before reusing the diagram for another episode.
    """

    def __init__(self):
        super().__init__()
        self._reference_path_port = self.DeclareAbstractInputPort(
            "reference_path", Value(ReferencePath.empty()))
        self._collision_probability_port = self.DeclareVectorInputPort(
            "collision_probability", 1)
        self.DeclarePerStepPublishEvent(self._record)
        self.plans: list[ReferencePath] = []
        self.collision_probabilities: list[float] = []

    def get_reference_path_input_port(self):
        return self._reference_path_port

    def get_collision_probability_input_port(self):
        return self._collision_probability_port

    def clear(self) -> None:
        self.plans.clear()
        self.collision_probabilities.clear()

    def _record(self, context):
        plan = self._reference_path_port.Eval(context)
        if not plan.is_empty and (not self.plans or plan.start_time > self.plans[-1].start_time):
            self.plans.append(plan)
            self.collision_probabilities.append(
                float(self._collision_probability_port.Eval(context)[0]))
