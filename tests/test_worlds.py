import hashlib
import math

import numpy as np
import pytest
import torch
from pydrake.geometry import Role, SceneGraph
from scipy.sparse import csgraph

from ikap_drake.data import world_seed
from ikap_drake.worlds import (DEFAULT_ROBOT_RADIUS, WORLD_FAMILIES, Box, Cylinder, Esdf, World,
                               astar, compute_esdf, crop_esdf, load_world, make_planning_grid,
                               make_world, register_world, sample_esdf, sample_start_goal,
                               save_world)

FAMILIES = sorted(WORLD_FAMILIES)


def _fingerprint(family: str, seeds, size: float) -> str:
    """SHA-256 of the newline-joined SHA-256 (hex) of each seed's World.to_json()."""
    return hashlib.sha256("\n".join(
        hashlib.sha256(make_world(family, seed, size=size).to_json().encode()).hexdigest()
        for seed in seeds).encode()).hexdigest()


def _reference_seeds(family: str) -> list[int]:
    """The seeds of the committed evaluation's worlds (splits eval and dev,
    base seed 0) and of the first four training worlds."""
    return [world_seed(0, family, k, split=split)
            for split, count in (("eval", 5), ("dev", 5), ("train", 4)) for k in range(count)]


# _fingerprint over seeds 0-149 at 30 m and 14 m and over _reference_seeds at
# 30 m, computed with the generators before a door that fills its wall was
# centred (commit 5a6885a), where the seeds in CRASHED raised numpy's
# "ValueError: high - low < 0" and are left out.
CRASHED = {("indoor", 30.0): (10, 18, 23, 40, 89),
           ("indoor", 14.0): (28, 50, 59, 61, 70, 82, 138)}
FINGERPRINTS = {
    ("campus", 30.0): "f03114896c68bda892ba12e8c1cb4ff944b414b6f9ec1d093cd6fc535c195ea2",
    ("forest", 30.0): "67630e094c037fcebdf61ec25362e2ea89b5af9c94d93afa7f035732fbb72086",
    ("garage", 30.0): "4ed719e81e4839ff7b5860147f688105be92b05085e6517f7d033d17cd719cb0",
    ("indoor", 30.0): "9eb4bbb01e7061650f11b74155aecd17ffe5d9e870b6a1d8b342d9b85a2901d7",
    ("campus", 14.0): "5e33e56be4064bd99d92100d24d9d40aa3702b45694ef939e10132da1d7c412e",
    ("forest", 14.0): "5db07c916c44b4c9b5a24053b63bda522ffd328c10c82c30679e182e5a309ea8",
    ("garage", 14.0): "bcadf5553ee660fe4fc4ae88b019d9869f54e796ce1b941ec8a6d00c4c3c2844",
    ("indoor", 14.0): "0fa88d1a41a63826fc79c292fd465271444e0f9ffca03f5006adc637a9e56f87",
}
REFERENCE_FINGERPRINTS = {
    "campus": "b3b73d52bc02f9490ad72724eb1a2dbb27e41f90cf4b7c30ce1b353020cc986b",
    "forest": "a7fbff41b8f134304ec3404e9f01afd2ae352f0fa0fcb3b2f21a98f80050b7ed",
    "garage": "a5632975d1aa641e68f4a722cd714e53596cccc3bb3178c1ce227f53b100bd4b",
    "indoor": "50f39e330b6fe9986d5e322e6dc0ed4ab921dea01b8b326507f9bf1999507844",
}


@pytest.mark.parametrize("family, size", sorted(FINGERPRINTS))
def test_worlds_that_built_before_are_unchanged_and_the_rest_build(family, size):
    crashed = CRASHED.get((family, size), ())
    kept = [seed for seed in range(150) if seed not in crashed]
    assert _fingerprint(family, kept, size) == FINGERPRINTS[family, size]
    for seed in crashed:
        assert make_world(family, seed, size=size).obstacles


@pytest.mark.parametrize("family", FAMILIES)
def test_the_evaluation_and_training_worlds_are_unchanged(family):
    assert _fingerprint(family, _reference_seeds(family), 30.0) == REFERENCE_FINGERPRINTS[family]


def box_signed_distance(p, center, yaw, size_xy):
    """Closed-form signed distance to a rotated rectangle."""
    d = p - np.asarray(center)
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]), axis=1)
    q = np.abs(local) - np.asarray(size_xy) / 2
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    inside = np.minimum(np.max(q, axis=1), 0)
    return outside + inside


