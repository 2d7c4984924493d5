"""Scenario files: the YAML round trip, the command line, the shipped
scenarios and one-line errors naming the field."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
import yaml

from ikap_drake.diagrams import (ClosedLoopConfig, PlantConfig, Scenario, ScenarioEpisode,
                                 ScenarioWorld, run_scenario)
from ikap_drake.diagrams.__main__ import main
from ikap_drake.evaluation._planners import CHECKPOINT_DIR
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems import DepthCameraConfig, Outcome
from ikap_drake.worlds import SCENE_DIR, load_scene, make_world, sample_start_goal

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "examples" / "scenarios"
SMALL = {"world": {"family": "forest", "seed": 1, "size": 10.0}, "planner": "ikap",
         "closed_loop": {"controller": "pid", "camera": {"width": 64, "height": 36}},
         "episode": {"sample": False, "start": [-2.9, 3.5, -0.85], "goal": [0.6, -1.6],
                     "max_time": 3.0}}


def _write(folder: Path, data: dict) -> Path:
    path = folder / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_scenario_round_trips_through_yaml(tmp_path, capsys):
    scenario = Scenario(
        world=ScenarioWorld(family="garage", seed=4, size=20.0), planner=None,
        closed_loop=ClosedLoopConfig(controller="pid",
                                     plant=PlantConfig.from_profile(DEFAULT_PROFILE, "dubins",
                                                                    turning_radius=2.0),
                                     camera=DepthCameraConfig(width=80, height=45)),
        episode=ScenarioEpisode(start=(1.0, 2.0, 0.5), goal=(3.0, -4.0), sample=False,
                                max_time=12.0),
        python_path=("..",))
    path = scenario.save(tmp_path / "scenario.yaml")
    assert Scenario.load(path) == scenario != Scenario()
    assert main(["print-scenario"]) == 0
    assert Scenario.from_dict(yaml.safe_load(capsys.readouterr().out)) == Scenario()


def test_a_drawn_pair_is_the_packages_draw():
    world = make_world("forest", 1, size=16.0)
    X_WB_start, p_WG = ScenarioEpisode(seed=5, min_distance=6.0).start_and_goal(world)
    pair = sample_start_goal(world, np.random.default_rng(5), min_distance=6.0)[0]
    np.testing.assert_array_equal(X_WB_start, pair.X_WS)
    np.testing.assert_array_equal(p_WG, pair.p_WG)


def test_the_command_line_runs_a_scenario_and_writes_its_three_files(tmp_path):
    path, out = _write(tmp_path, SMALL), tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "ikap_drake.diagrams", "run", str(path),
                           "--out", str(out), "--set", "episode.max_time=1.5",
                           "--set", "closed_loop.camera.width=48"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    names = ("episode.png", "episode.json", "episode.html")
    assert lines[:3] == [f"wrote {out / name}" for name in names] and len(lines) == 4
    assert lines[3].startswith("timeout: 1.5 s passed; 1.5 s simulated in ")
    result = json.loads((out / "episode.json").read_text())
    expected = Scenario.from_dict(SMALL).replace(
        episode=Scenario.from_dict(SMALL).episode.replace(max_time=1.5))
    expected = expected.replace(closed_loop=expected.closed_loop.replace(
        camera=DepthCameraConfig(width=48, height=36)))
    assert Scenario.from_dict(result["scenario"]) == expected
    assert result["summary"]["outcome"] == "timeout" and result["summary"]["num_plans"] >= 15
    assert result["summary"]["X_WB_start"] == SMALL["episode"]["start"]
    shipped = hashlib.sha256((CHECKPOINT_DIR / "ikap_cpu.pt").read_bytes()).hexdigest()
    assert result["planner"]["name"] == "iKap" and result["planner"]["sha256"] == shipped
    assert matplotlib.image.imread(out / "episode.png").ndim == 3
    assert (out / "episode.html").read_text().lstrip().lower().startswith("<!doctype html")


def test_the_shipped_scenarios_load_and_the_custom_controller_one_runs(tmp_path):
    shipped = {path.name: Scenario.load(path) for path in SCENARIOS.glob("*.yaml")}
    assert set(shipped) == {"forest_mpc.yaml", "campus_custom_controller.yaml",
                            "office_scene_file.yaml"}
    assert shipped["forest_mpc.yaml"].closed_loop.controller == "mpc"
    office = shipped["office_scene_file.yaml"].world.make(SCENARIOS)
    assert office == load_scene(SCENE_DIR / "office.sdf")
    scenario = shipped["campus_custom_controller.yaml"]
    brief = scenario.replace(episode=scenario.episode.replace(max_time=2.0))
    path_before = list(sys.path)
    run = run_scenario(brief, folder=SCENARIOS, replay=False)
    assert sys.path == path_before  # python_path only while the loop was built
    assert type(run.loop.controller).__name__ == "PurePursuit"
    assert run.result.outcome is Outcome.TIMEOUT and len(run.result.plans) >= 20
    np.testing.assert_allclose(run.result.path[0], scenario.episode.start)
    assert run.result.path_length() > 1.0  # the pure pursuit drives
    assert run.write(tmp_path) == [tmp_path / "episode.png", tmp_path / "episode.json"]
    sys.modules.pop("custom_controller", None)


@pytest.mark.parametrize("change, sets, message", [
    ({"episode": {"max_tim": 3.0}}, [],
     "{path}: Scenario.episode: unknown field(s) max_tim; valid fields: start, goal"),
    ({"world": {"file": "nowhere.json"}}, [],
     "{path}: world.file: world file {folder}/nowhere.json: cannot be read"),
    ({"closed_loop": {"controller": "pure pursuit"}}, [],
     "{path}: ClosedLoopConfig: controller must be one of pid, mpc or the import path"),
    ({"closed_loop": {"controller": "nosuch_module:Tracker"}}, [],
     "{path}: closed_loop.controller: controller 'nosuch_module:Tracker': cannot import "
     "nosuch_module: ModuleNotFoundError"),
    ({"planner": "missing.pt"}, [],
     "{path}: planner: 'missing.pt' is neither a shipped planner (ikap, iplanner) nor a "
     "planner file ({folder}/missing.pt does not exist)"),
    ({}, ["--set", "episode.maxtime=3"],
     "unknown field 'episode.maxtime' of ScenarioEpisode; did you mean max_time?"),
    ({}, ["--set", "episode.max_time=soon"], "episode.max_time: expected a number"),
    ({"episode": {"sample": True}}, [],
     "{path}: ScenarioEpisode: sample: true draws the start and the goal"),
])
def test_a_bad_scenario_fails_with_one_line_naming_the_field(tmp_path, capsys, change, sets,
                                                             message):
    data = {**SMALL, **{key: {**SMALL[key], **value} if key in ("closed_loop", "episode")
                        else value for key, value in change.items()}}
    path = _write(tmp_path, data)
    with pytest.raises(SystemExit) as exit:
        main(["run", str(path), "--out", str(tmp_path / "out"), "--no-replay", *sets])
    assert exit.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    expected = message.format(path=path, folder=tmp_path)
    assert error.startswith("python -m ikap_drake.diagrams") and ": error: " in error
    assert expected in error
    assert not (tmp_path / "out" / "episode.json").exists()


def test_a_scenarios_world_file_may_be_a_scene_file():
    world = ScenarioWorld(file="office.sdf").make(SCENE_DIR)
    assert world == load_scene(SCENE_DIR / "office.sdf")
    assert any(type(o).__name__ == "TriangleMesh" for o in world.obstacles)
