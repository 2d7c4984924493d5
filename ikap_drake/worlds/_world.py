"""The plain description of a world: obstacles on a ground plane.

A world is data, not Drake objects, so that it can be saved, hashed, sent to a
worker process and rebuilt anywhere. The ground plane z = 0 is implicit. A
:class:`Box` or :class:`Cylinder` is a vertical prism standing on it, so its
footprint in the xy plane is all that the 2D maps need; a
:class:`TriangleMesh` is any closed solid, its triangles given inline in W.

A world's ``height_band`` (z_low, z_high) is the slab of space the robot
occupies: a point (x, y) is blocked when the vertical segment through it
from z_low to z_high meets an obstacle's solid. ``None`` (the procedural
worlds) counts every obstacle's whole height. With a band, a prism lower
than z_low blocks nothing and a tabletop above z_high leaves the floor under
it free (its legs still block).

Frames: W is the world frame, z up. ``bounds`` is the drivable region
``(x_min, y_min, x_max, y_max)`` in meters; obstacles may lie on its edge
(outer walls).

:meth:`World.from_dict` (so :func:`load_world`) checks a description before
building it: the format and version, the fields (none missing, none
unknown), their types, finite numbers, positive sizes, ordered bounds and a
non-negative integer seed, a mesh's vertex and face lists, an ordered
height band; the bounds and every footprint (every mesh vertex) lie within
``MAX_COORDINATE`` meters of the origin, so no map of the world outgrows a
400 m square. The ``World`` constructor checks the same of its fields and
obstacles (a ``Box`` or ``Cylinder`` alone is not checked: the generators
make many that they throw away). A failed check raises
``ValueError("<where>: <field> must be ..., got <value>")``, the field named
as in the JSON (``obstacles[3].radius``).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ikap_drake._files import write_atomic
from ikap_drake._validation import check_choice, fail

__all__ = ["Box", "Cylinder", "DEFAULT_HEIGHT_BAND", "TriangleMesh", "World", "load_world",
           "save_world"]

WORLD_FORMAT = "ikap_drake.world"
WORLD_FORMAT_VERSION = 1
MAX_COORDINATE = 200.0
"""The bounds and every obstacle footprint lie within this many meters of the
origin along x and y: a 400 m square, whose 5 cm ESDF has 65 M cells."""
_MAX_LENGTH = 2 * MAX_COORDINATE
"""The largest obstacle dimension (size, radius, height), meters."""
DEFAULT_HEIGHT_BAND = (0.05, 0.5)
"""The robot's height band (z_low, z_high), meters, for scenes: from 5 cm
above the floor (thresholds, cables and rugs are driven over) to 5 cm above
the camera at 0.45 m (what the camera's mount would hit)."""
_RAY_OFFSET = np.array([0.7071067811865476e-7, 0.5773502691896258e-7])
"""Rays through a mesh are cast this far (meters) off the query points so that
they miss the edges and vertices of meshes on the grid's own lines."""


def _shown(value) -> str:
    """``repr(value)`` on one line, at most 80 characters."""
    text = " ".join(repr(value).split())
    return text if len(text) <= 80 else text[:77] + "..."


def _is_number(value) -> bool:
    """A finite int or float (numpy's included) that a float can hold, not a bool."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, (int, float, np.integer, np.floating)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int beyond the float range
        return False


def _check_numbers(owner: str, name: str, value, length: int, meaning: str) -> None:
    """Checks that ``value`` is a sequence of ``length`` finite numbers."""
    if not (isinstance(value, (tuple, list, np.ndarray)) and len(value) == length
            and all(_is_number(v) for v in value)):
        fail(owner, f"{name} must be {length} finite numbers {meaning}, got {_shown(value)}")


def _check_length(owner: str, **values) -> None:
    """Checks that every value (name=value) is a number of meters in
    (0, ``_MAX_LENGTH``]."""
    for name, value in values.items():
        if not (_is_number(value) and 0 < value <= _MAX_LENGTH):
            fail(owner, f"{name} must be a positive number of at most {_MAX_LENGTH:g} m, "
                        f"got {_shown(value)}")


def _check_tag(owner: str, name: str, tag) -> None:
    if not (isinstance(tag, str) and tag and tag.isprintable()):
        fail(owner, f"{name} must be a non-empty printable string, got {_shown(tag)}")


def _box_aabb(center, yaw: float, size) -> tuple[float, float, float, float]:
    """Axis-aligned bounds (x_min, y_min, x_max, y_max) of a box footprint."""
    cos, sin = abs(math.cos(yaw)), abs(math.sin(yaw))
    hx = (cos * size[0] + sin * size[1]) / 2
    hy = (sin * size[0] + cos * size[1]) / 2
    return (center[0] - hx, center[1] - hy, center[0] + hx, center[1] + hy)


def _cylinder_aabb(center, radius: float) -> tuple[float, float, float, float]:
    """Axis-aligned bounds (x_min, y_min, x_max, y_max) of a cylinder footprint."""
    x, y, r = center[0], center[1], radius
    return (x - r, y - r, x + r, y + r)


def _check_footprint(owner: str, name: str, aabb) -> None:
    """Checks that a footprint's (x_min, y_min, x_max, y_max) lies within
    ``MAX_COORDINATE`` of the origin."""
    if max(map(abs, aabb)) > MAX_COORDINATE:
        fail(owner, f"{name} must lie within {MAX_COORDINATE:g} m of the origin along x "
                    f"and y, got x from {aabb[0]:.6g} to {aabb[2]:.6g} m and y from "
                    f"{aabb[1]:.6g} to {aabb[3]:.6g} m")


def _check_box(owner: str, name: str, center, yaw, size, tag) -> None:
    """Checks the fields of the box ``name``, named ``<name>.<field>``."""
    _check_numbers(owner, f"{name}.center", center, 2, "(x, y), meters")
    if not _is_number(yaw):
        fail(owner, f"{name}.yaw must be a finite number of radians, got {_shown(yaw)}")
    _check_numbers(owner, f"{name}.size", size, 3, "(length, width, height), meters")
    _check_length(owner, **{f"{name}.size[{i}]": value for i, value in enumerate(size)})
    _check_tag(owner, f"{name}.tag", tag)
    _check_footprint(owner, name, _box_aabb(center, yaw, size))


def _check_cylinder(owner: str, name: str, center, radius, height, tag) -> None:
    """Checks the fields of the cylinder ``name``, named ``<name>.<field>``."""
    _check_numbers(owner, f"{name}.center", center, 2, "(x, y), meters")
    _check_length(owner, **{f"{name}.radius": radius, f"{name}.height": height})
    _check_tag(owner, f"{name}.tag", tag)
    _check_footprint(owner, name, _cylinder_aabb(center, radius))


@dataclass(frozen=True)
class Box:
    """A box standing on the ground.

    Args:
        center: (x, y) of the footprint's centre in W, meters.
        yaw: rotation about z, radians.
        size: (length along the box's x, width along its y, height), meters.
        tag: what it stands for ("wall", "car", ...), used for colours.
    """

    center: tuple[float, float]
    yaw: float
    size: tuple[float, float, float]
    tag: str = "box"

    def contains(self, p_W: np.ndarray) -> np.ndarray:
        """Whether points (N, 2) lie inside the footprint; (N,) bool."""
        d = np.asarray(p_W, dtype=np.float64) - self.center
        cos, sin = math.cos(self.yaw), math.sin(self.yaw)
        local_x = cos * d[:, 0] + sin * d[:, 1]
        local_y = -sin * d[:, 0] + cos * d[:, 1]
        return (np.abs(local_x) <= self.size[0] / 2) & (np.abs(local_y) <= self.size[1] / 2)

    @property
    def height(self) -> float:
        return self.size[2]

    def aabb(self) -> tuple[float, float, float, float]:
        """Axis-aligned bounds of the footprint, (x_min, y_min, x_max, y_max)."""
        return _box_aabb(self.center, self.yaw, self.size)

    def to_dict(self) -> dict:
        return {"type": "box", "center": list(self.center), "yaw": self.yaw,
                "size": list(self.size), "tag": self.tag}


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder standing on the ground.

    Args:
        center: (x, y) of the axis in W, meters.
        radius: meters.
        height: meters.
        tag: what it stands for ("tree", "bollard", ...).
    """

    center: tuple[float, float]
    radius: float
    height: float
    tag: str = "cylinder"

    def contains(self, p_W: np.ndarray) -> np.ndarray:
        """Whether points (N, 2) lie inside the footprint; (N,) bool."""
        d = np.asarray(p_W, dtype=np.float64) - self.center
        return np.einsum("ij,ij->i", d, d) <= self.radius ** 2

    def aabb(self) -> tuple[float, float, float, float]:
        """Axis-aligned bounds of the footprint, (x_min, y_min, x_max, y_max)."""
        return _cylinder_aabb(self.center, self.radius)

    def to_dict(self) -> dict:
        return {"type": "cylinder", "center": list(self.center),
                "radius": self.radius, "height": self.height, "tag": self.tag}


def _check_mesh(owner: str, name: str, vertices, faces, tag) -> None:
    """Checks the fields of the mesh ``name``: (N, 3) finite vertices within
    ``MAX_COORDINATE`` of the origin, at least one (M, 3) face of distinct
    vertex indices."""
    if not (isinstance(vertices, (tuple, list, np.ndarray)) and len(vertices) >= 3):
        fail(owner, f"{name}.vertices must be a list of at least 3 (x, y, z) points, got "
                    f"{_shown(vertices)}")
    for i, vertex in enumerate(vertices):
        _check_numbers(owner, f"{name}.vertices[{i}]", vertex, 3, "(x, y, z), meters")
    if not (isinstance(faces, (tuple, list, np.ndarray)) and len(faces) >= 1):
        fail(owner, f"{name}.faces must be a list of at least one (i, j, k) triangle, got "
                    f"{_shown(faces)}")
    for i, face in enumerate(faces):
        if not (isinstance(face, (tuple, list, np.ndarray)) and len(face) == 3
                and all(isinstance(k, (int, np.integer)) and not isinstance(k, bool)
                        and 0 <= k < len(vertices) for k in face) and len(set(face)) == 3):
            fail(owner, f"{name}.faces[{i}] must be 3 distinct vertex indices in "
                        f"[0, {len(vertices)}), got {_shown(face)}")
    points = np.asarray(vertices, dtype=np.float64)
    if np.abs(points).max() > MAX_COORDINATE:
        low, high = points.min(axis=0), points.max(axis=0)
        fail(owner, f"{name} must lie within {MAX_COORDINATE:g} m of the origin, got x from "
                    f"{low[0]:.6g} to {high[0]:.6g}, y from {low[1]:.6g} to {high[1]:.6g} "
                    f"and z from {low[2]:.6g} to {high[2]:.6g} m")
    _check_tag(owner, f"{name}.tag", tag)


@dataclass(frozen=True)
class TriangleMesh:
    """A closed triangle mesh in W (a table, a chair, a tilted box).

    Args:
        vertices: (N, 3) points (x, y, z) in W, meters.
        faces: (M, 3) vertex indices of the triangles.
        tag: what it stands for ("table", "chair", ...).
    """

    vertices: tuple[tuple[float, float, float], ...]
    faces: tuple[tuple[int, int, int], ...]
    tag: str = "mesh"

    def contains(self, p_W: np.ndarray, z_range=None) -> np.ndarray:
        """Whether the vertical line at each point (N, 2) meets the solid
        between ``z_range`` = (z_low, z_high) (None: at any height); (N,)
        bool. Casts a ray up through each point, pairs its crossings of the
        surface into inside intervals and tests their overlap with the range
        (a crossing inside the range counts too, so that open sheets block)."""
        p = np.asarray(p_W, dtype=np.float64) + _RAY_OFFSET
        z_low, z_high = (-math.inf, math.inf) if z_range is None else z_range
        V, F = np.asarray(self.vertices, dtype=np.float64), np.asarray(self.faces)
        a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
        det = ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
               - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
        upright = np.abs(det) > 1e-12  # vertical triangles have no area in xy
        a, b, c, det = a[upright], b[upright], c[upright], det[upright]
        point_index, heights = [], []
        step = max(1, 2 ** 21 // max(len(p), 1))  # (step, N) arrays of ~2 M entries
        for start in range(0, len(det), step):
            t = slice(start, start + step)
            dx = p[None, :, 0] - a[t, 0, None]
            dy = p[None, :, 1] - a[t, 1, None]
            w_b = (dx * (c[t, 1, None] - a[t, 1, None])
                   - dy * (c[t, 0, None] - a[t, 0, None])) / det[t, None]
            w_c = (dy * (b[t, 0, None] - a[t, 0, None])
                   - dx * (b[t, 1, None] - a[t, 1, None])) / det[t, None]
            hit = (w_b >= 0) & (w_c >= 0) & (w_b + w_c <= 1)
            triangle, point = np.nonzero(hit)
            triangle_global = triangle + start
            w_b, w_c = w_b[triangle, point], w_c[triangle, point]
            heights.append((1 - w_b - w_c) * a[triangle_global, 2]
                           + w_b * b[triangle_global, 2] + w_c * c[triangle_global, 2])
            point_index.append(point)
        inside = np.zeros(len(p), dtype=bool)
        if not point_index:
            return inside
        point_index, heights = np.concatenate(point_index), np.concatenate(heights)
        order = np.lexsort((heights, point_index))
        point_index, heights = point_index[order], heights[order]
        inside[point_index[(heights >= z_low) & (heights <= z_high)]] = True
        first = np.searchsorted(point_index, point_index)  # each point's first crossing
        enter = ((np.arange(len(point_index)) - first) % 2 == 0)[:-1] & (
            point_index[1:] == point_index[:-1])
        overlap = enter & (heights[:-1] <= z_high) & (heights[1:] >= z_low)
        inside[point_index[:-1][overlap]] = True
        return inside

    def aabb(self) -> tuple[float, float, float, float]:
        """Axis-aligned bounds of the footprint, (x_min, y_min, x_max, y_max)."""
        V = np.asarray(self.vertices, dtype=np.float64)
        return (float(V[:, 0].min()), float(V[:, 1].min()), float(V[:, 0].max()),
                float(V[:, 1].max()))

    def to_dict(self) -> dict:
        return {"type": "mesh", "vertices": [list(v) for v in self.vertices],
                "faces": [list(f) for f in self.faces], "tag": self.tag}


Primitive = Box | Cylinder
Obstacle = Box | Cylinder | TriangleMesh


_FIELDS = {"world": ("bounds", "family", "format", "height_band", "obstacles", "seed",
                     "version"),
           "box": ("center", "size", "tag", "type", "yaw"),
           "cylinder": ("center", "height", "radius", "tag", "type"),
           "mesh": ("faces", "tag", "type", "vertices")}
"""The fields of a world description and of its obstacles (``tag`` and
``height_band`` may be left out)."""
_OPTIONAL = ("tag", "height_band")


def _check_fields(owner: str, name: str, data: dict, kind: str) -> None:
    """Checks that ``data`` has the fields of ``kind`` (see ``_FIELDS``), none
    unknown and none missing but those of ``_OPTIONAL``."""
    unknown = sorted(map(str, set(data) - set(_FIELDS[kind])))
    if unknown:
        fail(owner, f"{name} has unknown field(s) {', '.join(unknown)}; valid fields: "
                    f"{', '.join(_FIELDS[kind])}")
    missing = [field for field in _FIELDS[kind] if field not in data and field not in _OPTIONAL]
    if missing:
        fail(owner, f"{name} is missing the field(s) {', '.join(missing)}")


def _check_bounds(owner: str, name: str, bounds) -> None:
    """Checks drivable bounds (x_min, y_min, x_max, y_max)."""
    _check_numbers(owner, name, bounds, 4, "(x_min, y_min, x_max, y_max), meters")
    x_min, y_min, x_max, y_max = bounds
    if not (x_max > x_min and y_max > y_min):
        fail(owner, f"{name} must be (x_min, y_min, x_max, y_max) with max > min, got "
                    f"{_shown(bounds)}")
    _check_footprint(owner, name, bounds)


def _check_band(owner: str, name: str, band) -> None:
    """Checks a height band (z_low, z_high): z_low < z_high, z_high > 0."""
    _check_numbers(owner, name, band, 2, "(z_low, z_high), meters")
    if not (band[0] < band[1] and band[1] > 0 and max(map(abs, band)) <= MAX_COORDINATE):
        fail(owner, f"{name} must be (z_low, z_high) with z_low < z_high, z_high > 0 and "
                    f"both within {MAX_COORDINATE:g} m, got {_shown(band)}")


def _primitive_from_dict(owner: str, name: str, data) -> Obstacle:
    """The obstacle ``name`` (``obstacles[<i>]``) of a world description."""
    if not isinstance(data, dict):
        fail(owner, f"{name} must be a JSON object, got {type(data).__name__} {_shown(data)}")
    kind = data.get("type")
    check_choice(owner, f"{name}.type", kind, ("box", "cylinder", "mesh"))
    _check_fields(owner, name, data, kind)
    tag = data.get("tag", kind)
    if kind == "mesh":
        _check_mesh(owner, name, data["vertices"], data["faces"], tag)
        return TriangleMesh(tuple(tuple(map(float, v)) for v in data["vertices"]),
                            tuple(tuple(map(int, f)) for f in data["faces"]), tag)
    center = data["center"]
    if kind == "box":
        _check_box(owner, name, center, data["yaw"], data["size"], tag)
        return Box(tuple(map(float, center)), float(data["yaw"]),
                   tuple(map(float, data["size"])), tag)
    _check_cylinder(owner, name, center, data["radius"], data["height"], tag)
    return Cylinder(tuple(map(float, center)), float(data["radius"]), float(data["height"]),
                    tag)


@dataclass(frozen=True)
class World:
    """A world: a ground plane at z = 0 plus obstacles.

    Args:
        family: generator name ("forest", "garage", "indoor", "campus", or
            any name for hand-made worlds and scenes).
        seed: the generator seed (recorded, not used by the methods).
        bounds: drivable region (x_min, y_min, x_max, y_max) in W, meters.
        obstacles: the prisms and meshes.
        height_band: (z_low, z_high) in meters, the slab that blocks the
            robot (module doc); None: every obstacle's whole height.
    """

    family: str
    seed: int
    bounds: tuple[float, float, float, float]
    obstacles: tuple[Obstacle, ...] = ()
    height_band: tuple[float, float] | None = None

    def __post_init__(self):
        _check_world("World", self.family, self.seed, self.bounds)
        if self.height_band is not None:
            _check_band("World", "height_band", self.height_band)
        if not isinstance(self.obstacles, (tuple, list)):
            fail("World", f"obstacles must be a tuple of Box, Cylinder and TriangleMesh, got "
                          f"{_shown(self.obstacles)}")
        for i, o in enumerate(self.obstacles):
            if isinstance(o, Box):
                _check_box("World", f"obstacles[{i}]", o.center, o.yaw, o.size, o.tag)
            elif isinstance(o, Cylinder):
                _check_cylinder("World", f"obstacles[{i}]", o.center, o.radius, o.height, o.tag)
            elif isinstance(o, TriangleMesh):
                _check_mesh("World", f"obstacles[{i}]", o.vertices, o.faces, o.tag)
            else:
                fail("World", f"obstacles[{i}] must be a Box, a Cylinder or a TriangleMesh, "
                              f"got {_shown(o)}")

    def blocks(self, obstacle: Obstacle, p_W: np.ndarray) -> np.ndarray:
        """Whether ``obstacle`` blocks the robot at points (N, 2) under this
        world's height band; (N,) bool."""
        if isinstance(obstacle, TriangleMesh):
            return obstacle.contains(p_W, self.height_band)
        if self.height_band is not None and obstacle.height < self.height_band[0]:
            return np.zeros(len(p_W), dtype=bool)
        return obstacle.contains(p_W)

    def extent(self) -> tuple[float, float, float, float]:
        """Axis-aligned bounds of the drivable region and every obstacle."""
        boxes = np.array([self.bounds] + [o.aabb() for o in self.obstacles])
        return (float(boxes[:, 0].min()), float(boxes[:, 1].min()),
                float(boxes[:, 2].max()), float(boxes[:, 3].max()))

    def to_dict(self) -> dict:
        """The JSON description; ``height_band`` only where it is set."""
        data = {"format": WORLD_FORMAT, "version": WORLD_FORMAT_VERSION,
                "family": self.family, "seed": self.seed, "bounds": list(self.bounds),
                "obstacles": [o.to_dict() for o in self.obstacles]}
        if self.height_band is not None:
            data["height_band"] = list(self.height_band)
        return data

    def to_json(self) -> str:
        """Canonical JSON text (sorted keys): equal worlds give equal bytes."""
        return json.dumps(self.to_dict(), sort_keys=True, indent=1) + "\n"

    @classmethod
    def from_dict(cls, data, *, where: str = "world description") -> "World":
        """The world of a description (the inverse of :meth:`to_dict`), checked
        first (module doc); ``where`` starts the error messages."""
        if not isinstance(data, dict):
            fail(where, f"not an {WORLD_FORMAT} description: expected a JSON object, got "
                        f"{type(data).__name__}")
        if data.get("format") != WORLD_FORMAT:
            fail(where, f"not an {WORLD_FORMAT} description: format must be "
                        f"{WORLD_FORMAT!r}, got {_shown(data.get('format'))}")
        version = data.get("version")
        if not (type(version) is int and version == WORLD_FORMAT_VERSION):
            fail(where, f"unsupported world format version {_shown(version)}; this code "
                        f"reads version {WORLD_FORMAT_VERSION}")
        _check_fields(where, "the world", data, "world")
        _check_world(where, data["family"], data["seed"], data["bounds"])
        band = data.get("height_band")
        if band is not None:
            _check_band(where, "height_band", band)
            band = tuple(map(float, band))
        obstacles = data["obstacles"]
        if not isinstance(obstacles, list):
            fail(where, f"obstacles must be a list of obstacle objects, got "
                        f"{type(obstacles).__name__} {_shown(obstacles)}")
        return cls(data["family"], data["seed"], tuple(map(float, data["bounds"])),
                   tuple(_primitive_from_dict(where, f"obstacles[{i}]", o)
                         for i, o in enumerate(obstacles)), band)

    @classmethod
    def from_json(cls, text: str, *, where: str = "world JSON") -> "World":
        """The world of a JSON text (:meth:`to_json`), checked as
        :meth:`from_dict` checks it."""
        try:
            data = json.loads(text)
        except (ValueError, RecursionError) as error:  # JSONDecodeError is a ValueError
            fail(where, f"not valid JSON: {error}")
        return cls.from_dict(data, where=where)


def _check_world(owner: str, family, seed, bounds) -> None:
    """Checks a world's family, seed and bounds."""
    if not (isinstance(family, str) and family and family.isprintable()):
        fail(owner, f"family must be a non-empty printable string, got {_shown(family)}")
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        fail(owner, f"seed must be a non-negative integer, got {_shown(seed)}")
    _check_bounds(owner, "bounds", bounds)


def save_world(world: World, path: str | os.PathLike) -> None:
    """Saves ``world`` as canonical JSON, atomically."""
    write_atomic(path, world.to_json().encode())


def load_world(path: str | os.PathLike) -> World:
    """Loads a world saved by :func:`save_world`, checked as
    :meth:`World.from_dict` checks it; ValueError naming the file (and the
    field) if it cannot be read or is malformed."""
    where = f"world file {path}"
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        fail(where, f"cannot be read ({error.strerror or error})")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        fail(where, f"not UTF-8 text: byte {data[error.start]:#04x} at offset {error.start}")
    return World.from_json(text, where=where)