@pytest.mark.parametrize("family", FAMILIES)
def test_same_seed_gives_the_same_world_and_another_seed_another(family):
    first, again = make_world(family, 7, size=12.0), make_world(family, 7, size=12.0)
    assert first.to_json() == again.to_json()
    assert make_world(family, 8, size=12.0).to_json() != first.to_json()
    assert len(first.obstacles) >= 3
    # Obstacles stay within a meter of the bounds (campus buildings may cross them).
    assert np.abs(first.extent()).max() <= 7.0


def test_families_have_their_character():
    tags = {family: {o.tag for o in make_world(family, 1).obstacles} for family in FAMILIES}
    assert tags["forest"] >= {"tree"}
    assert tags["garage"] >= {"wall", "pillar", "car"}
    assert tags["indoor"] >= {"wall"} and len(tags["indoor"]) >= 3  # walls + furniture
    assert tags["campus"] >= {"building", "tree"} and len(tags["campus"]) >= 4
    radii = [o.radius for o in make_world("forest", 1).obstacles if o.tag == "tree"]
    assert len(radii) > 80 and max(radii) - min(radii) > 0.25


def test_unknown_family_and_bad_arguments_are_clear_errors():
    with pytest.raises(ValueError, match="unknown world family 'moon'; valid: campus, forest, "
                                         "garage, indoor"):
        make_world("moon", 0)
    with pytest.raises(ValueError, match="non-negative"):
        make_world("forest", -1)


@pytest.mark.parametrize("size", [7.9, 200.1, math.nan, math.inf, -1, "30", None, 3.0])
def test_a_size_outside_8_to_200_m_is_a_clear_error(size):
    with pytest.raises(ValueError) as error:
        make_world("indoor", 0, size=size)
    assert str(error.value) == f"make_world: size must be a number of meters from 8 to 200, " \
                               f"got {size!r}"


@pytest.mark.parametrize("size", [8, 8.0, np.float32(12.5), 200.0])
def test_the_size_range_includes_its_ends(size):
    world = make_world("garage", 1, size=size)
    assert world.bounds == (-size / 2, -size / 2, size / 2, size / 2)


BOX, CYLINDER = Box((1.0, 2.0), 0.3, (1.0, 0.5, 2.0)), Cylinder((-1.0, 0.5), 0.4, 3.0)


PYTHON_WORLDS = [
    (lambda: World("test", 0, (-5.0, -5.0, 5.0, math.nan)), "bounds must be 4 finite numbers"),
    (lambda: World("test", 0, (5.0, -5.0, -5.0, 5.0)), "bounds must be (x_min, y_min"),
    (lambda: World("test", 0, (-5.0, -5.0, 5.0)), "bounds must be 4 finite numbers"),
    (lambda: World("test", 0, (-1e9, -5.0, 5.0, 5.0)), "bounds must lie within 200 m"),
    (lambda: World("test", -1, (-5.0, -5.0, 5.0, 5.0)), "seed must be a non-negative integer"),
    (lambda: World("test", 1.5, (-5.0, -5.0, 5.0, 5.0)), "seed must be a non-negative integer"),
    (lambda: World("", 0, (-5.0, -5.0, 5.0, 5.0)), "family must be a non-empty"),
    (lambda: World("test", 0, (-5.0, -5.0, 5.0, 5.0), (BOX, "tree")),
     "obstacles[1] must be a Box, a Cylinder or a TriangleMesh"),
    (lambda: World("test", 0, (-5.0, -5.0, 5.0, 5.0), (BOX, Cylinder((0.0, 0.0), -0.4, 1.0))),
     "obstacles[1].radius must be a positive number"),
    (lambda: World("test", 0, (-5.0, -5.0, 5.0, 5.0), (Cylinder((0.0,), 0.4, 1.0),)),
     "obstacles[0].center must be 2 finite numbers"),
    (lambda: World("test", 0, (-5.0, -5.0, 5.0, 5.0), (Box((0.0, 0.0), 0.0, (1.0, 2.0)),)),
     "obstacles[0].size must be 3 finite numbers"),
    (lambda: World("test", 0, (-5.0, -5.0, 5.0, 5.0), (Box((0.0, 0.0), math.inf, (1, 2, 3)),)),
     "obstacles[0].yaw must be a finite number"),
    (lambda: World("test", 0, (-5.0, -5.0, 5.0, 5.0), (Box((0.0, 0.0), 0.0, (1e6, 1, 1)),)),
     "obstacles[0].size[0] must be a positive number of at most 400 m"),
    (lambda: World("test", 0, (-5.0, -5.0, 5.0, 5.0), (CYLINDER, Cylinder((199.9, 0), 1, 1))),
     "obstacles[1] must lie within 200 m of the origin"),
]


