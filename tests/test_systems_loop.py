"""The closed-loop LeafSystems: plants, planners, trackers, monitors, logger."""

import copy
import math

import numpy as np
import pytest
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource, LogVectorOutput
from pydrake.systems.sensors import ImageDepth32F

from ikap_drake.kinematics import DubinsCar, KinematicBicycle, compose
from ikap_drake.mpc import TrackingMPC
from ikap_drake.planning import Planner, PlannerNetwork, load_planner, preset, save_planner
from ikap_drake.systems import (BicyclePlant, DubinsPlant, EpisodeMonitor, MonitorConfig,
                                MpcTracker, MpcTrackerConfig, Outcome, PidTracker,
                                PidTrackerConfig, PlannerSystem, ReferencePath,
                                ReferencePathLogger, ScriptedPlanner, VehiclePlant,
                                point_at_arc_length, project_onto_path, relative_poses)
from ikap_drake.worlds import Box, World, compute_esdf

R_MIN = 1.46


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """As run_episode does: tiny tensors, and other jobs share the cores."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def port_names(system, kind):
    count = system.num_input_ports() if kind == "input" else system.num_output_ports()
    get = system.get_input_port if kind == "input" else system.get_output_port
    return [get(i).get_name() for i in range(count)]


def arc_reference(radius=3.0, speed=1.0, duration=10.0, dt=0.1, start_time=0.0):
    """Poses along a left circle of ``radius`` from the origin heading +x."""
    t = np.arange(round(duration / dt) + 1) * dt
    phi = speed * t / radius
    return ReferencePath(np.stack((radius * np.sin(phi), radius * (1 - np.cos(phi)), phi), -1),
                         start_time, dt)


def line_reference(speed=1.0, num_poses=26, dt=0.1, y=0.0, start_time=0.0):
    x = speed * dt * np.arange(num_poses)
    return ReferencePath(np.stack((x, np.full_like(x, y), np.zeros_like(x)), -1), start_time, dt)


# ----------------------------------------------------------------- reference


def test_reference_path_samples_interpolates_and_holds():
    path = ReferencePath([[0, 0, 0], [1, 0, 0.5], [1, 2, 1.0]], start_time=2.0, dt=0.5)
    np.testing.assert_allclose(path.times(), [2.0, 2.5, 3.0])
    np.testing.assert_allclose(path.sample(2.25), [0.5, 0.0, 0.25])
    np.testing.assert_allclose(path.sample(2.75), [1.0, 1.0, 0.75])
    np.testing.assert_allclose(path.sample([0.0, 9.0]), [[0, 0, 0], [1, 2, 1.0]])
    np.testing.assert_allclose(path.arc_lengths(), [0, 1, 3])
    assert path.end_time == 3.0
    assert ReferencePath.from_dict(path.to_dict()).X_WP.tolist() == path.X_WP.tolist()
    # Immutable, so Drake's state copies share it.
    assert copy.deepcopy(path) is path
    with pytest.raises(ValueError):
        path.X_WP[0, 0] = 1.0
    with pytest.raises(ValueError, match="NaN"):
        ReferencePath([[0, 0, math.nan]])
    with pytest.raises(ValueError, match="dt"):
        ReferencePath([[0, 0, 0]], dt=0.0)
    with pytest.raises(ValueError, match="empty"):
        ReferencePath.empty().sample(0.0)
    with pytest.raises(ValueError, match="finite seconds, got nan"):
        path.sample([2.0, math.nan])


def test_reference_path_sample_equals_np_interp_per_coordinate_in_any_shape():
    rng = np.random.default_rng(0)
    for num_poses in (1, 2, 26):
        path = ReferencePath(np.cumsum(rng.normal(0, 1, (num_poses, 3)), 0), 1.5, 0.1)
        times = rng.uniform(0.0, 5.0, (4, 7))
        expected = np.stack([np.interp(times, path.times(), path.X_WP[:, c])
                             for c in range(3)], -1)
        np.testing.assert_allclose(path.sample(times), expected, rtol=0, atol=1e-12)
        assert path.sample(2.0).shape == (3,)


def test_projection_onto_polyline_hand_cases():
    points = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    projection = project_onto_path(points, [1.0, 0.5])
    assert projection.arc_length == pytest.approx(1.0)
    assert projection.lateral_offset == pytest.approx(0.5)  # left of +x
    np.testing.assert_allclose(projection.point, [1.0, 0.0])
    projection = project_onto_path(points, [2.5, 1.5])
    assert projection.segment == 1 and projection.arc_length == pytest.approx(3.5)
    assert projection.lateral_offset == pytest.approx(-0.5)  # right of +y
    arc = np.array([0.0, 2.0, 4.0])
    np.testing.assert_allclose(point_at_arc_length(points, arc, 3.0), [2.0, 1.0])
    np.testing.assert_allclose(point_at_arc_length(points, arc, 9.0), [2.0, 2.0])
    np.testing.assert_allclose(point_at_arc_length(points, arc, -1.0), [0.0, 0.0])


def test_relative_poses_matches_the_shared_kinematics():
    rng = np.random.default_rng(0)
    X_WB, X_WP = rng.normal(size=3), rng.normal(size=(5, 3))
    X_BP = relative_poses(X_WB, X_WP)
    np.testing.assert_allclose(compose(torch.tensor(X_WB).expand(5, 3),
                                       torch.tensor(X_BP)).numpy(), X_WP, atol=1e-12)


# -------------------------------------------------------------------- plants


@pytest.mark.parametrize("plant", [DubinsPlant(R_MIN), BicyclePlant.from_turning_radius(R_MIN)])
def test_plant_contract_and_vector_field(plant):
    assert port_names(plant, "input") == ["actuation"]
    assert port_names(plant, "output") == ["state"]
    assert plant.get_actuation_input_port().size() == 2
    assert plant.get_state_output_port().size() == 3
    assert plant.min_turning_radius == pytest.approx(R_MIN)
    context = plant.CreateDefaultContext()
    assert context.num_continuous_states() == 3
    assert not plant.HasDirectFeedthrough(0, 0)
    rng = np.random.default_rng(1)
    for _ in range(4):
        X, u = rng.normal(size=3), rng.normal(size=2) * 2
        plant.set_pose(context, X)
        plant.get_actuation_input_port().FixValue(context, u)
        derivatives = plant.EvalTimeDerivatives(context).CopyToVector()
        # Independent closed forms of the two models' saturated twists.
        if isinstance(plant.model, DubinsCar):
            v = u[0]
            w_max = math.sqrt(v * v + 1e-6) / R_MIN
            omega = w_max * math.tanh(u[1] / w_max)
        else:
            L, delta_max = plant.model.wheelbase, math.atan(plant.model.wheelbase / R_MIN)
            v = u[0]
            omega = v * math.tan(delta_max * math.tanh(u[1] / delta_max)) / L
        np.testing.assert_allclose(derivatives, [v * math.cos(X[2]), v * math.sin(X[2]), omega],
                                   rtol=1e-9, atol=1e-12)
        # The saturation: no path tighter than R_min, whatever the input.
        assert abs(omega) <= abs(v) / R_MIN + 1e-3
    with pytest.raises(ValueError, match="X_WB"):
        plant.set_pose(context, [0.0, math.inf, 0.0])


@pytest.mark.parametrize("plant", [DubinsPlant(R_MIN, max_speed=1.5),
                                   BicyclePlant.from_turning_radius(R_MIN)], ids=repr)
def test_plant_twist_is_the_models(plant):
    """The plant's compiled twist equals the model's torch twist, the signs
    of zero speed included."""
    for u in ([0.0, 0.0], [-0.0, -0.0], [0.3, -0.2], [-1.1, 4.0], [25.0, -25.0]):
        with torch.inference_mode():
            v, omega = (float(x) for x in plant.model.twist(torch.tensor(u, dtype=torch.float64)))
        got = plant.twist(u)
        assert got == pytest.approx((v, omega), rel=1e-14, abs=1e-300)
        assert math.copysign(1.0, got[0]) == math.copysign(1.0, v)


@pytest.mark.parametrize("make", [lambda: DubinsPlant(R_MIN, max_speed=1.5),
                                  lambda: BicyclePlant.from_turning_radius(R_MIN)],
                         ids=["dubins", "bicycle"])
def test_plant_rates_in_one_compiled_call_equal_the_python_expressions(make):
    """The compiled pose rates of the two models are the floats of the
    twist-then-trigonometry path that serves any other model."""
    compiled, generic = make(), make()
    generic._compiled_model = None
    rng = np.random.default_rng(2)
    contexts = [plant.CreateDefaultContext() for plant in (compiled, generic)]
    for _ in range(50):
        X, u = rng.normal(size=3) * 3, rng.normal(size=2) * 2
        rates = []
        for plant, context in zip((compiled, generic), contexts):
            plant.set_pose(context, X)
            plant.get_actuation_input_port().FixValue(context, u)
            rates.append(plant.EvalTimeDerivatives(context).CopyToVector())
        np.testing.assert_array_equal(*rates)


def test_plant_integrates_the_exact_arc():
    plant = BicyclePlant.from_turning_radius(R_MIN)
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    u = np.array([1.2, 0.2])
    source = builder.AddSystem(ConstantVectorSource(u))
    builder.Connect(source.get_output_port(), plant.get_actuation_input_port())
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(2.5)
    X = plant.get_state_output_port().Eval(
        plant.GetMyContextFromRoot(simulator.get_context()))
    expected = plant.model.step(torch.zeros(3, dtype=torch.float64),
                                torch.tensor(u), 2.5).numpy()
    np.testing.assert_allclose(X, expected, atol=1e-4)
    with pytest.raises(ValueError, match="VehicleModel"):
        VehiclePlant("bicycle")


# ------------------------------------------------------------------ planners


def run_planner(planner, X_WB, p_WG, depth=None, time=0.0):
    """Builds planner + fixed inputs, simulates to ``time``; returns the
    planner's (reference_path, collision_probability)."""
    builder = DiagramBuilder()
    builder.AddSystem(planner)
    for port, value in ((planner.get_state_input_port(), X_WB),
                        (planner.get_goal_input_port(), p_WG)):
        source = builder.AddSystem(ConstantVectorSource(np.asarray(value, dtype=float)))
        builder.Connect(source.get_output_port(), port)
    if depth is not None:
        image = ImageDepth32F(depth.shape[1], depth.shape[0])
        image.mutable_data[:, :, 0] = depth
        source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(image)))
        builder.Connect(source.get_output_port(), planner.get_depth_image_input_port())
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(time)
    context = planner.GetMyContextFromRoot(simulator.get_context())
    return (planner.get_reference_path_output_port().Eval(context),
            planner.get_collision_probability_output_port().Eval(context)[0])


