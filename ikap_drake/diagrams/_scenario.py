"""Scenario files: one YAML document that fixes one closed-loop episode.

As Drake's ``yaml_load_typed`` scenarios do for ``hardware_sim``, a
:class:`Scenario` (a :class:`~ikap_drake.configs.Config`: ``load``,
``save``, ``from_dict``, ``to_dict``) names all an episode needs:

- ``world`` (:class:`ScenarioWorld`): a procedural family, seed and size, or
  a world file;
- ``planner``: a shipped planner (``ikap``, ``iplanner``: the training-seed-0
  files), a planner file, or None for the straight-line ScriptedPlanner;
- ``closed_loop`` (:class:`~ikap_drake.diagrams.ClosedLoopConfig`): the
  controller (``pid``, ``mpc`` or ``package.module:name``), plant, rates,
  camera, monitor;
- ``episode`` (:class:`ScenarioEpisode`): the start pose and the goal, or a
  drawn pair, and the time limit;
- ``python_path``: folders searched first for a controller's module.

Relative paths (``world.file``, ``planner``, ``python_path``) are taken from
the scenario file's folder (the working directory for a scenario made in
code). :func:`run_scenario` runs a scenario and :meth:`ScenarioRun.write`
writes its PNG, JSON result and Meshcat replay; ``python -m
ikap_drake.diagrams run SCENARIO.yaml`` does both.
"""

from __future__ import annotations

import json
import math
import numbers
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydrake.geometry import Meshcat

from ikap_drake._files import write_atomic
from ikap_drake._validation import check_choice, check_count, check_positive, fail
from ikap_drake.configs import Config
from ikap_drake.diagrams._closed_loop import ClosedLoop, build_closed_loop
from ikap_drake.diagrams._config import CONTROLLERS, ClosedLoopConfig, controller_factory
from ikap_drake.diagrams._episode import EpisodeResult, run_episode
from ikap_drake.diagrams._output import plot_episode, save_meshcat_replay
from ikap_drake.worlds import (DEFAULT_WORLD_SIZE, WORLD_FAMILIES, World,
                               compute_esdf, make_planning_grid, make_world, read_world,
                               sample_start_goal)

if TYPE_CHECKING:
    from ikap_drake.evaluation import PlannerSpec

__all__ = ["SCENARIO_FILES", "Scenario", "ScenarioEpisode", "ScenarioRun", "ScenarioWorld",
           "run_scenario"]

SCENARIO_FILES = ("episode.png", "episode.json", "episode.html")
"""What :meth:`ScenarioRun.write` writes: the top-down PNG, the JSON result
and the Meshcat replay."""


def _path(folder, text: str) -> Path:
    """``text`` as a path, a relative one taken from ``folder`` (None: the
    working directory)."""
    return Path(folder or ".") / Path(text).expanduser()


def _numbers(value, count: int) -> bool:
    return (isinstance(value, tuple) and len(value) == count
            and all(isinstance(v, numbers.Real) and not isinstance(v, bool)
                    and math.isfinite(v) for v in value))


@dataclass(frozen=True)
class ScenarioWorld(Config):
    """The world: a procedural one (``family``, ``seed``, ``size``) or a file.

    Args:
        family: one of :data:`~ikap_drake.worlds.WORLD_FAMILIES` (forest,
            garage, indoor, campus); None with ``file``.
        seed: the family's seed, >= 0.
        size: side of the family's square drivable region, meters (8-200).
        file: a world file (``save_world`` JSON) or a scene file (SDFormat,
            URDF or model directives, :func:`~ikap_drake.worlds.load_scene`);
            None with ``family``.
    """

    family: str | None = None
    seed: int = 0
    size: float = DEFAULT_WORLD_SIZE
    file: str | None = None

    def __post_init__(self):
        owner = "ScenarioWorld"
        if (self.family is None) == (self.file is None):
            fail(owner, f"give family ({', '.join(WORLD_FAMILIES)}) for a procedural world or "
                        f"file for a world file, one of them; got family={self.family!r}, "
                        f"file={self.file!r}")
        if self.family is not None:
            check_choice(owner, "family", self.family, tuple(WORLD_FAMILIES))
        check_count(owner, minimum=0, seed=self.seed)
        check_positive(owner, size=self.size)  # make_world checks its range
        if self.file is not None and not (isinstance(self.file, str) and self.file.strip()):
            fail(owner, f"file must be a path, got {self.file!r}")

    def make(self, folder=None) -> World:
        """The world; a relative ``file`` is taken from ``folder``."""
        if self.file is None:
            return make_world(self.family, self.seed, size=self.size)
        return read_world(_path(folder, self.file))


