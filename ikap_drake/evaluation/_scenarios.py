"""What the experiments run on: evaluation worlds, their pairs and the
hand-made scenes of the qualitative figures.

World ``k`` of env ``e`` has the seed ``world_seed(seed, e, k, split)``
(``ikap_drake.data``); ``split="eval"`` gives seeds disjoint from every
training world's (``split="train"``), ``split="dev"`` a third set for
developing a protocol without looking at the evaluation worlds, and
``split="test"`` a fourth, locked set (:mod:`~ikap_drake.evaluation._freeze`).
Every random
draw of a world comes from its own generator seeded with (world seed,
purpose), so a world's pairs do not depend on the other worlds, on the
worker count or on the order of the runs, and fewer pairs are a prefix of
more. A scene env (a config's ``scenes``) has the same worlds, seeds and
draws, but each of its worlds is the scene itself: its ``worlds_per_env``
worlds are independent draws in the one scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import csgraph

from ikap_drake.data import ExplorationConfig, plan_frames, world_seed
from ikap_drake.evaluation._config import (NavigationConfig, QualitativeConfig,
                                           TrackingPairsConfig, scene_names)
from ikap_drake.evaluation._planners import oracle_path_length, oracle_planners
from ikap_drake.poses import transform_points
from ikap_drake.profile import RobotProfile
from ikap_drake.worlds import (Box, Cylinder, StartGoal, World, compute_esdf, geodesic_grid,
                               geodesic_length, make_planning_grid, make_world,
                               sample_start_goal)

__all__ = ["NavigationPair", "SPLITS", "Scene", "TrackingPair", "WorldSpec", "navigation_pairs",
           "qualitative_scenes", "recorded_pairs", "tracking_pairs", "with_shortest_paths"]

SPLITS = ("eval", "dev", "test")
_TRACKING, _NAVIGATION, _NAVIGATION_V2 = 1, 2, 3  # purposes of the per-world generators
_START_MARGIN = 0.2  # v2: a start is at least this much farther than the robot radius, m


@dataclass(frozen=True)
class WorldSpec:
    """A world as a worker rebuilds it: a procedural family and seed, or a
    hand-made world's or scene's canonical JSON (then in the episode keys).

    Args:
        family: generator family (or a hand-made world's or scene's name).
        seed: generator seed (a scene's: the seed of its draws).
        size: side of the procedural world, meters.
        world_json: a hand-made world or scene (``World.to_json()``), else None.
    """

    family: str
    seed: int
    size: float = 30.0
    world_json: str | None = None

    @classmethod
    def of(cls, world: World) -> "WorldSpec":
        return cls(world.family, world.seed, 0.0, world.to_json())

    def build(self) -> World:
        if self.world_json is not None:
            return World.from_json(self.world_json)
        return make_world(self.family, self.seed, size=self.size)

    def to_dict(self) -> dict:
        if self.world_json is not None:
            return {"family": self.family, "seed": self.seed, "world_json": self.world_json}
        return {"family": self.family, "seed": self.seed, "size": self.size}


@dataclass(frozen=True)
class _Pair:
    """Where a pair is: ``id`` (``<env>-<world index>-<rank>``), ``env``,
    ``world_index`` (its evaluation world) and ``world`` (the spec)."""

    id: str
    env: str
    world_index: int
    world: WorldSpec

    def _where(self) -> dict:
        return {"id": self.id, "env": self.env, "world_index": self.world_index,
                "world_seed": self.world.seed}


@dataclass(frozen=True)
class TrackingPair(_Pair):
    """A pose, a goal ahead and the world they are in (open-loop tracking).

    Args:
        id, env, world_index, world: where (:class:`_Pair`).
        X_WB: (x, y, yaw) where the depth is rendered and the plan made.
        p_WG: goal in W; goal_B: the same in the robot frame, meters.
        goal_kind: 0 on the explored trajectory, 1 in free space.
    """

    X_WB: tuple[float, float, float]
    p_WG: tuple[float, float]
    goal_B: tuple[float, float]
    goal_kind: int

    def to_dict(self) -> dict:
        return {**self._where(), "X_WB": list(self.X_WB), "p_WG": list(self.p_WG),
                "goal_B": list(self.goal_B), "goal_kind": self.goal_kind}


@dataclass(frozen=True)
class NavigationPair(_Pair):
    """A start pose and a goal for a closed-loop episode.

    Args:
        id, env, world_index, world: where (:class:`_Pair`).
        X_WS: start (x, y, yaw), heading along the grid path's first meter.
        p_WG: goal, meters.
        path_length: length of the collision-free grid path between them
            (it draws the pairs and sets the time limits), m.
        start_clearance: v2: the ESDF at the start, meters (None: v1).
        distance_bin: v2: the [low, high) straight-line distance bin, m.
        geodesic_length: the shortest path's length in the free space of
            the robot (:func:`with_shortest_paths`; None: not computed), m.
        kinematic_length: the length of the ``oracle`` control's path, the
            shortest forward path of curvature at most 1/R_min it plans
            (:func:`with_shortest_paths`; None: not computed or none found), m.
    """

    X_WS: tuple[float, float, float]
    p_WG: tuple[float, float]
    path_length: float
    start_clearance: float | None = None
    distance_bin: tuple[float, float] | None = None
    geodesic_length: float | None = None
    kinematic_length: float | None = None

    @property
    def distance(self) -> float:
        return math.dist(self.X_WS[:2], self.p_WG)

    @property
    def detour(self) -> float:
        """Grid path length / straight-line distance (>= 1)."""
        return self.path_length / self.distance

    def to_dict(self) -> dict:
        data = {**self._where(), "X_WS": list(self.X_WS), "p_WG": list(self.p_WG),
                "distance": self.distance, "path_length": self.path_length}
        if self.start_clearance is not None:
            data.update(start_clearance=self.start_clearance,
                        distance_bin=list(self.distance_bin))
        if self.geodesic_length is not None:
            data["geodesic_length"] = self.geodesic_length
        if self.kinematic_length is not None:
            data["kinematic_length"] = self.kinematic_length
        return data


def with_shortest_paths(pairs: list[NavigationPair], profile: RobotProfile
                        ) -> list[NavigationPair]:
    """The pairs with their ``geodesic_length`` (the any-angle shortest path
    between start and goal where the ESDF is at least the robot radius:
    :func:`ikap_drake.worlds.geodesic_length`) and ``kinematic_length`` (the
    ``oracle`` control's path from the start pose for ``profile``'s robot:
    :func:`~ikap_drake.evaluation._planners.oracle_path_length`), each world
    built once."""
    worlds = {}
    chosen = []
    for pair in pairs:
        if pair.world not in worlds:
            world = pair.world.build()
            worlds[pair.world] = (geodesic_grid(world, robot_radius=profile.radius),
                                  oracle_planners(world, compute_esdf(world), profile))
        grid, planners = worlds[pair.world]
        chosen.append(replace(pair, geodesic_length=geodesic_length(grid, pair.X_WS[:2],
                                                                    pair.p_WG),
                              kinematic_length=oracle_path_length(planners, pair.X_WS,
                                                                  pair.p_WG)))
    return chosen


def recorded_pairs(config: NavigationConfig, seed: int, split: str, rows: list[dict]
                   ) -> list[NavigationPair]:
    """The navigation pairs of a result's ``pairs`` rows (``to_dict``), in
    their worlds (``config``'s, of ``seed`` and ``split``).

    Raises:
        ValueError: if a row's world seed is not that of its world.
    """
    pairs = []
    for row in rows:
        spec = _world_spec(config, row["env"], row["world_index"], seed, split)
        if spec.seed != row["world_seed"]:
            raise ValueError(f"pair {row['id']}: world seed {row['world_seed']} is not world "
                             f"{row['world_index']} of {row['env']}'s ({spec.seed})")
        pairs.append(NavigationPair(
            row["id"], row["env"], row["world_index"], spec, tuple(row["X_WS"]),
            tuple(row["p_WG"]), row["path_length"], row.get("start_clearance"),
            tuple(row["distance_bin"]) if "distance_bin" in row else None,
            row.get("geodesic_length"), row.get("kinematic_length")))
    return pairs


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {list(SPLITS)} (training worlds are never "
                         f"evaluated), got {split!r}")


def _world_spec(config: TrackingPairsConfig | NavigationConfig, env: str, index: int,
                seed: int, split: str) -> WorldSpec:
    """World ``index`` of ``env``: the seeded procedural world of the family,
    or the scene of that name with the same seed (for its draws)."""
    scenes = dict(zip(scene_names(config.scenes), config.scenes))
    spec = WorldSpec(env, world_seed(seed, env, index, split=split), config.world_size)
    return spec if env not in scenes else WorldSpec(env, spec.seed, 0.0, scenes[env])


def _deal(count: int, worlds: int) -> list[int]:
    """Pairs per world when ``count`` pairs are dealt round-robin."""
    return [len(range(w, count, worlds)) for w in range(worlds)]


def _order(pairs_by_world: list[list], count: int) -> list:
    """Pair j of an env is the (j // W)-th pair of world j % W."""
    worlds = len(pairs_by_world)
    return [pairs_by_world[j % worlds][j // worlds] for j in range(count)]


def tracking_pairs(config: TrackingPairsConfig, seed: int, split: str = "eval"
                   ) -> list[TrackingPair]:
    """The open-loop pairs of every env (env-major, then round-robin over worlds)."""
    _check_split(split)
    exploration = ExplorationConfig(goal_distance=config.goal_distance,
                                    free_goal_fov_deg=config.goal_fov_deg)
    pairs = []
    for env in config.envs:
        by_world = []
        for index, count in enumerate(_deal(config.pairs_per_env, config.worlds_per_env)):
            spec = _world_spec(config, env, index, seed, split)
            world = spec.build()
            rng = np.random.default_rng([spec.seed, _TRACKING])
            frames = plan_frames(world, compute_esdf(world), config.frames_per_world, rng,
                                 exploration)
            order = rng.permutation(config.frames_per_world)
            columns = rng.integers(frames.goals_B.shape[1], size=config.frames_per_world)
            chosen = []
            for rank, frame in enumerate(order[:count]):
                X_WB = frames.X_WB[frame]
                goal_B = frames.goals_B[frame, columns[frame]].astype(np.float64)
                p_WG = transform_points(X_WB, goal_B[None])[0]
                chosen.append(TrackingPair(
                    f"{env}-{index}-{rank}", env, index, spec, tuple(map(float, X_WB)),
                    tuple(map(float, p_WG)), tuple(map(float, goal_B)),
                    int(frames.goal_kind[frame, columns[frame]])))
            by_world.append(chosen)
        pairs += _order(by_world, config.pairs_per_env)
    return pairs


def navigation_pairs(config: NavigationConfig, seed: int, split: str = "eval"
                     ) -> list[NavigationPair]:
    """The start/goal pairs of every env (env-major, then round-robin over
    worlds) under ``config.protocol``."""
    _check_split(split)
    config.check_scenes()
    if config.protocol == "v2":
        return _navigation_pairs_v2(config, seed, split)
    low, high = config.distance

    def draw(env, index, spec, world, count):
        rng = np.random.default_rng([spec.seed, _NAVIGATION])
        drawn = sample_start_goal(world, rng, num_pairs=count, min_distance=low,
                                  max_distance=high)
        return [NavigationPair(f"{env}-{index}-{rank}", env, index, spec,
                               tuple(map(float, pair.X_WS)), tuple(map(float, pair.p_WG)),
                               float(pair.length))
                for rank, pair in enumerate(drawn)]

    return _pairs_by_world(config, seed, split, draw)


def _pairs_by_world(config: NavigationConfig, seed: int, split: str, draw
                    ) -> list[NavigationPair]:
    """Each env's pairs dealt over its worlds, ``draw(env, index, spec,
    world, count)`` giving world ``index``'s, then ordered env-major and
    round-robin over the worlds."""
    pairs = []
    for env, total in config.pairs_per_env:
        by_world = []
        for index, count in enumerate(_deal(total, config.worlds_per_env)):
            spec = _world_spec(config, env, index, seed, split)
            by_world.append(draw(env, index, spec, spec.build(), count) if count else [])
        pairs += _order(by_world, total)
    return pairs


def _pair_bin(index: int, bins: int) -> int:
    """v2: the distance bin of an env's pair ``index``: every ``bins``
    consecutive pairs cover each bin once (any prefix is stratified), and the
    order rotates by one per round, so each world's pairs (``index % W``)
    visit many bins."""
    return (index + index // bins) % bins


def _draw_v2(world, esdf, grid, rng, bin_range, max_detour, max_tries: int = 400,
             goals_per_start: int = 40) -> StartGoal:
    """One v2 pair: a free start drawn uniformly, a goal drawn uniformly
    among the reachable cells in ``bin_range`` whose cheapest grid path is at
    most ``max_detour`` times the straight line."""
    cells = np.argwhere(grid.free)
    w = grid.free.shape[1]
    low, high = bin_range
    for _ in range(max_tries):
        start = cells[rng.integers(len(cells))]
        cost, parent = csgraph.dijkstra(grid.graph, indices=start[0] * w + start[1],
                                        return_predecessors=True)
        straight = np.hypot(*(cells - start).T) * grid.resolution
        choices = cells[np.isfinite(cost[cells[:, 0] * w + cells[:, 1]])
                        & (straight >= low) & (straight < high)]
        for goal in choices[rng.permutation(len(choices))[:goals_per_start]]:
            path = [goal[0] * w + goal[1]]
            while parent[path[-1]] >= 0:
                path.append(parent[path[-1]])
            pair = StartGoal.along(grid.to_point(np.array([divmod(i, w)
                                                           for i in reversed(path)])))
            if max_detour is None or pair.length <= max_detour * math.dist(pair.X_WS[:2],
                                                                           pair.p_WG):
                return pair
    raise ValueError(f"no start/goal pair {low:g}-{high:g} m apart with a detour <= "
                     f"{max_detour} found in world {world.family}/{world.seed} after "
                     f"{max_tries} starts; give shorter distances (--distance MIN,MAX) or a "
                     f"larger detour cap (--max-detour)")


def _navigation_pairs_v2(config: NavigationConfig, seed: int, split: str
                         ) -> list[NavigationPair]:
    """Protocol v2 (:class:`NavigationConfig`): pair j of an env lies in world
    ``j % W`` and distance bin ``(j + j // B) % B``; each world's pairs are
    drawn in order from the world's own generator."""
    bins = config.distance_bins

    def draw(env, index, spec, world, count):
        esdf = compute_esdf(world)
        grid = make_planning_grid(world, esdf, margin=_START_MARGIN)
        rng = np.random.default_rng([spec.seed, _NAVIGATION_V2])
        chosen = []
        for rank in range(count):
            bin_range = bins[_pair_bin(rank * config.worlds_per_env + index, len(bins))]
            pair = _draw_v2(world, esdf, grid, rng, bin_range, config.max_detour)
            chosen.append(NavigationPair(
                f"{env}-{index}-{rank}", env, index, spec, tuple(map(float, pair.X_WS)),
                tuple(map(float, pair.p_WG)), float(pair.length),
                float(esdf.distance(pair.X_WS[None, :2])[0]), bin_range))
        return chosen

    return _pairs_by_world(config, seed, split, draw)


@dataclass(frozen=True)
class Scene:
    """A qualitative case: a world, a start pose and goals visited in order.

    Args:
        name: file stem; title: figure title.
        world: the hand-made world.
        X_WB_start: (x, y, yaw) start.
        goals: ((x, y), ...) visited in order, meters.
    """

    name: str
    title: str
    world: World
    X_WB_start: tuple[float, float, float]
    goals: tuple[tuple[float, float], ...]

    def to_dict(self) -> dict:
        return {"name": self.name, "title": self.title, "world": self.world.to_dict(),
                "X_WB_start": list(self.X_WB_start), "goals": [list(g) for g in self.goals]}


def _open_field(half_size: float) -> World:
    return World("open_field", 0, (-half_size, -half_size, half_size, half_size))


def _obstacle_course() -> World:
    """A 24 m course along +x between two walls 10 m apart: staggered trees,
    a car-sized box and low walls that force weaving (every gap >= 1.6 m)."""
    trees = [(4.0, 0.4), (7.0, -1.8), (7.5, 2.2), (10.5, 0.0), (14.0, -2.2), (14.0, 1.6),
             (17.5, -0.4), (21.0, 2.0), (21.0, -2.4)]
    obstacles = [Cylinder(p, 0.4, 6.0, "tree") for p in trees]
    obstacles += [Box((12.5, 3.6), 0.0, (3.0, 0.3, 0.8), "wall"),
                  Box((19.0, -3.7), 0.0, (3.0, 0.3, 0.8), "wall"),
                  Box((16.0, 3.9), 0.3, (4.2, 1.8, 1.5), "car")]
    obstacles += [Box((12.0, y), 0.0, (30.0, 0.2, 2.0), "wall") for y in (-5.0, 5.0)]
    return World("obstacle_course", 0, (-2.0, -4.9, 26.0, 4.9), tuple(obstacles))


def qualitative_scenes(config: QualitativeConfig) -> list[Scene]:
    """The star, U-turn and obstacle-course scenes (see :class:`QualitativeConfig`)."""
    n, radius = config.star_points, config.star_radius
    vertices = [(radius * math.cos(math.pi / 2 + 2 * math.pi * k / n),
                 radius * math.sin(math.pi / 2 + 2 * math.pi * k / n)) for k in range(n)]
    order = [(2 * k) % n for k in range(1, n + 1)]  # every second vertex, back to 0
    first = vertices[order[0]]
    start = (*vertices[0], math.atan2(first[1] - vertices[0][1], first[0] - vertices[0][0]))
    turn = 180.0 - 180.0 / n
    return [
        Scene("star", f"star: {n} goals in star order ({turn:.0f} deg turns)",
              _open_field(radius + 6.0), start, tuple(vertices[k] for k in order)),
        Scene("uturn", f"U-turn: goal {config.uturn_distance:g} m behind",
              _open_field(config.uturn_distance + 8.0), (0.0, 0.0, 0.0),
              ((-config.uturn_distance, 0.0),)),
        Scene("obstacles", "obstacle course", _obstacle_course(), (0.0, 0.0, 0.0),
              ((24.0, 0.0),)),
    ]
