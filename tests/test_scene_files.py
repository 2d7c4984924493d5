"""Scene files as worlds: load_scene (SDFormat, URDF, model directives),
save_scene_sdf, TriangleMesh obstacles and the height band."""

import json
import math

import numpy as np
import pytest
from matplotlib.figure import Figure
from pydrake.geometry import Role, SceneGraph

from ikap_drake.data import GenerationSettings
from ikap_drake.data._cli import main as data_main
from ikap_drake.diagrams import draw_world
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
from ikap_drake.worlds import (DEFAULT_HEIGHT_BAND, SCENE_DIR, Box, Cylinder, TriangleMesh, World,
                               compute_esdf, load_scene, load_world, make_planning_grid,
                               make_world, register_world, save_scene_sdf, save_world)
from ikap_drake.worlds._scene_files import _box_mesh, _cylinder_mesh

CELL = 0.05  # the default ESDF resolution, meters

# The test scene, meters: a box, a cylinder, an OBJ crate and a table whose
# top (0.71-0.75 m) overhangs four legs.
BOX = ((3.0, 0.0), 0.4, (1.0, 0.6, 1.2))              # center, yaw, size
CYLINDER = ((0.0, 3.0), 0.4, 1.0)                      # center, radius, height
CRATE = ((0.0, -3.0), 0.3, (0.8, 0.5, 1.0))            # the OBJ mesh, posed by the file
TABLE = ((-3.0, 0.0), (1.6, 1.0))                      # center, top size
LEGS = [(-3.0 + sx * 0.75, sy * 0.45) for sx in (-1, 1) for sy in (-1, 1)]
LEG = 0.06


def _crate_obj() -> str:
    """The crate's OBJ text, in its own frame (base on z = 0), with a quad per
    side (split into triangles by the reader)."""
    hx, hy, h = CRATE[2][0] / 2, CRATE[2][1] / 2, CRATE[2][2]
    vertices = [(x, y, z) for z in (0.0, h) for x, y in ((-hx, -hy), (hx, -hy), (hx, hy),
                                                         (-hx, hy))]
    quads = [(1, 4, 3, 2), (5, 6, 7, 8), (1, 2, 6, 5), (2, 3, 7, 6), (3, 4, 8, 7), (4, 1, 5, 8)]
    normals = ["0 0 -1", "0 0 1", "0 -1 0", "1 0 0", "0 1 0", "-1 0 0"]
    return ("".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
            + "".join(f"vn {n}\n" for n in normals)
            + "".join("f " + " ".join(f"{k}//{i + 1}" for k in q) + "\n"
                      for i, q in enumerate(quads)))


def _links() -> list[tuple[str, tuple, str]]:
    """(name, (x, y, z, yaw), SDFormat geometry) of the test scene's links."""
    (bx, by), yaw, (sx, sy, sz) = BOX
    (cx, cy), radius, height = CYLINDER
    (tx, ty), (lx, ly) = TABLE
    links = [("box_1", (bx, by, sz / 2, yaw), f"<box><size>{sx} {sy} {sz}</size></box>"),
             ("post_1", (cx, cy, height / 2, 0.0),
              f"<cylinder><radius>{radius}</radius><length>{height}</length></cylinder>"),
             ("crate_1", (*CRATE[0], 0.0, CRATE[1]), "<mesh><uri>crate.obj</uri></mesh>"),
             ("table_top", (tx, ty, 0.73, 0.0), f"<box><size>{lx} {ly} 0.04</size></box>")]
    links += [(f"table_leg_{i}", (x, y, 0.355, 0.0), f"<box><size>{LEG} {LEG} 0.71</size></box>")
              for i, (x, y) in enumerate(LEGS)]
    return links


