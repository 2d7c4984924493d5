"""Speed limits and the collision-aware recovery in the closed loop."""

import math

import numpy as np
import pytest
import torch

from ikap_drake.diagrams import ClosedLoopConfig, build_closed_loop, run_episode
from ikap_drake.planning import (Planner, PlannerNetwork, PlanResult, keypoints_to_reference,
                                 preset)
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems import Outcome, RecoveryConfig, ScriptedPlanner, reverse_arc
from ikap_drake.worlds import Box, World

EMPTY = World("empty", 0, (-15.0, -15.0, 15.0, 15.0))
# A wall 2 m ahead that is open to the robot's left (y > 0.5).
BLOCKED = World("blocked", 0, (-15.0, -15.0, 15.0, 15.0),
                (Box((2.3, -2.5), 0.0, (0.4, 6.0, 1.5), "wall"),))


@pytest.mark.parametrize("controller", ["pid", "mpc"])
def test_executed_speed_never_exceeds_the_profile_limit(controller):
    """A plan at twice v_max: the plant and both trackers hold v_max."""
    planner = ScriptedPlanner(path_W=[[0.0, 0.0], [40.0, 0.0]], speed=3.0)
    loop = build_closed_loop(world=EMPTY, planner=planner,
                             config=ClosedLoopConfig(controller=controller))
    result = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[14.0, 0.0], max_time=6.0)
    v_max = DEFAULT_PROFILE.max_speed
    assert loop.plant.model.max_speed == v_max
    assert v_max * 0.9 < result.peak_speed() <= v_max
    assert result.summary()["peak_speed"] == result.peak_speed()


def test_reverse_arc_backs_away_and_turns_the_front():
    poses = reverse_arc(26, 0.1, distance=1.0, speed=0.5, turning_radius=1.46, turn_left=True)
    steps = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
    assert np.allclose(steps[:20], 0.05, atol=1e-4) and np.allclose(steps[20:], 0.0)  # chords
    assert poses[-1, 0] < -0.9 and poses[-1, 2] == pytest.approx(1.0 / 1.46)
    right = reverse_arc(26, 0.1, 1.0, 0.5, 1.46, turn_left=False)
    assert np.allclose(right[:, 1:], -poses[:, 1:])  # the mirror image


def fearful_planner():
    """An untrained cpu planner whose collision probability is ~1 everywhere."""
    torch.manual_seed(0)
    planner = Planner(PlannerNetwork(preset("cpu")))
    with torch.no_grad():
        planner.network.head.fear_mlp[-1].bias.fill_(20.0)
    return planner


def test_recovery_backs_a_blocked_robot_away_instead_of_into_the_wall():
    goal = [6.0, -2.0]  # behind the wall: the plan runs into it
    planner = fearful_planner()
    off = build_closed_loop(world=BLOCKED, planner=planner,
                            config=ClosedLoopConfig(recovery=None))
    crashed = run_episode(off, X_WB_start=[0.0, 0.0, 0.0], p_WG=goal, max_time=8.0)
    assert crashed.outcome is Outcome.COLLISION and crashed.recoveries == 0

    config = ClosedLoopConfig(recovery=RecoveryConfig(trigger_duration=0.5))
    loop = build_closed_loop(world=BLOCKED, planner=planner, config=config)
    result = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=goal, max_time=8.0)
    assert result.outcome is not Outcome.COLLISION, result.reason
    assert result.recoveries >= 2
    assert result.path_length() > 2.0  # it keeps moving
    forward = np.cos(result.path[:-1, 2]) * np.diff(result.path[:, 0]) \
        + np.sin(result.path[:-1, 2]) * np.diff(result.path[:, 1])
    assert forward.min() < -0.005  # it reversed (0.5 m/s is 0.01 m per 20 ms sample)
    assert result.path[:, 2].max() > 0.3  # and swung its front to the open, left side
    again = run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=goal, max_time=8.0)
    assert np.array_equal(again.path, result.path)  # reused loop, same episode
    assert again.recoveries == result.recoveries