def test_planner_ports_are_the_same():
    network = Planner(PlannerNetwork(preset("cpu")))
    for planner in (PlannerSystem(network), ScriptedPlanner()):
        assert port_names(planner, "input") == ["depth_image", "state", "goal"]
        assert port_names(planner, "output") == ["reference_path", "collision_probability"]
        assert not planner.HasDirectFeedthrough(1, 0)  # state -> reference_path


def test_scripted_planner_straight_line_to_goal():
    reference, probability = run_planner(ScriptedPlanner(speed=2.0, num_poses=11),
                                         X_WB=[1.0, 1.0, 0.3], p_WG=[4.0, 5.0], time=0.25)
    assert probability == 0.0
    assert reference.start_time == pytest.approx(0.2)  # 10 Hz: plans at 0, 0.1, 0.2
    assert reference.dt == 0.1 and reference.num_poses == 11
    np.testing.assert_allclose(reference.X_WP[0, :2], [1.0, 1.0])
    # 0.2 m apart along the unit direction (0.6, 0.8), stopping at the goal (5 m away).
    steps = np.diff(reference.X_WP[:, :2], axis=0)
    np.testing.assert_allclose(steps, np.tile([0.12, 0.16], (10, 1)), atol=1e-12)
    np.testing.assert_allclose(reference.X_WP[:, 2], math.atan2(4, 3))
    far, _ = run_planner(ScriptedPlanner(speed=2.0, num_poses=40), [1.0, 1.0, 0.3],
                         [4.0, 5.0])
    np.testing.assert_allclose(far.X_WP[-1, :2], [4.0, 5.0])