@dataclass(frozen=True)
class ScenarioEpisode(Config):
    """Where the episode starts, where it goes and for how long.

    Args:
        start: the start pose X_WB (x, y, yaw), meters and radians; None
            with ``sample``.
        goal: the goal p_WG (x, y), meters; None with ``sample``.
        sample: draw the start and the goal with
            :func:`~ikap_drake.worlds.sample_start_goal` (a collision-free grid
            path joins them) instead.
        seed: the draw's seed (``numpy.random.default_rng``), >= 0.
        min_distance: the drawn pair's straight-line distance, at least, meters.
        max_time: the time limit, simulated seconds.
    """

    start: tuple[float, float, float] | None = None
    goal: tuple[float, float] | None = None
    sample: bool = True
    seed: int = 0
    min_distance: float = 10.0
    max_time: float = 60.0

    def __post_init__(self):
        owner = "ScenarioEpisode"
        if not isinstance(self.sample, bool):
            fail(owner, f"sample must be true or false, got {self.sample!r}")
        if self.sample and (self.start is not None or self.goal is not None):
            fail(owner, "sample: true draws the start and the goal; leave start and goal "
                        "null, or set sample: false")
        if not self.sample and not (_numbers(self.start, 3) and _numbers(self.goal, 2)):
            fail(owner, f"give start as [x, y, yaw] and goal as [x, y] (finite numbers), or "
                        f"sample: true; got start={self.start!r}, goal={self.goal!r}")
        check_count(owner, minimum=0, seed=self.seed)
        check_positive(owner, min_distance=self.min_distance, max_time=self.max_time)

    def start_and_goal(self, world: World, esdf=None) -> tuple[np.ndarray, np.ndarray]:
        """(X_WB_start (3,), p_WG (2,)): the given ones or the drawn pair."""
        if not self.sample:
            return np.array(self.start, dtype=np.float64), np.array(self.goal, dtype=np.float64)
        pair = sample_start_goal(world, np.random.default_rng(self.seed),
                                 grid=make_planning_grid(world, esdf),
                                 min_distance=self.min_distance)[0]
        return pair.X_WS, pair.p_WG


@dataclass(frozen=True)
class Scenario(Config):
    """One closed-loop episode (module docstring).

    Args:
        world: the world.
        planner: ``"ikap"`` or ``"iplanner"`` (the shipped planners of
            training seed 0, any case), a planner file, or None for the
            straight-line :class:`~ikap_drake.systems.ScriptedPlanner`.
        closed_loop: the controller, plant, rates, camera and monitor.
        episode: start, goal and time limit.
        python_path: folders put first on ``sys.path`` while the loop is
            built, for a controller's ``package.module:name``.
    """

    world: ScenarioWorld = field(default_factory=lambda: ScenarioWorld(family="forest"))
    planner: str | None = "ikap"
    closed_loop: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)
    episode: ScenarioEpisode = field(default_factory=ScenarioEpisode)
    python_path: tuple[str, ...] = ()

    def __post_init__(self):
        owner = "Scenario"
        if self.planner is not None and not (isinstance(self.planner, str)
                                             and self.planner.strip()):
            fail(owner, f"planner must be ikap, iplanner, a planner file or null, "
                        f"got {self.planner!r}")
        if not all(isinstance(folder, str) and folder.strip() for folder in self.python_path):
            fail(owner, f"python_path must be a list of folders, got {self.python_path!r}")


def _named(name: str, function, *args):
    """``function(*args)``, its ValueError prefixed with the field ``name``."""
    try:
        return function(*args)
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None


