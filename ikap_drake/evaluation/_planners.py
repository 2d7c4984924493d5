"""Which planners an evaluation compares: the shipped checkpoints or files
named on the command line (``NAME=PATH`` or ``PATH``), and the controls of
the navigation experiments:

- ``straight``: the segment to the (local) goal at the speed limit, no
  network (:class:`~ikap_drake.systems.ScriptedPlanner`);
- ``blind:NAME`` / ``blind:PATH``: a planner fed the depth image of an empty
  world (ground only) instead of the rendered one;
- ``oracle``: a near-shortest forward path of curvature at most 1/R_min on the
  world's map that keeps the robot radius plus 0.15 m from every obstacle
  (plus 0.1 m where no such path exists), at the speed limit
  (:class:`~ikap_drake.systems.KinematicOraclePlanner`);
- ``grid-oracle``: the cheapest collision-free 8-connected grid path on the
  map, smoothed, whatever the turning radius, at the speed limit
  (:class:`~ikap_drake.systems.OraclePlanner`).

Controls run with the same plant, tracker, recovery settings and monitor as
the learned planners; straight and the oracles predict no collision, so their
recovery never triggers. They take the robot profile of the first planner
file listed (the default profile if none).
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import ikap_drake
from ikap_drake.diagrams import ClosedLoopConfig
from ikap_drake.planning import Planner, load_planner
from ikap_drake.profile import DEFAULT_PROFILE, RobotProfile
from ikap_drake.systems import (DepthCameraConfig, DepthRenderer, KinematicOraclePlanner,
                                OraclePlanner, PlannerSystem, ScriptedPlanner)
from ikap_drake.worlds import Esdf, KinematicPlanner, World, make_planning_grid

__all__ = ["CHECKPOINT_DIR", "CONTROLS", "PlannerSpec", "SHIPPED", "SHIPPED_SEEDS", "control_spec",
           "default_planner_specs", "is_grid_oracle", "oracle_path_length", "oracle_planners",
           "parse_planner_specs", "planner_block", "planner_spec", "shipped_planner_specs"]

CONTROLS = ("straight", "blind", "oracle", "grid-oracle")
"""The control planners (module docstring)."""

CHECKPOINT_DIR = Path(ikap_drake.__file__).resolve().parent / "checkpoints"
"""Package data: the planners shipped with the package."""

SHIPPED = ((0, "iPlanner", "iplanner_cpu.pt"), (0, "iKap", "ikap_cpu.pt"),
           (1, "iPlanner", "iplanner_cpu_seed1.pt"), (1, "iKap", "ikap_cpu_seed1.pt"),
           (2, "iPlanner", "iplanner_cpu_seed2.pt"), (2, "iKap", "ikap_cpu_seed2.pt"))
"""(training seed, display name, file in :data:`CHECKPOINT_DIR`) of the shipped
planners, each seed's baseline first as in the paper's tables; the seed is
the training's ``--seed`` (the file's ``metadata["config"]["seed"]``)."""
SHIPPED_SEEDS = tuple(dict.fromkeys(seed for seed, _, _ in SHIPPED))
"""The training seeds shipped, (0, 1, 2); seed 0 is the default."""

_ORACLE_MARGINS = (0.15, 0.1)
"""The ``oracle`` control's :class:`~ikap_drake.worlds.KinematicPlanner`
margins, meters: the first, and the second where the first finds no path
(part of its identity)."""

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
        profile: the robot profile the file records (a dict); a control's
            is the robot it drives.
        control: None for a planner file, else one of :data:`CONTROLS`.
        file_sha256: a blind control's planner file digest (``sha256`` is
            then that of the control as a whole).
    """

    name: str
    path: str | None
    sha256: str
    kind: str | None
    training: dict
    profile: dict
    control: str | None = None
    file_sha256: str | None = None

    @property
    def robot_profile(self) -> RobotProfile:
        return RobotProfile.from_dict(self.profile)

    @property
    def is_learned(self) -> bool:
        """A planner file run as trained (not a control)."""
        return self.control is None

    def load(self) -> Planner:
        """The planner of the file (checks that it did not change since the spec).

        Raises:
            ValueError: for the straight and the two oracle controls, which have none.
        """
        if self.path is None:
            raise ValueError(f"planner {self.name!r} ({self.control}) has no planner file")
        if _sha256(Path(self.path)) != (self.file_sha256 or self.sha256):
            raise ValueError(f"planner file {self.path} changed during the evaluation")
        return load_planner(self.path)

    def identity(self) -> dict:
        """What an episode's cache key holds of the planner."""
        identity = {"name": self.name, "sha256": self.sha256}
        return identity if self.control is None else {**identity, "control": self.control}

    def training_summary(self) -> dict:
        """What results show of the training config: the planner, preset,
        robot (read from a nested ``profile`` where the file has one),
        goal term, epochs, seeds and default-data settings."""
        robot = self.training.get("profile")
        training = {**(robot if isinstance(robot, dict) else {}), **self.training}
        return {key: training[key] for key in
                ("planner", "preset", "model", "turning_radius", "max_speed", "goal_term",
                 "epochs", "seed", "data_seed", "data_frames_per_env", "data_worlds_per_env",
                 "data_free_goal_fov_deg") if key in training}

    def to_dict(self) -> dict:
        summary = self.training_summary()
        return {"name": self.name,
                "path": None if self.path is None else _display_path(self.path),
                "sha256": self.sha256, "kind": self.kind, "control": self.control,
                "training": summary, "profile": dict(self.profile)}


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