def test_scripted_planner_follows_a_given_path_from_the_closest_point():
    path_W = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]])
    reference, _ = run_planner(ScriptedPlanner(path_W, speed=1.0, num_poses=61),
                               X_WB=[3.0, -0.4, 2 * math.pi], p_WG=[99.0, 99.0])
    np.testing.assert_allclose(reference.X_WP[0, :2], [3.0, 0.0])
    np.testing.assert_allclose(reference.X_WP[10, :2], [4.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(reference.X_WP[20, :2], [4.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(reference.X_WP[-1, :2], [4.0, 4.0])  # held at the end
    # Headings along the segments, within pi of the vehicle's (2 pi here).
    assert reference.X_WP[0, 2] == pytest.approx(2 * math.pi)
    assert reference.X_WP[20, 2] == pytest.approx(2 * math.pi + math.pi / 2)
    with pytest.raises(ValueError, match="path_W"):
        ScriptedPlanner(path_W=[[0.0, 0.0]])
    with pytest.raises(ValueError, match="period"):
        ScriptedPlanner(period=0.0)


def test_planner_system_runs_the_network_in_the_vehicle_frame():
    torch.manual_seed(0)
    planner = Planner(PlannerNetwork(preset("cpu")))
    depth = np.full((90, 160), 4.0, dtype=np.float32)
    depth[:, :40] = np.inf  # no return on the left
    X_WB, p_WG = np.array([1.0, 2.0, 0.5]), np.array([6.0, 4.0])
    reference, probability = run_planner(PlannerSystem(planner), X_WB, p_WG, depth)
    # Independently: the goal in B by the shared kinematics, then compose.
    X_WB_t = torch.tensor(X_WB, dtype=torch.float32)
    cos, sin = math.cos(0.5), math.sin(0.5)
    d = p_WG - X_WB[:2]
    p_BG = torch.tensor([[cos * d[0] + sin * d[1], -sin * d[0] + cos * d[1]]])
    expected = planner.plan(torch.from_numpy(depth)[None], p_BG)
    X_WP = compose(X_WB_t.expand(expected.reference.shape[1], 3), expected.reference[0])
    np.testing.assert_allclose(reference.X_WP, X_WP.numpy(), atol=1e-5)
    assert probability == pytest.approx(float(expected.collision_probability[0]))
    assert reference.start_time == 0.0 and reference.dt == 0.1
    np.testing.assert_allclose(reference.X_WP[0, :2], X_WB[:2], atol=1e-5)
    with pytest.raises(ValueError, match="Planner"):
        PlannerSystem(object())


def test_planner_system_takes_ikap_and_iplanner_files(tmp_path):
    torch.manual_seed(1)
    network = PlannerNetwork(preset("cpu"))
    depth = np.full((90, 160), 3.0, dtype=np.float32)
    X_WB, p_WG = [0.5, -1.0, 2.0], [-4.0, 3.0]
    expected, _ = run_planner(PlannerSystem(Planner(network)), X_WB, p_WG, depth)
    for kind in ("ikap", "iplanner"):
        save_planner(tmp_path / f"{kind}.pt", network, kind=kind)
        planner = load_planner(tmp_path / f"{kind}.pt")
        assert planner.kind == kind
        reference, _ = run_planner(PlannerSystem(planner), X_WB, p_WG, depth)
        np.testing.assert_array_equal(reference.X_WP, expected.X_WP)


def test_plan_once_mode_plans_at_initialization_only():
    reference, _ = run_planner(ScriptedPlanner(period=None), [0.0, 0.0, 0.0], [5.0, 0.0],
                               time=0.55)
    assert reference.start_time == 0.0


# ------------------------------------------------------------------ trackers


def track(tracker, plant, reference, X_WB_start, duration):
    """Plant + tracker on a fixed reference; returns (times, poses (N, 3))."""
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    builder.AddSystem(tracker)
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(reference)))
    builder.Connect(source.get_output_port(), tracker.get_reference_path_input_port())
    builder.Connect(plant.get_state_output_port(), tracker.get_state_input_port())
    builder.Connect(tracker.get_actuation_output_port(), plant.get_actuation_input_port())
    logger = LogVectorOutput(plant.get_state_output_port(), builder, publish_period=0.02)
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    plant.set_pose(plant.GetMyMutableContextFromRoot(context), X_WB_start)
    simulator.AdvanceTo(duration)
    log = logger.FindLog(context)
    return log.sample_times(), log.data().T


def time_matched_error(reference, times, poses):
    return np.linalg.norm(poses[:, :2] - reference.sample(times)[:, :2], axis=1)


def test_tracker_ports_are_the_same():
    model = KinematicBicycle.from_turning_radius(R_MIN)
    for tracker in (PidTracker(model), MpcTracker(model)):
        assert port_names(tracker, "input") == ["state", "reference_path"]
        assert port_names(tracker, "output") == ["actuation"]
        assert tracker.get_actuation_output_port().size() == 2
        assert not tracker.HasDirectFeedthrough(0, 0)
        assert tracker.period == 0.02


def test_pid_step_steers_back_and_keeps_schedule():
    pid = PidTracker(DubinsCar())  # no turning limit: input = (v, yaw rate) exactly
    reference = line_reference(speed=1.0)
    # Left of the path, heading along it: turn right (negative rate), at v_ref;
    # aim angle to the point 1 m ahead on the path, kp = 2, ki = 0.1.
    u, memory = pid._control(0.0, np.array([0.0, 0.5, 0.0]), reference, np.zeros(3))
    alpha = math.atan2(-0.5, 1.0)
    assert memory[1] == pytest.approx(alpha)
    assert u[0] == pytest.approx(1.0)
    assert u[1] == pytest.approx(2.0 * alpha + 0.1 * alpha * 0.02, rel=1e-6)
    # The derivative term acts on the change of the aim angle.
    u2, _ = pid._control(0.02, np.array([0.0, 0.5, 0.0]), reference,
                         np.array([1.0, alpha + 0.01, 0.0]))
    curvature = 2.0 * alpha + 0.1 * alpha * 0.02 - 0.05 * 0.5
    assert u2[0] == pytest.approx(1.02)  # 2 cm behind schedule at t = 0.02 s
    assert u2[1] / u2[0] == pytest.approx(curvature, rel=1e-6)
    # With R_min the same request is clipped just inside the limit.
    v, omega = DubinsCar(R_MIN).twist(torch.tensor(
        PidTracker(DubinsCar(R_MIN))._control(0.0, np.array([0.0, 0.5, 0.0]), reference,
                                              np.zeros(3))[0]))
    assert float(omega) == pytest.approx(-0.99 * float(v) / R_MIN, rel=1e-3)
    # One meter behind schedule: faster by speed_gain * 1 m.
    u, _ = pid._control(1.0, np.array([0.0, 0.0, 0.0]), reference, np.zeros(3))
    assert u[0] == pytest.approx(2.0)
    # The bicycle gets a steering angle for the same curvature.
    bicycle = KinematicBicycle.from_turning_radius(R_MIN)
    u, _ = PidTracker(bicycle)._control(0.0, np.array([0.0, 0.1, 0.0]), reference, np.zeros(3))
    curvature = 2.0 * math.atan2(-0.1, 1.0) + 0.1 * math.atan2(-0.1, 1.0) * 0.02
    v, omega = bicycle.twist(torch.tensor(u))
    assert float(omega / v) == pytest.approx(curvature, rel=1e-3)
    with pytest.raises(ValueError, match="lookahead_distance"):
        PidTrackerConfig(lookahead_distance=0.0)


def test_mpc_real_time_iterations_converge_to_the_mpc_solution():
    model = KinematicBicycle.from_turning_radius(R_MIN)
    # (a tolerance below the test's: warm updates stop once a step is that small)
    mpc = MpcTracker(model, MpcTrackerConfig(horizon=15, tolerance=1e-8))
    reference = arc_reference(radius=2.5)
    X_WB = np.array([0.1, -0.2, 0.1])
    memory = np.concatenate(([math.nan], np.zeros(30)))
    for _ in range(30):  # same time and state: the iterates must converge
        u, memory = mpc._control(0.0, X_WB, reference, memory)
    target = torch.from_numpy(relative_poses(X_WB, reference.sample(np.arange(16) * 0.1)))
    solver = TrackingMPC(model, 0.1, max_iterations=50, tolerance=1e-8)
    with torch.inference_mode():
        expected = solver(target[None]).inputs[0].numpy()
    np.testing.assert_allclose(memory[1:].reshape(15, 2), expected, atol=2e-4)
    assert mpc.cold_solves == 1
    with pytest.raises(ValueError, match="horizon"):
        MpcTrackerConfig(horizon=0)


@pytest.mark.parametrize("tracker_class, tolerance", [(MpcTracker, 0.015), (PidTracker, 0.05)])
@pytest.mark.parametrize("model", [DubinsCar(R_MIN), KinematicBicycle.from_turning_radius(R_MIN)],
                         ids=["dubins", "bicycle"])
def test_trackers_follow_a_feasible_arc(tracker_class, tolerance, model):
    reference = arc_reference(radius=3.0, speed=1.0, duration=10.0)
    times, poses = track(tracker_class(model), VehiclePlant(model), reference,
                         [0.0, 0.0, 0.0], duration=8.0)
    error = time_matched_error(reference, times, poses)
    assert error.mean() < tolerance, error.mean()
    assert error.max() < 3 * tolerance
    # It went round the arc (3.0 m radius), not somewhere else.
    np.testing.assert_allclose(np.linalg.norm(poses[-1, :2] - [0.0, 3.0]), 3.0, atol=0.1)


def test_trackers_cannot_turn_tighter_than_the_plant():
    model = KinematicBicycle.from_turning_radius(R_MIN)
    reference = arc_reference(radius=0.6, speed=1.0, duration=6.0)  # infeasible
    for tracker in (PidTracker(model), MpcTracker(model)):
        _, poses = track(tracker, VehiclePlant(model), reference, [0.0, 0.0, 0.0], 4.0)
        heading = np.unwrap(poses[:, 2])
        arc = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
        curvature = np.abs(np.diff(heading)) / np.maximum(arc, 1e-9)
        assert curvature[arc > 1e-3].max() <= 1 / R_MIN + 1e-3


# ------------------------------------------------------------------ monitors


def run_monitor(config, X_WB, reference, p_WG, duration, esdf=None, actuation=(0.0, 0.0),
                model=DubinsCar()):
    builder = DiagramBuilder()
    plant = builder.AddSystem(VehiclePlant(model))
    monitor = builder.AddSystem(EpisodeMonitor(config, esdf))
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(reference)))
    goal = builder.AddSystem(ConstantVectorSource(np.asarray(p_WG, dtype=float)))
    drive = builder.AddSystem(ConstantVectorSource(np.asarray(actuation, dtype=float)))
    builder.Connect(plant.get_state_output_port(), monitor.get_state_input_port())
    builder.Connect(source.get_output_port(), monitor.get_reference_path_input_port())
    builder.Connect(goal.get_output_port(), monitor.get_goal_input_port())
    builder.Connect(drive.get_output_port(), plant.get_actuation_input_port())
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    plant.set_pose(plant.GetMyMutableContextFromRoot(context), X_WB)
    simulator.set_monitor(monitor.simulator_monitor)
    status = simulator.AdvanceTo(duration)
    monitor_context = monitor.GetMyContextFromRoot(context)
    return monitor.outcome(monitor_context), context.get_time(), status


