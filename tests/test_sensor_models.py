"""The sensor and estimation models: depth noise against the stereo error's
closed form, latency as a time shift, odometry drift against the random
walk's variance, and their configs."""

import math

import numpy as np
import pytest
import yaml
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.systems.sensors import ImageDepth32F
from pydrake.trajectories import PiecewisePolynomial

from ikap_drake.diagrams import (CLOSED_LOOP_NAMES, SENSOR_MODEL_NAMES, ClosedLoopConfig,
                                 PlantConfig, Scenario, add_camera_and_planner,
                                 build_closed_loop, run_episode)
from ikap_drake.diagrams.__main__ import _load, _parser
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems import (SENSOR_PRESETS, DepthCameraConfig, DepthNoise, DepthNoiseConfig,
                                LatencyConfig, MonitorConfig, OdometryDrift,
                                OdometryDriftConfig, ScriptedPlanner, add_depth_noise,
                                depth_frame_key)
from ikap_drake.worlds import World

D435I = SENSOR_PRESETS["realsense_d435i"]
FB = D435I.focal_length_px * D435I.baseline
EMPTY = World("empty", 0, (-10.0, -10.0, 10.0, 10.0))
TINY_CAMERA = DepthCameraConfig(width=32, height=18)
FREE_DUBINS = PlantConfig(DEFAULT_PROFILE.replace(model="dubins"), turning_limit=False)
NO_END = MonitorConfig(goal_tolerance=None, deadlock_window=None, untrackable_duration=None)


def noisy(depth, config=D435I, time=0.1):
    return add_depth_noise(np.asarray(depth, dtype=np.float32), config,
                           depth_frame_key(config.seed, time))


@pytest.mark.parametrize("z", [1.5, 4.0])
def test_the_depth_error_on_a_plane_has_the_stereo_closed_form_std(z):
    measured = noisy(np.full((300, 300), z))
    error = measured[measured > 0] - z
    # sigma_z = z^2 sigma_d / (f b), with the quantisation's uniform error
    # (step^2 / 12) added to the disparity's variance.
    sigma_d = math.hypot(D435I.subpixel_std_px, D435I.disparity_step_px / math.sqrt(12))
    expected = z ** 2 * sigma_d / FB
    assert expected == pytest.approx(float(D435I.depth_std(z)), rel=0.01)
    assert error.std() == pytest.approx(expected, rel=0.04)  # 90,000 samples: 0.3 % s.e.
    assert abs(error.mean()) < 0.05 * expected + 1e-4


def test_disparities_are_quantised_to_the_disparity_step():
    measured = noisy(np.linspace(0.5, 6.0, 200 * 200).reshape(200, 200))
    steps = FB / measured[(measured > 0) & np.isfinite(measured)] / D435I.disparity_step_px
    assert np.abs(steps - np.round(steps)).max() < 1e-3
    distinct = np.unique(np.round(steps))
    assert np.diff(distinct).min() == 1  # neighbouring levels one step apart


def test_nothing_reads_below_the_min_range_or_beyond_the_max_range():
    near = noisy(np.full((100, 100), 0.2))
    assert (near == 0).all()  # too close
    for z in (0.27, 0.28, 0.29, 9.9):
        measured = noisy(np.full((100, 100), z))
        finite = measured[np.isfinite(measured) & (measured > 0)]
        assert finite.min(initial=math.inf) >= D435I.min_range
        assert finite.max(initial=0.0) <= D435I.max_range
    assert np.isinf(noisy(np.full((100, 100), 9.9))).any()  # noise past max_range
    clean = np.array([[0.0, np.inf, 2.0]], dtype=np.float32)
    assert noisy(clean)[0, 0] == 0 and np.isinf(noisy(clean)[0, 1])  # kept as reported


