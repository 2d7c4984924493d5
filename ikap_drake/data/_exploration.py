r"""Exploration trajectories of a Dubins car and the frames and goals taken
along them.

A trajectory starts at a sampled start pose, follows the A* path to a
sampled goal (:func:`ikap_drake.worlds.sample_start_goal`) with a pure
pursuit law, and is integrated by :class:`ikap_drake.kinematics.DubinsCar`
(exact SE(2) steps, turn rate saturated inside :math:`v/R_{\min}`), so every
trajectory is kinematically feasible by construction. A trajectory ends at
the goal, when the car would come within ``robot_radius`` of an obstacle
(the step is dropped), or when it stops making progress along the path.

Frames are taken every ``frame_spacing`` meters driven. Each frame gets
``trajectory_goals`` goals, iPlanner-style: future positions on the same
trajectory ``goal_distance`` meters of arc ahead, and ``free_goals`` goals:
points drawn in the camera's horizontal field of view at ``goal_distance``
meters, kept if they lie in free space (ESDF at least ``robot_radius +
planning_margin``). Goals are stored in the robot frame B of the frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ikap_drake.configs import Config
from ikap_drake.kinematics import DubinsCar, relative, transform_points
from ikap_drake.worlds import (DEFAULT_ROBOT_RADIUS, Esdf, PlanningGrid, World,
                               make_planning_grid, sample_start_goal)

__all__ = ["ExplorationConfig", "FramePlan", "GOAL_FREE_SPACE", "GOAL_TRAJECTORY",
           "drive_paths", "plan_frames"]

GOAL_TRAJECTORY, GOAL_FREE_SPACE = 0, 1
# Path points (0.1-0.14 m apart) seen per pure pursuit step, and among them
# those searched for the nearest one (the progress along the path).
_WINDOW, _PROGRESS_SEARCH = 40, 20


@dataclass(frozen=True)
class ExplorationConfig(Config):
    """How the car explores a world and where frames and goals are taken.

    Args:
        turning_radius: minimum turning radius of the Dubins car, meters.
        speed: forward speed, m/s.
        dt: integration step, seconds.
        lookahead: pure pursuit lookahead distance, meters.
        frame_spacing: meters driven between frames.
        goal_distance: (min, max) distance of goals ahead, meters.
        trajectory_goals: goals per frame on the future trajectory.
        free_goals: goals per frame drawn from free space in view.
        free_goal_fov_deg: angular width of the free-goal sector, degrees.
        robot_radius: the robot's radius, meters.
        planning_margin: extra clearance of the A* paths, meters.
        path_distance: (min, max) straight-line start-goal distance, meters.
        batch: most trajectories driven together (vectorised); each batch has
            just enough for the frames still missing, judged by the frames
            per trajectory so far (at first: the mean path distance over the
            frame spacing).
    """

    turning_radius: float = 1.0
    speed: float = 1.0
    dt: float = 0.1
    lookahead: float = 1.2
    frame_spacing: float = 0.5
    goal_distance: tuple[float, float] = (1.5, 8.0)
    trajectory_goals: int = 1
    free_goals: int = 1
    free_goal_fov_deg: float = 87.0
    robot_radius: float = DEFAULT_ROBOT_RADIUS
    planning_margin: float = 0.2
    path_distance: tuple[float, float] = (6.0, 25.0)
    batch: int = 16

    def __post_init__(self):
        object.__setattr__(self, "goal_distance", tuple(map(float, self.goal_distance)))
        object.__setattr__(self, "path_distance", tuple(map(float, self.path_distance)))
        problems = []
        for name in ("turning_radius", "speed", "dt", "lookahead", "frame_spacing",
                     "robot_radius"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                problems.append(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("goal_distance", "path_distance"):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                problems.append(f"{name} must be (min, max) with 0 < min <= max, "
                                f"got {getattr(self, name)}")
        if self.trajectory_goals < 0 or self.free_goals < 0 or \
                self.trajectory_goals + self.free_goals < 1:
            problems.append("need trajectory_goals, free_goals >= 0 with at least one goal")
        if self.batch < 1:
            problems.append(f"batch must be >= 1, got {self.batch}")
        if problems:
            raise ValueError("ExplorationConfig: " + "; ".join(problems))

    @property
    def goals_per_frame(self) -> int:
        return self.trajectory_goals + self.free_goals

    def car(self) -> DubinsCar:
        return DubinsCar(turning_radius=self.turning_radius)


def drive_paths(paths: list[np.ndarray], X_WS: np.ndarray, esdf: Esdf,
                config: ExplorationConfig = ExplorationConfig()) -> list[np.ndarray]:
    r"""Drives a Dubins car along each path with pure pursuit, all at once.

    The command is the pure pursuit yaw rate :math:`\omega = 2 v \sin\alpha / \ell`
    toward the first path point at least ``lookahead`` meters away
    (:math:`\alpha` its bearing in B, :math:`\ell` its distance), passed
    through ``DubinsCar.input_for_twist`` (curvature clipped inside the limit)
    and ``DubinsCar.step``.

    Args:
        paths: M paths (K_m, 2) in W, meters.
        X_WS: (M, 3) start poses.
        esdf: the world's signed distance field.
        config: speeds, limits and radii.

    Returns:
        M trajectories (T_m, 3) of poses (x, y, yaw), one per ``dt``.
    """
    M = len(paths)
    lengths = np.array([len(p) for p in paths])
    # Each step looks at a window of path points from the current progress;
    # padding with the goal keeps the window inside the array.
    K = int(lengths.max()) + _WINDOW
    P = np.stack([np.concatenate([p, np.repeat(p[-1:], K - len(p), 0)]) for p in paths])
    goal = P[np.arange(M), lengths - 1]
    rows, offsets = np.arange(M)[:, None], np.arange(_WINDOW)
    car = config.car()
    X = torch.as_tensor(np.asarray(X_WS, dtype=np.float64))
    v = torch.full((M,), config.speed, dtype=torch.float64)
    progress = np.zeros(M, dtype=np.int64)
    stalled = np.zeros(M, dtype=np.int64)
    steps = np.ones(M, dtype=np.int64)  # poses kept per trajectory
    active = np.ones(M, dtype=bool)
    history = [X.numpy().copy()]
    path_lengths = [np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in paths]
    max_steps = int(3 * max(path_lengths) / (config.speed * config.dt)) + 10
    stall_steps = int(5.0 / config.dt)
    for _ in range(max_steps):
        pose = history[-1]
        window = progress[:, None] + offsets
        offset = P[rows, window] - pose[:, None, :2]
        distance = np.hypot(offset[..., 0], offset[..., 1])
        nearest = distance[:, :_PROGRESS_SEARCH].argmin(axis=1)
        stalled = np.where(nearest > 0, 0, stalled + 1)
        progress = progress + nearest
        ahead = (offsets >= nearest[:, None]) & (distance >= config.lookahead)
        target = np.where(ahead.any(axis=1), ahead.argmax(axis=1), _WINDOW - 1)
        dx, dy = offset[np.arange(M), target].T
        alpha = np.arctan2(dy, dx) - pose[:, 2]
        omega = 2 * config.speed * np.sin(alpha) / np.maximum(np.hypot(dx, dy), 1e-3)
        X = car.step(X, car.input_for_twist(v, torch.as_tensor(omega)), config.dt)
        pose = X.numpy().copy()
        active &= (esdf.distance(pose[:, :2]) >= config.robot_radius) & (stalled < stall_steps)
        steps += active
        active &= np.hypot(*(pose[:, :2] - goal).T) >= config.lookahead / 2
        history.append(pose)
        if not active.any():
            break
    history = np.stack(history, axis=1)
    return [history[m, :steps[m]] for m in range(M)]


@dataclass(frozen=True, eq=False)
class FramePlan:
    """Where frames of one world are taken and their goals.

    Args:
        X_WB: (N, 3) frame poses (x, y, yaw), float64.
        goals_B: (N, G, 2) goal positions in each frame's robot frame, float32.
        goal_kind: (N, G) uint8, ``GOAL_TRAJECTORY`` (0) or ``GOAL_FREE_SPACE`` (1).
        trajectory_id: (N,) int32, which trajectory of the world.
        trajectories: the driven trajectories (T, 3).
    """

    X_WB: np.ndarray
    goals_B: np.ndarray
    goal_kind: np.ndarray
    trajectory_id: np.ndarray
    trajectories: list[np.ndarray]


def _frames_on(trajectory: np.ndarray, rng: np.random.Generator,
               config: ExplorationConfig) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices and trajectory-goal indices (F, trajectory_goals)."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(trajectory[:, :2], axis=0),
                                                          axis=1))])
    low, high = config.goal_distance
    stations = np.arange(rng.uniform(0, config.frame_spacing), arc[-1] - low,
                         config.frame_spacing)
    frames = np.searchsorted(arc, stations)
    ahead = np.minimum(high, arc[-1] - arc[frames])
    draws = rng.uniform(size=(len(frames), config.trajectory_goals))
    goal_arc = arc[frames, None] + low + draws * (ahead[:, None] - low)
    goals = np.minimum(np.searchsorted(arc, goal_arc), len(arc) - 1)
    return frames, goals


def _free_goals(X_WB: np.ndarray, world: World, esdf: Esdf, rng: np.random.Generator,
                config: ExplorationConfig, candidates: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """(N, free_goals, 2) goals in B and (N, free_goals) bool: found in free space."""
    N, G = len(X_WB), config.free_goals
    low, high = config.goal_distance
    half = math.radians(config.free_goal_fov_deg) / 2
    r = rng.uniform(low, high, size=(N, G, candidates))
    bearing = rng.uniform(-half, half, size=(N, G, candidates))
    p_B = np.stack((r * np.cos(bearing), r * np.sin(bearing)), axis=-1)
    p_W = transform_points(torch.as_tensor(X_WB)[:, None, None, :].expand(N, G, candidates, 3),
                           torch.as_tensor(p_B)[..., None, :])[..., 0, :].numpy()
    x_min, y_min, x_max, y_max = world.bounds
    margin = config.robot_radius
    ok = (esdf.distance(p_W) >= config.robot_radius + config.planning_margin) \
        & (p_W[..., 0] > x_min + margin) & (p_W[..., 0] < x_max - margin) \
        & (p_W[..., 1] > y_min + margin) & (p_W[..., 1] < y_max - margin)
    first = ok.argmax(axis=-1)
    chosen = np.take_along_axis(p_B, first[..., None, None], axis=2)[:, :, 0]
    return chosen, ok.any(axis=-1)


def plan_frames(world: World, esdf: Esdf, num_frames: int, rng: np.random.Generator,
                config: ExplorationConfig = ExplorationConfig(),
                grid: PlanningGrid | None = None, max_batches: int = 100) -> FramePlan:
    """Drives exploration trajectories through ``world`` until ``num_frames``
    frames are collected; see the module docstring.

    Raises:
        ValueError: if the world yields no frames in ``max_batches`` batches.
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    if grid is None:
        grid = make_planning_grid(world, esdf, robot_radius=config.robot_radius,
                                  margin=config.planning_margin)
    poses, goal_poses, trajectory_ids, trajectories = [], [], [], []
    count = 0
    for _ in range(max_batches):
        if count >= num_frames:
            break
        per_trajectory = count / len(trajectories) if trajectories else \
            sum(config.path_distance) / 2 / config.frame_spacing
        wanted = math.ceil(1.2 * (num_frames - count) / max(per_trajectory, 1.0))
        # One search serves two trajectories: one leaving its start cell and
        # one arriving there (a path from it, driven backwards).
        pairs = sample_start_goal(world, rng, num_pairs=min(config.batch, wanted), grid=grid,
                                  min_distance=config.path_distance[0],
                                  max_distance=config.path_distance[1], goals_per_start=2)
        pairs = [pair.reversed() if k % 2 else pair for k, pair in enumerate(pairs)]
        driven = drive_paths([p.path_W for p in pairs], np.stack([p.X_WS for p in pairs]),
                             esdf, config)
        for trajectory in driven:
            frames, goals = _frames_on(trajectory, rng, config)
            if len(frames) == 0:
                continue
            poses.append(trajectory[frames])
            goal_poses.append(trajectory[goals])
            trajectory_ids.append(np.full(len(frames), len(trajectories), dtype=np.int32))
            trajectories.append(trajectory)
            count += len(frames)
    if count < num_frames:
        raise ValueError(f"world {world.family}/{world.seed} gave only {count} of "
                         f"{num_frames} frames in {max_batches} batches of trajectories")
    X_WB = np.concatenate(poses)[:num_frames]
    X_WG = np.concatenate(goal_poses)[:num_frames]
    trajectory_id = np.concatenate(trajectory_ids)[:num_frames]
    N = num_frames
    X = torch.as_tensor(X_WB)
    trajectory_goals = relative(X[:, None, :].expand(N, X_WG.shape[1], 3),
                                torch.as_tensor(X_WG))[..., :2].numpy()
    kinds = [np.full((N, config.trajectory_goals), GOAL_TRAJECTORY, dtype=np.uint8)]
    goals = [trajectory_goals]
    if config.free_goals:
        free, found = _free_goals(X_WB, world, esdf, rng, config)
        # Where no free point was found, fall back to a goal on the trajectory.
        free = np.where(found[..., None], free,
                        _final_positions(X_WB, trajectory_id, trajectories)[:, None, :])
        goals.append(free)
        kinds.append(np.where(found, GOAL_FREE_SPACE, GOAL_TRAJECTORY).astype(np.uint8))
    return FramePlan(X_WB, np.concatenate(goals, axis=1).astype(np.float32),
                     np.concatenate(kinds, axis=1), trajectory_id, trajectories)


def _final_positions(X_WB: np.ndarray, trajectory_id: np.ndarray,
                     trajectories: list[np.ndarray]) -> np.ndarray:
    """(N, 2): the end of each frame's trajectory, in the frame's B."""
    ends = np.stack([trajectories[t][-1] for t in trajectory_id])
    return relative(torch.as_tensor(X_WB), torch.as_tensor(ends))[:, :2].numpy()
