"""The navigation controls (straight, blind, oracle, grid-oracle) and protocol v2: each
control on a hand-made world, v2 pairs honour their protocol, SPL on known
cases, and v1 pairs are those of the committed evaluation."""

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from ikap_drake.diagrams import ClosedLoopConfig, build_closed_loop, run_episode
from ikap_drake.evaluation import NavigationConfig, default_configs, navigation_pairs
from ikap_drake.evaluation._experiments import (navigation_summary, reference_length,
                                                reference_time, sct, spl)
from ikap_drake.evaluation._planners import (CONTROLS, _digest, control_spec, empty_world_depth,
                                             is_grid_oracle, parse_planner_specs, planner_block,
                                             planner_spec)
from ikap_drake.evaluation._scenarios import (NavigationPair, WorldSpec, _pair_bin,
                                              with_shortest_paths)
from ikap_drake.evaluation._tasks import NavigateRecord
from ikap_drake.planning import PlannerNetwork, preset, save_planner
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems import (DepthCameraConfig, DepthRenderer, KinematicOraclePlanner,
                                OraclePlanner, Outcome, PlannerSystem)
from ikap_drake.worlds import Box, World, astar, compute_esdf, dubins_to_point, make_planning_grid

ROOT = Path(__file__).resolve().parents[1]
# A wall across the straight line from (0, 0) to (6, 0), open above y = 3.
WALL = World("wall", 0, (-4.0, -6.0, 10.0, 8.0),
             (Box((3.0, -1.5), 0.0, (0.4, 9.0, 1.5), "wall"),))
EMPTY = World("empty", 0, (-15.0, -15.0, 15.0, 15.0))
LOOP = ClosedLoopConfig(controller="mpc")


@pytest.fixture(scope="module")
def planner_file(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("planners") / "untrained.pt"
    save_planner(path, PlannerNetwork(preset("cpu")), "ikap")
    return path


def _block(spec, world, loop=LOOP):
    esdf = compute_esdf(world)
    planner = spec.load() if spec.path is not None else None
    return build_closed_loop(world=world, planner=planner_block(spec, planner, world, esdf, loop),
                             config=loop, esdf=esdf)


@pytest.mark.parametrize("control", ["oracle", "grid-oracle"])
def test_the_oracles_reach_a_goal_behind_a_wall_that_the_straight_line_hits(control):
    loop = _block(control_spec(control), WALL)
    assert isinstance(loop.planner, KinematicOraclePlanner if control == "oracle"
                      else OraclePlanner)
    oracle = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[6.0, 0.0], max_time=30.0)
    assert oracle.outcome is Outcome.REACHED_GOAL, oracle.reason
    assert oracle.path[:, 1].max() > 3.0  # around the wall's open end
    assert DEFAULT_PROFILE.max_speed * 0.8 < oracle.peak_speed() <= DEFAULT_PROFILE.max_speed
    straight = run_episode(_block(control_spec("straight"), WALL), X_WB_start=[0.0, 0.0, 0.0],
                           p_WG=[6.0, 0.0], max_time=30.0)
    assert straight.outcome is Outcome.COLLISION


def test_the_oracle_path_is_the_grid_path_clear_of_obstacles():
    esdf = compute_esdf(WALL)
    grid = make_planning_grid(WALL, esdf)
    oracle = OraclePlanner(grid, speed=1.5, smoothing=0.0)
    path = oracle.path([0.0, 0.0], [6.0, 0.0])
    cells = astar(grid, grid.to_cell([0.0, 0.0]), grid.to_cell([6.0, 0.0]))
    # Raw (unsmoothed): the same cost as A*'s optimal path, both ends exact.
    assert np.allclose(path[0], [0.0, 0.0]) and np.allclose(path[-1], [6.0, 0.0])
    assert grid.path_cost(np.array([grid.to_cell(p) for p in path])) == \
        pytest.approx(grid.path_cost(cells), rel=1e-9)
    smooth = OraclePlanner(grid, speed=1.5).path([0.0, 0.0], [6.0, 0.0])
    assert esdf.distance(smooth).min() > DEFAULT_PROFILE.radius
    inside = OraclePlanner(grid).path([0.0, 0.0], [3.0, -1.5])  # a goal inside the wall
    assert esdf.distance(inside[-1:])[0] >= DEFAULT_PROFILE.radius


