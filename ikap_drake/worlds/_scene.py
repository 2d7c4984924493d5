"""Registration of a :class:`World` into a Drake ``SceneGraph``.

Every obstacle is its own geometry for collision queries (proximity) and
visualisers (illustration). Cameras (perception) see the same shapes merged
into one triangle mesh per obstacle tag: RenderEngineVtk's cost grows with
the number of geometries it draws, and a forest of 123 obstacles renders a
160x90 depth frame 1.4-1.8x faster as three meshes than as 123 primitives
(1.15-2.5x over the four families in three runs, ``benchmarks/render.py``).
Cylinders become prisms of :data:`CYLINDER_SIDES` sides with the
cylinder's footprint area (vertices 1.3 % beyond the radius, the middle of
each side 0.6 % inside it): VTK's cost is the triangles in view, and in a
forest 16 sides render 1.9x faster than the 50 of a VTK ``Cylinder`` while
the depth stays within 1 cm (p99) of an analytic ray cast of the cylinders.
A :class:`TriangleMesh` is its own triangles, in both the cameras' meshes and
as a Drake ``Mesh`` for collision queries, where Drake uses the mesh's convex
hull (so a scene loader gives each convex part its own mesh).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import (Box as DrakeBox, Cylinder as DrakeCylinder, GeometryId,
                              GeometryInstance, HalfSpace, IllustrationProperties, InMemoryMesh,
                              Mesh, PerceptionProperties, ProximityProperties, RenderLabel, Rgba,
                              SceneGraph, SourceId)
from pydrake.math import RigidTransform, RotationMatrix

from ikap_drake.worlds._world import Box, Obstacle, Primitive, TriangleMesh, World

__all__ = ["CYLINDER_SIDES", "WorldGeometry", "obstacle_instances", "perception_instances",
           "register_world"]

CYLINDER_SIDES = 16
"""Sides of the prism that stands for a cylinder in the perception meshes."""

_EQUAL_AREA_RADIUS = float(np.sqrt(2 * np.pi / (CYLINDER_SIDES
                                                 * np.sin(2 * np.pi / CYLINDER_SIDES))))
"""Vertex radius of a regular prism with a unit circle's area, per unit radius."""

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
        obstacle_ids: one id per ``world.obstacles`` entry, in order
            (proximity and illustration roles).
        perception_ids: the merged meshes the cameras see, one per tag.
    """

    source_id: SourceId
    ground_id: GeometryId
    obstacle_ids: tuple[GeometryId, ...]
    perception_ids: tuple[GeometryId, ...]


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
    shape, name ``<tag>_<index>``) carrying proximity and illustration
    properties, so that registering it assigns both roles; usable with
    ``SceneGraph.RegisterAnchoredGeometry`` or, on a Context,
    ``RegisterGeometry(context, source_id, scene_graph.world_frame_id(), ...)``.
    Cameras see :func:`perception_instances` instead."""
    instances = []
    for index, obstacle in enumerate(world.obstacles):
        instance = _primitive_instance(obstacle, index)
        instance.set_proximity_properties(ProximityProperties())
        instance.set_illustration_properties(
            _illustration(_COLOURS.get(obstacle.tag, _DEFAULT_COLOUR)))
        instances.append(instance)
    return instances


def _primitive_instance(obstacle: Obstacle, index: int) -> GeometryInstance:
    """The obstacle as a Drake Box / Cylinder at X_WG, or a Drake Mesh in W,
    named ``<tag>_<index>``."""
    name = f"{obstacle.tag}_{index}"
    if isinstance(obstacle, TriangleMesh):
        return GeometryInstance(RigidTransform(), _obj_mesh([obstacle], name), name)
    if isinstance(obstacle, Box):
        shape = DrakeBox(*obstacle.size)
        rotation = RotationMatrix.MakeZRotation(obstacle.yaw)
    else:
        shape = DrakeCylinder(obstacle.radius, obstacle.height)
        rotation = RotationMatrix()
    X_WG = RigidTransform(rotation, [*obstacle.center, obstacle.height / 2])
    return GeometryInstance(X_WG, shape, name)


def _footprint(obstacle: Primitive) -> np.ndarray:
    """The obstacle's outline on the ground, counter-clockwise: (n, 2) in W;
    a cylinder's is the regular polygon of its footprint area."""
    if isinstance(obstacle, Box):
        hx, hy = 0.5 * obstacle.size[0], 0.5 * obstacle.size[1]
        corners = np.array([(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)])
        c, s = np.cos(obstacle.yaw), np.sin(obstacle.yaw)
        return np.asarray(obstacle.center) + corners @ np.array([[c, s], [-s, c]])
    angles = 2 * np.pi * np.arange(CYLINDER_SIDES) / CYLINDER_SIDES
    return np.asarray(obstacle.center) + _EQUAL_AREA_RADIUS * obstacle.radius * np.stack(
        (np.cos(angles), np.sin(angles)), -1)