def test_monitor_ports():
    monitor = EpisodeMonitor()
    assert port_names(monitor, "input") == ["state", "reference_path", "goal", "geometry_query"]
    assert port_names(monitor, "output") == ["outcome"]


def test_monitor_outcome_port_holds_the_code_and_the_measure():
    monitor = EpisodeMonitor(MonitorConfig(goal_tolerance=0.5))
    context = monitor.CreateDefaultContext()
    monitor.get_state_input_port().FixValue(context, [0.0, 0.0, 0.0])
    monitor.get_reference_path_input_port().FixValue(context, line_reference())
    monitor.get_goal_input_port().FixValue(context, [0.25, 0.0])
    port = monitor.get_outcome_output_port()
    np.testing.assert_array_equal(port.Eval(context), [0.0, 0.0])  # 0: running
    Simulator(monitor, context).AdvanceTo(0.01)
    np.testing.assert_array_equal(port.Eval(context), [1.0, 0.25])  # 1: reached_goal
    assert monitor.outcome(context) == (Outcome.REACHED_GOAL, 0.25)


def test_monitor_collision_by_esdf():
    world = World("wall", 0, (-5, -5, 5, 5), (Box((2.0, 0.0), 0.0, (0.2, 4.0, 1.0)),))
    config = MonitorConfig(robot_radius=0.3)
    (outcome, distance), t, status = run_monitor(
        config, [0.0, 0.0, 0.0], line_reference(), [5.0, 0.0], 5.0,
        esdf=compute_esdf(world), actuation=(1.0, 0.0))
    assert outcome is Outcome.COLLISION
    assert "collision" in status.message()
    # The disc (0.3 m) meets the wall face at x = 1.9 when x = 1.6, at 1 m/s.
    assert t == pytest.approx(1.6, abs=0.03)
    assert distance == pytest.approx(0.3, abs=0.03)


