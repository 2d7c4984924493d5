r"""Running one episode of a closed loop, and what it returns.

The tracking error between a plan and the executed path (the paper's Table I
measure, made precise by the evaluation) is built from
:func:`plan_deviation`: for a plan :math:`X_{WP}(t)` made at :math:`t_0` and
the executed positions :math:`p_{WB}(t_j)` logged every ``log_period``
seconds,

.. math::

    e_j = \|p_{WB}(t_j) - p_{WP}(t_j)\|, \qquad t_0 \le t_j \le t_0 + T\,dt,

with ``matching="time"`` (the pose the plan scheduled for that instant), or
the distance from :math:`p_{WB}(t_j)` to the plan's polyline with
``matching="closest"`` (where the vehicle went, whatever its timing).
"""

from __future__ import annotations

import json
import math
import numbers
import time
from dataclasses import dataclass, field

import numpy as np

from ikap_drake import _threads
from ikap_drake.diagrams._closed_loop import ClosedLoop
from ikap_drake.paths import ReferencePath, project_onto_path
from ikap_drake.systems import Outcome

__all__ = ["EpisodeResult", "plan_deviation", "run_episode"]


def plan_deviation(plan: ReferencePath, times: np.ndarray, path: np.ndarray, *,
                   matching: str = "time") -> tuple[np.ndarray, np.ndarray]:
    """Distances between a plan and the executed path over the plan's span.

    Args:
        plan: the plan.
        times: (N,) sample times of the executed path, seconds.
        path: (N, 2+) executed positions (x, y, ...) at ``times``, meters.
        matching: ``"time"`` (distance to the plan's pose at the same time) or
            ``"closest"`` (distance to the plan's polyline).

    Returns:
        ``(sample_times, distances)``, both (M,) for the samples with
        ``plan.start_time <= t <= plan.end_time``, meters.
    """
    if matching not in ("time", "closest"):
        raise ValueError(f"plan_deviation: matching must be 'time' or 'closest', "
                         f"got {matching!r}")
    times = np.asarray(times, dtype=np.float64)
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[0] != times.shape[0] or path.shape[1] < 2:
        raise ValueError(f"plan_deviation: path must be (N, 2+) with N = {len(times)} "
                         f"samples, got {path.shape}")
    tolerance = 1e-9
    inside = (times >= plan.start_time - tolerance) & (times <= plan.end_time + tolerance)
    t, p = times[inside], path[inside, :2]
    if matching == "time":
        distances = np.linalg.norm(p - plan.sample(t)[:, :2], axis=1)
    else:
        points, arc = plan.X_WP[:, :2], plan.arc_lengths()
        distances = np.array([np.linalg.norm(q - project_onto_path(points, q, arc).point)
                              for q in p])
    return t, distances