def test_holes_and_flying_pixels_live_in_the_edge_band_at_their_rates():
    config = D435I.replace(subpixel_std_px=0.0, disparity_step_px=0.0, dropout_probability=0.0,
                           hole_probability=0.3, flying_probability=0.4)
    depth = np.full((3000, 8), 1.0, dtype=np.float32)
    depth[:, 4:] = 3.0  # a step: 33.7 px to 11.2 px of disparity
    measured = noisy(depth, config)
    band = np.zeros(depth.shape, bool)
    band[:, 3:5] = True
    np.testing.assert_allclose(measured[~band], depth[~band], rtol=1e-6)
    inside = measured[band]
    holes = inside == 0
    flying = (inside > 1.0 + 1e-4) & (inside < 3.0 - 1e-4)
    assert inside[~holes].min() >= 1.0 - 1e-6 and inside[~holes].max() <= 3.0 + 1e-6
    n = inside.size
    for count, p in ((holes.sum(), 0.3), (flying.sum(), 0.7 * 0.4)):
        assert abs(count - n * p) < 4 * math.sqrt(n * p * (1 - p))
    dropouts = noisy(np.full((200, 200), 2.0), D435I.replace(dropout_probability=0.05)) == 0
    assert abs(dropouts.mean() - 0.05) < 4 * math.sqrt(0.05 * 0.95 / dropouts.size)


def test_the_noise_of_a_frame_is_a_function_of_the_seed_and_its_time():
    depth = np.full((40, 60), 2.0)
    assert np.array_equal(noisy(depth, time=0.3), noisy(depth, time=0.3))
    assert not np.array_equal(noisy(depth, time=0.3), noisy(depth, time=0.4))
    assert not np.array_equal(noisy(depth, D435I.replace(seed=1)), noisy(depth))
    block = DepthNoise("realsense_d435i")
    context = block.CreateDefaultContext()
    image = ImageDepth32F(60, 40)
    image.mutable_data[:, :, 0] = 2.0
    block.get_input_port().FixValue(context, image)
    context.SetTime(0.3)
    out = block.get_output_port().Eval(context).data[:, :, 0]
    assert np.array_equal(out, noisy(depth, time=0.3))


def _straight_loop(latency=None, period=None, controller="pid"):
    config = ClosedLoopConfig(controller=controller, plant=FREE_DUBINS, camera=TINY_CAMERA,
                              monitor=NO_END, collision_check="none", latency=latency)
    loop = build_closed_loop(world=EMPTY, planner=ScriptedPlanner(period=period), config=config)
    return run_episode(loop, X_WB_start=[0.0, 0.0, 0.3], p_WG=[6.0, 2.0], max_time=2.0)


def test_a_100ms_compute_latency_shifts_the_executed_path_by_100ms():
    clean = _straight_loop()
    late = _straight_loop(LatencyConfig(sensor_latency=0.0, compute_latency=0.1))
    shift = 5  # 0.1 s of 0.02 s samples
    np.testing.assert_array_equal(late.path[:shift + 1], np.tile(late.path[0], (shift + 1, 1)))
    np.testing.assert_allclose(late.path[shift:], clean.path[:len(late.path) - shift],
                               atol=1e-6)
    assert np.abs(late.path[shift + 10] - clean.path[shift + 10]).max() > 0.05


def test_with_sensor_latency_the_planner_plans_from_the_pose_100ms_old():
    result = _straight_loop(LatencyConfig(sensor_latency=0.1, compute_latency=0.0), period=0.1)
    starts = np.array([plan.X_WP[0, :2] for plan in result.plans])
    times = np.array([plan.start_time for plan in result.plans])
    seen = np.column_stack([np.interp(np.maximum(times - 0.1, 0.0), result.times,
                                      result.path[:, i]) for i in (0, 1)])
    assert len(times) >= 15
    np.testing.assert_allclose(starts, seen, atol=1e-9)
    now = np.column_stack([np.interp(times, result.times, result.path[:, i]) for i in (0, 1)])
    assert np.abs(starts[5:] - now[5:]).max() > 0.05  # not the current pose