def _planner_spec(planner: str | None, folder):
    """The :class:`~ikap_drake.evaluation.PlannerSpec` of ``planner`` (None: none)."""
    if planner is None:
        return None
    from ikap_drake.evaluation._planners import (  # the evaluation imports this package
        CHECKPOINT_DIR, SHIPPED, planner_spec)

    shipped = {name.lower(): (name, CHECKPOINT_DIR / file) for seed, name, file in SHIPPED
               if seed == 0}
    if planner.lower() in shipped:
        return planner_spec(*shipped[planner.lower()])
    path = _path(folder, planner)
    if not path.is_file():
        raise ValueError(f"{planner!r} is neither a shipped planner "
                         f"({', '.join(sorted(shipped))}) nor a planner file "
                         f"({path.resolve()} does not exist)")
    return planner_spec(path.stem, path)


@contextmanager
def _on_sys_path(folders):
    """``folders`` first on ``sys.path`` inside the block."""
    saved = list(sys.path)
    sys.path[:0] = [str(folder) for folder in folders]
    try:
        yield
    finally:
        sys.path[:] = saved


@dataclass(frozen=True)
class ScenarioRun:
    """A scenario's episode.

    Args:
        scenario: what ran.
        world: its world.
        planner: the planner file's :class:`~ikap_drake.evaluation.PlannerSpec`
            (name, path, SHA-256, profile), None for the scripted planner.
        loop: the closed loop (with Meshcat where it recorded a replay).
        result: the episode.
    """

    scenario: Scenario
    world: World
    planner: PlannerSpec | None
    loop: ClosedLoop
    result: EpisodeResult

    def to_dict(self) -> dict:
        """The JSON result: the scenario, the planner file and the episode's summary."""
        return {"scenario": self.scenario.to_dict(),
                "planner": None if self.planner is None else self.planner.to_dict(),
                "summary": self.result.summary()}

    def write(self, out) -> list[Path]:
        """Writes :data:`SCENARIO_FILES` into the folder ``out`` (the replay
        only with Meshcat), each atomically; returns the paths written."""
        out = Path(out)
        written = [plot_episode(self.result, self.world, out / SCENARIO_FILES[0]),
                   write_atomic(out / SCENARIO_FILES[1],
                                (json.dumps(self.to_dict(), indent=1) + "\n").encode())]
        if self.loop.meshcat is not None:
            written.append(save_meshcat_replay(self.loop, self.result, out / SCENARIO_FILES[2]))
        return written


def run_scenario(scenario: Scenario, *, folder=None, replay: bool = True) -> ScenarioRun:
    """Builds and runs ``scenario``'s episode.

    Args:
        scenario: the scenario.
        folder: where its relative paths start (the scenario file's folder;
            None: the working directory).
        replay: record the episode in a Meshcat (on localhost) for the HTML
            replay.

    Raises:
        ValueError: naming the field, for a world file or planner that
            cannot be read, a controller that cannot be imported, or a start
            and goal that cannot be drawn.
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"run_scenario: scenario must be a Scenario, got "
                         f"{type(scenario).__name__}")
    world = _named("world.file" if scenario.world.file else "world", scenario.world.make,
                   folder)
    spec = _named("planner", _planner_spec, scenario.planner, folder)
    config = scenario.closed_loop
    esdf = compute_esdf(world)
    X_WB_start, p_WG = _named("episode", scenario.episode.start_and_goal, world, esdf)
    meshcat = Meshcat() if replay else None
    with _on_sys_path(_path(folder, entry) for entry in scenario.python_path):
        if config.controller not in CONTROLLERS:
            _named("closed_loop.controller", controller_factory, config.controller)
        loop = build_closed_loop(world=world, planner=None if spec is None else spec.load(),
                                 config=config, esdf=esdf, meshcat=meshcat)
    result = run_episode(loop, X_WB_start=X_WB_start, p_WG=p_WG,
                         max_time=scenario.episode.max_time, record=replay)
    return ScenarioRun(scenario, world, spec, loop, result)
