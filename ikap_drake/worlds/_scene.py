"""Registration of a :class:`World` into a Drake ``SceneGraph``."""

from __future__ import annotations

from dataclasses import dataclass

from pydrake.geometry import (Box as DrakeBox, Cylinder as DrakeCylinder, GeometryId,
                              GeometryInstance, HalfSpace, IllustrationProperties,
                              PerceptionProperties, ProximityProperties, RenderLabel, Rgba,
                              SceneGraph, SourceId)
from pydrake.math import RigidTransform, RotationMatrix

from ikap_drake.worlds._world import Box, World

__all__ = ["WorldGeometry", "obstacle_instances", "register_world"]

_COLOURS = {
    "tree": (0.35, 0.25, 0.15), "rock": (0.5, 0.5, 0.5), "log": (0.45, 0.3, 0.2),
    "wall": (0.85, 0.85, 0.8), "pillar": (0.6, 0.6, 0.6), "car": (0.2, 0.35, 0.7),
    "building": (0.75, 0.65, 0.55), "bench": (0.5, 0.35, 0.2), "bollard": (0.3, 0.3, 0.3),
    "planter": (0.4, 0.55, 0.3), "low_wall": (0.7, 0.7, 0.65),
    "ground": (0.55, 0.6, 0.5),
}
_DEFAULT_COLOUR = (0.7, 0.5, 0.4)
# One render label for all obstacles; the ground gets its own.
_OBSTACLE_LABEL, _GROUND_LABEL = RenderLabel(1), RenderLabel(2)


@dataclass(frozen=True)
class WorldGeometry:
    """Handles to a registered world.

    Args:
        source_id: the SceneGraph source that owns the geometry.
        ground_id: the ground half space.
        obstacle_ids: one id per ``world.obstacles`` entry, in order.
    """

    source_id: SourceId
    ground_id: GeometryId
    obstacle_ids: tuple[GeometryId, ...]


def _perception(colour, label: RenderLabel) -> PerceptionProperties:
    properties = PerceptionProperties()
    properties.AddProperty("phong", "diffuse", Rgba(*colour, 1.0))
    properties.AddProperty("label", "id", label)
    return properties


def _illustration(colour) -> IllustrationProperties:
    properties = IllustrationProperties()
    properties.AddProperty("phong", "diffuse", Rgba(*colour, 1.0))
    return properties


def obstacle_instances(world: World) -> list[GeometryInstance]:
    """One anchored ``GeometryInstance`` per obstacle of ``world`` (pose X_WG,
    shape, name ``<tag>_<index>``) carrying perception, proximity and
    illustration properties, so that registering it assigns all three roles;
    usable with ``SceneGraph.RegisterAnchoredGeometry`` or, on a Context,
    ``RegisterGeometry(context, source_id, scene_graph.world_frame_id(), ...)``."""
    instances = []
    for index, obstacle in enumerate(world.obstacles):
        if isinstance(obstacle, Box):
            shape = DrakeBox(*obstacle.size)
            rotation = RotationMatrix.MakeZRotation(obstacle.yaw)
        else:
            shape = DrakeCylinder(obstacle.radius, obstacle.height)
            rotation = RotationMatrix()
        X_WG = RigidTransform(rotation, [*obstacle.center, obstacle.height / 2])
        instance = GeometryInstance(X_WG, shape, f"{obstacle.tag}_{index}")
        colour = _COLOURS.get(obstacle.tag, _DEFAULT_COLOUR)
        instance.set_perception_properties(_perception(colour, _OBSTACLE_LABEL))
        instance.set_proximity_properties(ProximityProperties())
        instance.set_illustration_properties(_illustration(colour))
        instances.append(instance)
    return instances


def register_world(scene_graph: SceneGraph, world: World, *,
                   source_name: str = "world") -> WorldGeometry:
    """Registers ``world`` as anchored geometry of a new source.

    Every obstacle gets the perception (cameras), proximity (collision
    queries) and illustration (visualisers) roles. The ground is a
    ``HalfSpace`` at z = 0 with the perception and illustration roles only:
    touching the ground is not a collision, and (measured with drake 1.51.1)
    a proximity ``HalfSpace`` among a few hundred anchored proximity
    geometries crashes SceneGraph.

    Returns:
        the :class:`WorldGeometry` handles.
    """
    source_id = scene_graph.RegisterSource(source_name)
    colour = _COLOURS["ground"]
    ground_id = scene_graph.RegisterAnchoredGeometry(
        source_id, GeometryInstance(RigidTransform(), HalfSpace(), "ground"))
    scene_graph.AssignRole(source_id, ground_id, _perception(colour, _GROUND_LABEL))
    scene_graph.AssignRole(source_id, ground_id, _illustration(colour))
    ids = tuple(scene_graph.RegisterAnchoredGeometry(source_id, instance)
                for instance in obstacle_instances(world))
    return WorldGeometry(source_id, ground_id, ids)