def test_straight_drives_the_segment_to_the_goal():
    result = run_episode(_block(control_spec("straight"), EMPTY), X_WB_start=[0.0, 0.0, 0.3],
                         p_WG=[8.0, 8.0 * math.tan(0.3)], max_time=20.0)
    assert result.outcome is Outcome.REACHED_GOAL
    direction = np.array([math.cos(0.3), math.sin(0.3)])
    offsets = result.path[:, :2] @ np.array([-direction[1], direction[0]])
    assert np.abs(offsets).max() < 0.05


def test_blind_feeds_the_empty_world_image_whatever_is_rendered(planner_file):
    source = planner_spec("net", planner_file)
    blind = control_spec("blind", source=source)
    assert blind.name == "blind-net" and blind.sha256 != source.sha256
    camera = DepthCameraConfig()
    empty = empty_world_depth(camera)
    assert np.allclose(empty, DepthRenderer(None, camera).render([3.0, -2.0, 1.0]), rtol=1e-5)
    assert np.isinf(empty[0]).all() and np.isfinite(empty[-1]).all()  # sky above, ground below
    planner = source.load()
    X_WB, p_WG = [0.0, 0.0, 0.0], [6.0, 0.0]
    plans = []
    for world in (EMPTY, WALL):
        loop = _block(blind, world, ClosedLoopConfig(controller="mpc", planner_period=None))
        assert isinstance(loop.planner, PlannerSystem)
        plans.append(run_episode(loop, X_WB_start=X_WB, p_WG=p_WG, max_time=0.05).plans[0])
        seeing = build_closed_loop(world=world, planner=planner,
                                   config=ClosedLoopConfig(controller="mpc", planner_period=None))
        plans.append(run_episode(seeing, X_WB_start=X_WB, p_WG=p_WG, max_time=0.05).plans[0])
    blind_empty, seeing_empty, blind_wall, seeing_wall = plans
    assert np.array_equal(blind_empty.X_WP, blind_wall.X_WP)  # the wall is never seen
    assert np.allclose(blind_empty.X_WP, seeing_empty.X_WP, atol=1e-5)
    assert not np.allclose(seeing_wall.X_WP, seeing_empty.X_WP, atol=1e-3)  # it sees the wall


def test_controls_parse_and_name_themselves(planner_file):
    specs = parse_planner_specs([f"net={planner_file}", "straight", "blind:net", "oracle",
                                 f"blind:{planner_file}", "grid-oracle"])
    assert [s.name for s in specs] == ["net", "straight", "blind-net", "oracle", "blind-untrained",
                                       "grid-oracle"]
    assert [s.control for s in specs] == [None, "straight", "blind", "oracle", "blind",
                                          "grid-oracle"]
    assert set(CONTROLS) == {"straight", "blind", "oracle", "grid-oracle"}
    assert len({specs[k].sha256 for k in (1, 3, 5)}) == 3  # straight and the two oracles
    assert specs[0].identity() == {"name": "net", "sha256": specs[0].sha256}  # v1 cache keys
    assert specs[1].path is None and specs[1].robot_profile == specs[0].robot_profile
    with pytest.raises(ValueError, match="no planner file"):
        specs[1].load()
    with pytest.raises(ValueError, match="blind:NAME"):
        parse_planner_specs(["blind:"])
    with pytest.raises(ValueError, match="control must be one of"):
        control_spec("random")