def test_monitor_goal_reached_and_deadlock():
    (outcome, distance), t, _ = run_monitor(MonitorConfig(goal_tolerance=0.5),
                                            [0.0, 0.0, 0.0], line_reference(), [3.0, 0.0],
                                            10.0, actuation=(1.0, 0.0))
    assert outcome is Outcome.REACHED_GOAL and t == pytest.approx(2.5, abs=0.03)
    # Standing still: no progress for deadlock_window seconds.
    config = MonitorConfig(deadlock_window=2.0, untrackable_duration=None)
    (outcome, waited), t, _ = run_monitor(config, [0.0, 0.0, 0.0], line_reference(),
                                          [3.0, 0.0], 10.0)
    assert outcome is Outcome.DEADLOCK and t == pytest.approx(2.0, abs=0.03)
    # Circling at 1 m radius, a far goal: going nowhere, no net progress.
    (outcome, spread), t, _ = run_monitor(config, [0.0, 0.0, 0.0], line_reference(),
                                          [30.0, 0.0], 10.0, actuation=(1.0, 1.0))
    assert outcome is Outcome.DEADLOCK and spread <= 1.0 + 1e-6
    # Driving away from the goal (a detour) is going somewhere: no deadlock.
    config = MonitorConfig(deadlock_window=2.0, deadlock_radius=0.5, untrackable_duration=None)
    (outcome, _), t, _ = run_monitor(config, [0.0, 0.0, 0.0], line_reference(),
                                     [-30.0, 0.0], 6.0, actuation=(1.0, 0.0))
    assert outcome is Outcome.RUNNING
    # Disabled checks: the simulation runs out.
    config = MonitorConfig(goal_tolerance=None, deadlock_window=None, untrackable_duration=None)
    (outcome, _), t, _ = run_monitor(config, [0.0, 0.0, 0.0], line_reference(), [0.0, 0.0], 3.0)
    assert outcome is Outcome.RUNNING and t == 3.0