def control_spec(control: str, profile: RobotProfile = DEFAULT_PROFILE,
                 source: PlannerSpec | None = None) -> PlannerSpec:
    """A control planner (module docstring) driving ``profile``'s robot;
    ``source`` is the planner file a ``"blind"`` control feeds (its profile
    is then the file's).

    Raises:
        ValueError: for an unknown control, a blind control without a
            planner file, or a profile without a speed limit.
    """
    if control not in CONTROLS:
        raise ValueError(f"control must be one of {list(CONTROLS)}, got {control!r}")
    if control == "blind":
        if source is None or not source.is_learned:
            raise ValueError("the blind control needs a planner file (blind:NAME or blind:PATH)")
        identity = {"control": control, "file_sha256": source.sha256}
        return PlannerSpec(f"blind-{source.name}", source.path, _digest(identity), source.kind,
                           source.training, source.profile, control, source.sha256)
    if profile.max_speed is None:
        raise ValueError(f"the {control} control drives at the profile's max_speed, which is "
                         f"None; give a planner file whose profile has a speed limit")
    identity = {"control": control, "profile": profile.to_dict(),
                **({"margins": list(_ORACLE_MARGINS)} if control == "oracle" else {})}
    return PlannerSpec(control, None, _digest(identity), None, {}, profile.to_dict(), control)


def _digest(data: dict) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def oracle_planners(world: World, esdf: Esdf, profile: RobotProfile
                    ) -> tuple[KinematicPlanner, KinematicPlanner]:
    """The ``oracle`` control's planners on ``world`` for ``profile``'s
    robot: the first margin of :data:`_ORACLE_MARGINS`, then its fallback."""
    first, fallback = (KinematicPlanner.for_world(world, esdf, profile.turning_radius,
                                                  profile.radius, margin=margin)
                       for margin in _ORACLE_MARGINS)
    return first, fallback


def oracle_path_length(planners: tuple[KinematicPlanner, KinematicPlanner], X_WS, p_WG
                       ) -> float | None:
    """The length of the path the ``oracle`` control plans from the pose
    X_WS (3,) to p_WG (2,) with ``planners`` (:func:`oracle_planners`),
    meters; None where neither finds one."""
    for planner in planners:
        path = planner.plan(X_WS, p_WG)
        if path is not None:
            return float(path.length)
    return None


def is_grid_oracle(planner: dict) -> bool:
    """True for a results file's planner entry that followed the grid path:
    ``grid-oracle``, or an ``oracle`` recorded while ``oracle`` was the grid
    oracle (its SHA-256 then the digest of its control and profile alone)."""
    control = planner.get("control")
    return control == "grid-oracle" or (control == "oracle" and planner.get("sha256") == _digest(
        {"control": "oracle", "profile": planner.get("profile")}))


def shipped_planner_specs(seed: int = 0, controls: bool = True) -> list[PlannerSpec]:
    """The shipped iPlanner and iKap of training ``seed`` (package data), then
    (with ``controls``) ``straight``, ``blind-iKap`` (that seed's iKap) and
    ``oracle``.

    Raises:
        ValueError: for a seed not in :data:`SHIPPED_SEEDS`, or if a shipped
            file is missing, saying what to do.
    """
    if seed not in SHIPPED_SEEDS:
        raise ValueError(f"the shipped planners are of training seeds "
                         f"{', '.join(map(str, SHIPPED_SEEDS))}, got {seed!r}")
    files = [(name, CHECKPOINT_DIR / file) for s, name, file in SHIPPED if s == seed]
    missing = [path.name for _, path in files if not path.is_file()]
    if missing:
        raise ValueError(f"the shipped planner files {missing} are missing from "
                         f"{CHECKPOINT_DIR}; train them (python -m ikap_drake.training) or "
                         f"name planner files with --planners NAME=PATH [NAME=PATH ...]")
    if not controls:
        return [planner_spec(name, path) for name, path in files]
    return parse_planner_specs([f"{name}={path}" for name, path in files]
                               + ["straight", "blind:iKap", "oracle"])