def test_spl_and_sct_on_known_cases():
    spec = WorldSpec("forest", 1)
    # grid path 8 m, geodesic 6.5 m: l = 6.5 - 0.5 (goal tolerance) = 6 m, t_ref = 6 / 1.5 s
    pairs = [NavigationPair(f"p{k}", "forest", 0, spec, (0.0, 0.0, 0.0), (6.0, 0.0), 8.0,
                            geodesic_length=6.5) for k in range(4)]
    profile = replace(DEFAULT_PROFILE, max_speed=1.5)
    assert reference_length(pairs[0], 0.5) == 6.0 and reference_length(pairs[0], None) == 6.5
    assert reference_time(pairs[0], profile, 0.5) == pytest.approx(4.0)
    rows = [NavigateRecord(outcome, "", time, 1.0, path_length, 0.0, 1, 1.5, 1.0, 0, {}, ())
            for outcome, time, path_length in (("reached_goal", 4.0, 6.0),   # shortest: 1
                                               ("reached_goal", 8.0, 12.0),  # twice: 0.5
                                               ("reached_goal", 5.0, 5.8),   # inside: 1
                                               ("collision", 1.0, 3.0))]     # failed: 0
    lengths = [reference_length(pair, 0.5) for pair in pairs]
    times = [reference_time(pair, profile, 0.5) for pair in pairs]
    assert spl(lengths, rows) == pytest.approx((1 + 0.5 + 1 + 0) / 4)
    assert sct(times, rows) == pytest.approx((1 + 0.5 + 0.8 + 0) / 4)
    assert math.isnan(spl([], [])) and math.isnan(sct([], []))
    cell = navigation_summary(pairs, {("net", "mpc"): rows}, profile,
                              {"mpc": 0.5})["mpc"]["net"]["overall"]
    assert cell["spl"] == pytest.approx(0.625) and cell["collision_rate"] == 0.25
    assert cell["sct"] == pytest.approx(0.575)
    assert cell["driven_over_shortest"] == pytest.approx((6 + 12 + 5.8) / 6 / 3)
    assert cell["driven_over_grid"] == pytest.approx((6 + 12 + 5.8) / 8 / 3)
    kinematic = replace(pairs[0], kinematic_length=7.25)  # t_ref = (7.25 - 0.5) / 1.5 s
    assert reference_time(kinematic, profile, 0.5) == pytest.approx(4.5)


def test_the_kinematic_reference_is_the_oracle_path_and_no_shorter_than_the_geodesic():
    profile = replace(DEFAULT_PROFILE, max_speed=1.5)
    start, goal = (0.0, 0.0, math.pi / 2), (6.0, 0.0)  # the goal to the side: a turn first
    pair = NavigationPair("p", "empty", 0, WorldSpec.of(EMPTY), start, goal, 6.0)
    (measured,) = with_shortest_paths([pair], profile)
    closed_form, _ = dubins_to_point(start, goal, profile.turning_radius)
    assert measured.kinematic_length == pytest.approx(closed_form, abs=0.05)
    assert measured.geodesic_length == pytest.approx(6.0, abs=1e-6)
    assert measured.kinematic_length > measured.geodesic_length
    assert measured.to_dict()["kinematic_length"] == measured.kinematic_length


V2 = NavigationConfig(pairs_per_env=(("forest", 6), ("indoor", 6)), worlds_per_env=2,
                      distance=(5.0, 9.0), bin_width=1.0, max_detour=1.3, protocol="v2",
                      max_time=60.0, time_base=10.0, time_factor=2.0)


@pytest.fixture(scope="module")
def v2_pairs():
    return navigation_pairs(V2, seed=0, split="dev")