@pytest.mark.parametrize("build, names", PYTHON_WORLDS, ids=[names for _, names in PYTHON_WORLDS])
def test_a_world_built_in_python_checks_its_fields(build, names):
    with pytest.raises(ValueError) as error:
        build()
    assert str(error.value).startswith("World: ") and names in str(error.value)
    assert "\n" not in str(error.value)


def test_a_world_built_in_python_keeps_its_values():
    """The checks convert nothing: a hand-made world's JSON holds what it was given."""
    world = World("test", 0, (-5, -5, 5, 5), (Box((0, 1), 0, (1, 2, 3), "car"),))
    assert world.bounds == (-5, -5, 5, 5) and isinstance(world.bounds[0], int)
    assert '"yaw": 0\n' in world.to_json()


def test_world_json_round_trip_is_exact_and_atomic(tmp_path):
    world = make_world("campus", 3, size=14.0)
    path = tmp_path / "w.json"
    save_world(world, path)
    loaded = load_world(path)
    assert loaded == world
    assert loaded.to_json() == path.read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["w.json"]  # no temporary left behind
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad.json.*not valid JSON"):
        load_world(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text('{"format": "something else"}')
    with pytest.raises(ValueError, match="not an ikap_drake.world"):
        load_world(tmp_path / "other.json")


def test_esdf_equals_the_analytic_distance_to_a_box_within_one_cell():
    box = Box((0.3, -0.2), 0.6, (2.0, 0.8, 1.0))
    world = World("test", 0, (-3.0, -3.0, 3.0, 3.0), (box,))
    esdf = compute_esdf(world, resolution=0.05)
    centres = esdf.cell_centers().reshape(-1, 2)
    exact = box_signed_distance(centres, box.center, box.yaw, box.size[:2])
    error = esdf.values.ravel() - exact
    assert np.abs(error).max() <= 0.05
    assert np.abs(error).mean() < 0.015
    inside = box.contains(centres)
    assert (esdf.values.ravel()[inside] < 0).all() and (esdf.values.ravel()[~inside] > 0).all()


def test_esdf_equals_the_analytic_distance_to_a_cylinder_within_one_cell():
    cylinder = Cylinder((-0.4, 0.7), 0.55, 2.0)
    world = World("test", 0, (-3.0, -3.0, 3.0, 3.0), (cylinder,))
    esdf = compute_esdf(world, resolution=0.05)
    centres = esdf.cell_centers().reshape(-1, 2)
    exact = np.linalg.norm(centres - cylinder.center, axis=1) - cylinder.radius
    assert np.abs(esdf.values.ravel() - exact).max() <= 0.05
    # Bilinear lookups between cell centres stay within one cell too.
    points = np.random.default_rng(0).uniform(-2.5, 2.5, size=(500, 2))
    exact = np.linalg.norm(points - cylinder.center, axis=1) - cylinder.radius
    assert np.abs(esdf.distance(points) - exact).max() <= 0.05


def test_esdf_distance_is_bilinear_and_clamps_at_the_border():
    origin, resolution = np.array([1.0, -2.0]), 0.25
    h, w = 9, 13
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    x, y = origin[0] + resolution * jj, origin[1] + resolution * ii
    esdf = Esdf(origin, resolution, 0.7 * x - 1.3 * y + 0.2 * x * y + 3.0)
    points = np.random.default_rng(1).uniform([1.0, -2.0], [4.0, 0.0], size=(200, 2))
    # Bilinear interpolation reproduces a bilinear field exactly.
    expected = 0.7 * points[:, 0] - 1.3 * points[:, 1] + 0.2 * points.prod(axis=1) + 3.0
    np.testing.assert_allclose(esdf.distance(points), expected, atol=1e-5)
    far = np.array([[100.0, -100.0]])
    np.testing.assert_allclose(esdf.distance(far), esdf.values[0, -1], atol=1e-6)
    # Any leading shape; one point gives a scalar.
    assert esdf.distance(points.reshape(10, 20, 2)).shape == (10, 20)
    assert esdf.distance(points[0]).shape == ()
    with pytest.raises(ValueError, match="finite"):
        esdf.distance([2.0, math.nan])
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\).*\(3,\)"):
        esdf.distance([1.0, 2.0, 3.0])


