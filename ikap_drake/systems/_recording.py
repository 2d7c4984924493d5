"""Recording of the planner's outputs over an episode."""

from __future__ import annotations

from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem, ValueProducer

from ikap_drake.paths import ReferencePath

__all__ = ["ReferencePathLog", "ReferencePathLogger"]


class ReferencePathLog:
    """The plans a :class:`ReferencePathLogger` saw in one Context, in order.

    Attributes:
        plans: every distinct plan, oldest first.
        collision_probabilities: the collision probability seen with each
            plan, one per plan.
    """

    def __init__(self):
        self.plans: list[ReferencePath] = []
        self.collision_probabilities: list[float] = []

    def Clear(self) -> None:
        """Empties the log (as ``VectorLog.Clear`` does)."""
        self.plans.clear()
        self.collision_probabilities.clear()


class ReferencePathLogger(LeafSystem):
    """Keeps every distinct plan seen on its input, in order, in the Context.

    .. pydrake_system::

        name: ReferencePathLogger
        input_ports:
        - reference_path
        - collision_probability

    At every simulator step (a per-step publish) a plan whose start time is
    newer than the last one logged is appended to the Context's
    :class:`ReferencePathLog`, with its collision probability. As
    ``VectorLogSink``'s log, it is a cache entry of the Context that only
    the publish writes: :meth:`FindLog` reads it, a new Context starts with
    an empty one, and ``FindMutableLog(root_context).Clear()`` empties it
    before a Context is reused (``SetDefaultContext`` leaves logs as they
    are). :meth:`GetLog` takes this system's own Context.

    Attributes:
        plans, collision_probabilities: those of the log this logger wrote
            to last, i.e. of its Context when one Simulator runs it;
            :meth:`FindLog` names the Context.
    """

    def __init__(self):
        super().__init__()
        self._reference_path_port = self.DeclareAbstractInputPort(
            "reference_path", Value(ReferencePath.empty()))
        self._collision_probability_port = self.DeclareVectorInputPort(
            "collision_probability", 1)
        self._log_entry = self.DeclareCacheEntry(
            "log", ValueProducer(allocate=lambda: Value(ReferencePathLog()),
                                 calc=lambda context, value: None),
            prerequisites_of_calc={self.nothing_ticket()})
        self.DeclarePerStepPublishEvent(self._record)
        self._last_log = ReferencePathLog()

    def get_reference_path_input_port(self):
        return self._reference_path_port

    def get_collision_probability_input_port(self):
        return self._collision_probability_port

    def GetLog(self, context) -> ReferencePathLog:
        """The log of this system's ``context`` (to read)."""
        return self.GetMutableLog(context)

    def GetMutableLog(self, context) -> ReferencePathLog:
        """The log of this system's ``context`` (to clear)."""
        self.ValidateContext(context)
        # Never calculated, so never up to date: the mutable access that
        # VectorLogSink uses too, which triggers no computation.
        return self._log_entry.get_mutable_cache_entry_value(context).GetMutableValueOrThrow()

    def FindLog(self, root_context) -> ReferencePathLog:
        """The log within the containing Diagram's ``root_context``."""
        return self.GetLog(self.GetMyContextFromRoot(root_context))

    def FindMutableLog(self, root_context) -> ReferencePathLog:
        """The log within the containing Diagram's ``root_context``, to clear."""
        return self.GetMutableLog(self.GetMyContextFromRoot(root_context))

    @property
    def plans(self) -> list[ReferencePath]:
        return self._last_log.plans

    @property
    def collision_probabilities(self) -> list[float]:
        return self._last_log.collision_probabilities

    def clear(self) -> None:
        """Empties the log this logger wrote to last."""
        self._last_log.Clear()

    def _record(self, context):
        log = self._last_log = self.GetMutableLog(context)
        plan = self._reference_path_port.Eval(context)
        if not plan.is_empty and (not log.plans or plan.start_time > log.plans[-1].start_time):
            log.plans.append(plan)
            log.collision_probabilities.append(
                float(self._collision_probability_port.Eval(context)[0]))
