"""Scene files as worlds: SDFormat, URDF and Drake model directives.

:func:`load_scene` reads a scene with Drake's own ``Parser`` (strict: a
warning, such as an ignored ``<heightmap>``, is an error) into a
``MultibodyPlant``, finalises it and reads every body's collision geometry
(its visual geometry where it has none) at the default Context's poses
X_WG = X_WB X_BG. Bodies are meant to be welded or static; a free body counts
at its default pose. Each geometry becomes one obstacle:

- a ``Box`` or ``Cylinder`` standing upright on z = 0 stays a
  :class:`Box` / :class:`Cylinder` prism;
- any other box, cylinder (a prism of :data:`SCENE_CYLINDER_SIDES` sides with
  the cylinder's cross-section area), ``Sphere`` or ``Ellipsoid`` (a UV
  sphere), ``Mesh`` (the OBJ file's triangles, scaled) or ``Convex`` (the
  convex hull of the OBJ file's vertices) becomes a :class:`TriangleMesh` in W.

The ground is implicit: a geometry whose top is at or below z = 0 (a ground
box, an upward ``HalfSpace`` at z <= 0) is not an obstacle, and a scene
needs none. A world's obstacles carry the tag of their body's name without a
trailing ``_<number>`` (``table_2`` -> ``table``). The loaded world keeps a
height band (:data:`DEFAULT_HEIGHT_BAND` unless given), so its ESDF counts
only what the robot can hit: the floor under a tabletop at 0.75 m is free.

:func:`save_scene_sdf` writes any world as an SDFormat file (prisms as
``<box>`` / ``<cylinder>``, meshes as OBJ files beside it) that
:func:`load_scene` reads back as the same world.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np
from pydrake.geometry import (Box as DrakeBox, Convex, Cylinder as DrakeCylinder, Ellipsoid,
                              HalfSpace, Mesh, SceneGraph, Sphere)
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex
from scipy.spatial import ConvexHull, QhullError

from ikap_drake._files import write_atomic
from ikap_drake._validation import fail
from ikap_drake.worlds._world import (DEFAULT_HEIGHT_BAND, MAX_COORDINATE, Box, Cylinder,
                                      TriangleMesh, World, load_world)

__all__ = ["SCENE_CYLINDER_SIDES", "SCENE_DIR", "SCENE_SUFFIXES", "is_scene_file",
           "load_scene", "read_world", "save_scene_sdf"]

SCENE_DIR = Path(__file__).parent / "scenes"
"""Package data: the shipped scenes (``office.sdf`` and its ``chair.obj``)."""
SCENE_SUFFIXES = (".sdf", ".urdf", ".dmd.yaml", ".yaml")
"""The scene file kinds :func:`load_scene` reads."""
SCENE_CYLINDER_SIDES = 32
"""Sides of the prism that stands for a cylinder that is not upright on the
ground (its cross-section area kept)."""
_ON_GROUND = 1e-6
"""How close (meters) a prism's base must be to z = 0, and a ground's top to
or below it."""
_UPRIGHT = 1e-9
"""How close the cosine of a prism's axis to world z must be to 1."""


