"""The plain description of a world: obstacle primitives on a ground plane.

A world is data, not Drake objects, so that it can be saved, hashed, sent to a
worker process and rebuilt anywhere. Every obstacle is a vertical prism that
stands on the ground plane z = 0 (the ground itself is implicit), so its
footprint in the xy plane is all that the 2D maps need.

Frames: W is the world frame, z up. ``bounds`` is the drivable region
``(x_min, y_min, x_max, y_max)`` in meters; obstacles may lie on its edge
(outer walls).

:meth:`World.from_dict` (so :func:`load_world`) checks a description before
building it: the format and version, the fields (none missing, none
unknown), their types, finite numbers, positive sizes, ordered bounds and a
non-negative integer seed; the bounds and every footprint lie within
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

__all__ = ["Box", "Cylinder", "World", "load_world", "save_world"]

WORLD_FORMAT = "ikap_drake.world"
WORLD_FORMAT_VERSION = 1
MAX_COORDINATE = 200.0
"""The bounds and every obstacle footprint lie within this many meters of the
origin along x and y: a 400 m square, whose 5 cm ESDF has 65 M cells."""
_MAX_LENGTH = 2 * MAX_COORDINATE
"""The largest obstacle dimension (size, radius, height), meters."""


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


Primitive = Box | Cylinder


_FIELDS = {"world": ("bounds", "family", "format", "obstacles", "seed", "version"),
           "box": ("center", "size", "tag", "type", "yaw"),
           "cylinder": ("center", "height", "radius", "tag", "type")}
"""The fields of a world description and of its obstacles (``tag`` may be left out)."""


def _check_fields(owner: str, name: str, data: dict, kind: str) -> None:
    """Checks that ``data`` has the fields of ``kind`` (see ``_FIELDS``), none
    unknown and none missing but ``tag``."""
    unknown = sorted(map(str, set(data) - set(_FIELDS[kind])))
    if unknown:
        fail(owner, f"{name} has unknown field(s) {', '.join(unknown)}; valid fields: "
                    f"{', '.join(_FIELDS[kind])}")
    missing = [field for field in _FIELDS[kind] if field not in data and field != "tag"]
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


def _primitive_from_dict(owner: str, name: str, data) -> Primitive:
    """The obstacle ``name`` (``obstacles[<i>]``) of a world description."""
    if not isinstance(data, dict):
        fail(owner, f"{name} must be a JSON object, got {type(data).__name__} {_shown(data)}")
    kind = data.get("type")
    check_choice(owner, f"{name}.type", kind, ("box", "cylinder"))
    _check_fields(owner, name, data, kind)
    center, tag = data["center"], data.get("tag", kind)
    if kind == "box":
        _check_box(owner, name, center, data["yaw"], data["size"], tag)
        return Box(tuple(map(float, center)), float(data["yaw"]),
                   tuple(map(float, data["size"])), tag)
    _check_cylinder(owner, name, center, data["radius"], data["height"], tag)
    return Cylinder(tuple(map(float, center)), float(data["radius"]), float(data["height"]),
                    tag)


@dataclass(frozen=True)
class World:
    """A procedural world: a ground plane at z = 0 plus obstacle prisms.

    Args:
        family: generator name ("forest", "garage", "indoor", "campus", or
            any name for hand-made worlds).
        seed: the generator seed (recorded, not used by the methods).
        bounds: drivable region (x_min, y_min, x_max, y_max) in W, meters.
        obstacles: the primitives.
    """

    family: str
    seed: int
    bounds: tuple[float, float, float, float]
    obstacles: tuple[Primitive, ...] = ()

    def __post_init__(self):
        _check_world("World", self.family, self.seed, self.bounds)
        if not isinstance(self.obstacles, (tuple, list)):
            fail("World", f"obstacles must be a tuple of Box and Cylinder, got "
                          f"{_shown(self.obstacles)}")
        for i, o in enumerate(self.obstacles):
            if isinstance(o, Box):
                _check_box("World", f"obstacles[{i}]", o.center, o.yaw, o.size, o.tag)
            elif isinstance(o, Cylinder):
                _check_cylinder("World", f"obstacles[{i}]", o.center, o.radius, o.height, o.tag)
            else:
                fail("World", f"obstacles[{i}] must be a Box or a Cylinder, got {_shown(o)}")

    def extent(self) -> tuple[float, float, float, float]:
        """Axis-aligned bounds of the drivable region and every obstacle."""
        boxes = np.array([self.bounds] + [o.aabb() for o in self.obstacles])
        return (float(boxes[:, 0].min()), float(boxes[:, 1].min()),
                float(boxes[:, 2].max()), float(boxes[:, 3].max()))

    def to_dict(self) -> dict:
        return {"format": WORLD_FORMAT, "version": WORLD_FORMAT_VERSION,
                "family": self.family, "seed": self.seed, "bounds": list(self.bounds),
                "obstacles": [o.to_dict() for o in self.obstacles]}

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
        obstacles = data["obstacles"]
        if not isinstance(obstacles, list):
            fail(where, f"obstacles must be a list of obstacle objects, got "
                        f"{type(obstacles).__name__} {_shown(obstacles)}")
        return cls(data["family"], data["seed"], tuple(map(float, data["bounds"])),
                   tuple(_primitive_from_dict(where, f"obstacles[{i}]", o)
                         for i, o in enumerate(obstacles)))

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