@dataclass
class EpisodeResult:
    """What one episode did.

    Args:
        outcome: how it ended.
        reason: a sentence saying why.
        time: simulated time at the end, seconds.
        wall_time: wall time of the simulation, seconds.
        X_WB_start: (3,) start pose; p_WG: (2,) goal, meters.
        times, path: (N,) sample times and (N, 3) executed poses X_WB.
        input_times, inputs: (M,) times and (M, 2) actuation the controller held.
        plans: every distinct plan, in order; collision_probabilities: one each.
        timings: wall seconds spent rendering, in the network, in the
            controller and elsewhere (``render``, ``network``, ``controller``,
            ``other``).
        config: the loop's config (a dict).
        recoveries: how many times the planner backed away (recovery).
    """

    outcome: Outcome
    reason: str
    time: float
    wall_time: float
    X_WB_start: np.ndarray
    p_WG: np.ndarray
    times: np.ndarray
    path: np.ndarray
    input_times: np.ndarray
    inputs: np.ndarray
    plans: list[ReferencePath]
    collision_probabilities: list[float]
    timings: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    recoveries: int = 0

    @property
    def success(self) -> bool:
        return self.outcome is Outcome.REACHED_GOAL

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.time / self.wall_time if self.wall_time > 0 else math.inf

    def path_length(self) -> float:
        return float(np.linalg.norm(np.diff(self.path[:, :2], axis=0), axis=1).sum())

    def speeds(self) -> np.ndarray:
        """Executed speed between consecutive logged poses, m/s; steps shorter
        than 1 ms (the final pose, logged when the episode ends just after a
        sample) are skipped, since rounding dominates their quotient."""
        steps = np.diff(self.times)
        distances = np.linalg.norm(np.diff(self.path[:, :2], axis=0), axis=1)
        kept = steps >= 1e-3
        return distances[kept] / steps[kept]

    def peak_speed(self) -> float:
        """Highest executed speed between logged poses, m/s."""
        speeds = self.speeds()
        return float(speeds.max()) if speeds.size else 0.0

    def mean_speed(self) -> float:
        """Driven length over simulated time, m/s."""
        return self.path_length() / self.time if self.time > 0 else 0.0

    def goal_distance(self) -> float:
        """Distance from the final pose to the goal, meters."""
        return float(np.linalg.norm(self.path[-1, :2] - self.p_WG))

    def deviation(self, plan_index: int = 0, matching: str = "time"):
        """:func:`plan_deviation` of plan ``plan_index`` against this path."""
        return plan_deviation(self.plans[plan_index], self.times, self.path, matching=matching)

    def summary(self) -> dict:
        """The JSON-serialisable headline numbers."""
        summary = {"outcome": self.outcome.value, "reason": self.reason,
                   "success": self.success, "time": self.time, "wall_time": self.wall_time,
                   "realtime_factor": self.realtime_factor, "path_length": self.path_length(),
                   "goal_distance": self.goal_distance(), "num_plans": len(self.plans),
                   "peak_speed": self.peak_speed(), "mean_speed": self.mean_speed(),
                   "recoveries": self.recoveries,
                   "X_WB_start": self.X_WB_start.tolist(), "p_WG": self.p_WG.tolist(),
                   "timings": dict(self.timings)}
        if self.plans:
            _, error = self.deviation(0)
            summary["first_plan_deviation"] = {"mean": float(error.mean()),
                                               "mean_squared": float((error ** 2).mean()),
                                               "max": float(error.max()),
                                               "samples": int(error.size)}
        return summary

    def to_dict(self) -> dict:
        """The summary plus every logged array (lists), the plans and the config."""
        return {**self.summary(), "config": self.config, "times": self.times.tolist(),
                "path": self.path.tolist(), "input_times": self.input_times.tolist(),
                "inputs": self.inputs.tolist(), "plans": [p.to_dict() for p in self.plans],
                "collision_probabilities": list(self.collision_probabilities)}

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


def _reset_profiling(loop: ClosedLoop) -> list:
    """Calls the planner's and the controller's ``reset_profiling()`` where
    they have one (the profiling hook of :data:`~ikap_drake.systems.TRACKER`):
    profiling kept on the systems, not simulation state. Returns the render,
    network and controller timers (None: none)."""
    for block in (loop.planner, loop.controller):
        getattr(block, "reset_profiling", lambda: None)()
    return [getattr(loop.planner, "render_timer", None),
            getattr(loop.planner, "network_timer", None), getattr(loop.controller, "timer", None)]


def run_episode(loop: ClosedLoop, *, X_WB_start, p_WG, max_time: float = 60.0,
                record: bool = False, torch_threads: int | None = 1) -> EpisodeResult:
    """Simulates ``loop`` from ``X_WB_start`` toward ``p_WG`` until the
    monitor ends the episode or ``max_time`` passes (a timeout).

    The loop can be reused: each call resets its Context to t = 0 and every
    system's default state, resets the integrator, clears the logs and
    zeroes the profiling (timers, cold solves), so the same call gives the
    same episode bit for bit, whatever ran on the loop before (the result's
    ``wall_time`` and ``timings`` aside).

    Args:
        loop: from :func:`~ikap_drake.diagrams.build_closed_loop`.
        X_WB_start: (3,) start pose (x, y, yaw), meters and radians.
        p_WG: (2,) goal position in W, meters.
        max_time: time limit, simulated seconds.
        record: with Meshcat, record the episode for
            :func:`~ikap_drake.diagrams.save_meshcat_replay`.
        torch_threads: torch's intra-op threads during the episode (restored
            afterwards; None leaves them). The loop's tensors are tiny: with
            more threads than free cores, OpenMP waits made the MPC 5x slower
            on the 2-core test machine.

    Returns:
        the :class:`EpisodeResult`.
    """
    X_WB_start = np.asarray(X_WB_start, dtype=np.float64)
    p_WG = np.asarray(p_WG, dtype=np.float64)
    if X_WB_start.shape != (3,) or not np.isfinite(X_WB_start).all():
        raise ValueError(f"run_episode: X_WB_start must be a finite (x, y, yaw), "
                         f"got {X_WB_start!r}")
    if p_WG.shape != (2,) or not np.isfinite(p_WG).all():
        raise ValueError(f"run_episode: p_WG must be a finite (x, y), got {p_WG!r}")
    if not (isinstance(max_time, numbers.Real) and not isinstance(max_time, bool)
            and math.isfinite(max_time) and max_time > 0):
        raise ValueError(f"run_episode: max_time must be positive seconds, got {max_time!r}")
    if record and loop.visualizer is None:
        raise ValueError("run_episode: record=True needs a loop built with meshcat")
    if torch_threads is not None and (isinstance(torch_threads, bool)
                                      or not isinstance(torch_threads, int) or torch_threads < 1):
        raise ValueError(f"run_episode: torch_threads must be an int >= 1 or None, "
                         f"got {torch_threads!r}")
    with _threads.torch_threads(torch_threads):
        return _simulate(loop, X_WB_start, p_WG, max_time, record)