def test_recovery_config_is_validated():
    with pytest.raises(ValueError, match="threshold must be a number in \\(0, 1\\)"):
        RecoveryConfig(threshold=1.5)
    with pytest.raises(ValueError, match="reverse_speed must be a number > 0 m/s"):
        RecoveryConfig(reverse_speed=0.0)
    for angles in ((60.0, 30.0), (0.0,), (180.0,), ("30",)):
        with pytest.raises(ValueError, match="detour_angles_deg must be increasing angles"):
            RecoveryConfig(detour_angles_deg=angles)
    with pytest.raises(ValueError, match="detour_threshold must be a number in \\(0, 1\\)"):
        RecoveryConfig(detour_threshold=1.0)
    assert RecoveryConfig(detour_angles_deg=[30, 60]).detour_angles_deg == (30.0, 60.0)


class BearingPlanner(Planner):
    """Plans the straight segment to the goal; its collision probability is
    high for goals within 50 degrees of straight ahead (a wall there)."""

    def _result(self, goals):
        goals = self.profile.local_goal(torch.as_tensor(goals, dtype=torch.float32))
        keypoints = goals[:, None, :] * torch.linspace(0.2, 1.0, 5)[None, :, None]
        logit = 10.0 * (math.radians(50.0) - torch.atan2(goals[:, 1], goals[:, 0]).abs())
        return PlanResult(keypoints, keypoints_to_reference(keypoints, self.num_poses),
                          torch.sigmoid(logit), logit, goals)

    def encode(self, depth):
        return torch.zeros(1, 1, 1, 1)

    def plan_encoded(self, features, goals):
        self.detour_calls += len(goals) > 1
        return self._result(goals)


def _first_plan(world, recovery):
    planner = BearingPlanner(PlannerNetwork(preset("cpu")))
    planner.detour_calls = 0
    loop = build_closed_loop(world=world, planner=planner,
                             config=ClosedLoopConfig(recovery=recovery))
    run_episode(loop, X_WB_start=[0.0, 0.0, 0.0], p_WG=[6.0, 0.0], max_time=0.05)
    context = loop.planner.GetMyContextFromRoot(loop.simulator.get_context())
    path = loop.planner.get_reference_path_output_port().Eval(context)
    probability = loop.planner.get_collision_probability_output_port().Eval(context)[0]
    return path.X_WP[-1], probability, planner.detour_calls


def test_a_blocked_goal_is_turned_toward_the_freer_side_by_the_first_clear_angle():
    detours = RecoveryConfig()  # angles 30, 60, 90, threshold 0.5
    assert detours.detour_angles_deg == (30.0, 60.0, 90.0) and detours.detour_threshold == 0.5
    end, probability, calls = _first_plan(BLOCKED, RecoveryConfig(detour_angles_deg=()))
    assert abs(end[1]) < 1e-6 and probability > 0.99 and calls == 0  # at the goal, blocked
    end, probability, calls = _first_plan(BLOCKED, detours)
    assert calls == 1 and probability < 0.5
    # 60 degrees (30 is still blocked), to the left: the wall is open there.
    assert math.degrees(math.atan2(end[1], end[0])) == pytest.approx(60.0, abs=0.5)
    mirrored = World("mirrored", 0, BLOCKED.bounds, (Box((2.3, 2.5), 0.0, (0.4, 6.0, 1.5), "wall"),))
    end, _, _ = _first_plan(mirrored, detours)
    assert math.degrees(math.atan2(end[1], end[0])) == pytest.approx(-60.0, abs=0.5)
    end, probability, _ = _first_plan(BLOCKED, RecoveryConfig(detour_angles_deg=(10.0, 20.0)))
    assert abs(end[1]) < 1e-6 and probability > 0.99  # no clear angle: the plan to the goal


def test_speeds_skip_the_sliver_step_of_a_final_pose():
    from ikap_drake.diagrams import EpisodeResult
    times = np.array([0.0, 0.02, 0.04, 0.04 + 4e-16])
    path = np.array([[0.0, 0, 0], [0.02, 0, 0], [0.04, 0, 0], [0.04 + 1e-15, 0, 0]])
    result = EpisodeResult(Outcome.COLLISION, "", 0.04, 1.0, path[0], np.zeros(2), times, path,
                           np.zeros(0), np.zeros((0, 2)), [], [])
    assert result.peak_speed() == pytest.approx(1.0)