def _drift_errors(config, times, seeds, speed=1.0):
    """{time: (seeds, 3) errors, (steps)} of OdometryDrift fed X_WB = (speed t, 0, 0)."""
    builder = DiagramBuilder()
    motion = PiecewisePolynomial.FirstOrderHold([0.0, 100.0],
                                                np.array([[0.0, 100.0 * speed], [0, 0], [0, 0]]))
    source = builder.AddSystem(TrajectorySource(motion))
    drift = builder.AddSystem(OdometryDrift(config))
    builder.Connect(source.get_output_port(), drift.get_input_port())
    diagram = builder.Build()
    errors, steps = {t: [] for t in times}, {}
    simulator = Simulator(diagram)
    context = drift.GetMyContextFromRoot(simulator.get_context())
    for seed in seeds:
        drift.config = config.replace(seed=seed)
        simulator.get_mutable_context().SetTime(0.0)
        diagram.SetDefaultContext(simulator.get_mutable_context())
        simulator.Initialize()
        for t in times:
            simulator.AdvanceTo(t)
            errors[t].append(drift.error(context))
            steps[t] = drift.steps(context)
    return {t: np.array(e) for t, e in errors.items()}, steps


def test_odometry_drift_variance_grows_as_the_random_walks_closed_form():
    config = OdometryDriftConfig(position_per_sqrt_m=0.05, yaw_per_sqrt_m_deg=1.0,
                                 position_per_sqrt_s=0.02, yaw_per_sqrt_s_deg=0.5, period=0.4)
    errors, steps = _drift_errors(config, (2.0, 8.0), range(300), speed=1.5)
    for t, e in errors.items():
        elapsed = steps[t] * config.period
        expected = config.variance(1.5 * elapsed, elapsed)
        # 300 draws: the variance's s.e. is sqrt(2 / 299) = 8 %.
        np.testing.assert_allclose(e.var(axis=0), expected, rtol=0.3)
        assert np.abs(e.mean(axis=0)).max() < 4 * math.sqrt(expected.max() / len(e))
    assert errors[8.0].var(axis=0)[0] > 3 * errors[2.0].var(axis=0)[0]


def test_with_zero_drift_rates_the_estimate_is_the_true_pose_and_the_monitor_sees_the_truth():
    zero = OdometryDriftConfig(position_per_sqrt_m=0.0, yaw_per_sqrt_m_deg=0.0,
                               position_per_sqrt_s=0.0, yaw_per_sqrt_s_deg=0.0)
    paths = []
    for drift in (None, zero, OdometryDriftConfig(position_per_sqrt_m=0.2)):
        config = ClosedLoopConfig(plant=FREE_DUBINS, camera=TINY_CAMERA, odometry_drift=drift)
        loop = build_closed_loop(world=EMPTY, config=config)
        result = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[3.0, 1.0], max_time=1.5)
        paths.append(result.path)
        if drift is None:
            continue
        context = loop.simulator.get_context()
        truth = loop.plant.get_state_output_port().Eval(loop.plant.GetMyContextFromRoot(context))
        block = loop.sensor_models["odometry_drift"]
        estimate = block.get_output_port().Eval(block.GetMyContextFromRoot(context))
        monitor = loop.monitor.get_state_input_port().Eval(loop.monitor.GetMyContextFromRoot(
            context))
        controller = loop.controller.GetInputPort("state").Eval(
            loop.controller.GetMyContextFromRoot(context))
        np.testing.assert_array_equal(monitor, truth)
        np.testing.assert_array_equal(controller, estimate)
        if drift is zero:
            np.testing.assert_array_equal(estimate, truth)
        else:
            assert np.abs(estimate - truth).max() > 1e-3
    # The same path (the walk's events split the integration's steps elsewhere).
    np.testing.assert_allclose(paths[1], paths[0], rtol=0, atol=1e-12)
    assert np.abs(paths[2][-1] - paths[0][-1]).max() > 1e-4