def _reset(loop: ClosedLoop):
    """The loop's simulator, its context back at t = 0 in the default state.

    One Simulator and Context serve every episode of a loop: a new Context
    clones SceneGraph's render engine, and the first render of a clone cost
    50-70 ms here. Every other system's state is reset to its default
    (SceneGraph keeps its geometry, a parameter), the integrator is reset
    and the three logs, cache entries of the Context that
    ``SetDefaultContext`` leaves, are cleared."""
    simulator = loop.simulator
    # A fresh integrator too: its step-size history would otherwise carry
    # over from the previous episode (differences of ~1e-9 m).
    simulator.get_mutable_integrator().Reset()
    context = simulator.get_mutable_context()
    context.SetTime(0.0)
    for system in loop.diagram.GetSystems():
        if system is not loop.rig.scene_graph:
            system.SetDefaultContext(system.GetMyMutableContextFromRoot(context))
    for logger in (loop.state_logger, loop.actuation_logger, loop.reference_logger):
        logger.FindMutableLog(context).Clear()
    return simulator, context


def _simulate(loop: ClosedLoop, X_WB_start, p_WG, max_time, record) -> EpisodeResult:
    timers = _reset_profiling(loop)
    simulator, context = _reset(loop)
    loop.plant.set_pose(loop.plant.GetMyMutableContextFromRoot(context), X_WB_start)
    loop.get_goal_input_port().FixValue(context, p_WG)
    if record:
        loop.visualizer.DeleteRecording()
        loop.visualizer.StartRecording()
    start = time.perf_counter()
    simulator.Initialize()
    simulator.AdvanceTo(max_time)
    wall_time = time.perf_counter() - start
    if record:
        loop.visualizer.StopRecording()
        loop.visualizer.PublishRecording()
    monitor_context = loop.monitor.GetMyContextFromRoot(context)
    outcome, _ = loop.monitor.outcome(monitor_context)
    reason = loop.monitor.reason(monitor_context)
    if outcome is Outcome.RUNNING:
        outcome, reason = Outcome.TIMEOUT, f"timeout: {max_time} s passed"
    state_log = loop.state_logger.FindLog(context)
    input_log = loop.actuation_logger.FindLog(context)
    times, path = state_log.sample_times(), state_log.data().T
    if len(times) == 0 or times[-1] < context.get_time():  # log the final pose too
        X_WB_final = loop.plant.get_state_output_port().Eval(
            loop.plant.GetMyContextFromRoot(context))
        times, path = np.append(times, context.get_time()), np.vstack((path, X_WB_final))
    recoveries = loop.planner.recoveries(loop.planner.GetMyContextFromRoot(context)) \
        if hasattr(loop.planner, "recoveries") else 0
    render, network, controller = (t.seconds if t is not None else 0.0 for t in timers)
    timings = {"render": render, "network": network, "controller": controller,
               "other": wall_time - render - network - controller}
    plan_log = loop.reference_logger.FindLog(context)
    return EpisodeResult(outcome, reason, context.get_time(), wall_time, X_WB_start, p_WG,
                         np.array(times), np.array(path),
                         input_log.sample_times().copy(), input_log.data().T.copy(),
                         list(plan_log.plans), list(plan_log.collision_probabilities),
                         timings, loop.config.to_dict(), recoveries)
