"""The evaluation on worlds of scene files: the shipped office as an env of
tracking and navigation-v2, its content in the episode keys, clear errors."""

import json
import shutil

import pytest
import torch

from ikap_drake.evaluation import (Episode, NavigationConfig, Runner, TrackTask,
                                   default_configs, main, navigation_pairs, planner_spec,
                                   run_tracking)
from ikap_drake.evaluation._plots import tracking_examples_figure
from ikap_drake.evaluation._report import markdown
from ikap_drake.planning import Planner, PlannerNetwork, preset, save_planner
from ikap_drake.worlds import SCENE_DIR, load_scene

OFFICE = SCENE_DIR / "office.sdf"


@pytest.fixture(scope="module")
def planner_file(tmp_path_factory):
    """A small untrained planner (fixed seed)."""
    torch.manual_seed(2)
    return save_planner(tmp_path_factory.mktemp("planner") / "ikap.pt",
                        Planner(PlannerNetwork(preset("cpu"))), kind="ikap",
                        metadata={"config": {"planner": "ikap", "turning_radius": 1.46}})


def test_quick_tracking_runs_in_the_office_as_its_own_env(planner_file, tmp_path):
    configs = default_configs(quick=True, envs=("forest",), scenes=(load_scene(OFFICE),),
                              controllers=("pid",))
    spec = planner_spec("iKap", planner_file)
    with Runner(cache=tmp_path / "episodes.jsonl", progress=False) as runner:
        result = run_tracking(runner, [spec], configs["tracking"], seed=0)
    assert result["envs"] == ["forest", "office"]
    office = [pair for pair in result["pairs"] if pair["env"] == "office"]
    assert [pair["id"] for pair in office] == ["office-0-0"]
    x, y, _ = office[0]["X_WB"]
    assert 0 < x < 10 and 0 < y < 8  # inside the office's walls
    error = result["mean_error"]["time"]["pid"]["iKap"]
    assert error["office"] >= 0 and error["overall"] == pytest.approx(
        (error["forest"] + error["office"]) / 2)
    example = next(e for e in result["examples"] if e["pair"]["env"] == "office")
    assert json.loads(example["world"]["world_json"])["family"] == "office"
    table = markdown("tracking", result)
    assert "| forest | office | overall |" in table and "Scene envs (office)" in table
    assert tracking_examples_figure(result).startswith(b"\x89PNG")


def test_quick_navigation_v2_on_the_command_line_lists_the_office(planner_file, tmp_path,
                                                                  capsys):
    out = tmp_path / "out"
    assert main(["navigation-v2", "--quick", "--scenes", str(OFFICE), "--workers", "1",
                 "--quiet", "--out", str(out), "--planners", f"iKap={planner_file}"]) == 0
    result = json.loads((out / "navigation-v2" / "results.json").read_text())
    assert result["envs"] == ["office"] and set(result["config"]["pairs_per_env"]) == {"office"}
    cell = result["success"]["mpc"]["iKap"]["office"]
    assert cell["episodes"] == 1 and sum(cell["outcomes"].values()) == 1
    assert "office" in (out / "navigation-v2" / "table.md").read_text()
    assert (out / "navigation-v2" / "paths.png").stat().st_size > 0
    assert json.loads(capsys.readouterr().out)["episodes_run"] == 1


def test_an_edited_scene_runs_its_episodes_again(planner_file, tmp_path):
    edited = tmp_path / "office.sdf"
    shutil.copytree(SCENE_DIR, tmp_path, dirs_exist_ok=True)
    text = edited.read_text()
    assert "<pose>3.85 3.35 0.355 0 0 0</pose>" in text
    edited.write_text(text.replace("<pose>3.85 3.35 0.355 0 0 0</pose>",
                                   "<pose>3.95 3.35 0.355 0 0 0</pose>"))  # a table leg moved
    spec = planner_spec("iKap", planner_file)

    def first_pair(path):
        config = default_configs(quick=True, envs=(), scenes=(load_scene(path),))
        assert NavigationConfig.from_dict(config["navigation-v2"].to_dict()) == \
            config["navigation-v2"]
        return navigation_pairs(config["navigation-v2"], seed=0)[0]

    original, again, moved = first_pair(OFFICE), first_pair(OFFICE), first_pair(edited)
    loop = default_configs(quick=True)["tracking"].loop("pid")
    task = TrackTask(original.X_WS, original.p_WG)
    keys = [Episode(pair.world, spec, loop, task).key() for pair in (original, again, moved)]
    assert keys[0] == keys[1] != keys[2]
    assert original.world.seed == moved.world.seed  # the same draws, another world
    procedural = navigation_pairs(default_configs(quick=True, envs=("forest",))["navigation-v2"],
                                  seed=0)[0]
    assert set(procedural.world.to_dict()) == {"family", "seed", "size"}


def test_distances_that_do_not_fit_are_refused_where_pairs_are_drawn():
    configs = default_configs(envs=(), scenes=(load_scene(OFFICE),))  # tracking runs
    configs["navigation"].check_scenes()  # v1: 6-12 m, its minimum fits
    with pytest.raises(ValueError, match=r"scene office is 10 x 8 m \(12.8 m corner to "
                                         r"corner\): no pairs 15 m apart fit"):
        navigation_pairs(configs["navigation-v2"], seed=0)


@pytest.mark.parametrize("arguments, message", [
    (["tracking", "--scenes", "{tmp}/nowhere.sdf"], "scene file {tmp}/nowhere.sdf: not found"),
    (["tracking", "--scenes", "{tmp}"], "holds no scene file"),
    (["navigation-v2", "--scenes", str(OFFICE)], "scene office is 10 x 8 m"),
    (["navigation", "--scenes", str(OFFICE), "--navigation-pairs", "forest=2,moon=1"],
     "ENV=COUNT items with distinct envs among forest, garage, indoor, campus, office"),
])
def test_bad_scenes_give_one_line_errors(arguments, message, planner_file, tmp_path, capsys):
    arguments = [item.format(tmp=tmp_path) for item in arguments]
    with pytest.raises(SystemExit) as exit_info:
        main([*arguments, "--planners", f"iKap={planner_file}", "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert message.format(tmp=tmp_path) in error
    assert not (tmp_path / "out").exists()
