r"""A depth camera on a planar vehicle, rendered headless by RenderEngineVtk
or by RenderEngineGl (an X display, or a private Xvfb).

Depth values (``RgbdSensor``'s ``depth_image_32f``, float32 meters) are
Z-depths: the distance along the optical axis, not along the ray. Drake sets

- ``0`` where the nearest surface is closer than ``depth_min`` ("too close"),
- ``+inf`` where it is farther than ``depth_max`` or the ray hits nothing
  ("too far", e.g. the sky),

and the true depth otherwise. Surfaces closer than the near clipping plane
(``0.01`` m, or half of ``depth_min`` if smaller) are cut away by the
renderer; a robot can only get that close by colliding. The far clipping
plane lies at ``depth_max``: what lies beyond it would read ``+inf`` anyway,
and llvmpipe spends its time on the triangles inside the clipping range,
seen or not. These values are
stored faithfully; mapping them to what a network wants is the network's
preprocessing.

The camera frame C looks along its +z with +y down. It is mounted on the
vehicle frame B (x forward, y left, z up, on the ground) at

.. math::

    X_{BC} = \big(R_y(\text{pitch})\,R_0,\ [\text{forward}, 0, \text{height}]\big),
    \qquad R_0 = \text{RollPitchYaw}(-\pi/2, 0, -\pi/2),

so a positive pitch tilts the optical axis down.

``render_engine="vtk"`` (the default) renders with RenderEngineVtk,
headless through EGL. ``render_engine="gl"`` renders with RenderEngineGl,
which draws through an X display: ``DISPLAY``, or where it is not set a
private virtual one that the first GL camera of a process starts
(:func:`~ikap_drake.systems._x_display.x_display`; Debian package
``xvfb``). Where no GPU is, both draw on Mesa's software
rasteriser, llvmpipe; there GL rendered the project's worlds at 160x90
2.7-5.0x faster than VTK, and at 640x360 2.2-2.8x, with depth equal to
VTK's to 5e-6 m (99th percentile) wherever the camera is outside every
obstacle (``benchmarks/render_settings.py``; with the camera inside an
obstacle the two differ). Mesa aborts a process that starts RenderEngineGl
after a RenderEngineVtk, so a process uses one engine kind:
:func:`add_world_and_depth_camera` refuses to mix them with a clear error.

llvmpipe spreads each frame over a pool of one thread per CPU unless
``LP_NUM_THREADS`` says otherwise, and reads the variable once per
process. Drawing in the calling thread (``0``) gives the same images; for
frames up to :data:`SMALL_FRAME_PIXELS` it was faster with GL (1.06-1.67x
per frame) and in the closed loop with VTK (1.03-1.39x per frame in 8 of 8
alternating runs of ``benchmarks/closed_loop.py``; level in VTK's render
benchmark), and slower only with GL at 640x360. So when a camera of at most
that many pixels starts the process's first engine, the camera sets
``LP_NUM_THREADS=0`` unless it is already set. GPU drivers ignore it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (ClippingRange, Cylinder, DepthRange, DepthRenderCamera, FrameId,
                              GeometryFrame, GeometryInstance, IllustrationProperties,
                              MakeRenderEngineGl, MakeRenderEngineVtk, ProximityProperties,
                              RenderCameraCore, RenderEngineGlParams, RenderEngineVtkParams,
                              Rgba, SceneGraph, SourceId)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from ikap_drake.configs import Config
from ikap_drake.systems._pose_source import VehiclePoseSource
from ikap_drake.systems._x_display import x_display
from ikap_drake.worlds import (DEFAULT_ROBOT_RADIUS, World, WorldGeometry,
                               perception_instances, register_world)

__all__ = ["DepthCameraConfig", "DepthCameraRig", "DepthRenderer", "RENDER_ENGINES",
           "SMALL_FRAME_PIXELS", "add_world_and_depth_camera"]

_NEAR_CLIP = 0.01

RENDER_ENGINES = ("vtk", "gl")
"""The values of :attr:`DepthCameraConfig.render_engine`."""

SMALL_FRAME_PIXELS = 320 * 180
"""The largest frame (width x height) for which a camera has llvmpipe draw
in the calling thread (module docstring)."""


@dataclass(frozen=True)
class DepthCameraConfig(Config):
    """A pinhole depth camera, D435i-like by default (87 deg HFOV, 16:9,
    0.1-10 m), at the training resolution 160x90 (``width=640, height=360``
    is the paper's).

    Args:
        width, height: image size, pixels.
        horizontal_fov_deg: horizontal field of view, degrees (square pixels,
            so the vertical one follows from the aspect ratio).
        depth_min, depth_max: valid depth range, meters.
        mount_height: height of the optical centre above the ground, meters.
        mount_forward: offset of the optical centre along B's x, meters.
        pitch_deg: downward tilt of the optical axis, degrees.
        renderer_name: the SceneGraph renderer to use (added if missing).
        render_engine: the kind of renderer added: ``"vtk"``
            (RenderEngineVtk, headless) or ``"gl"`` (RenderEngineGl: draws
            through ``DISPLAY`` or a private Xvfb; module docstring).
    """

    width: int = 160
    height: int = 90
    horizontal_fov_deg: float = 87.0
    depth_min: float = 0.1
    depth_max: float = 10.0
    mount_height: float = 0.45
    mount_forward: float = 0.0
    pitch_deg: float = 0.0
    renderer_name: str = "ikap_drake_vtk"
    render_engine: str = "vtk"

    def __post_init__(self):
        problems = []
        if self.render_engine not in RENDER_ENGINES:
            problems.append(f"render_engine must be one of {', '.join(map(repr, RENDER_ENGINES))}, "
                            f"got {self.render_engine!r}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and value >= 1):
                problems.append(f"{name} must be a positive integer, got {value!r}")
        if not 0 < self.horizontal_fov_deg < 180:
            problems.append(f"horizontal_fov_deg must lie in (0, 180), "
                            f"got {self.horizontal_fov_deg!r}")
        if not 0 < self.depth_min < self.depth_max < math.inf:
            problems.append(f"need 0 < depth_min < depth_max < inf, got "
                            f"{self.depth_min!r}, {self.depth_max!r}")
        if not 0 < self.mount_height < math.inf:
            problems.append(f"mount_height must be positive, got {self.mount_height!r}")
        if not -90 < self.pitch_deg < 90:
            problems.append(f"pitch_deg must lie in (-90, 90), got {self.pitch_deg!r}")
        if problems:
            raise ValueError("DepthCameraConfig: " + "; ".join(problems))

    @property
    def focal_length(self) -> float:
        """Focal length in pixels (the same along x and y)."""
        return self.width / 2 / math.tan(math.radians(self.horizontal_fov_deg) / 2)

    @property
    def principal_point(self) -> tuple[float, float]:
        """(cx, cy) in pixels, with pixel (u, v) centred at (u, v) as Drake's
        ``CameraInfo`` documents: the image centre, ``((w - 1) / 2, (h - 1) / 2)``."""
        return ((self.width - 1) / 2, (self.height - 1) / 2)

    def camera_info(self) -> CameraInfo:
        """The intrinsics that describe the rendered images (use these to
        back-project depth)."""
        f = self.focal_length
        return CameraInfo(self.width, self.height, f, f, *self.principal_point)

    def _render_camera_info(self) -> CameraInfo:
        """The intrinsics handed to the renderer. Measured with drake 1.51.1:
        RenderEngineVtk draws pixel (u, v) through the ray of (u + 0.5, v +
        0.5) (pixel centres at half-integers, cf. RobotLocomotion/drake
        PR #10190), so the principal point is passed half a pixel further on
        to render the images :meth:`camera_info` describes."""
        f = self.focal_length
        cx, cy = self.principal_point
        return CameraInfo(self.width, self.height, f, f, cx + 0.5, cy + 0.5)

    def X_BC(self) -> RigidTransform:
        """Pose of the camera frame C in the vehicle frame B."""
        R_BC = RotationMatrix.MakeYRotation(math.radians(self.pitch_deg)) @ RotationMatrix(
            RollPitchYaw(-math.pi / 2, 0.0, -math.pi / 2))
        return RigidTransform(R_BC, [self.mount_forward, 0.0, self.mount_height])

    def depth_render_camera(self) -> DepthRenderCamera:
        near = min(_NEAR_CLIP, self.depth_min / 2)
        core = RenderCameraCore(self.renderer_name, self._render_camera_info(),
                                ClippingRange(near, self.depth_max), RigidTransform())
        return DepthRenderCamera(core, DepthRange(self.depth_min, self.depth_max))

    def describe(self) -> dict:
        """The settings plus the derived model: intrinsics and X_BC (4x4)."""
        cx, cy = self.principal_point
        return {**self.to_dict(), "fx": self.focal_length, "fy": self.focal_length,
                "cx": cx, "cy": cy, "X_BC": self.X_BC().GetAsMatrix4().tolist()}

    @classmethod
    def from_dict(cls, data: dict, *, where: str | None = None) -> "DepthCameraConfig":
        """The config of :meth:`to_dict` or :meth:`describe` output (the
        derived intrinsics and X_BC are dropped)."""
        if isinstance(data, dict):
            data = {k: v for k, v in data.items() if k not in ("fx", "fy", "cx", "cy", "X_BC")}
        return super().from_dict(data, where=where)


@dataclass(frozen=True)
class DepthCameraRig:
    """Handles returned by :func:`add_world_and_depth_camera`.

    Args:
        scene_graph: the SceneGraph holding the world and the vehicle.
        world_geometry: the world's geometry ids.
        vehicle_source_id: the source owning the vehicle frame and body.
        vehicle_frame_id: the frame B moved by ``pose_source``.
        pose_source: the :class:`VehiclePoseSource`.
        sensor: the ``RgbdSensor`` attached to B.
    """

    scene_graph: SceneGraph
    world_geometry: WorldGeometry
    vehicle_source_id: SourceId
    vehicle_frame_id: FrameId
    pose_source: VehiclePoseSource
    sensor: RgbdSensor

    def get_X_WB_input_port(self):
        """The vehicle pose (x, y, yaw) input, to connect or export."""
        return self.pose_source.get_X_WB_input_port()

    def get_depth_image_output_port(self):
        """The float32 depth image output (``depth_image_32f``)."""
        return self.sensor.depth_image_32F_output_port()


# The engine kinds this process has started (Mesa aborts on mixing them).
_started_engines: set[str] = set()


def _make_render_engine(camera: DepthCameraConfig):
    """The render engine ``camera.render_engine`` names; for a small frame,
    llvmpipe draws in the calling thread unless ``LP_NUM_THREADS`` says
    otherwise (module docstring). Mesa reads the variable once, when
    the process's first engine starts it.

    Raises:
        ValueError: an engine kind other than the one this process already
            started, or ``"gl"`` without an X display (:func:`x_display`).
    """
    kind = camera.render_engine
    other = next(iter(_started_engines - {kind}), None)
    if other is not None:
        raise ValueError(f"DepthCameraConfig: render_engine={kind!r} in a process that "
                         f"already started render_engine={other!r}: Mesa aborts a process "
                         f"that mixes RenderEngineVtk and RenderEngineGl; use one kind per "
                         f"process (e.g. one process per kind)")
    if kind == "gl":
        try:
            x_display()
        except ValueError as error:
            raise ValueError(f"DepthCameraConfig: render_engine='gl': {error}") from None
    if camera.width * camera.height <= SMALL_FRAME_PIXELS:
        os.environ.setdefault("LP_NUM_THREADS", "0")
    engine = (MakeRenderEngineGl(RenderEngineGlParams()) if kind == "gl"
              else MakeRenderEngineVtk(RenderEngineVtkParams()))
    _started_engines.add(kind)
    return engine


def add_world_and_depth_camera(builder: DiagramBuilder, *, world: World,
                               camera: DepthCameraConfig = DepthCameraConfig(),
                               scene_graph: SceneGraph | None = None,
                               robot_radius: float | None = DEFAULT_ROBOT_RADIUS,
                               robot_height: float = 0.4,
                               name: str = "vehicle") -> DepthCameraRig:
    """Adds a world, a moving vehicle frame and a depth camera on it.

    Registers ``world`` (see ``register_world``), a vehicle source and frame
    B, a :class:`VehiclePoseSource` driving B, and an ``RgbdSensor`` mounted
    at ``camera.X_BC()``. Its colour and label images share the depth
    camera's intrinsics and are rendered only if their ports are evaluated.
    With ``robot_radius`` set, B also carries a cylinder body (proximity and
    illustration roles, not perception, so the camera does not see it) for
    collision queries and visualisation.

    Args:
        builder: the diagram builder.
        world: the world to register.
        camera: the camera settings.
        scene_graph: an existing SceneGraph in ``builder``; else one is added.
        robot_radius, robot_height: the body cylinder, meters (None: no body).
        name: prefix of the source and system names.

    Returns:
        the :class:`DepthCameraRig`; its ``X_WB`` input is left unconnected.
    """
    if scene_graph is None:
        scene_graph = builder.AddSystem(SceneGraph())
        scene_graph.set_name("scene_graph")
    if not scene_graph.HasRenderer(camera.renderer_name):
        scene_graph.AddRenderer(camera.renderer_name, _make_render_engine(camera))
    world_geometry = register_world(scene_graph, world)
    source_id = scene_graph.RegisterSource(name)
    frame_id = scene_graph.RegisterFrame(source_id, GeometryFrame(f"{name}_B"))
    if robot_radius is not None:
        X_BG = RigidTransform([0.0, 0.0, 0.02 + robot_height / 2])
        body_id = scene_graph.RegisterGeometry(
            source_id, frame_id,
            GeometryInstance(X_BG, Cylinder(robot_radius, robot_height), f"{name}_body"))
        scene_graph.AssignRole(source_id, body_id, ProximityProperties())
        illustration = IllustrationProperties()
        illustration.AddProperty("phong", "diffuse", Rgba(0.9, 0.4, 0.1, 1.0))
        scene_graph.AssignRole(source_id, body_id, illustration)
    pose_source = builder.AddSystem(VehiclePoseSource(frame_id))
    pose_source.set_name(f"{name}_pose_source")
    builder.Connect(pose_source.get_geometry_pose_output_port(),
                    scene_graph.get_source_pose_port(source_id))
    sensor = builder.AddSystem(RgbdSensor(frame_id, camera.X_BC(),
                                          camera.depth_render_camera()))
    sensor.set_name(f"{name}_depth_camera")
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return DepthCameraRig(scene_graph, world_geometry, source_id, frame_id, pose_source, sensor)


class DepthRenderer:
    """Renders depth images of worlds from vehicle poses.

    Builds a Diagram (SceneGraph with the ground + :class:`VehiclePoseSource`
    + ``RgbdSensor``) once; :meth:`set_world` swaps the obstacles inside its
    Context (measured ~4x cheaper than building a new renderer), and each
    :meth:`render` sets the exported ``X_WB`` input and evaluates
    ``depth_image_32f``. Not picklable (Drake systems are not): make one per
    process.

    Args:
        world: the first world (None: ground only).
        camera: the camera settings.
        merge_obstacles: see the obstacles as one mesh per tag, as cameras
            in a closed loop do (False: one Drake primitive per obstacle).
    """

    def __init__(self, world: World | None = None,
                 camera: DepthCameraConfig = DepthCameraConfig(), *,
                 merge_obstacles: bool = True):
        self.camera = camera
        self.merge_obstacles = merge_obstacles
        builder = DiagramBuilder()
        rig = add_world_and_depth_camera(builder, world=World("ground", 0, (-1.0, -1.0, 1.0, 1.0)),
                                         camera=camera, robot_radius=None)
        self._X_WB_port = builder.ExportInput(rig.get_X_WB_input_port(), "X_WB")
        self._depth_port = builder.ExportOutput(rig.get_depth_image_output_port(),
                                                "depth_image_32f")
        self.diagram = builder.Build()
        self.diagram.set_name("depth_renderer")
        self._context = self.diagram.CreateDefaultContext()
        self._X_WB_input = self.diagram.get_input_port(self._X_WB_port)
        self._depth_output = self.diagram.get_output_port(self._depth_port)
        self._scene_graph = rig.scene_graph
        self._source_id = rig.world_geometry.source_id
        self._obstacle_ids: list = []
        if world is not None:
            self.set_world(world)

    def set_world(self, world: World) -> None:
        """Replaces the obstacles by those of ``world`` (the ground stays);
        only what the camera sees (:func:`perception_instances`) is registered."""
        context = self._scene_graph.GetMyMutableContextFromRoot(self._context)
        for geometry_id in self._obstacle_ids:
            self._scene_graph.RemoveGeometry(context, self._source_id, geometry_id)
        frame_id = self._scene_graph.world_frame_id()
        self._obstacle_ids = [
            self._scene_graph.RegisterGeometry(context, self._source_id, frame_id, instance)
            for instance in perception_instances(world, merge=self.merge_obstacles)]

    def render(self, X_WB) -> np.ndarray:
        """The depth image (height, width) float32 in meters (0 too close,
        +inf too far), seen from the vehicle pose (x, y, yaw)."""
        self._X_WB_input.FixValue(self._context, np.asarray(X_WB, dtype=np.float64))
        image = self._depth_output.Eval(self._context)
        # The image is a view into the port cache, which the next render
        # overwrites: copy it.
        return np.array(image.data[:, :, 0], copy=True)
