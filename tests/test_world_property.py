"""Every family builds, maps and yields start/goal pairs for every seed and
size: a property test over 2904 worlds (726 seeds and sizes per family, from
the smallest to the largest world)."""

import numpy as np
import pytest

from ikap_drake.worlds import (DEFAULT_ROBOT_RADIUS, DEFAULT_WORLD_SIZE, MAX_WORLD_SIZE,
                               WORLD_FAMILIES, World, compute_esdf, make_planning_grid,
                               make_world, sample_start_goal)

# size (m): (seeds, ESDF resolution (m), planning grid resolution (m), least
# start-goal distance (m)); the default size uses the package defaults.
SWEEP = {
    8.0: (range(500), 0.1, 0.2, 2.0),
    12.5: (range(200), 0.1, 0.2, 3.0),
    DEFAULT_WORLD_SIZE: (range(20), 0.05, 0.1, 5.0),
    60.0: (range(5), 0.2, 0.4, 5.0),
    MAX_WORLD_SIZE: (range(1), 0.4, 0.4, 5.0),
}
CRAMPED = {("campus", 8.0, 17), ("campus", 8.0, 332)}
"""Worlds whose one building covers (nearly) all of the 8 m square, so the
robot has no room: they build as before (every world that builds keeps its
obstacles), and the sampler says so in one line."""


def check(family: str, seed: int, size: float, resolution: float, grid_resolution: float,
          min_distance: float) -> None:
    """Builds the world and asserts its properties (raises on the first that fails)."""
    world = make_world(family, seed, size=size)
    # Every obstacle passes the World checks (again after a JSON round trip) and
    # stays within a meter of the bounds (campus buildings may cross them).
    assert World.from_json(world.to_json()) == world and world.obstacles
    assert np.abs(world.extent()).max() <= size / 2 + 1.0
    esdf = compute_esdf(world, resolution=resolution)
    assert np.isfinite(esdf.values).all() and (esdf.values < 0).any()
    x_min, y_min, x_max, y_max = world.extent()
    top = esdf.origin_W + resolution * (np.array(esdf.shape[::-1]) - 1)
    assert (esdf.origin_W <= (x_min, y_min)).all() and (top >= (x_max, y_max)).all()
    grid = make_planning_grid(world, esdf, resolution=grid_resolution)
    rng = np.random.default_rng(seed)
    if (family, size, seed) in CRAMPED:
        with pytest.raises(ValueError, match=f"world campus/{seed} has no free cell|no "
                                             f"start/goal pair") as error:
            sample_start_goal(world, rng, grid=grid, min_distance=min_distance)
        assert "\n" not in str(error.value)
        return
    (pair,) = sample_start_goal(world, rng, grid=grid, min_distance=min_distance)
    assert np.hypot(*(pair.p_WG - pair.X_WS[:2])) >= min_distance - 1e-9
    assert esdf.distance(pair.path_W).min() >= DEFAULT_ROBOT_RADIUS


@pytest.mark.parametrize("size", sorted(SWEEP))
@pytest.mark.parametrize("family", sorted(WORLD_FAMILIES))
def test_every_seed_builds_maps_and_yields_start_goal_pairs(family, size):
    seeds, *settings = SWEEP[size]
    failures = []
    for seed in seeds:
        try:
            check(family, seed, size, *settings)
        except Exception as error:  # noqa: BLE001 - every failing seed is listed below
            failures.append(f"{family}/{seed} at {size} m: {type(error).__name__}: {error}")
    assert not failures, f"{len(failures)} of {len(seeds)} seeds fail:\n" + "\n".join(failures)