def test_monitor_untrackable_when_the_vehicle_does_not_follow():
    # The plan moves away at 1 m/s; the vehicle stands still. The gap to the
    # plan passes 1 m at t = 1 s (lag 1 s: checked from t = 1 s), and the
    # episode ends 2 s later.
    config = MonitorConfig(deadlock_window=None, untrackable_distance=1.0, untrackable_lag=1.0,
                           untrackable_duration=2.0)
    reference = line_reference(speed=1.0, num_poses=101)
    (outcome, deviation), t, _ = run_monitor(config, [0.0, 0.0, 0.0], reference, [50.0, 0.0],
                                             10.0)
    assert outcome is Outcome.UNTRACKABLE and t == pytest.approx(3.0, abs=0.05)
    assert deviation == pytest.approx(3.0, abs=0.05)
    # Driving along with it: never untrackable.
    (outcome, _), t, _ = run_monitor(config, [0.0, 0.0, 0.0], reference, [50.0, 0.0], 5.0,
                                     actuation=(1.0, 0.0))
    assert outcome is Outcome.RUNNING
    with pytest.raises(ValueError, match="goal_tolerance"):
        MonitorConfig(goal_tolerance=-1.0)


def test_reference_logger_keeps_each_plan_once():
    builder = DiagramBuilder()
    planner = builder.AddSystem(ScriptedPlanner(period=0.1))
    logger = builder.AddSystem(ReferencePathLogger())
    for port, value in ((planner.get_state_input_port(), [0.0, 0.0, 0.0]),
                        (planner.get_goal_input_port(), [5.0, 0.0])):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(), port)
    builder.Connect(planner.get_reference_path_output_port(),
                    logger.get_reference_path_input_port())
    builder.Connect(planner.get_collision_probability_output_port(),
                    logger.get_collision_probability_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.95)
    np.testing.assert_allclose([p.start_time for p in logger.plans], np.arange(10) * 0.1,
                               atol=1e-12)
    assert logger.collision_probabilities == [0.0] * 10
    # The log lives in the Context: FindLog (root) and GetLog (own) read it,
    # a clone copies it, a new Context starts empty.
    context = simulator.get_context()
    log = logger.FindLog(context)
    assert log is logger.GetLog(logger.GetMyContextFromRoot(context))
    assert log.plans is logger.plans and len(log.collision_probabilities) == 10
    clone = context.Clone()
    assert len(logger.FindLog(clone).plans) == 10 and logger.FindLog(clone) is not log
    assert logger.FindLog(diagram.CreateDefaultContext()).plans == []
    with pytest.raises(RuntimeError):
        logger.GetLog(context)  # the root, not the logger's own Context
    logger.clear()
    assert logger.plans == [] and log.plans == []
    assert len(logger.FindLog(clone).plans) == 10
    logger.FindMutableLog(clone).Clear()
    assert logger.FindLog(clone).plans == logger.FindLog(clone).collision_probabilities == []
