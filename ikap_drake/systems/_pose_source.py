"""A LeafSystem that moves a SceneGraph frame with a planar vehicle pose."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import FrameId, FramePoseVector
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

__all__ = ["VehiclePoseSource", "planar_to_rigid_transform"]


def planar_to_rigid_transform(X_WB) -> RigidTransform:
    """The 3D pose of a planar pose (x, y, yaw): a yaw about z, on z = 0."""
    x, y, yaw = np.asarray(X_WB, dtype=np.float64)
    return RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.0])


class VehiclePoseSource(LeafSystem):
    """Turns a planar vehicle pose into a ``FramePoseVector`` for SceneGraph.

    .. pydrake_system::

        name: VehiclePoseSource
        input_ports:
        - X_WB
        output_ports:
        - geometry_pose

    ``X_WB`` is the vector (x, y, yaw) of the vehicle frame B in the z-up
    world W (meters, meters, radians; B: x forward, y left, z up, origin on
    the ground). ``geometry_pose`` holds the 3D pose of B for ``frame_id``;
    connect it to ``scene_graph.get_source_pose_port(source_id)`` of the
    source that registered the frame. The output is direct feedthrough, so a
    plant should feed ``X_WB`` from its state (no algebraic loop).

    Args:
        frame_id: the SceneGraph frame that follows the vehicle.
    """

    def __init__(self, frame_id: FrameId):
        super().__init__()
        self._frame_id = frame_id
        self._X_WB_port = self.DeclareVectorInputPort("X_WB", 3)
        self._geometry_pose_port = self.DeclareAbstractOutputPort(
            "geometry_pose", lambda: Value(FramePoseVector()), self._calc_geometry_pose)

    def get_X_WB_input_port(self):
        return self._X_WB_port

    def get_geometry_pose_output_port(self):
        return self._geometry_pose_port

    def _calc_geometry_pose(self, context, output):
        poses = output.get_mutable_value()
        poses.clear()
        poses.set_value(self._frame_id,
                        planar_to_rigid_transform(self._X_WB_port.Eval(context)))
