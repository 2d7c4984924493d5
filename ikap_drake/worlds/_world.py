"""The plain description of a world: obstacle primitives on a ground plane.

A world is data, not Drake objects, so that it can be saved, hashed, sent to a
worker process and rebuilt anywhere. Every obstacle is a vertical prism that
stands on the ground plane z = 0 (the ground itself is implicit), so its
footprint in the xy plane is all that the 2D maps need.

Frames: W is the world frame, z up. ``bounds`` is the drivable region
``(x_min, y_min, x_max, y_max)`` in meters; obstacles may lie on its edge
(outer walls).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ikap_drake._files import write_atomic

__all__ = ["Box", "Cylinder", "World", "load_world", "save_world"]

WORLD_FORMAT = "ikap_drake.world"
WORLD_FORMAT_VERSION = 1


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
        cos, sin = abs(math.cos(self.yaw)), abs(math.sin(self.yaw))
        hx = (cos * self.size[0] + sin * self.size[1]) / 2
        hy = (sin * self.size[0] + cos * self.size[1]) / 2
        return (self.center[0] - hx, self.center[1] - hy,
                self.center[0] + hx, self.center[1] + hy)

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
        x, y, r = self.center[0], self.center[1], self.radius
        return (x - r, y - r, x + r, y + r)

    def to_dict(self) -> dict:
        return {"type": "cylinder", "center": list(self.center),
                "radius": self.radius, "height": self.height, "tag": self.tag}


Primitive = Box | Cylinder


def _primitive_from_dict(data: dict) -> Primitive:
    kind = data.get("type")
    if kind == "box":
        return Box(tuple(map(float, data["center"])), float(data["yaw"]),
                   tuple(map(float, data["size"])), str(data.get("tag", "box")))
    if kind == "cylinder":
        return Cylinder(tuple(map(float, data["center"])), float(data["radius"]),
                        float(data["height"]), str(data.get("tag", "cylinder")))
    raise ValueError(f"unknown obstacle type {kind!r}; valid: 'box', 'cylinder'")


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
        x_min, y_min, x_max, y_max = self.bounds
        if not (x_max > x_min and y_max > y_min):
            raise ValueError(f"World bounds must be (x_min, y_min, x_max, y_max) with "
                             f"max > min, got {self.bounds}")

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
    def from_dict(cls, data: dict) -> "World":
        if not isinstance(data, dict) or data.get("format") != WORLD_FORMAT:
            raise ValueError(f"not an {WORLD_FORMAT} description (missing 'format': "
                             f"{WORLD_FORMAT!r})")
        if data.get("version") != WORLD_FORMAT_VERSION:
            raise ValueError(f"unsupported world format version {data.get('version')!r}; "
                             f"this code reads version {WORLD_FORMAT_VERSION}")
        try:
            return cls(str(data["family"]), int(data["seed"]),
                       tuple(map(float, data["bounds"])),
                       tuple(_primitive_from_dict(o) for o in data["obstacles"]))
        except (KeyError, TypeError) as error:
            raise ValueError(f"malformed world description: {error!r}") from error

    @classmethod
    def from_json(cls, text: str) -> "World":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"world file is not valid JSON: {error}") from error
        return cls.from_dict(data)


def save_world(world: World, path: str | os.PathLike) -> None:
    """Saves ``world`` as canonical JSON, atomically."""
    write_atomic(path, world.to_json().encode())


def load_world(path: str | os.PathLike) -> World:
    """Loads a world saved by :func:`save_world`; ValueError if malformed."""
    try:
        text = Path(path).read_text()
    except OSError as error:
        raise ValueError(f"cannot read world file {path}: {error}") from error
    try:
        return World.from_json(text)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from error
