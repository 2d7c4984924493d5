"""Episode outputs for people: a top-down PNG and a Meshcat HTML replay."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
from matplotlib import patches
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from ikap_drake._files import write_atomic as write_bytes_atomic
from ikap_drake.diagrams._closed_loop import ClosedLoop
from ikap_drake.diagrams._episode import EpisodeResult
from ikap_drake.worlds import Box, Cylinder, TriangleMesh, World

__all__ = ["draw_world", "plot_episode", "replay_camera", "save_meshcat_replay",
           "write_bytes_atomic"]

_OUTCOME_COLOURS = {"reached_goal": "tab:green", "collision": "tab:red",
                    "collision_person": "tab:pink", "deadlock": "tab:orange", "untrackable": "tab:purple",
                    "timeout": "tab:gray"}


def draw_world(axes, world: World) -> None:
    """Draws the world's bounds and obstacle footprints on matplotlib ``axes``,
    top-down; a mesh as its triangles' shadow, lighter (overhangs included)."""
    x0, y0, x1, y1 = world.bounds
    axes.add_patch(patches.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False,
                                     edgecolor="0.6", linestyle="--", linewidth=0.8))
    for obstacle in world.obstacles:
        if isinstance(obstacle, Cylinder):
            axes.add_patch(patches.Circle(obstacle.center, obstacle.radius, color="0.35",
                                          linewidth=0))
        elif isinstance(obstacle, Box):
            length, width = obstacle.size[:2]
            cos, sin = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
            corner = (obstacle.center[0] - (cos * length - sin * width) / 2,
                      obstacle.center[1] - (sin * length + cos * width) / 2)
            axes.add_patch(patches.Rectangle(corner, length, width,
                                             angle=math.degrees(obstacle.yaw), color="0.5",
                                             linewidth=0))
        elif isinstance(obstacle, TriangleMesh):
            vertices = np.asarray(obstacle.vertices)[:, :2]
            axes.add_collection(PolyCollection(vertices[np.asarray(obstacle.faces)],
                                               facecolor="0.75", edgecolor="none"))
    axes.set_aspect("equal")


def plot_episode(result: EpisodeResult, world: World, path, *, title: str | None = None,
                 plans_every: int = 5, margin: float = 3.0) -> Path:
    """Writes a top-down PNG of an episode: obstacle footprints, every
    ``plans_every``-th plan, the executed path, start pose and goal.

    Args:
        result: the episode.
        world: its world.
        path: the PNG file (written atomically).
        title: the figure title; default the outcome and times.
        plans_every: draw one plan in this many (>= 1).
        margin: meters of view around the start, goal and path.

    Returns:
        the path written.
    """
    if isinstance(plans_every, bool) or not isinstance(plans_every, int) or plans_every < 1:
        raise ValueError(f"plot_episode: plans_every must be an int >= 1, got {plans_every!r}")
    # A bare Figure (no pyplot): no global backend state, nothing to close.
    figure = Figure(figsize=(7, 7), dpi=120)
    axes = figure.subplots()
    draw_world(axes, world)
    for plan in result.plans[::plans_every]:
        axes.plot(plan.X_WP[:, 0], plan.X_WP[:, 1], color="tab:blue", linewidth=0.7,
                  alpha=0.5)
    axes.plot([], [], color="tab:blue", linewidth=0.7, label="plans")
    colour = _OUTCOME_COLOURS.get(result.outcome.value, "k")
    axes.plot(result.path[:, 0], result.path[:, 1], color=colour, linewidth=2.0,
              label=f"executed ({result.outcome.value})")
    x, y, yaw = result.X_WB_start
    axes.plot(x, y, "o", color="k", markersize=6, label="start")
    axes.arrow(x, y, 0.8 * math.cos(yaw), 0.8 * math.sin(yaw), width=0.05, color="k",
               length_includes_head=True)
    axes.plot(*result.p_WG, "*", color="gold", markeredgecolor="k", markersize=16,
              label="goal")
    points = np.vstack((result.path[:, :2], result.X_WB_start[None, :2], result.p_WG[None]))
    lo, hi = points.min(0) - margin, points.max(0) + margin
    axes.set_xlim(lo[0], hi[0])
    axes.set_ylim(lo[1], hi[1])
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.legend(loc="best", fontsize=8)
    axes.set_title(title or f"{result.outcome.value} after {result.time:.1f} s "
                            f"({result.path_length():.1f} m, {len(result.plans)} plans)")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", bbox_inches="tight")
    return write_bytes_atomic(path, buffer.getvalue())


def save_meshcat_replay(loop: ClosedLoop, result: EpisodeResult, path) -> Path:
    """Writes the Meshcat recording of an episode (``run_episode(...,
    record=True)``) as a self-contained HTML file, with the executed path and
    the plans drawn as lines, opening at :func:`replay_camera`'s view of the
    driven path.

    Returns:
        the path written.
    """
    if loop.meshcat is None:
        raise ValueError("save_meshcat_replay: the loop was built without meshcat")
    meshcat = loop.meshcat
    height = 0.05
    meshcat.SetLine("/episode/executed_path",
                    np.vstack((result.path[:, :2].T, np.full(len(result.path), height))),
                    4.0)
    meshcat.Delete("/episode/plans")
    for i, plan in enumerate(result.plans[::5]):
        meshcat.SetLine(f"/episode/plans/{i}",
                        np.vstack((plan.X_WP[:, :2].T, np.full(plan.num_poses, height))), 1.0)
    p_WC, p_WT = replay_camera(result.path[:, :2])
    meshcat.SetCameraPose(p_WC, p_WT)
    return write_bytes_atomic(path, meshcat.StaticHtml().encode())


def replay_camera(path_xy: np.ndarray, margin: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """A three-quarter view (from the south-west, 45 degrees above the
    ground) that frames the driven path ``path_xy`` (N, 2) plus ``margin``
    meters: the camera position p_WC and the target p_WT (3,), meters, for
    ``Meshcat.SetCameraPose``. The camera backs off until every corner of
    that box is within 33 degrees of the view axis (Meshcat's default
    perspective camera sees 37.5 degrees either side vertically)."""
    low, high = path_xy.min(axis=0) - margin, path_xy.max(axis=0) + margin
    p_WT = np.array([*(low + high) / 2, 0.0])
    elevation = math.radians(45)
    toward_camera = np.array([-math.cos(elevation) / math.sqrt(2),
                              -math.cos(elevation) / math.sqrt(2), math.sin(elevation)])
    corners = np.array([[x, y, 0.0] for x in (low[0], high[0]) for y in (low[1], high[1])])
    distance = float(np.linalg.norm(high - low)) / 2
    while True:
        p_WC = p_WT + distance * toward_camera
        rays = corners - p_WC
        cosines = rays @ (p_WT - p_WC) / (np.linalg.norm(rays, axis=1) * distance)
        if np.all(cosines >= math.cos(math.radians(33))):
            return p_WC, p_WT
        distance *= 1.1