def _box_mesh(size) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) and outward triangles (12, 3) of a box centred at G's origin."""
    corners = np.array([(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    return corners * np.asarray(size, float) / 2, np.array(faces)


def _cylinder_mesh(radius: float, length: float) -> tuple[np.ndarray, np.ndarray]:
    """A prism along G's z of :data:`SCENE_CYLINDER_SIDES` sides with the
    cylinder's cross-section area: vertices and outward triangles."""
    n = SCENE_CYLINDER_SIDES
    ring = radius * math.sqrt(2 * math.pi / (n * math.sin(2 * math.pi / n)))
    angles = 2 * math.pi * np.arange(n) / n
    xy = ring * np.stack((np.cos(angles), np.sin(angles)), -1)
    vertices = np.vstack([np.column_stack((xy, np.full(n, z))) for z in (-length / 2,
                                                                         length / 2)]
                         + [[(0.0, 0.0, -length / 2), (0.0, 0.0, length / 2)]])
    k, k1 = np.arange(n), (np.arange(n) + 1) % n
    faces = np.vstack([np.column_stack((k, k1, k1 + n)), np.column_stack((k, k1 + n, k + n)),
                       np.column_stack((np.full(n, 2 * n), k1, k)),
                       np.column_stack((np.full(n, 2 * n + 1), k + n, k1 + n))])
    return vertices, faces


def _ellipsoid_mesh(radii) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere of 8 rings and 16 segments scaled by ``radii``: vertices
    and outward triangles."""
    rings, segments = 8, 16
    polar = math.pi * np.arange(1, rings) / rings
    azimuth = 2 * math.pi * np.arange(segments) / segments
    p, a = np.meshgrid(polar, azimuth, indexing="ij")
    unit = np.column_stack(((np.sin(p) * np.cos(a)).ravel(), (np.sin(p) * np.sin(a)).ravel(),
                            np.cos(p).ravel()))
    vertices = np.vstack([unit, [(0, 0, 1), (0, 0, -1)]]) * np.asarray(radii, float)
    top, bottom = len(unit), len(unit) + 1
    k, k1 = np.arange(segments), (np.arange(segments) + 1) % segments
    faces = [np.column_stack((np.full(segments, top), k, k1))]
    for r in range(rings - 2):
        a0, b0 = r * segments + k, r * segments + k1
        faces += [np.column_stack((a0, a0 + segments, b0)),
                  np.column_stack((b0, a0 + segments, b0 + segments))]
    last = (rings - 2) * segments
    faces.append(np.column_stack((np.full(segments, bottom), last + k1, last + k)))
    return vertices, np.vstack(faces)


def _read_obj(where: str, path: str, scale) -> tuple[np.ndarray, np.ndarray]:
    """The vertices (N, 3), scaled, and triangles (M, 3) of a Wavefront OBJ
    file (polygons split into fans)."""
    if Path(path).suffix.lower() != ".obj":
        fail(where, f"mesh {path} is not an OBJ file; only .obj meshes are read")
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as error:
        fail(where, f"mesh {path} cannot be read ({error.strerror or error})")
    vertices, faces = [], []
    for number, line in enumerate(text.splitlines(), 1):
        fields = line.split()
        try:
            if fields[:1] == ["v"]:
                vertices.append([float(v) for v in fields[1:4]])
                if len(vertices[-1]) != 3 or not all(map(math.isfinite, vertices[-1])):
                    raise ValueError
            elif fields[:1] == ["f"]:
                polygon = [int(field.split("/")[0]) for field in fields[1:]]
                polygon = [k - 1 if k > 0 else len(vertices) + k for k in polygon]
                if len(polygon) < 3 or not all(0 <= k < len(vertices) for k in polygon):
                    raise ValueError
                faces += [(polygon[0], polygon[i], polygon[i + 1])
                          for i in range(1, len(polygon) - 1)]
        except ValueError:
            fail(where, f"mesh {path} line {number} is not a valid OBJ vertex or face: "
                        f"{line.strip()[:60]!r}")
    faces = [f for f in faces if len(set(f)) == 3]
    if not faces:
        fail(where, f"mesh {path} has no faces")
    return np.array(vertices) * np.asarray(scale, float), np.array(faces)


def _convex_hull(where: str, path: str, scale) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull of an OBJ file's scaled vertices: vertices and triangles."""
    vertices, _ = _read_obj(where, path, scale)
    try:
        hull = ConvexHull(vertices)
    except QhullError:
        fail(where, f"convex mesh {path} has no volume (its vertices are coplanar)")
    return vertices, hull.simplices


def _mesh_file(where: str, name: str, shape) -> tuple[str, np.ndarray]:
    """The file and scale of a Drake ``Mesh`` / ``Convex``."""
    if not shape.source().is_path():
        fail(where, f"geometry {name}: in-memory meshes are not read; give an OBJ file")
    return str(shape.source().path()), shape.scale3()


def _obstacle(where: str, name: str, tag: str, shape, X_WG):
    """The obstacle for one geometry, or None for the ground."""
    R, p = X_WG.rotation().matrix(), X_WG.translation()
    upright = abs(R[2, 2]) >= 1 - _UPRIGHT
    if isinstance(shape, HalfSpace):
        if R[2, 2] >= 1 - _UPRIGHT and p[2] <= _ON_GROUND:
            return None
        fail(where, f"geometry {name}: a half space is supported only as the ground "
                    f"(normal +z, at z <= 0)")
    if isinstance(shape, DrakeBox):
        size = (shape.width(), shape.depth(), shape.height())
        if upright and abs(p[2] - size[2] / 2) <= _ON_GROUND:
            return Box((float(p[0]), float(p[1])), float(math.atan2(R[1, 0], R[0, 0])),
                       tuple(map(float, size)), tag)
        vertices, faces = _box_mesh(size)
    elif isinstance(shape, DrakeCylinder):
        if upright and abs(p[2] - shape.length() / 2) <= _ON_GROUND:
            return Cylinder((float(p[0]), float(p[1])), float(shape.radius()),
                            float(shape.length()), tag)
        vertices, faces = _cylinder_mesh(shape.radius(), shape.length())
    elif isinstance(shape, Sphere):
        vertices, faces = _ellipsoid_mesh([shape.radius()] * 3)
    elif isinstance(shape, Ellipsoid):
        vertices, faces = _ellipsoid_mesh([shape.a(), shape.b(), shape.c()])
    elif isinstance(shape, Mesh):
        vertices, faces = _read_obj(where, *_mesh_file(where, name, shape))
    elif isinstance(shape, Convex):
        vertices, faces = _convex_hull(where, *_mesh_file(where, name, shape))
    else:
        fail(where, f"geometry {name}: {type(shape).__name__} is not supported; supported: "
                    f"box, cylinder, sphere, ellipsoid, mesh (OBJ), convex (OBJ) and a "
                    f"ground plane")
    vertices_W = vertices @ R.T + p
    if vertices_W[:, 2].max() <= _ON_GROUND:
        return None
    return TriangleMesh(tuple(map(tuple, vertices_W.tolist())), tuple(map(tuple, faces.tolist())),
                        tag)


def _parse(where: str, path: Path) -> tuple[MultibodyPlant, SceneGraph]:
    """The finalised plant and scene graph of a scene file."""
    plant = MultibodyPlant(0.0)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = Parser(plant)
    parser.SetStrictParsing()
    try:
        if path.name.endswith(".yaml") and not path.name.endswith(".dmd.yaml"):
            parser.AddModelsFromString(path.read_text(encoding="utf-8"), "dmd.yaml")
        else:
            parser.AddModels(str(path))
        plant.Finalize()
    except (RuntimeError, UnicodeDecodeError) as error:
        message = " ".join(str(error).split())
        fail(where, f"Drake cannot parse it: {message}")
    return plant, scene_graph


def is_scene_file(path: str | os.PathLike) -> bool:
    """``path`` names a scene file (one of :data:`SCENE_SUFFIXES`)."""
    return any(Path(path).name.endswith(suffix) for suffix in SCENE_SUFFIXES)


def read_world(path: str | os.PathLike) -> World:
    """The world in ``path``: a scene file (:func:`load_scene`, default
    height band) or a world JSON file (:func:`load_world`)."""
    return load_scene(path) if is_scene_file(path) else load_world(path)


def load_scene(path: str | os.PathLike, *,
               height_band: tuple[float, float] = DEFAULT_HEIGHT_BAND,
               bounds: tuple[float, float, float, float] | None = None,
               family: str | None = None) -> World:
    """The :class:`World` of an SDFormat, URDF or model-directives file
    (module doc).

    Args:
        path: a ``.sdf``, ``.urdf``, ``.dmd.yaml`` or ``.yaml`` file.
        height_band: (z_low, z_high) of the robot, meters (stored in the world).
        bounds: the drivable region (x_min, y_min, x_max, y_max), meters;
            default the obstacles' footprints' bounds.
        family: the world's family; default the file's name without suffix.

    Raises:
        ValueError: one line naming the file and the problem (not found, not
            parseable, a missing or faceless mesh, an unsupported shape, no
            geometry besides the ground, geometry beyond ``MAX_COORDINATE``).
    """
    path = Path(path)
    where = f"scene file {path}"
    if not is_scene_file(path):
        fail(where, f"must be one of {', '.join(SCENE_SUFFIXES)}")
    if not path.is_file():
        fail(where, "not found")
    plant, scene_graph = _parse(where, path)
    inspector, context = scene_graph.model_inspector(), plant.CreateDefaultContext()
    obstacles = []
    for index in range(plant.num_bodies()):
        body = plant.get_body(BodyIndex(index))
        tag = re.sub(r"_\d+$", "", body.name()) or body.name()
        X_WB = plant.EvalBodyPoseInWorld(context, body)
        for geometry in (plant.GetCollisionGeometriesForBody(body)
                         or plant.GetVisualGeometriesForBody(body)):
            name = inspector.GetName(geometry)
            obstacle = _obstacle(where, name, tag, inspector.GetShape(geometry),
                                 X_WB @ inspector.GetPoseInFrame(geometry))
            if obstacle is None:
                continue
            x_min, y_min, x_max, y_max = obstacle.aabb()
            if max(abs(x_min), abs(y_min), abs(x_max), abs(y_max)) > MAX_COORDINATE:
                fail(where, f"geometry {name} must lie within {MAX_COORDINATE:g} m of the "
                            f"origin along x and y, got x from {x_min:.6g} to {x_max:.6g} m "
                            f"and y from {y_min:.6g} to {y_max:.6g} m")
            obstacles.append(obstacle)
    if not obstacles:
        fail(where, "has no geometry (collision or visual) besides the ground")
    if bounds is None:
        boxes = np.array([o.aabb() for o in obstacles])
        bounds = (*boxes[:, :2].min(axis=0).tolist(), *boxes[:, 2:].max(axis=0).tolist())
    if family is None:
        family = next(path.name[:-len(s)] for s in SCENE_SUFFIXES if path.name.endswith(s))
    try:
        return World(family, 0, tuple(bounds), tuple(obstacles), tuple(height_band))
    except ValueError as error:
        fail(where, str(error).removeprefix("World: "))


def _geometry_sdf(shape: str) -> str:
    return (f"   <collision name=\"collision\"><geometry>{shape}</geometry></collision>\n"
            f"   <visual name=\"visual\"><geometry>{shape}</geometry></visual>\n")


def save_scene_sdf(world: World, path: str | os.PathLike) -> Path:
    """Writes ``world`` as an SDFormat 1.9 file: one static model named after
    its family, one link ``<tag>_<index>`` per obstacle; a mesh goes to the
    OBJ file ``<stem>_<index>.obj`` beside it. Files are written atomically,
    the SDFormat file last. The height band is not part of the file: pass it
    to :func:`load_scene`. Returns the SDFormat path."""
    path = Path(path)
    links = []
    for index, obstacle in enumerate(world.obstacles):
        if isinstance(obstacle, TriangleMesh):
            obj = path.with_name(f"{path.stem}_{index}.obj")
            lines = [f"v {x!r} {y!r} {z!r}\n" for x, y, z in obstacle.vertices]
            lines += [f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in obstacle.faces]
            write_atomic(obj, "".join(lines).encode())
            pose, shape = "0 0 0 0 0 0", f"<mesh><uri>{escape(obj.name)}</uri></mesh>"
        elif isinstance(obstacle, Box):
            (x, y), (length, width, height) = obstacle.center, obstacle.size
            pose = f"{x!r} {y!r} {height / 2!r} 0 0 {obstacle.yaw!r}"
            shape = f"<box><size>{length!r} {width!r} {height!r}</size></box>"
        else:
            (x, y), height = obstacle.center, obstacle.height
            pose = f"{x!r} {y!r} {height / 2!r} 0 0 0"
            shape = (f"<cylinder><radius>{obstacle.radius!r}</radius>"
                     f"<length>{height!r}</length></cylinder>")
        links.append(f"  <link name={quoteattr(f'{obstacle.tag}_{index}')}>\n"
                     f"   <pose>{pose}</pose>\n{_geometry_sdf(shape)}  </link>\n")
    text = ("<?xml version=\"1.0\"?>\n<sdf version=\"1.9\">\n"
            f" <model name={quoteattr(world.family)}>\n  <static>true</static>\n"
            + "".join(links) + " </model>\n</sdf>\n")
    return write_atomic(path, text.encode())