def default_planner_specs(controls: bool = True) -> list[PlannerSpec]:
    """The shipped planners of training seed 0 (:func:`shipped_planner_specs`):
    iPlanner and iKap, then (with ``controls``) ``straight``, ``blind-iKap``
    and ``oracle``.

    Raises:
        ValueError: if a shipped file is missing, saying what to do.
    """
    return shipped_planner_specs(0, controls)


def _is_control(item: str) -> bool:
    return item in ("straight", "oracle", "grid-oracle") or item.startswith("blind:")


def parse_planner_specs(items: list[str] | None) -> list[PlannerSpec]:
    """``NAME=PATH`` or ``PATH`` items (the name then is the file's stem) and
    controls (``straight``, ``oracle``, ``grid-oracle``, ``blind:NAME`` for a
    planner listed by name or ``blind:PATH``); None or empty:
    :func:`default_planner_specs`.

    Raises:
        ValueError: for an invalid or repeated name, or an unreadable file.
    """
    if not items:
        return default_planner_specs()
    specs = []
    for item in items:
        if _is_control(item):
            continue
        name, separator, path = item.partition("=")
        if not separator:
            name, path = Path(item).stem, item
        if not path:
            raise ValueError(f"--planners item {item!r} has no path: use NAME=PATH or PATH "
                             "(or a control: straight, oracle, grid-oracle, blind:NAME)")
        specs.append(planner_spec(name, path))
    profile = specs[0].robot_profile if specs else DEFAULT_PROFILE
    by_name = {spec.name: spec for spec in specs}
    for item in items:
        if not _is_control(item):
            continue
        if item.startswith("blind:"):
            source = item[len("blind:"):]
            if not source:
                raise ValueError(f"--planners item {item!r}: use blind:NAME (a planner "
                                 f"listed) or blind:PATH")
            source = by_name.get(source) or planner_spec(Path(source).stem, source)
            specs.append(control_spec("blind", source=source))
        else:
            specs.append(control_spec(item, profile))
    names = [spec.name for spec in specs]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ValueError(f"planner names must be unique, got {repeated} more than once "
                         f"(name them with NAME=PATH)")
    return specs


_EMPTY_DEPTH: dict = {}  # per process: camera config -> the ground-only depth image


def empty_world_depth(camera: DepthCameraConfig) -> np.ndarray:
    """The (H, W) float32 depth image of an empty world (ground only),
    meters; the same (to float rounding) from every pose on the flat ground."""
    if camera not in _EMPTY_DEPTH:
        _EMPTY_DEPTH[camera] = DepthRenderer(None, camera).render([0.0, 0.0, 0.0])
    return _EMPTY_DEPTH[camera]


def planner_block(spec: PlannerSpec, planner: Planner | None, world: World, esdf: Esdf,
                  loop: ClosedLoopConfig):
    """What :func:`~ikap_drake.diagrams.build_closed_loop` takes for ``spec``:
    the loaded ``planner`` itself for a planner file, a planner LeafSystem
    for a control (``planner``: the blind control's loaded file, else None)."""
    if spec.control is None:
        return planner
    if spec.control == "blind":
        return PlannerSystem(planner, period=loop.planner_period,
                             reference_dt=loop.reference_dt, recovery=loop.recovery,
                             depth_override=empty_world_depth(loop.camera))
    profile = spec.robot_profile
    options = dict(speed=profile.max_speed, num_poses=profile.num_poses,
                   period=loop.planner_period, reference_dt=loop.reference_dt or profile.dt)
    if spec.control == "straight":
        return ScriptedPlanner(**options)
    if spec.control == "oracle":
        first, fallback = oracle_planners(world, esdf, profile)
        return KinematicOraclePlanner(first, fallback=fallback, **options)
    grid = make_planning_grid(world, esdf, robot_radius=profile.radius)
    return OraclePlanner(grid, **options)