def _cylinder_points(centre, rng, shape):
    angles = rng.uniform(0, 2 * math.pi, size=shape)
    radii = rng.uniform(1.0, 2.0, size=shape)
    return np.stack((centre[0] + radii * np.cos(angles), centre[1] + radii * np.sin(angles)), -1)


def test_sample_esdf_matches_numpy_and_finite_differences():
    cylinder = Cylinder((0.2, -0.1), 0.5, 1.0)
    world = World("test", 0, (-4.0, -4.0, 4.0, 4.0), (cylinder,))
    esdf = compute_esdf(world, resolution=0.05)
    crops = [crop_esdf(esdf, centre, extent=5.0, resolution=0.1) for centre in ((0, 0), (0.7, 0.3))]
    grids = torch.tensor(np.stack([c.values for c in crops]))[:, None].double()
    origins = torch.tensor(np.stack([c.origin_W for c in crops]))
    p = _cylinder_points(cylinder.center, np.random.default_rng(2), (2, 40))
    p_W = torch.tensor(p, requires_grad=True)
    d = sample_esdf(grids, origins, torch.tensor([0.1, 0.1], dtype=torch.float64), p_W)
    assert d.shape == (2, 40)
    np.testing.assert_allclose(d.detach().numpy(), [c.distance(q) for c, q in zip(crops, p)],
                               atol=1e-9)
    # Gradients of the map built from footprints point away from the axis.
    d.sum().backward()
    radial = (p - np.array(cylinder.center)) / np.linalg.norm(p - cylinder.center, axis=-1,
                                                              keepdims=True)
    assert (np.einsum("bnk,bnk->bn", p_W.grad.numpy(), radial) > 0.95).all()
    # Finite differences of the interpolant (random points avoid cell edges).
    points = torch.tensor(p[:, :6], requires_grad=True)
    assert torch.autograd.gradcheck(lambda q: sample_esdf(grids, origins, 0.1, q), (points,),
                                    eps=1e-6, atol=1e-5)
    outside = torch.tensor([[[50.0, 50.0]], [[-50.0, 3.0]]], requires_grad=True)
    sample_esdf(grids, origins, 0.1, outside).sum().backward()
    assert torch.count_nonzero(outside.grad) == 0


def test_sample_esdf_gradient_equals_the_analytic_cylinder_gradient():
    """On a grid of exact distances, the lookup's gradient is the analytic one
    up to the interpolation error O(resolution / distance)."""
    centre, radius, resolution = np.array([0.3, -0.4]), 0.5, 0.05
    origin = np.array([-3.0, -3.0])
    jj, ii = np.meshgrid(np.arange(121), np.arange(121))
    cells = origin + resolution * np.stack((jj, ii), axis=-1)
    exact = np.linalg.norm(cells - centre, axis=-1) - radius
    grid = torch.tensor(exact)[None, None]
    p = _cylinder_points(centre, np.random.default_rng(3), (1, 50))
    p_W = torch.tensor(p, requires_grad=True)
    d = sample_esdf(grid, torch.tensor(origin)[None], resolution, p_W)
    np.testing.assert_allclose(d.detach().numpy(),
                               np.linalg.norm(p - centre, axis=-1) - radius, atol=2e-3)
    d.sum().backward()
    analytic = (p - centre) / np.linalg.norm(p - centre, axis=-1, keepdims=True)
    np.testing.assert_allclose(p_W.grad.numpy(), analytic, atol=0.03)


def test_sample_esdf_rejects_bad_shapes_with_the_shapes_in_the_message():
    grids, origins = torch.zeros(2, 1, 5, 5), torch.zeros(2, 2)
    with pytest.raises(ValueError, match=r"p_W must be \(2, N, 2\), got \(2, 3\)"):
        sample_esdf(grids, origins, 0.1, torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"esdf must be \(B, 1, h, w\)"):
        sample_esdf(torch.zeros(2, 5, 5), origins, 0.1, torch.zeros(2, 3, 2))


