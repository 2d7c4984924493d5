"""Drake LeafSystems and builder helpers of the simulation side.

- :class:`VehiclePoseSource`: planar pose (x, y, yaw) -> SceneGraph frame pose.
- :class:`DepthCameraConfig`, :func:`add_world_and_depth_camera`
  (:class:`DepthCameraRig` handles) and :class:`DepthRenderer`: a headless
  RenderEngineVtk depth camera on the vehicle.
"""

from ikap_drake.systems._camera import (DepthCameraConfig, DepthCameraRig, DepthRenderer,
                                        add_world_and_depth_camera)
from ikap_drake.systems._pose_source import VehiclePoseSource, planar_to_rigid_transform

__all__ = [
    "DepthCameraConfig",
    "DepthCameraRig",
    "DepthRenderer",
    "VehiclePoseSource",
    "add_world_and_depth_camera",
    "planar_to_rigid_transform",
]