def _sdf(links, ground: str = "") -> str:
    body = "".join(f"<link name='{name}'><pose>{x} {y} {z} 0 0 {yaw}</pose><collision "
                   f"name='c'><geometry>{geometry}</geometry></collision></link>\n"
                   for name, (x, y, z, yaw), geometry in links)
    return (f"<?xml version='1.0'?><sdf version='1.9' xmlns:drake='http://drake.mit.edu'>"
            f"<model name='scene'><static>true</static>\n{ground}{body}</model></sdf>\n")


def _urdf(links) -> str:
    def geometry(text):
        for old, new in (("<box><size>", "<box size='"), ("</size></box>", "'/>"),
                         ("<cylinder><radius>", "<cylinder radius='"),
                         ("</radius><length>", "' length='"), ("</length></cylinder>", "'/>"),
                         ("<mesh><uri>", "<mesh filename='"), ("</uri></mesh>", "'/>")):
            text = text.replace(old, new)
        return text
    body = "".join(f"<link name='{name}'><collision><geometry>{geometry(g)}</geometry>"
                   f"</collision></link><joint name='j_{name}' type='fixed'><parent "
                   f"link='world'/><child link='{name}'/><origin xyz='{x} {y} {z}' "
                   f"rpy='0 0 {yaw}'/></joint>\n" for name, (x, y, z, yaw), g in links)
    return f"<?xml version='1.0'?><robot name='scene'>\n{body}</robot>\n"


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The test scene's folder (crate.obj, scene.sdf, scene.urdf,
    scene.dmd.yaml) and its world loaded from scene.sdf."""
    folder = tmp_path_factory.mktemp("scene")
    (folder / "crate.obj").write_text(_crate_obj())
    (folder / "scene.sdf").write_text(_sdf(_links()))
    (folder / "scene.urdf").write_text(_urdf(_links()))
    (folder / "scene.dmd.yaml").write_text(
        f"directives:\n- add_model:\n    name: scene\n    file: file://{folder / 'scene.sdf'}\n")
    return folder, load_scene(folder / "scene.sdf")


def _rectangle_sdf(p, center, yaw, size):
    """Signed distance (N,) to a rotated rectangle, meters."""
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.asarray(p) - center
    q = np.abs(np.stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]), -1))
    q -= np.array(size[:2]) / 2
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def _analytic_sdf(p):
    """The test scene's signed distance in its height band: the box, the
    cylinder, the crate and the legs (not the tabletop above the band)."""
    fields = [_rectangle_sdf(p, *BOX), _rectangle_sdf(p, *CRATE),
              np.linalg.norm(p - np.array(CYLINDER[0]), axis=1) - CYLINDER[1]]
    fields += [_rectangle_sdf(p, leg, 0.0, (LEG, LEG)) for leg in LEGS]
    return np.min(fields, axis=0)


def test_sdf_scene_loads_as_prisms_and_meshes(scene):
    _, world = scene
    kinds = sorted((type(o).__name__, o.tag) for o in world.obstacles)
    assert kinds == sorted([("Box", "box"), ("Cylinder", "post"), ("TriangleMesh", "crate"),
                            ("TriangleMesh", "table_top")] + [("Box", "table_leg")] * 4)
    assert world.height_band == DEFAULT_HEIGHT_BAND and world.family == "scene"
    box = next(o for o in world.obstacles if o.tag == "box")
    np.testing.assert_allclose([*box.center, box.yaw, *box.size],
                               [*BOX[0], BOX[1], *BOX[2]], atol=1e-12)
    crate = next(o for o in world.obstacles if o.tag == "crate")
    assert len(crate.faces) == 12  # six quads, two triangles each
    x_min, y_min, x_max, y_max = world.bounds  # default: the footprints' bounds
    assert x_min == pytest.approx(-3.0 - 0.8) and x_max > 3.0 and y_max == pytest.approx(3.4)


def test_scene_esdf_matches_the_analytic_distance(scene):
    _, world = scene
    esdf = compute_esdf(world)
    centres = esdf.cell_centers().reshape(-1, 2)
    truth = _analytic_sdf(centres)
    near = np.abs(truth) <= 2.0
    error = np.abs(esdf.values.reshape(-1)[near] - truth[near])
    # Measured: max 0.039 m, p99 0.037 m (below a cell, as for prisms alone).
    assert error.max() <= CELL and np.percentile(error, 99) <= 0.045


def test_overhang_is_free_under_the_tabletop_and_blocked_at_its_legs(scene):
    _, world = scene
    esdf = compute_esdf(world)
    under, leg = TABLE[0], LEGS[0]
    assert esdf.distance(under) == pytest.approx(_analytic_sdf(np.array([under]))[0], abs=CELL)
    assert esdf.distance(under) > 0.3 and esdf.distance(leg) < 0
    grid = make_planning_grid(world, esdf, robot_radius=0.2, margin=0.0)
    assert grid.free[grid.to_cell(under)] and not grid.free[grid.to_cell(leg)]
    # A band up to 1 m meets the tabletop: the floor under it is blocked.
    tall = World(world.family, 0, world.bounds, world.obstacles, (0.05, 1.0))
    assert compute_esdf(tall).distance(under) < -0.3


def test_camera_sees_the_mesh_at_the_analytic_distance(scene):
    _, world = scene
    camera = DepthCameraConfig()
    X_WB = (0.0, -5.0, math.pi / 2)  # 0.45 m up, looking along +y at the crate
    depth = DepthRenderer(world, camera).render(X_WB)
    # The optical axis meets the crate's side where the ray x = 0 (local
    # frame: rotated by -yaw) enters the rectangle (slab method).
    (cx, cy), yaw, (lx, ly, _) = CRATE
    c, s = math.cos(yaw), math.sin(yaw)
    origin = np.array([c * (0.0 - cx) + s * (-5.0 - cy), -s * (0.0 - cx) + c * (-5.0 - cy)])
    direction = np.array([s, c])
    half = np.array([lx, ly]) / 2
    entry = np.max(np.minimum((-half - origin) / direction, (half - origin) / direction))
    h, w = depth.shape
    seen = depth[h // 2 - 1:h // 2 + 1, w // 2 - 1:w // 2 + 1]
    np.testing.assert_allclose(seen, entry - camera.mount_forward, atol=0.02)


def test_scene_graph_holds_every_obstacle_and_the_tabletop_above_the_robot(scene):
    _, world = scene
    scene_graph = SceneGraph()
    geometry = register_world(scene_graph, world)
    inspector = scene_graph.model_inspector()
    assert inspector.NumGeometriesWithRole(Role.kProximity) == len(world.obstacles)
    assert len(geometry.perception_ids) == len({o.tag for o in world.obstacles})
    query = scene_graph.get_query_output_port().Eval(scene_graph.CreateDefaultContext())
    # 0.3 m above the floor under the tabletop: its underside (0.71 m) is nearest.
    distances = query.ComputeSignedDistanceToPoint([*TABLE[0], 0.3])
    assert min(d.distance for d in distances) == pytest.approx(0.41, abs=1e-6)


def test_draw_world_shows_each_mesh(scene):
    _, world = scene
    axes = Figure().subplots()
    draw_world(axes, world)
    assert len(axes.collections) == sum(isinstance(o, TriangleMesh) for o in world.obstacles)


def test_world_of_a_scene_round_trips_through_json(scene, tmp_path):
    _, world = scene
    assert World.from_json(world.to_json()) == world
    save_world(world, tmp_path / "world.json")
    assert load_world(tmp_path / "world.json") == world
    assert '"height_band": [' in world.to_json() and '"type": "mesh"' in world.to_json()


@pytest.mark.parametrize("kind", ["urdf", "dmd.yaml"])
def test_urdf_and_model_directives_load_the_same_scene(scene, kind):
    folder, world = scene
    other = load_scene(folder / f"scene.{kind}")
    assert len(other.obstacles) == len(world.obstacles)
    assert sorted(o.tag for o in other.obstacles) == sorted(o.tag for o in world.obstacles)
    np.testing.assert_allclose(compute_esdf(other).values, compute_esdf(world).values, atol=1e-6)


def test_the_ground_is_implicit(tmp_path):
    plane = ("<link name='ground'><collision name='c'><geometry><plane><normal>0 0 1</normal>"
             "</plane></geometry></collision></link><link name='slab'><pose>0 0 -0.05 0 0 0"
             "</pose><collision name='c'><geometry><box><size>20 20 0.1</size></box>"
             "</geometry></collision></link>\n")
    (tmp_path / "crate.obj").write_text(_crate_obj())
    (tmp_path / "bare.sdf").write_text(_sdf(_links()))
    (tmp_path / "grounded.sdf").write_text(_sdf(_links(), ground=plane))
    assert (load_scene(tmp_path / "grounded.sdf").obstacles
            == load_scene(tmp_path / "bare.sdf").obstacles)


def _as_mesh(obstacle):
    """A prism of a procedural world as a TriangleMesh in W."""
    if isinstance(obstacle, Box):
        vertices, faces = _box_mesh(obstacle.size)
        c, s = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
        vertices = vertices @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    else:
        vertices, faces = _cylinder_mesh(obstacle.radius, obstacle.height)
    vertices = vertices + [*obstacle.center, obstacle.height / 2]
    return TriangleMesh(tuple(map(tuple, vertices.tolist())), tuple(map(tuple, faces.tolist())),
                        obstacle.tag)


@pytest.mark.parametrize("family", ["forest", "indoor"])
@pytest.mark.parametrize("as_meshes", [False, True], ids=["prisms", "meshes"])
def test_procedural_world_through_sdformat_keeps_its_esdf(family, as_meshes, tmp_path):
    world = make_world(family, 0)
    written = (World(family, 0, world.bounds, tuple(map(_as_mesh, world.obstacles)))
               if as_meshes else world)
    save_scene_sdf(written, tmp_path / f"{family}.sdf")
    loaded = load_scene(tmp_path / f"{family}.sdf", bounds=world.bounds)
    kind = TriangleMesh if as_meshes else (Box, Cylinder)
    assert len(loaded.obstacles) == len(world.obstacles)
    assert all(isinstance(o, kind) for o in loaded.obstacles)
    original = compute_esdf(world)
    error = np.abs(compute_esdf(loaded).distance(original.cell_centers()) - original.values)
    near = error[np.abs(original.values) <= 2.0]
    # Measured (forest, indoor): prisms max 0 / 0.071 m, p99 0 / 0.050 m;
    # meshes max 0.050 / 0.071 m, p99 0.013 / 0.050 m: cells whose centres lie
    # on a wall's edge, and the 32-sided prisms of the trees.
    assert near.max() <= 1.5 * CELL and np.percentile(near, 99) <= 1.2 * CELL


def test_shipped_office_loads():
    world = load_scene(SCENE_DIR / "office.sdf")
    assert world.bounds == (0.0, 0.0, 10.0, 8.0)
    tags = {o.tag: type(o) for o in world.obstacles}
    assert tags["chair"] is TriangleMesh and tags["table_top"] is TriangleMesh
    assert tags["wall"] is Box and tags["table_leg"] is Box
    esdf = compute_esdf(world)
    assert esdf.distance((5.0, 4.0)) > 1.0  # under the conference table
    assert esdf.distance((3.85, 3.35)) < 0  # its leg


_BOX = "<box><size>1 1 1</size></box>"
_VISUAL = ("<?xml version='1.0'?><sdf version='1.9'><model name='m'><static>true</static><link "
           "name='l'><visual name='v'><geometry><mesh><uri>{}</uri></mesh></geometry></visual>"
           "</link></model></sdf>")
"""A scene of one visual mesh (Drake reads collision meshes itself)."""
BAD_SCENES = [
    # (file name, SDFormat geometry or whole text, what the message says)
    ("absent.sdf", None, "not found"),
    ("scene.obj", _BOX, "must be one of .sdf, .urdf"),
    ("broken.sdf", "<?xml version='1.0'?><sdf version='1.9'><model name='m'", "XML"),
    ("missing.sdf", "<mesh><uri>nowhere.obj</uri></mesh>", "does not exist"),
    ("capsule.sdf", "<capsule><radius>0.2</radius><length>1</length></capsule>",
     "Capsule is not supported"),
    ("heightmap.sdf", "<heightmap><uri>h.png</uri><size>1 1 1</size></heightmap>", "heightmap"),
    ("empty.sdf", "<?xml version='1.0'?><sdf version='1.9'><model name='m'><static>true"
                  "</static><link name='l'/></model></sdf>", "has no geometry"),
    ("ground.sdf", "<plane><normal>0 0 1</normal><size>5 5</size></plane>", "has no geometry"),
    ("tilted.sdf", "<plane><normal>1 0 0</normal><size>5 5</size></plane>", "half space"),
    ("faceless.sdf", "<mesh><uri>faceless.obj</uri></mesh>", "empty, or not an OBJ file"),
    ("faceless_visual.sdf", _VISUAL.format("faceless.obj"), "has no faces"),
    ("badline.sdf", _VISUAL.format("badline.obj"), "line 2 is not a valid OBJ"),
    ("stl.sdf", _VISUAL.format("shape.stl"), "only .obj meshes"),
    ("far.sdf", "<box><size>1 1 1</size></box>", "must lie within 200 m"),
]


@pytest.mark.parametrize("name, text, says", BAD_SCENES, ids=[b[0] for b in BAD_SCENES])
def test_bad_scene_files_give_one_line_errors(name, text, says, tmp_path):
    (tmp_path / "faceless.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    (tmp_path / "badline.obj").write_text("v 0 0 0\nv 1 zero 0\n")
    (tmp_path / "shape.stl").write_text("solid s\nendsolid s\n")
    path = tmp_path / name
    if text is not None:
        if not text.startswith("<?xml"):
            where = {"far.sdf": (300.0, 0.0, 0.5), "ground.sdf": (0.0, 0.0, 0.0)}.get(
                name, (0.0, 0.0, 0.5))
            text = _sdf([("thing", (*where, 0.0), text)])
        path.write_text(text)
    with pytest.raises(ValueError) as error:
        load_scene(path)
    message = str(error.value)
    assert "\n" not in message and message.startswith(f"scene file {path}:")
    assert says in message


BAD_MESHES = [
    ({"vertices": [[0, 0, 0], [1, 0, 0]], "faces": [[0, 1, 0]]}, "at least 3"),
    ({"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": [[0, 1, 3]]}, "faces[0] must be"),
    ({"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": []}, "at least one"),
    ({"vertices": [[0, 0, 0], [1, 0, "z"], [0, 1, 0]], "faces": [[0, 1, 2]]}, "vertices[1]"),
    ({"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 500]], "faces": [[0, 1, 2]]}, "within 200 m"),
]


@pytest.mark.parametrize("mesh, says", BAD_MESHES)
def test_bad_meshes_and_bands_in_world_files_give_one_line_errors(mesh, says):
    data = World("hand", 0, (0.0, 0.0, 1.0, 1.0)).to_dict()
    data["obstacles"] = [{"type": "mesh", **mesh}]
    with pytest.raises(ValueError) as error:
        World.from_dict(data, where="world file w.json")
    assert "\n" not in str(error.value) and says in str(error.value)
    data["obstacles"], data["height_band"] = [], [0.5, 0.1]
    with pytest.raises(ValueError, match=r"^world file w.json: height_band must be"):
        World.from_dict(data, where="world file w.json")


def test_data_generation_takes_scene_files(tmp_path):
    out = tmp_path / "data"
    assert data_main(["generate", "--scenes", str(SCENE_DIR), "--frames", "4",
                      "--worlds-per-env", "2", "--shard-size", "2", "--out", str(out),
                      "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert [w["env"] for w in manifest["worlds"]] == ["office", "office"]
    office = load_scene(SCENE_DIR / "office.sdf")
    assert load_world(out / "worlds" / "office_001.json") == office
    depth = np.load(out / "shards" / "office_000_000.npz")["depth"]
    assert depth.shape == (2, 90, 160) and (depth > 0).any()
    assert data_main(["info", str(out)]) == 0


def test_generation_settings_hold_scenes_only_when_given():
    assert "scenes" not in GenerationSettings().to_dict()  # procedural manifests as they were
    office = load_scene(SCENE_DIR / "office.sdf")
    settings = GenerationSettings(envs=(), scenes=(office.to_json(),))
    assert settings.all_envs == ("office",) and settings.world("office", 7) == office
    assert GenerationSettings.from_dict(settings.to_dict()) == settings
    forest = World("forest", 0, office.bounds, office.obstacles, office.height_band)
    with pytest.raises(ValueError, match=r"env names repeat: \['forest', 'forest'\]"):
        GenerationSettings(envs=("forest",), scenes=(forest.to_json(),))
    small = World("closet", 0, (0.0, 0.0, 3.0, 3.0), office.obstacles[:1])
    with pytest.raises(ValueError, match="scene closet's bounds .* are too small for paths"):
        GenerationSettings(scenes=(small.to_json(),))


def test_spheres_ellipsoids_convex_hulls_and_lying_cylinders_become_meshes(tmp_path):
    (tmp_path / "crate.obj").write_text(_crate_obj())
    links = [("ball", (0.0, 0.0, 0.3, 0.0), "<sphere><radius>0.3</radius></sphere>"),
             ("egg", (2.0, 0.0, 0.2, 0.0), "<ellipsoid><radii>0.5 0.3 0.2</radii></ellipsoid>"),
             ("hull", (4.0, 0.0, 0.0, 0.0), "<mesh><uri>crate.obj</uri></mesh>"),
             ("pipe", (6.0, 0.0, 0.1, 0.0),
              "<cylinder><radius>0.1</radius><length>2</length></cylinder>")]
    text = _sdf(links).replace("<uri>", "<drake:declare_convex/><uri>")
    # Lay the pipe along y: roll it by 90 degrees.
    text = text.replace("<pose>6.0 0.0 0.1 0 0 0.0</pose>", "<pose>6.0 0.0 0.1 1.5708 0 0</pose>")
    (tmp_path / "shapes.sdf").write_text(text)
    world = load_scene(tmp_path / "shapes.sdf")
    assert all(isinstance(o, TriangleMesh) for o in world.obstacles)
    aabbs = {o.tag: np.array(o.aabb()) for o in world.obstacles}
    np.testing.assert_allclose(aabbs["ball"], [-0.3, -0.3, 0.3, 0.3], atol=1e-9)
    np.testing.assert_allclose(aabbs["egg"], [1.5, -0.3, 2.5, 0.3], atol=1e-9)
    np.testing.assert_allclose(aabbs["hull"], [3.6, -0.25, 4.4, 0.25], atol=1e-9)
    np.testing.assert_allclose(aabbs["pipe"][[1, 3]], [-1.0, 1.0], atol=1e-4)
    esdf = compute_esdf(world)
    # The pipe lies from z = 0 to 0.2 m: it blocks the band along its length.
    assert esdf.distance((6.0, 0.9)) < 0 and esdf.distance((6.0, 1.2)) > 0
    assert esdf.distance((0.0, 0.0)) < -0.2 and esdf.distance((4.0, 0.0)) < -0.2