def test_v2_pairs_honour_range_bins_cap_and_start_clearance(v2_pairs):
    assert V2.distance_bins == [(5.0, 6.0), (6.0, 7.0), (7.0, 8.0), (8.0, 9.0)]
    assert [p.env for p in v2_pairs] == ["forest"] * 6 + ["indoor"] * 6
    grids = {}
    for j, pair in enumerate(v2_pairs):
        index = j % 6
        assert pair.world_index == index % 2
        assert pair.distance_bin == V2.distance_bins[_pair_bin(index, 4)]
        low, high = pair.distance_bin
        assert low - 1e-9 <= pair.distance < high
        assert 1.0 - 1e-9 <= pair.detour <= 1.3
        assert pair.start_clearance >= DEFAULT_PROFILE.radius + 0.2 - 1e-6
        key = (pair.env, pair.world_index)
        if key not in grids:
            world = pair.world.build()
            grids[key] = (make_planning_grid(world), compute_esdf(world))
        grid, esdf = grids[key]
        assert esdf.distance(np.array([pair.X_WS[:2]]))[0] == pytest.approx(pair.start_clearance)
        cells = astar(grid, grid.to_cell(pair.X_WS[:2]), grid.to_cell(pair.p_WG))
        assert cells is not None  # reachable
        assert V2.time_limit(pair.path_length) == pytest.approx(
            min(60.0, 10.0 + 2.0 * pair.path_length / 1.5))
    for env in ("forest", "indoor"):
        counts = {b: sum(p.distance_bin == b for p in v2_pairs if p.env == env)
                  for b in V2.distance_bins}
        assert sorted(counts.values()) == [1, 1, 2, 2]  # stratified: 6 pairs over 4 bins
    assert {p.distance_bin for p in v2_pairs[:6] if p.world_index == 0} == \
        {V2.distance_bins[k] for k in (0, 2, 1)}  # a world's pairs visit several bins


def test_v2_fewer_pairs_are_a_prefix_and_the_cap_is_enforced(v2_pairs):
    fewer = navigation_pairs(NavigationConfig(**{**_fields(V2), "pairs_per_env": (
        ("forest", 4), ("indoor", 4))}), seed=0, split="dev")
    by_env = {env: [p.to_dict() for p in v2_pairs if p.env == env] for env in ("forest", "indoor")}
    assert [p.to_dict() for p in fewer] == by_env["forest"][:4] + by_env["indoor"][:4]
    with pytest.raises(ValueError, match="max_detour must be >= 1"):
        NavigationConfig(protocol="v2", max_detour=0.9)
    with pytest.raises(ValueError, match="protocol must be one of"):
        NavigationConfig(protocol="v3")


def _fields(config):
    return {name: getattr(config, name) for name in config.__dataclass_fields__}


def test_v1_pairs_and_their_geodesics_are_those_of_the_committed_evaluation():
    committed = json.loads((ROOT / "results/evaluation/navigation/results.json").read_text())
    assert committed["seed"] == 0 and committed["split"] == "eval"
    counts = committed["config"]["pairs_per_env"]
    config = default_configs()["navigation"]
    assert config.protocol == "v1" and dict(config.pairs_per_env) == counts
    small = NavigationConfig(**{**_fields(config), "pairs_per_env": (("forest", counts["forest"]),)})
    pairs = [p.to_dict() for p in with_shortest_paths(navigation_pairs(small, seed=0),
                                                      config.profile)]
    expected = [p for p in committed["pairs"] if p["env"] == "forest"]
    assert len(pairs) == len(expected) == counts["forest"]
    for ours, theirs in zip(pairs, expected):
        assert ours.keys() == theirs.keys()
        for key in ours:
            assert ours[key] == pytest.approx(theirs[key], abs=1e-9), key


def test_a_recorded_oracle_is_known_as_the_grid_oracle_it_was_or_the_kinematic_one():
    legacy = {"control": "oracle", "profile": DEFAULT_PROFILE.to_dict(),
              "sha256": _digest({"control": "oracle", "profile": DEFAULT_PROFILE.to_dict()})}
    assert is_grid_oracle(legacy)
    assert is_grid_oracle(control_spec("grid-oracle").to_dict())
    assert not is_grid_oracle(control_spec("oracle").to_dict())
    assert not is_grid_oracle(control_spec("straight").to_dict())
