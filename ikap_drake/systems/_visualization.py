"""Live drawing of the current plan in Meshcat."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import Meshcat, Rgba
from pydrake.systems.framework import LeafSystem

from ikap_drake.paths import ReferencePath

__all__ = ["ReferencePathVisualizer"]


class ReferencePathVisualizer(LeafSystem):
    """Draws the current reference path as a Meshcat line.

    .. pydrake_system::

        name: ReferencePathVisualizer
        input_ports:
        - reference_path

    Every ``period`` seconds the path's positions are sent to ``meshcat`` at
    ``path`` (a few centimetres above the ground), unless they equal the
    points sent last: a memo of what Meshcat shows, keyed on the points, so
    a reused loop draws a new episode's plans however their times repeat.

    Args:
        meshcat: the Meshcat instance.
        period: drawing period, seconds.
        path: the Meshcat path of the line.
        rgba: its colour.
        height: z of the line, meters.
    """

    def __init__(self, meshcat: Meshcat, period: float = 0.1, path: str = "/reference_path",
                 rgba: Rgba = Rgba(0.1, 0.4, 0.9, 1.0), height: float = 0.05):
        super().__init__()
        self._meshcat, self._path, self._rgba, self._height = meshcat, path, rgba, height
        self._reference_path_port = self.DeclareAbstractInputPort(
            "reference_path", Value(ReferencePath.empty()))
        self.DeclarePeriodicPublishEvent(period, 0.0, self._draw)
        self._drawn_points = None

    def get_reference_path_input_port(self):
        return self._reference_path_port

    def _draw(self, context):
        plan = self._reference_path_port.Eval(context)
        if plan.is_empty:
            return
        points = np.vstack((plan.X_WP[:, :2].T, np.full(plan.num_poses, self._height)))
        if self._drawn_points is not None and np.array_equal(points, self._drawn_points):
            return
        self._meshcat.SetLine(self._path, points, 3.0, self._rgba)
        self._drawn_points = points
