"""The closed-loop Diagram, the episode runner and their outputs."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
import torch
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from ikap_drake.diagrams import (ClosedLoopConfig, EpisodeResult, PlantConfig,
                                 build_closed_loop, plan_deviation, plot_episode, run_episode,
                                 replay_camera, save_meshcat_replay)
from ikap_drake.planning import Planner, PlannerNetwork, preset
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems import (DepthCameraConfig, MonitorConfig, MpcTrackerConfig, Outcome,
                                ReferencePath, ScriptedPlanner)
from ikap_drake.worlds import Box, Cylinder, World

UNLIMITED_DUBINS = PlantConfig(DEFAULT_PROFILE.replace(model="dubins"), turning_limit=False)

ROOT = Path(__file__).resolve().parents[1]
EMPTY = World("empty", 0, (-10.0, -10.0, 10.0, 10.0))
WALL = World("wall", 0, (-10.0, -10.0, 10.0, 10.0),
             (Box((4.0, 0.0), 0.0, (0.2, 6.0, 1.0), "wall"),))
SMALL_CAMERA = DepthCameraConfig(width=64, height=36)


@pytest.mark.parametrize("plant", ["dubins", "bicycle"])
@pytest.mark.parametrize("controller", ["pid", "mpc"])
def test_obstacle_free_loop_reaches_the_goal(controller, plant):
    config = ClosedLoopConfig(controller=controller,
                              plant=PlantConfig.from_profile(DEFAULT_PROFILE, plant),
                              camera=SMALL_CAMERA)
    loop = build_closed_loop(world=EMPTY, config=config)
    result = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[6.0, 3.0], max_time=20.0)
    assert result.outcome is Outcome.REACHED_GOAL, result.reason
    assert result.goal_distance() <= 0.5 + 0.05
    assert 5.0 < result.time < 10.0  # 6.7 m at the scripted 1 m/s
    # What was recorded: 10 Hz plans, 50 Hz inputs and poses.
    assert len(result.plans) == pytest.approx(result.time / 0.1 + 1, abs=1)
    np.testing.assert_allclose(np.diff(result.input_times), 0.02, atol=1e-9)
    assert result.path.shape[1] == 3 and result.inputs.shape[1] == 2
    np.testing.assert_allclose(result.path[0], [0.0, 0.0, 0.0])
    summary = json.loads(json.dumps(result.summary()))
    assert summary["outcome"] == "reached_goal" and summary["success"]
    assert summary["timings"]["controller"] > 0
    assert json.loads(result.to_json())["config"]["controller"] == controller


def _bits(result: EpisodeResult) -> tuple:
    """What an episode computed and recorded, as exact bytes (wall times aside)."""
    arrays = (result.times, result.path, result.input_times, result.inputs,
              *(plan.X_WP for plan in result.plans))
    return (result.outcome, result.reason, result.recoveries,
            np.array([result.time, *(p.start_time for p in result.plans),
                      *(p.dt for p in result.plans), *result.collision_probabilities]).tobytes(),
            *(np.ascontiguousarray(a).tobytes() for a in arrays))


@pytest.mark.parametrize("controller", ["pid", "mpc"])
def test_a_reused_loop_repeats_an_episode_bit_for_bit(controller):
    config = ClosedLoopConfig(controller=controller, camera=SMALL_CAMERA)
    reach = dict(X_WB_start=[0.0, 2.0, 0.0], p_WG=[2.0, 3.0], max_time=10.0)
    crash = dict(X_WB_start=[0.0, 0.0, 0.0], p_WG=[8.0, 0.0], max_time=10.0)
    fresh = build_closed_loop(world=WALL, config=config)
    alone = run_episode(fresh, **reach)
    loop = build_closed_loop(world=WALL, config=config)
    first, again = run_episode(loop, **reach), run_episode(loop, **reach)
    other = run_episode(loop, **crash)
    after_other = run_episode(loop, **reach)
    assert alone.outcome is Outcome.REACHED_GOAL and other.outcome is Outcome.COLLISION
    assert len(alone.plans) > 10
    assert _bits(first) == _bits(alone) == _bits(again) == _bits(after_other)
    # Profiling stays on the systems, zeroed by each episode.
    assert loop.controller.timer.count == fresh.controller.timer.count > 0
    if controller == "mpc":
        assert loop.controller.cold_solves == fresh.controller.cold_solves == 1


@pytest.mark.parametrize("collision_check", ["esdf", "scene_graph"])
def test_driving_into_a_wall_ends_as_a_collision(collision_check):
    config = ClosedLoopConfig(controller="pid", plant=UNLIMITED_DUBINS,
                              collision_check=collision_check, camera=SMALL_CAMERA)
    loop = build_closed_loop(world=WALL, config=config)
    result = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[8.0, 0.0], max_time=20.0)
    assert result.outcome is Outcome.COLLISION, result.reason
    # The robot's disc (0.3 m) touches the wall face (x = 3.9) at x = 3.6.
    assert result.path[-1, 0] == pytest.approx(3.6, abs=0.05)


def connections_by_name(diagram):
    return {(dst.get_name(), dst.get_input_port(i).get_name()):
            (src.get_name(), src.get_output_port(j).get_name())
            for (dst, i), (src, j) in diagram.connection_map().items()}


def test_swapping_the_controller_changes_only_that_block():
    loops = {name: build_closed_loop(world=EMPTY, config=ClosedLoopConfig(controller=name))
             for name in ("pid", "mpc")}
    systems = {name: {s.get_name(): type(s).__name__ for s in loop.diagram.GetSystems()}
               for name, loop in loops.items()}
    assert systems["pid"].keys() == systems["mpc"].keys()
    differing = {n for n in systems["pid"] if systems["pid"][n] != systems["mpc"][n]}
    assert differing == {"controller"}
    assert systems["pid"]["controller"] == "PidTracker"
    assert systems["mpc"]["controller"] == "MpcTracker"
    assert connections_by_name(loops["pid"].diagram) == connections_by_name(loops["mpc"].diagram)
    # The plant swaps the same way.
    bicycle = build_closed_loop(world=EMPTY, config=ClosedLoopConfig(
        controller="pid", plant=PlantConfig(DEFAULT_PROFILE)))
    assert connections_by_name(bicycle.diagram) == connections_by_name(loops["pid"].diagram)


def test_full_loop_with_camera_and_network_has_no_algebraic_loop():
    torch.manual_seed(0)
    world = World("trees", 0, (-10.0, -10.0, 10.0, 10.0),
                  tuple(Cylinder((4.0 + i, y), 0.3, 2.0, "tree") for i, y in
                        ((0, 1.5), (1, -1.5), (2, 2.0))))
    monitor = MonitorConfig(goal_tolerance=None, deadlock_window=None, untrackable_duration=None)
    config = ClosedLoopConfig(controller="mpc", camera=SMALL_CAMERA, monitor=monitor,
                              collision_check="none")
    loop = build_closed_loop(world=world, planner=Planner(PlannerNetwork(preset("cpu"))),
                             config=config)
    result = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[9.0, 0.0], max_time=0.55)
    assert result.outcome is Outcome.TIMEOUT and result.time == pytest.approx(0.55)
    assert [p.start_time for p in result.plans] == pytest.approx(np.arange(6) * 0.1)
    # The camera renders only when the planner samples it, once per plan.
    assert loop.planner.render_timer.count == 6 == loop.planner.network_timer.count
    assert all(0.0 <= p <= 1.0 for p in result.collision_probabilities)
    assert all(result.timings[k] > 0 for k in ("render", "network", "controller"))


class _ScheduleProbe(LeafSystem):
    """Records, at 50 Hz, the start time of the plan a controller would see."""

    def __init__(self):
        super().__init__()
        self.port = self.DeclareAbstractInputPort("reference_path", Value(ReferencePath.empty()))
        self.DeclarePeriodicDiscreteUpdateEvent(0.02, 0.0, self._update)
        self.DeclareDiscreteState(1)
        self.seen = []

    def _update(self, context, state):
        self.seen.append((context.get_time(), self.port.Eval(context).start_time))


def test_a_controller_update_at_a_planning_instant_sees_the_new_plan():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource
    builder = DiagramBuilder()
    planner = builder.AddSystem(ScriptedPlanner(period=0.1))
    probe = builder.AddSystem(_ScheduleProbe())
    for port, value in ((planner.get_state_input_port(), [0.0, 0.0, 0.0]),
                        (planner.get_goal_input_port(), [5.0, 0.0])):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(), port)
    builder.Connect(planner.get_reference_path_output_port(), probe.port)
    Simulator(builder.Build()).AdvanceTo(0.61)
    plans = [0.1 * m for m in range(7)]  # Drake's event times: offset + m * period
    for time, start_time in probe.seen:
        # The newest plan made at or before this instant, the same one included.
        assert start_time == max(p for p in plans if p <= time)
    assert sum(time in plans for time, _ in probe.seen) >= 3  # coinciding instants occur


def test_plan_once_and_track_it():
    config = ClosedLoopConfig(controller="mpc", planner_period=None,
                              monitor=MonitorConfig(goal_tolerance=None), camera=SMALL_CAMERA)
    planner = ScriptedPlanner(path_W=[[0.0, 0.0], [3.0, 0.0], [6.0, 2.0]], period=None)
    loop = build_closed_loop(world=EMPTY, planner=planner, config=config)
    result = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[6.0, 2.0], max_time=2.5)
    assert len(result.plans) == 1
    times, error = result.deviation(0)
    assert times[0] == 0.0 and times[-1] == pytest.approx(2.5)
    assert error.mean() < 0.05  # a feasible plan, tracked by the MPC
    assert result.summary()["first_plan_deviation"]["mean"] == pytest.approx(error.mean())


def test_plan_deviation_hand_cases():
    plan = ReferencePath(np.stack((np.arange(11) * 0.1, np.zeros(11), np.zeros(11)), -1), 1.0,
                         0.1)
    times = 0.9 + 0.02 * np.arange(70)
    exact = np.stack((np.clip(times - 1.0, 0.0, 1.0), np.zeros_like(times)), -1)
    t, error = plan_deviation(plan, times, exact)
    assert t.min() >= 1.0 - 1e-9 and t.max() <= 2.0 + 1e-9 and len(t) == 51
    np.testing.assert_allclose(error, 0.0, atol=1e-12)
    _, error = plan_deviation(plan, times, exact + [0.0, 0.25])  # a known offset
    np.testing.assert_allclose(error, 0.25)
    late = np.stack((np.clip(times - 1.2, 0.0, 1.0), np.zeros_like(times)), -1)
    _, error = plan_deviation(plan, times, late)
    assert error.max() == pytest.approx(0.2)  # 0.2 s behind at 1 m/s ...
    _, error = plan_deviation(plan, times, late, matching="closest")
    np.testing.assert_allclose(error, 0.0, atol=1e-12)  # ... but on the path
    with pytest.raises(ValueError, match="matching"):
        plan_deviation(plan, times, exact, matching="nearest")
    with pytest.raises(ValueError, match="path"):
        plan_deviation(plan, times, exact[:5])


def test_config_round_trip_and_bad_arguments():
    config = ClosedLoopConfig(controller="pid", plant=PlantConfig.from_profile(
        DEFAULT_PROFILE, "dubins", turning_radius=2.0),
                              mpc=MpcTrackerConfig(horizon=12), planner_period=None)
    again = ClosedLoopConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert again == config
    with pytest.raises(ValueError, match="controller"):
        ClosedLoopConfig(controller="lqr")
    with pytest.raises(ValueError, match="model must be one of dubins, bicycle"):
        PlantConfig.from_dict({"kind": "tank"})
    with pytest.raises(ValueError, match="the bicycle needs its turning radius"):
        PlantConfig.from_dict({"kind": "bicycle", "turning_radius": None})
    with pytest.raises(ValueError, match=r"unknown field\(s\) controler"):
        ClosedLoopConfig.from_dict({"controler": "pid"})
    with pytest.raises(ValueError, match="mpc"):
        ClosedLoopConfig.from_dict({"mpc": {"horizont": 3}})
    loop = build_closed_loop(world=EMPTY, config=ClosedLoopConfig(controller="pid"))
    with pytest.raises(ValueError, match="X_WB_start"):
        run_episode(loop, X_WB_start=[0.0, 0.0], p_WG=[1.0, 1.0])
    with pytest.raises(ValueError, match="max_time"):
        run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[1.0, 1.0], max_time=-1.0)
    with pytest.raises(ValueError, match="meshcat"):
        run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[1.0, 1.0], record=True)
    with pytest.raises(ValueError, match="planner"):
        build_closed_loop(world=EMPTY, planner="iplanner")


@pytest.fixture(scope="module")
def wall_episode():
    config = ClosedLoopConfig(controller="pid", plant=UNLIMITED_DUBINS,
                              camera=SMALL_CAMERA)
    loop = build_closed_loop(world=WALL, config=config)
    return run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[8.0, 0.0], max_time=20.0)


def test_top_down_png(tmp_path, wall_episode: EpisodeResult):
    path = plot_episode(wall_episode, WALL, tmp_path / "sub" / "episode.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert not list(path.parent.glob(".*.tmp"))  # atomic: no temporary left
    with pytest.raises(ValueError, match="plans_every"):
        plot_episode(wall_episode, WALL, tmp_path / "x.png", plans_every=0)


def test_meshcat_live_view_and_html_replay(tmp_path):
    try:
        from pydrake.geometry import StartMeshcat
        meshcat = StartMeshcat()
    except Exception as error:  # no free port or no network stack here
        pytest.skip(f"Meshcat could not start: {error}")
    config = ClosedLoopConfig(controller="pid", camera=SMALL_CAMERA)
    loop = build_closed_loop(world=WALL, config=config, meshcat=meshcat)
    result = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[2.0, 1.0], max_time=10.0,
                         record=True)
    assert result.outcome is Outcome.REACHED_GOAL
    assert meshcat.HasPath("/reference_path")  # the live plan
    html = save_meshcat_replay(loop, result, tmp_path / "replay.html").read_text()
    assert html.startswith("<!DOCTYPE html>") and "meshcat" in html.lower()
    assert len(html) > 100_000  # the viewer and the recorded scene are inlined


def test_a_reused_loop_draws_each_episodes_plan():
    """Plans made once, at t = 0: the second episode's plan shares the first's
    start time, and must be drawn all the same."""
    try:
        from pydrake.geometry import StartMeshcat
        meshcat = StartMeshcat()
    except Exception as error:  # no free port or no network stack here
        pytest.skip(f"Meshcat could not start: {error}")
    config = ClosedLoopConfig(controller="pid", planner_period=None, camera=SMALL_CAMERA)
    loop = build_closed_loop(world=EMPTY, planner=ScriptedPlanner(period=None), config=config,
                             meshcat=meshcat)
    run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[5.0, 0.0], max_time=0.3)
    assert meshcat.HasPath("/reference_path")
    meshcat.Delete("/reference_path")
    run_episode(loop, X_WB_start=[0.0, 1.0, 0.0], p_WG=[5.0, 1.0], max_time=0.3)
    assert meshcat.HasPath("/reference_path")


def test_the_replay_camera_frames_the_driven_path():
    path = np.array([[0.0, 0.0], [6.0, 2.0], [10.0, -4.0]])
    p_WC, p_WT = replay_camera(path, margin=3.0)
    assert np.allclose(p_WT, [5.0, -1.0, 0.0])
    view = (p_WT - p_WC) / np.linalg.norm(p_WT - p_WC)
    assert p_WC[2] > 0 and p_WC[0] < p_WT[0] and p_WC[1] < p_WT[1]  # above, from the south-west
    corners = [[x, y, 0.0] for x in (-3.0, 13.0) for y in (-7.0, 5.0)]
    for corner in corners:  # the margin box lies inside the 75-degree view cone
        ray = (np.array(corner) - p_WC) / np.linalg.norm(np.array(corner) - p_WC)
        assert np.degrees(np.arccos(np.clip(ray @ view, -1, 1))) < 37.5


def _browser():
    return next((shutil.which(name) for name in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(name)), None)


@pytest.mark.skipif(_browser() is None, reason="no chromium on PATH (Debian: apt-get install "
                                               "chromium), so the replay is not opened in a "
                                               "browser")
def test_the_replay_opens_on_the_course_in_headless_chromium(tmp_path):
    """(~15 s: an episode, then chromium renders the HTML with WebGL.)"""
    try:
        from pydrake.geometry import StartMeshcat
        meshcat = StartMeshcat()
    except Exception as error:  # no free port or no network stack here
        pytest.skip(f"Meshcat could not start: {error}")
    loop = build_closed_loop(world=WALL, config=ClosedLoopConfig(controller="pid",
                                                                 camera=SMALL_CAMERA),
                             meshcat=meshcat)
    result = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[2.0, 1.0], max_time=10.0,
                         record=True)
    html = save_meshcat_replay(loop, result, tmp_path / "replay.html")
    screenshot = tmp_path / "replay.png"
    subprocess.run([_browser(), "--headless", "--no-sandbox", "--disable-gpu",
                    "--disable-dev-shm-usage", "--no-first-run",
                    f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={screenshot}",
                    "--window-size=800,600", "--virtual-time-budget=15000",
                    html.resolve().as_uri()],
                   capture_output=True, timeout=180, check=True)
    image = matplotlib.image.imread(screenshot)[:, :, :3]
    assert image.std() > 0.05  # not blank
    red, green, blue = image[..., 0], image[..., 1], image[..., 2]
    robot = (red > 0.8) & (green > 0.3) & (green < 0.7) & (blue < 0.3)  # the orange vehicle
    assert robot.sum() > 30, "the vehicle is not in view"


def test_example_script_runs_and_writes_results(tmp_path):
    script = ROOT / "examples" / "forest_closed_loop.py"
    help_text = subprocess.run([sys.executable, str(script), "--help"], capture_output=True,
                               text=True, check=True).stdout
    assert "--planner" in help_text and "--controllers" in help_text
    bad = subprocess.run([sys.executable, str(script), "--planner", "missing.pt"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--planner" in bad.stderr
    subprocess.run([sys.executable, str(script), "--world-size", "12", "--min-distance", "5",
                    "--max-time", "20", "--out", str(tmp_path)], capture_output=True,
                   text=True, check=True)
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["episodes"]) == {"pid", "mpc"}
    for controller, episode in results["episodes"].items():
        assert episode["summary"]["outcome"] == "reached_goal"
        assert (tmp_path / f"{controller}.png").stat().st_size > 10_000
    assert "| pid |" in (tmp_path / "results.md").read_text()


def test_benchmark_script_prints_a_table_and_json(tmp_path):
    output = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "closed_loop.py"), "--duration", "0.5",
         "--repeats", "1", "--world-size", "10", "--controllers", "pid"],
        capture_output=True, text=True, check=True).stdout
    summary = json.loads(output.strip().splitlines()[-1])
    assert summary["benchmark"] == "closed_loop"
    assert set(summary["rows"]) == {"pid + scripted planner (baseline)",
                                    "pid + cpu planner + depth"}
    assert all(row["realtime_factor"] > 0 for row in summary["rows"].values())
    # Nothing ends an episode early: every row simulates the whole duration.
    assert all(row["simulated_seconds"] == [0.5] for row in summary["rows"].values())
    assert "| pid + cpu planner + depth |" in output