def test_with_the_models_off_the_loop_has_its_systems_and_with_them_on_the_four_more():
    off = build_closed_loop(world=EMPTY, config=ClosedLoopConfig(camera=TINY_CAMERA))
    assert [s.get_name() for s in off.diagram.GetSystems()] == list(CLOSED_LOOP_NAMES)
    assert off.sensor_models == {}
    on = build_closed_loop(world=EMPTY, config=ClosedLoopConfig(
        camera=TINY_CAMERA, depth_noise="realsense_d435i", latency="latency_100ms",
        odometry_drift="vio_drift"))
    assert {s.get_name() for s in on.diagram.GetSystems()} == set(CLOSED_LOOP_NAMES) | set(
        SENSOR_MODEL_NAMES)
    assert set(on.sensor_models) == set(SENSOR_MODEL_NAMES)
    result = run_episode(on, X_WB_start=[0.0, 0.0, 0.0], p_WG=[3.0, 1.0], max_time=1.0)
    assert len(result.plans) > 0 and result.time == pytest.approx(1.0)
    builder = DiagramBuilder()
    parts = add_camera_and_planner(builder, world=EMPTY, config=ClosedLoopConfig(
        camera=TINY_CAMERA, depth_noise="realsense_d435i"))
    assert "depth_noise" in {s.get_name() for s in builder.GetSystems()}
    assert parts.planner.get_name() == "planner"
    with pytest.raises(ValueError, match=r"^add_camera_and_planner: config.latency") as error:
        add_camera_and_planner(DiagramBuilder(), world=EMPTY,
                               config=ClosedLoopConfig(latency="latency_100ms"))
    assert "\n" not in str(error.value)


def test_sensor_configs_round_trip_and_presets_resolve_by_name(tmp_path):
    assert ClosedLoopConfig().depth_noise is None and ClosedLoopConfig().latency is None \
        and ClosedLoopConfig().odometry_drift is None
    config = ClosedLoopConfig(depth_noise="realsense_d435i", latency="latency_100ms",
                              odometry_drift=OdometryDriftConfig(seed=7))
    assert config.depth_noise == D435I and config.latency == SENSOR_PRESETS["latency_100ms"]
    assert ClosedLoopConfig.from_dict(config.to_dict()) == config
    path = config.save(tmp_path / "loop.json")
    assert ClosedLoopConfig.load(path) == config
    named = ClosedLoopConfig.from_dict({"depth_noise": "realsense_d435i", "latency": None,
                                        "odometry_drift": "vio_drift"})
    assert named.depth_noise == D435I and named.odometry_drift == SENSOR_PRESETS["vio_drift"]

    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(yaml.safe_dump({"closed_loop": {"depth_noise": "realsense_d435i"}}))
    args = _parser().parse_args(["run", str(scenario), "--set", "closed_loop.latency=latency_100ms",
                                 "--set", "closed_loop.odometry_drift.seed=3",
                                 "--set", "closed_loop.depth_noise.hole_probability=0.1"])
    loaded = _load(args).closed_loop
    assert loaded.depth_noise == D435I.replace(hole_probability=0.1)
    assert loaded.latency == SENSOR_PRESETS["latency_100ms"]
    assert loaded.odometry_drift == OdometryDriftConfig(seed=3)
    assert Scenario.from_dict(Scenario().to_dict()).closed_loop.depth_noise is None


@pytest.mark.parametrize("data, message", [
    ({"depth_noise": "realsense"}, r"ClosedLoopConfig\.depth_noise: expected a DepthNoiseConfig "
                                   r".* preset name \(realsense_d435i\), got 'realsense'"),
    ({"latency": "vio_drift"}, r"preset name \(latency_100ms\), got 'vio_drift'"),
    ({"latency": {"sensor_latency": -0.1}}, r"LatencyConfig: sensor_latency must be a "
                                            r"non-negative number, got -0.1"),
    ({"depth_noise": {"hole_probability": 1.5}}, r"DepthNoiseConfig: hole_probability must be "
                                                 r"a probability in \[0, 1\], got 1.5"),
    ({"depth_noise": {"min_range": 20.0}}, r"DepthNoiseConfig: need min_range < max_range"),
    ({"odometry_drift": {"period": 0}}, r"OdometryDriftConfig: period must be a positive"),
    ({"odometry_drift": {"seed": -1}}, r"OdometryDriftConfig: seed must be an integer >= 0"),
    ({"odometry_drift": {"drift": 1}}, r"unknown field\(s\) drift; valid fields: "
                                       r"position_per_sqrt_m"),
])
def test_a_bad_sensor_model_fails_with_one_line_naming_the_field(data, message):
    with pytest.raises(ValueError, match=message) as error:
        ClosedLoopConfig.from_dict(data)
    assert "\n" not in str(error.value)
