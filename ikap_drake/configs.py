"""One way to save and load the configuration dataclasses.

Every setting of the package (a planner network, a training run, a robot,
a camera, a controller, a closed loop, an experiment) is a frozen dataclass
that inherits :class:`Config`. Its fields hold numbers, strings, bools,
None, tuples, dicts or other configs, and its ``__post_init__`` checks them
(with :mod:`ikap_drake._validation`). :class:`Config` gives all of them the
same four methods, driven by the type hints:

- ``to_dict()``: plain data for JSON or YAML (tuples become lists, nested
  configs dicts);
- ``from_dict(data)``: the inverse; lists become tuples where the field is a
  tuple, dicts become nested configs, missing fields take their defaults
  and an unknown field is an error that names the valid ones (a config
  whose fields moved reads its older files through ``upgrade(data)``);
- ``load(path)`` / ``save(path)``: a JSON (``.json``) or YAML file, read with
  ``yaml.safe_load`` rules (plus ``3e-4`` read as a number, as JSON does) and
  written atomically.

Example:
    >>> from ikap_drake.profile import RobotProfile
    >>> RobotProfile.from_dict({"turning_radius": 2.0}).turning_radius
    2.0
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import types
import typing
from pathlib import Path

import numpy as np
import yaml

from ikap_drake._files import write_atomic

__all__ = ["MAX_NESTING", "Config", "parse_data", "read_data"]


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that reads ``3e-4`` as a number, as JSON does (PyYAML's
    YAML 1.1 rules read a float without a dot as a string)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$"),
    list("-+.0123456789"))


MAX_NESTING = 32
"""The deepest nesting of lists and mappings a config file may hold."""


def read_data(path: str | os.PathLike):
    """The plain data of a JSON file (``.json``) or a YAML file (any other
    name); ValueError naming the file and the problem if it cannot be read."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"cannot read config file {path}: "
                         f"{getattr(error, 'strerror', None) or error}") from None
    return parse_data(text, f"config file {path}", json_only=path.suffix.lower() == ".json")


def parse_data(text: str, source: str, *, json_only: bool = False):
    """The plain data of a JSON or YAML text (``yaml.safe_load`` rules, see
    :class:`Config`); ValueError naming ``source`` (e.g. ``"config file
    x.yaml"``) for text that is not valid, or nests lists and mappings deeper
    than :data:`MAX_NESTING` levels (a self-referencing YAML alias included)."""
    try:
        data = json.loads(text) if json_only else yaml.load(text, Loader=_Loader)
    except json.JSONDecodeError as error:
        raise ValueError(f"{source} is not valid JSON: {error}") from None
    except yaml.YAMLError as error:
        raise ValueError(f"{source} is not valid YAML: "
                         f"{' '.join(str(error).split())}") from None
    except RecursionError:
        data = None
        depth = math.inf
    else:
        depth = _nesting(data)
    if depth > MAX_NESTING:
        raise ValueError(f"{source} nests lists and mappings more than {MAX_NESTING} levels "
                         f"deep (or refers to itself); a config is a mapping of fields")
    return data


def _nesting(data) -> float:
    """How deep lists and mappings nest in ``data`` (inf past :data:`MAX_NESTING`)."""
    deepest, stack = 0, [(data, 0)]
    while stack:
        value, depth = stack.pop()
        if depth > MAX_NESTING:
            return math.inf
        deepest = max(deepest, depth)
        items = value.values() if isinstance(value, dict) else value if isinstance(
            value, list) else ()
        stack.extend((item, depth + 1) for item in items)
    return deepest


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Config):
        return value.to_dict()
    if isinstance(value, (tuple, list)):
        return [_plain(item) for item in value]
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    return value


def _typed(hint, value, where: str):
    """``value`` (plain data) as the type ``hint`` wants it: tuples from
    lists, configs from mappings; anything else is left to ``__post_init__``."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        if value is None:
            return None
        (hint, *others) = [arg for arg in typing.get_args(hint) if arg is not type(None)]
        if others:
            return value
    if isinstance(hint, type) and issubclass(hint, Config):
        return value if isinstance(value, hint) else hint.from_dict(value, where=where)
    if typing.get_origin(hint) is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(hint)
        items = args[:1] * len(value) if len(args) == 2 and args[1] is Ellipsis else args
        if len(items) != len(value):
            return tuple(value)  # the wrong length: __post_init__ names it
        return tuple(_typed(item, element, f"{where}[{i}]")
                     for i, (item, element) in enumerate(zip(items, value)))
    return value


class Config:
    """Mixin of the configuration dataclasses (see the module docstring)."""

    def to_dict(self) -> dict:
        """Plain data (JSON/YAML-ready), field by field in declaration order."""
        return {field.name: _plain(getattr(self, field.name))
                for field in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: dict, *, where: str | None = None):
        """The config of plain data (the inverse of :meth:`to_dict`).

        Args:
            data: {field: value}; missing fields take their defaults.
            where: how errors name this config (default: the class name;
                nested configs: ``Outer.field``).
        """
        where = where or cls.__name__
        if not isinstance(data, dict):
            raise ValueError(f"{where}: expected a mapping of fields, got "
                             f"{type(data).__name__}")
        data = cls.upgrade(data, where)
        names = [field.name for field in dataclasses.fields(cls) if field.init]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {', '.join(map(str, unknown))}; "
                             f"valid fields: {', '.join(names)}")
        hints = typing.get_type_hints(cls)
        values = {name: _typed(hints[name], value, f"{where}.{name}")
                  for name, value in data.items()}
        try:
            return cls(**values)
        except TypeError as error:  # e.g. a list where a number belongs
            raise ValueError(f"{where}: {error}") from None

    @classmethod
    def upgrade(cls, data: dict, where: str) -> dict:
        """The fields of ``data`` as this version names them (a config
        whose fields moved overrides this; the mapping is not changed)."""
        return data

    @classmethod
    def load(cls, path: str | os.PathLike):
        """The config saved in the JSON or YAML file ``path``."""
        return cls.from_dict(read_data(path), where=f"{cls.__name__} in {path}")

    def save(self, path: str | os.PathLike) -> Path:
        """Writes the config to ``path`` atomically: JSON for a ``.json``
        name, YAML otherwise. Returns the path."""
        data = self.to_dict()
        if Path(path).suffix.lower() == ".json":
            text = json.dumps(data, indent=2) + "\n"
        else:
            text = yaml.safe_dump(data, sort_keys=False)
        return write_atomic(path, text.encode())

    def replace(self, **changes):
        """A copy with ``changes`` (field=value), checked like a new config."""
        return dataclasses.replace(self, **changes)
