"""Evaluation worlds, pairs and scenes: disjoint from training, reproducible,
collision-free, prefix-stable; configs reject bad values."""

import math

import numpy as np
import pytest

from ikap_drake.data import world_seed
from ikap_drake.evaluation import (ENVS, NavigationConfig, QualitativeConfig, RadiusConfig,
                                   TrackingPairsConfig, default_configs, navigation_pairs,
                                   qualitative_scenes, tracking_pairs)
from ikap_drake.worlds import astar, compute_esdf, make_planning_grid

SMALL = TrackingPairsConfig(pairs_per_env=4, worlds_per_env=2, frames_per_world=12)


@pytest.fixture(scope="module")
def pairs():
    return tracking_pairs(SMALL, seed=0)


def test_tracking_pairs_are_reproducible_collision_free_and_ahead(pairs):
    assert [p.to_dict() for p in tracking_pairs(SMALL, seed=0)] == [p.to_dict() for p in pairs]
    assert [p.env for p in pairs] == [env for env in ENVS for _ in range(4)]
    assert [p.world_index for p in pairs[:4]] == [0, 1, 0, 1]  # dealt round-robin
    esdfs = {}
    for pair in pairs:
        key = (pair.env, pair.world_index)
        if key not in esdfs:
            esdfs[key] = compute_esdf(pair.world.build())
        assert esdfs[key].distance(np.array([pair.X_WB[:2]]))[0] >= 0.3
        distance = math.hypot(*pair.goal_B)
        assert 1.5 - 1e-6 <= distance <= 8.0 + 0.2  # arc length ahead >= straight distance
        assert pair.goal_B[0] > -1e-6 or pair.goal_kind == 0  # free goals lie ahead
        X, (gx, gy) = pair.X_WB, pair.goal_B
        expected = (X[0] + math.cos(X[2]) * gx - math.sin(X[2]) * gy,
                    X[1] + math.sin(X[2]) * gx + math.cos(X[2]) * gy)
        assert pair.p_WG == pytest.approx(expected)


def test_evaluation_worlds_are_not_training_worlds(pairs):
    training = {world_seed(s, env, k, split="train") for s in range(3) for env in ENVS
                for k in range(16)}
    assert not training & {pair.world.seed for pair in pairs}
    dev = tracking_pairs(SMALL, seed=0, split="dev")
    assert not {p.world.seed for p in dev} & {p.world.seed for p in pairs}
    with pytest.raises(ValueError, match="training worlds are never evaluated"):
        tracking_pairs(SMALL, seed=0, split="train")


def test_fewer_pairs_are_a_prefix_and_another_seed_draws_others(pairs):
    fewer = tracking_pairs(TrackingPairsConfig(pairs_per_env=2, worlds_per_env=2,
                                               frames_per_world=12), seed=0)
    by_env = {env: [p.to_dict() for p in pairs if p.env == env] for env in ENVS}
    assert [p.to_dict() for p in fewer] == [d for env in ENVS for d in by_env[env][:2]]
    other = tracking_pairs(SMALL, seed=1)
    assert {p.world.seed for p in other}.isdisjoint({p.world.seed for p in pairs})


def test_navigation_pairs_respect_the_distances_and_are_prefix_stable():
    config = NavigationConfig(pairs_per_env=(("garage", 3), ("indoor", 2)), worlds_per_env=2)
    drawn = navigation_pairs(config, seed=0)
    assert [p.env for p in drawn] == ["garage"] * 3 + ["indoor"] * 2
    assert all(6.0 - 0.15 <= p.distance <= 12.0 + 0.15 for p in drawn)  # 0.1 m grid cells
    assert all(p.path_length >= p.distance - 1e-9 for p in drawn)
    fewer = navigation_pairs(NavigationConfig(pairs_per_env=(("garage", 2),), worlds_per_env=2),
                             seed=0)
    assert [p.to_dict() for p in fewer] == [p.to_dict() for p in drawn[:2]]


def test_qualitative_scenes_are_feasible():
    star, uturn, course = qualitative_scenes(QualitativeConfig())
    goals = np.array(star.goals)
    assert len(goals) == 5 and np.allclose(np.hypot(*goals.T), 6.0)
    assert np.allclose(goals[-1], star.X_WB_start[:2])  # back to the start vertex
    legs = np.diff(np.vstack((star.X_WB_start[:2], goals)), axis=0)
    headings = np.arctan2(legs[:, 1], legs[:, 0])
    turns = np.degrees(np.abs(np.angle(np.exp(1j * np.diff(headings)))))
    assert np.allclose(turns, 144.0)
    assert star.X_WB_start[2] == pytest.approx(headings[0])
    assert uturn.goals == ((-4.0, 0.0),) and uturn.X_WB_start == (0.0, 0.0, 0.0)
    grid = make_planning_grid(course.world)
    path = astar(grid, grid.to_cell(course.X_WB_start[:2]), grid.to_cell(course.goals[0]))
    assert path is not None and len(path) > 1


def test_configs_reject_bad_values():
    with pytest.raises(ValueError, match="envs must be distinct names"):
        TrackingPairsConfig(envs=("moon",))
    with pytest.raises(ValueError, match="frames_per_world"):
        TrackingPairsConfig(pairs_per_env=50, worlds_per_env=1, frames_per_world=10)
    with pytest.raises(ValueError, match="turning_radii"):
        RadiusConfig(turning_radii=(1.0, -2.0))
    with pytest.raises(ValueError, match="distance must be"):
        NavigationConfig(distance=(5.0, 2.0))
    with pytest.raises(ValueError, match="star_points must be odd"):
        QualitativeConfig(star_points=6)
    with pytest.raises(ValueError, match="multiple of the number of envs"):
        default_configs(tracking_pairs=5)
    configs = default_configs()
    assert configs["tracking"].pairs.num_pairs == 200
    assert dict(configs["navigation"].pairs_per_env) == {"forest": 17, "garage": 23,
                                                         "indoor": 31, "campus": 29}
    assert configs["radius"].turning_radii == (0.5, 0.75, 1.0, 1.46, 2.0, 3.0)