def test_crop_copies_source_cells_and_repeats_the_border():
    world = World("test", 0, (-2.0, -2.0, 2.0, 2.0), (Cylinder((0.0, 0.0), 0.5, 1.0),))
    esdf = compute_esdf(world, resolution=0.05)
    crop = crop_esdf(esdf, (0.33, -0.21), extent=2.0, resolution=0.1)
    assert crop.shape == (20, 20)
    centre = crop.origin_W + 0.1 * 9.5
    assert np.abs(centre - (0.33, -0.21)).max() <= 0.05 + 1e-9
    np.testing.assert_allclose(crop.values, esdf.distance(crop.cell_centers()), atol=1e-6)
    edge = crop_esdf(esdf, (10.0, 0.0), extent=2.0, resolution=0.1)
    np.testing.assert_allclose(edge.values, esdf.distance(edge.cell_centers()), atol=1e-6)


@pytest.mark.parametrize("family", FAMILIES)
def test_sampled_start_goal_pairs_are_connected_by_astar(family):
    world = make_world(family, 11, size=14.0)
    esdf = compute_esdf(world)
    grid = make_planning_grid(world, esdf)
    pairs = sample_start_goal(world, np.random.default_rng(0), num_pairs=3, grid=grid,
                              min_distance=4.0)
    for pair in pairs:
        start, goal = grid.to_cell(pair.X_WS[:2]), grid.to_cell(pair.p_WG)
        path = astar(grid, start, goal)
        assert path is not None
        assert tuple(path[0]) == start and tuple(path[-1]) == goal
        assert grid.free[path[:, 0], path[:, 1]].all()
        assert np.abs(np.diff(path, axis=0)).max() == 1  # 8-connected steps
        # A* (Python) and the sampler's Dijkstra (scipy) find equally cheap paths.
        sampled = np.array([grid.to_cell(p) for p in pair.path_W])
        assert grid.path_cost(path) == pytest.approx(grid.path_cost(sampled), rel=1e-6)
        # The path keeps the robot clear of every obstacle.
        assert esdf.distance(pair.path_W).min() >= DEFAULT_ROBOT_RADIUS
        assert np.hypot(*(pair.p_WG - pair.X_WS[:2])) >= 4.0


def test_astar_is_optimal_and_reports_unreachable_goals():
    world = World("test", 0, (-3.0, -3.0, 3.0, 3.0), (Box((0.0, 0.0), 0.0, (0.4, 4.0, 1.0)),))
    grid = make_planning_grid(world)
    start, goal = grid.to_cell((-2.0, 0.0)), grid.to_cell((2.0, 0.3))
    path = astar(grid, start, goal)
    w = grid.free.shape[1]
    cost = csgraph.dijkstra(grid.graph, indices=start[0] * w + start[1])[goal[0] * w + goal[1]]
    assert grid.path_cost(path) == pytest.approx(cost, rel=1e-6)  # float32 clearances
    wall = World("test", 0, (-3.0, -3.0, 3.0, 3.0), (Box((0.0, 0.0), 0.0, (0.4, 7.0, 1.0)),))
    blocked = make_planning_grid(wall)
    assert astar(blocked, blocked.to_cell((-2.0, 0.0)), blocked.to_cell((2.0, 0.0))) is None
    assert astar(blocked, blocked.to_cell((0.0, 0.0)), blocked.to_cell((2.0, 0.0))) is None
    with pytest.raises(ValueError, match="outside the"):
        astar(blocked, (0, 0), (10_000, 0))
    with pytest.raises(ValueError, match="no start/goal pair"):
        sample_start_goal(wall, np.random.default_rng(0), grid=blocked, min_distance=5.0,
                          max_tries=3)


def test_register_world_gives_every_obstacle_its_roles():
    world = make_world("garage", 2, size=12.0)
    scene_graph = SceneGraph()
    handles = register_world(scene_graph, world)
    inspector = scene_graph.model_inspector()
    n, tags = len(world.obstacles), {obstacle.tag for obstacle in world.obstacles}
    assert len(handles.obstacle_ids) == n
    assert inspector.NumGeometriesWithRole(Role.kProximity) == n
    # The ground half space is seen and drawn, but is not a collision geometry;
    # cameras see one merged mesh per obstacle tag.
    assert len(handles.perception_ids) == len(tags)
    assert inspector.NumGeometriesWithRole(Role.kPerception) == len(tags) + 1
    assert inspector.NumGeometriesWithRole(Role.kIllustration) == n + 1
    assert {inspector.GetName(i) for i in handles.perception_ids} == \
        {f"{tag}_mesh" for tag in tags}
    pose = inspector.GetPoseInFrame(handles.obstacle_ids[0]).translation()
    np.testing.assert_allclose(pose, [*world.obstacles[0].center, world.obstacles[0].height / 2])