def _obstacles_obj(obstacles: list[Obstacle]) -> str:
    """Wavefront OBJ text of the obstacles: prisms from z = 0 to their
    height (the sides and the top; the bottom lies on the ground and is never
    seen) with outward face normals, then meshes with their triangles'
    normals."""
    vertices, normals, faces = [], [], []
    first, first_normal = 1, 1  # OBJ indices start at 1
    for obstacle in (o for o in obstacles if not isinstance(o, TriangleMesh)):
        ring = _footprint(obstacle)
        n = len(ring)
        vertices += [np.column_stack((ring, np.zeros(n))),
                     np.column_stack((ring, np.full(n, float(obstacle.height))))]
        edges = np.roll(ring, -1, axis=0) - ring
        outward = np.stack((edges[:, 1], -edges[:, 0]), -1)
        outward /= np.linalg.norm(outward, axis=1, keepdims=True)
        normals += [np.column_stack((outward, np.zeros(n))), np.array([[0.0, 0.0, 1.0]])]
        k = np.arange(n)
        a, b, m = first + k, first + (k + 1) % n, first_normal + k
        sides = np.stack((np.column_stack((a, b, b + n, m)),
                          np.column_stack((a, b + n, a + n, m))), 1).reshape(-1, 4)
        k = np.arange(1, n - 1)
        top = np.column_stack((np.full(n - 2, first + n), first + n + k, first + n + k + 1,
                               np.full(n - 2, first_normal + n)))
        faces += [sides, top]
        first, first_normal = first + 2 * n, first_normal + n + 1
    for mesh in (o for o in obstacles if isinstance(o, TriangleMesh)):
        V, F = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
        normal = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
        vertices.append(V)
        normals.append(normal)
        faces.append(np.column_stack((first + F, first_normal + np.arange(len(F)))))
        first, first_normal = first + len(V), first_normal + len(F)
    a, b, c, m = np.concatenate(faces).T
    return "".join(_format_rows(line, rows) for line, rows in (
        ("v %.6f %.6f %.6f\n", np.concatenate(vertices)),
        ("vn %.6f %.6f %.6f\n", np.concatenate(normals)),
        ("f %d//%d %d//%d %d//%d\n", np.column_stack((a, m, b, m, c, m)))))


def _format_rows(line: str, rows: np.ndarray) -> str:
    """``line`` %-formatted with each row of ``rows`` (one format call)."""
    return (line * len(rows)) % tuple(rows.ravel().tolist())


def _obj_mesh(obstacles: list[Obstacle], name: str) -> Mesh:
    """A Drake ``Mesh`` of the obstacles' OBJ text (:func:`_obstacles_obj`)."""
    return Mesh(InMemoryMesh(mesh_file=MemoryFile(_obstacles_obj(obstacles), ".obj",
                                                  f"{name}.obj")), 1.0)


def perception_instances(world: World, *, merge: bool = True) -> list[GeometryInstance]:
    """What cameras see of ``world``'s obstacles: one anchored mesh per
    obstacle tag (name ``<tag>_mesh``, perception role only, the tag's
    colour, the obstacle render label); none for a world without obstacles.
    With ``merge=False``, one Drake ``Box`` / ``Cylinder`` per obstacle
    instead (the shapes of :func:`obstacle_instances`), to compare against."""
    if not merge:
        instances = []
        for index, obstacle in enumerate(world.obstacles):
            instance = _primitive_instance(obstacle, index)
            instance.set_perception_properties(
                _perception(_COLOURS.get(obstacle.tag, _DEFAULT_COLOUR), _OBSTACLE_LABEL))
            instances.append(instance)
        return instances
    by_tag: dict[str, list[Obstacle]] = {}
    for obstacle in world.obstacles:
        by_tag.setdefault(obstacle.tag, []).append(obstacle)
    instances = []
    for tag, obstacles in by_tag.items():
        instance = GeometryInstance(RigidTransform(), _obj_mesh(obstacles, tag), f"{tag}_mesh")
        instance.set_perception_properties(
            _perception(_COLOURS.get(tag, _DEFAULT_COLOUR), _OBSTACLE_LABEL))
        instances.append(instance)
    return instances


def register_world(scene_graph: SceneGraph, world: World, *,
                   source_name: str = "world") -> WorldGeometry:
    """Registers ``world`` as anchored geometry of a new source.

    Every obstacle gets the proximity (collision queries) and illustration
    (visualisers) roles; the cameras see :func:`perception_instances`. The
    ground is a ``HalfSpace`` at z = 0 with the perception and illustration
    roles only: touching the ground is not a collision, and (measured with
    drake 1.51.1) a proximity ``HalfSpace`` among a few hundred anchored
    proximity geometries crashes SceneGraph.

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
    perception_ids = tuple(scene_graph.RegisterAnchoredGeometry(source_id, instance)
                           for instance in perception_instances(world))
    return WorldGeometry(source_id, ground_id, ids, perception_ids)
