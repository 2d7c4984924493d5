"""Which planners an evaluation compares: the shipped checkpoints or files
named on the command line (``NAME=PATH`` or ``PATH``)."""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

import ikap_drake
from ikap_drake.planning import Planner, load_planner
from ikap_drake.profile import RobotProfile

__all__ = ["CHECKPOINT_DIR", "PlannerSpec", "default_planner_specs", "parse_planner_specs",
           "planner_spec"]

CHECKPOINT_DIR = Path(ikap_drake.__file__).resolve().parent / "checkpoints"
"""Package data: the planners shipped with the package."""

# (display name, file) of the shipped planners, baseline first as in the paper's tables.
SHIPPED = (("iPlanner", "iplanner_cpu.pt"), ("iKap", "ikap_cpu.pt"))

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")


@dataclass(frozen=True)
class PlannerSpec:
    """A planner file to evaluate, identified by its content.

    Args:
        name: display name in tables and figures.
        path: the planner file (absolute).
        sha256: hex digest of the file (the cache key and the record).
        kind: how it was trained, from the file (``"ikap"``, ``"iplanner"``).
        training: the training settings recorded in the file's metadata
            (``metadata["config"]``, empty if absent).
        profile: the robot profile the file records (a dict).
    """

    name: str
    path: str
    sha256: str
    kind: str | None
    training: dict
    profile: dict

    @property
    def robot_profile(self) -> RobotProfile:
        return RobotProfile.from_dict(self.profile)

    def load(self) -> Planner:
        """The planner (checks that the file did not change since the spec)."""
        if _sha256(Path(self.path)) != self.sha256:
            raise ValueError(f"planner file {self.path} changed during the evaluation")
        return load_planner(self.path)

    def to_dict(self) -> dict:
        training = self.training
        summary = {key: training.get(key) for key in
                   ("planner", "preset", "turning_radius", "max_speed", "goal_term", "epochs",
                    "seed", "data_seed",
                    "data_frames_per_env", "data_worlds_per_env", "data_free_goal_fov_deg")
                   if key in training}
        return {"name": self.name, "path": _display_path(self.path), "sha256": self.sha256,
                "kind": self.kind, "training": summary, "profile": dict(self.profile)}


def _display_path(path: str) -> str:
    """A shipped file as ``ikap_drake/checkpoints/<file>``; others relative to
    the working directory where they lie below it (records stay machine-free)."""
    path = Path(path)
    for root in (CHECKPOINT_DIR.parent.parent, Path.cwd().resolve()):
        if path.is_relative_to(root):
            return str(path.relative_to(root))
    return str(path)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def planner_spec(name: str, path) -> PlannerSpec:
    """Reads ``path`` once (format, kind, metadata) and names it ``name``.

    Raises:
        ValueError: an invalid name, a missing file or one that is not a
            planner file (:class:`~ikap_drake.planning.PlannerFileError`).
    """
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(f"planner name {name!r} is not valid: use letters, digits and "
                         f"'_.+-', starting with a letter or digit")
    path = Path(path).expanduser().resolve()
    if not path.is_file():
        raise ValueError(f"planner file {path} does not exist")
    planner = load_planner(path)  # PlannerFileError (a ValueError) if it is not one
    training = planner.metadata.get("config")
    return PlannerSpec(name, str(path), _sha256(path), planner.kind,
                       dict(training) if isinstance(training, dict) else {},
                       planner.profile.to_dict())


def default_planner_specs() -> list[PlannerSpec]:
    """The shipped iPlanner and iKap checkpoints (package data).

    Raises:
        ValueError: if a shipped file is missing, saying what to do.
    """
    missing = [file for _, file in SHIPPED if not (CHECKPOINT_DIR / file).is_file()]
    if missing:
        raise ValueError(f"the shipped planner files {missing} are missing from "
                         f"{CHECKPOINT_DIR}; train them (python -m ikap_drake.training) or "
                         f"name planner files with --planners NAME=PATH [NAME=PATH ...]")
    return [planner_spec(name, CHECKPOINT_DIR / file) for name, file in SHIPPED]


def parse_planner_specs(items: list[str] | None) -> list[PlannerSpec]:
    """``NAME=PATH`` or ``PATH`` items (the name then is the file's stem);
    None or empty: :func:`default_planner_specs`.

    Raises:
        ValueError: for an invalid or repeated name, or an unreadable file.
    """
    if not items:
        return default_planner_specs()
    specs = []
    for item in items:
        name, separator, path = item.partition("=")
        if not separator:
            name, path = Path(item).stem, item
        if not path:
            raise ValueError(f"--planners item {item!r} has no path: use NAME=PATH or PATH")
        specs.append(planner_spec(name, path))
    names = [spec.name for spec in specs]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ValueError(f"planner names must be unique, got {repeated} more than once "
                         f"(name them with NAME=PATH)")
    return specs
