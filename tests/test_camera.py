import dataclasses
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from pydrake.geometry import FrameId, FramePoseVector, Role
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import DiagramBuilder

from ikap_drake.systems import (DepthCameraConfig, DepthRenderer, VehiclePoseSource,
                                add_world_and_depth_camera)
from ikap_drake.worlds import CYLINDER_SIDES, Box, Cylinder, World, make_world

BOUNDS = (-10.0, -10.0, 10.0, 10.0)


def rays_W(camera: DepthCameraConfig, X_WB):
    """Camera centre and per-pixel ray directions in W, scaled so that the
    ray parameter is the Z-depth (the camera-frame z component is 1)."""
    x, y, yaw = X_WB
    X_WC = RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.0]) @ camera.X_BC()
    cx, cy = camera.principal_point
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    f = camera.focal_length
    rays_C = np.stack(((u - cx) / f, (v - cy) / f, np.ones_like(u, dtype=float)), axis=-1)
    return X_WC.translation(), rays_C @ X_WC.rotation().matrix().T


def ray_cast(camera, X_WB, cylinders=(), wall_x=None):
    """Analytic Z-depth of ground z = 0, vertical cylinders and a wall plane
    x = wall_x (facing -x); +inf where nothing is hit within the range."""
    c, d = rays_W(camera, X_WB)
    depth = np.full(d.shape[:2], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        ground = np.where(d[..., 2] < 0, -c[2] / d[..., 2], np.inf)
        depth = np.minimum(depth, ground)
        if wall_x is not None:
            t = np.where(d[..., 0] > 0, (wall_x - c[0]) / d[..., 0], np.inf)
            depth = np.minimum(depth, np.where(c[2] + t * d[..., 2] <= 3.0, t, np.inf))
        for (px, py), radius, height in cylinders:
            ox, oy = c[0] - px, c[1] - py
            a = d[..., 0] ** 2 + d[..., 1] ** 2
            b = 2 * (ox * d[..., 0] + oy * d[..., 1])
            disc = b * b - 4 * a * (ox * ox + oy * oy - radius ** 2)
            t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
            z = c[2] + t * d[..., 2]
            hit = (disc >= 0) & (t > 0) & (z >= 0) & (z <= height)
            depth = np.minimum(depth, np.where(hit, t, np.inf))
    depth[depth > camera.depth_max] = np.inf
    depth[depth < camera.depth_min] = 0.0
    return depth


def test_camera_config_validates_and_round_trips():
    camera = DepthCameraConfig()
    assert (camera.width, camera.height, camera.horizontal_fov_deg) == (160, 90, 87.0)
    info = camera.camera_info()
    assert info.fov_x() == pytest.approx(math.radians(87.0))
    # Square pixels: the vertical field of view follows from the aspect ratio.
    assert math.tan(info.fov_y() / 2) == pytest.approx(math.tan(math.radians(43.5)) * 90 / 160)
    assert DepthCameraConfig.from_dict(camera.describe()) == camera
    with pytest.raises(ValueError, match="width must be a positive integer"):
        DepthCameraConfig(width=0)
    with pytest.raises(ValueError, match="depth_min < depth_max"):
        DepthCameraConfig(depth_min=5.0, depth_max=1.0)
    with pytest.raises(ValueError, match=r"unknown field\(s\) colour"):
        DepthCameraConfig.from_dict({"colour": True})



@pytest.mark.parametrize("depth_max", [4.0, 10.0])
def test_depth_reads_true_up_to_depth_max_and_inf_beyond(depth_max):
    # A long wall seen at an angle: its depth grows smoothly across the image.
    camera = DepthCameraConfig(depth_max=depth_max)
    wall_x = 0.4 * depth_max
    wall = Box((wall_x + 0.1, 0.0), 0.0, (0.2, 80.0, 3.0), "wall")
    X_WB = [0.0, 0.0, 0.9]
    depth = DepthRenderer(World("test", 0, BOUNDS, (wall,)), camera).render(X_WB)
    unclipped = ray_cast(dataclasses.replace(camera, depth_max=1e6), X_WB, wall_x=wall_x)
    inside = unclipped < 0.995 * depth_max
    beyond = unclipped > 1.005 * depth_max
    assert (inside & (unclipped > 0.9 * depth_max)).sum() > 50 and beyond.sum() > 50
    np.testing.assert_allclose(depth[inside], unclipped[inside], rtol=2e-3)
    assert np.isinf(depth[beyond]).all()

def test_pose_source_outputs_the_vehicle_frame_pose():
    frame_id = FrameId.get_new_id()
    system = VehiclePoseSource(frame_id)
    assert system.num_input_ports() == 1 and system.num_output_ports() == 1
    assert system.get_X_WB_input_port().get_name() == "X_WB"
    assert system.get_X_WB_input_port().size() == 3
    assert system.get_geometry_pose_output_port().get_name() == "geometry_pose"
    context = system.CreateDefaultContext()
    system.get_X_WB_input_port().FixValue(context, [1.5, -2.0, 0.8])
    poses = system.get_geometry_pose_output_port().Eval(context)
    assert isinstance(poses, FramePoseVector)
    X_WB = poses.value(frame_id)
    np.testing.assert_allclose(X_WB.translation(), [1.5, -2.0, 0.0])
    np.testing.assert_allclose(X_WB.rotation().matrix()[:2, 0], [math.cos(0.8), math.sin(0.8)])


@pytest.mark.parametrize("pitch_deg", [0.0, 6.0])  # 6 deg: the axis meets the wall first
def test_a_wall_renders_at_its_distance(pitch_deg):
    camera = DepthCameraConfig(width=64, height=36, pitch_deg=pitch_deg)
    wall = Box((3.1, 0.0), 0.0, (0.2, 12.0, 3.0), "wall")  # front face at x = 3.0
    renderer = DepthRenderer(World("test", 0, BOUNDS, (wall,)), camera)
    depth = renderer.render([0.0, 0.0, 0.0])
    centre = depth[17:19, 31:33]
    # Z-depth of the optical axis' hit point: 3 / cos(pitch).
    assert np.abs(centre - 3.0 / math.cos(math.radians(pitch_deg))).max() < 0.01
    expected = ray_cast(camera, [0.0, 0.0, 0.0], wall_x=3.0)
    finite = np.isfinite(expected) & (expected > 0)
    assert np.abs(depth[finite] - expected[finite]).max() < 0.01
    # The same scene seen from a moved and turned vehicle.
    moved = DepthRenderer(World("test", 0, BOUNDS, (Box((2.0 + 3.1 * math.cos(0.5),
                                                          -1.0 + 3.1 * math.sin(0.5)), 0.5,
                                                         (0.2, 12.0, 3.0)),)), camera)
    np.testing.assert_allclose(moved.render([2.0, -1.0, 0.5]), depth, atol=0.01)


def test_a_cylinder_silhouette_matches_an_analytic_ray_cast():
    camera = DepthCameraConfig(width=160, height=90)
    cylinders = [((4.0, 0.6), 0.5, 2.0), ((6.5, -1.5), 0.3, 1.0)]
    world = World("test", 0, BOUNDS, tuple(Cylinder(c, r, h) for c, r, h in cylinders))
    X_WB = [0.2, -0.1, 0.05]
    depth = DepthRenderer(world, camera).render(X_WB)
    expected = ray_cast(camera, X_WB, cylinders)
    ground = ray_cast(camera, X_WB)
    on_cylinder = expected < ground
    with np.errstate(invalid="ignore"):  # inf - inf where nothing is hit
        seen = np.abs(depth - expected) < 0.02
        rendered_cylinder = (np.abs(depth - ground) > 0.02) | (np.isinf(ground)
                                                               & np.isfinite(depth))
    assert on_cylinder.sum() > 400
    intersection = (on_cylinder & rendered_cylinder).sum()
    union = (on_cylinder | rendered_cylinder).sum()
    assert intersection / union > 0.97
    # Disagreements only on silhouette edges: every wrong pixel touches a
    # pixel of the other class in the analytic image.
    wrong = np.argwhere(on_cylinder != rendered_cylinder)
    padded = np.pad(on_cylinder, 1, mode="edge")
    for i, j in wrong:
        window = padded[i:i + 3, j:j + 3]
        assert window.any() and not window.all()
    assert seen[on_cylinder & rendered_cylinder].mean() > 0.98


def test_depth_is_zero_when_too_close_and_inf_without_a_return():
    camera = DepthCameraConfig(width=32, height=18, depth_min=0.5, pitch_deg=-10.0)
    wall = Box((0.5, 0.0), 0.0, (0.2, 0.6, 0.6))  # front face 0.4 m ahead, 0.6 m high
    depth = DepthRenderer(World("test", 0, BOUNDS, (wall,)), camera).render([0.0, 0.0, 0.0])
    assert (depth[8:10, 15:17] == 0).all()  # closer than depth_min
    assert np.isinf(depth[0]).all()  # camera tilted up: sky above the wall
    assert np.isfinite(depth[-1, 0])  # ground near the robot
    assert not np.isnan(depth).any()


def test_world_and_camera_builder_moves_the_body_for_collision_queries():
    world = World("test", 0, BOUNDS, (Box((2.0, 0.0), 0.0, (1.0, 1.0, 1.0)),))
    builder = DiagramBuilder()
    rig = add_world_and_depth_camera(builder, world=world,
                                     camera=DepthCameraConfig(width=16, height=9))
    builder.ExportInput(rig.get_X_WB_input_port(), "X_WB")
    builder.ExportOutput(rig.scene_graph.get_query_output_port(), "query")
    builder.ExportOutput(rig.get_depth_image_output_port(), "depth")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    query = diagram.GetOutputPort("query")
    inputs = diagram.get_input_port(0)
    inputs.FixValue(context, [0.0, 0.0, 0.0])
    assert query.Eval(context).ComputePointPairPenetration() == []
    inputs.FixValue(context, [1.7, 0.0, 1.0])  # body (radius 0.3) overlaps the box
    assert len(query.Eval(context).ComputePointPairPenetration()) == 1
    # The body has no perception role: the camera inside it sees the box.
    assert np.isfinite(diagram.GetOutputPort("depth").Eval(context).data).any()


def test_set_world_swaps_obstacles_exactly():
    camera = DepthCameraConfig(width=48, height=27)
    first = World("test", 0, BOUNDS, (Box((3.0, 0.5), 0.3, (1.0, 2.0, 1.5)),))
    second = World("test", 1, BOUNDS, (Cylinder((2.0, -0.4), 0.4, 2.0),
                                       Cylinder((5.0, 1.0), 0.3, 2.0)))
    renderer = DepthRenderer(first, camera)
    X_WB = [0.1, 0.0, 0.05]
    seen_first = renderer.render(X_WB)
    renderer.set_world(second)
    np.testing.assert_array_equal(renderer.render(X_WB), DepthRenderer(second, camera).render(X_WB))
    assert not np.array_equal(renderer.render(X_WB), seen_first)
    renderer.set_world(World("test", 2, BOUNDS))  # ground only
    np.testing.assert_allclose(renderer.render(X_WB), ray_cast(camera, X_WB), atol=0.01)


def test_merged_perception_meshes_render_as_the_primitives():
    """The camera sees a world's obstacles as one prism mesh per tag; boxes
    (a garage) render as the same obstacles registered as Drake Box
    primitives, to float rounding."""
    world = make_world("garage", 0, size=30.0)
    camera = DepthCameraConfig()
    merged = DepthRenderer(world, camera)
    primitives = DepthRenderer(world, camera, merge_obstacles=False)
    tags = {obstacle.tag for obstacle in world.obstacles}
    for renderer, seen in ((merged, len(tags)), (primitives, len(world.obstacles))):
        scene_graph = renderer._scene_graph
        inspector = scene_graph.get_query_output_port().Eval(
            scene_graph.GetMyContextFromRoot(renderer._context)).inspector()
        assert inspector.NumGeometriesWithRole(Role.kPerception) == 1 + seen
    poses = [[x, 0.3 * x, 0.3 * x] for x in np.linspace(-10.0, 10.0, 12)]
    a = np.stack([merged.render(X_WB) for X_WB in poses])
    b = np.stack([primitives.render(X_WB) for X_WB in poses])
    hit_a, hit_b = np.isfinite(a) & (a > 0), np.isfinite(b) & (b > 0)
    assert (hit_a != hit_b).mean() < 1e-4
    both = hit_a & hit_b
    assert both.mean() > 0.3
    assert np.abs(a[both] - b[both]).max() < 1e-3  # m


def test_a_cylinders_prism_has_its_footprint_area():
    from ikap_drake.worlds._scene import _footprint
    for radius in (0.1, 0.6):
        ring = _footprint(Cylinder((1.0, -2.0), radius, 2.0)) - (1.0, -2.0)
        x, y = ring.T
        area = 0.5 * (x @ np.roll(y, -1) - y @ np.roll(x, -1))  # shoelace, counter-clockwise
        assert len(ring) == CYLINDER_SIDES
        assert area == pytest.approx(math.pi * radius ** 2, rel=1e-12)


def test_a_forests_cylinders_render_as_an_analytic_ray_cast():
    """The trees and rocks of a forest, seen as prisms of CYLINDER_SIDES
    sides, match an analytic ray cast of the true cylinders: within 12 mm
    (p99) off their silhouettes, on nearly every pixel."""
    forest = make_world("forest", 0, size=30.0)
    world = dataclasses.replace(forest, obstacles=tuple(
        o for o in forest.obstacles if isinstance(o, Cylinder)))
    cylinders = [(o.center, o.radius, o.height) for o in world.obstacles]
    camera = DepthCameraConfig()
    renderer = DepthRenderer(world, camera)
    poses = [[x, 0.3 * x, 0.3 * x] for x in np.linspace(-10.0, 10.0, 12)]
    depth = np.stack([renderer.render(X_WB) for X_WB in poses])
    expected = np.stack([ray_cast(camera, X_WB, cylinders) for X_WB in poses])
    hit, hit_expected = np.isfinite(depth) & (depth > 0), np.isfinite(expected) & (expected > 0)
    assert (hit != hit_expected).mean() < 5e-3
    error = np.abs(depth[hit & hit_expected] - expected[hit & hit_expected])
    interior = error[error < 0.2]  # the rest: silhouette pixels, another obstacle behind
    assert len(interior) > 0.99 * len(error) and len(error) > 0.5 * depth.size
    assert np.percentile(interior, 99) < 0.012  # m


_GL_IN_CHILD = """
import hashlib, os, sys, numpy as np
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
from ikap_drake.worlds import Cylinder, World
cylinders = [((4.0, 0.6), 0.5, 2.0), ((6.5, -1.5), 0.3, 1.0)]
world = World("test", 0, (-10.0, -10.0, 10.0, 10.0), tuple(Cylinder(c, r, h) for c, r, h in cylinders))
depth = DepthRenderer(world, DepthCameraConfig(render_engine="gl")).render([0.2, -0.1, 0.05])
np.save(sys.argv[1], depth)
print(os.environ.get("LP_NUM_THREADS"), hashlib.sha256(depth.tobytes()).hexdigest())
try:
    DepthRenderer(world, DepthCameraConfig())
except ValueError as error:
    print(error)
"""


def _render_in_child(code, *args, lp_num_threads=None, display=None):
    """Runs ``code`` with ``args`` in a fresh process (``LP_NUM_THREADS`` as
    given, else unset; ``DISPLAY`` as given, ``""`` unset, None inherited);
    returns its stdout lines."""
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    if display == "":
        env.pop("DISPLAY", None)
    elif display is not None:
        env["DISPLAY"] = display
    if lp_num_threads is not None:
        env["LP_NUM_THREADS"] = lp_num_threads
    done = subprocess.run([sys.executable, "-c", code, *map(str, args)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines()


def _gl_in_child(display, images_file, lp_num_threads=None):
    """Renders the two-cylinder scene with RenderEngineGl in a fresh process;
    returns (its stdout lines)."""
    return _render_in_child(_GL_IN_CHILD, images_file, lp_num_threads=lp_num_threads,
                            display=display)


_VTK_IN_CHILD = """
import hashlib, os, sys
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
from ikap_drake.worlds import make_world
camera = DepthCameraConfig(width=int(sys.argv[1]), height=int(sys.argv[2]))
depth = DepthRenderer(make_world("forest", 0, size=12.0), camera).render([0.0, 0.0, 0.3])
print(os.environ.get("LP_NUM_THREADS"), hashlib.sha256(depth.tobytes()).hexdigest())
"""


def test_a_small_vtk_frame_draws_in_the_calling_thread_with_the_pools_images():
    def child(width, height, lp_num_threads=None):
        return _render_in_child(_VTK_IN_CHILD, width, height,
                                lp_num_threads=lp_num_threads)[0].split()

    threads, image = child(160, 90)
    pool_threads, pool_image = child(160, 90, lp_num_threads="2")
    assert (threads, pool_threads) == ("0", "2") and image == pool_image
    assert child(640, 360)[0] == "None"  # a larger frame keeps llvmpipe's pool


def test_the_gl_engine_renders_the_analytic_ray_cast_and_vtk_depth(x_display, tmp_path):
    camera = DepthCameraConfig(width=160, height=90)
    cylinders = [((4.0, 0.6), 0.5, 2.0), ((6.5, -1.5), 0.3, 1.0)]
    world = World("test", 0, BOUNDS, tuple(Cylinder(c, r, h) for c, r, h in cylinders))
    X_WB = [0.2, -0.1, 0.05]
    lines = _gl_in_child(x_display, tmp_path / "gl.npy")
    pool_lines = _gl_in_child(x_display, tmp_path / "gl_pool.npy", lp_num_threads="2")
    # A small GL frame draws in llvmpipe's calling thread unless told
    # otherwise, with the same images as its thread pool.
    assert lines[0].split()[0] == "0" and pool_lines[0].split()[0] == "2"
    assert lines[0].split()[1] == pool_lines[0].split()[1]
    # A process that started RenderEngineGl refuses RenderEngineVtk (Mesa would abort it).
    assert "already started render_engine='gl'" in lines[1]
    gl = np.load(tmp_path / "gl.npy")
    vtk = DepthRenderer(world, camera).render(X_WB)
    expected, ground = ray_cast(camera, X_WB, cylinders), ray_cast(camera, X_WB)
    on_cylinder = expected < ground
    with np.errstate(invalid="ignore"):
        rendered_cylinder = (np.abs(gl - ground) > 0.02) | (np.isinf(ground) & np.isfinite(gl))
    assert (on_cylinder & rendered_cylinder).sum() / (on_cylinder | rendered_cylinder).sum() > 0.97
    hit_gl, hit_vtk = np.isfinite(gl) & (gl > 0), np.isfinite(vtk) & (vtk > 0)
    both = hit_gl & hit_vtk
    assert np.mean(hit_gl != hit_vtk) < 0.002
    assert np.abs(gl[both] - vtk[both]).max() < 1e-4


_GL_ON_PRIVATE_XVFB = """
import hashlib, os, sys
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
from ikap_drake.systems import _x_display
from ikap_drake.worlds import Cylinder, World
cylinders = [((4.0, 0.6), 0.5, 2.0), ((6.5, -1.5), 0.3, 1.0)]
world = World("test", 0, (-10.0, -10.0, 10.0, 10.0), tuple(Cylinder(c, r, h) for c, r, h in cylinders))
depth = DepthRenderer(world, DepthCameraConfig(render_engine="gl")).render([0.2, -0.1, 0.05])
print(os.environ["DISPLAY"], _x_display._private_server[1].pid,
      hashlib.sha256(depth.tobytes()).hexdigest(), flush=True)
os._exit(0)  # no interpreter shutdown: the server must end with the connection
"""


def _has_exited(pid: int) -> bool:
    """True once process ``pid`` is gone or a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def test_a_gl_camera_without_display_starts_a_private_xvfb_that_ends_with_it(x_display,
                                                                             tmp_path):
    expected = _gl_in_child(x_display, tmp_path / "gl.npy")[0].split()[1]
    display, pid, image = _render_in_child(_GL_ON_PRIVATE_XVFB, display="")[0].split()
    assert display.startswith(":") and image == expected
    deadline = time.monotonic() + 10
    while not _has_exited(int(pid)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _has_exited(int(pid)), "the private Xvfb outlived the process drawing on it"


_GL_WITHOUT_XVFB = """
import os
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
os.environ["PATH"] = ""  # no Xvfb to start
try:
    DepthRenderer(None, DepthCameraConfig(render_engine="gl"))
except ValueError as error:
    print(error)
print(os.environ.get("DISPLAY"))
"""


def test_the_gl_engine_needs_a_display_and_no_other_engine_in_the_process(monkeypatch):
    error, display = _render_in_child(_GL_WITHOUT_XVFB, display="")
    assert error.startswith("DepthCameraConfig: render_engine='gl': RenderEngineGl draws "
                            "through an X display: DISPLAY is not set and Xvfb")
    assert "apt-get install xvfb" in error and display == "None"
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    DepthRenderer(None, DepthCameraConfig())  # this process runs RenderEngineVtk
    monkeypatch.setenv("DISPLAY", ":0")
    with pytest.raises(ValueError, match="render_engine='gl' in a process that already "
                                         "started render_engine='vtk'"):
        DepthRenderer(None, DepthCameraConfig(render_engine="gl"))
    with pytest.raises(ValueError, match="render_engine must be one of 'vtk', 'gl', got 'egl'"):
        DepthCameraConfig(render_engine="egl")
