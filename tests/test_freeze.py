"""The locked test split: the freeze record, the checks of a test run
against it, and the claims judged on its results."""

import json
import shutil

import pytest

from ikap_drake.data import world_seed
from ikap_drake.evaluation import _freeze
from ikap_drake.evaluation._cli import main
from ikap_drake.evaluation._config import default_configs
from ikap_drake.evaluation._planners import shipped_planner_specs
from ikap_drake.evaluation._scenarios import SPLITS


def test_the_test_split_draws_worlds_of_its_own():
    assert "test" in SPLITS
    seeds = {split: {world_seed(0, env, k, split=split) for env in ("forest", "indoor")
                     for k in range(5)} for split in ("train", *SPLITS)}
    for split in seeds:
        for other in seeds:
            if split != other:
                assert not seeds[split] & seeds[other]


def test_package_digest_follows_the_sources_and_skips_caches_and_planners(tmp_path):
    root = tmp_path / "package"
    shutil.copytree(_freeze._PACKAGE / "worlds", root / "worlds",
                    ignore=shutil.ignore_patterns("__pycache__"))
    before = _freeze.package_digest(root)
    (root / "__pycache__").mkdir()
    (root / "__pycache__" / "x.pyc").write_bytes(b"cache")
    (root / "checkpoints").mkdir()
    (root / "checkpoints" / "planner.pt").write_bytes(b"weights")
    assert _freeze.package_digest(root) == before
    source = root / "worlds" / "_families.py"
    source.write_text(source.read_text() + "\n")
    assert _freeze.package_digest(root) != before
    assert _freeze.package_digest() == _freeze.package_digest()


def _record(draws=(0, 2)):
    planners = {0: shipped_planner_specs(0)}
    configs = default_configs(quick=True)
    return _freeze.freeze_record(planners, configs, draws, None), planners, configs


def test_a_test_run_is_checked_against_every_frozen_item(monkeypatch):
    record, planners, configs = _record()
    commands = ["navigation-v2", "tracking"]
    _freeze.check_frozen(record, planners, configs, commands, 2)
    with pytest.raises(ValueError, match="--seed 1 is not a frozen draw"):
        _freeze.check_frozen(record, planners, configs, commands, 1)
    with pytest.raises(ValueError, match="radius is not a frozen command"):
        _freeze.check_frozen(record, planners, configs, ["radius"], 0)
    changed = default_configs(quick=True, v2_pairs=3)
    with pytest.raises(ValueError, match="navigation-v2 config differs"):
        _freeze.check_frozen(record, planners, changed, commands, 0)
    with pytest.raises(ValueError, match="planners of training seed 1 differ"):
        _freeze.check_frozen(record, {1: shipped_planner_specs(1)}, configs, commands, 0)
    monkeypatch.setattr(_freeze, "package_digest", lambda: "0" * 64)
    with pytest.raises(ValueError, match="code differs"):
        _freeze.check_frozen(record, planners, configs, commands, 0)


def test_freeze_writes_once_and_a_test_run_needs_the_record(tmp_path, capsys):
    out = tmp_path / "test"
    assert main(["freeze", "--quick", "--envs", "forest", "--seeds", "0", "--draws", "0,3",
                 "--out", str(out)]) == 0
    record = _freeze.load_freeze(out / "freeze.json")
    assert record["draws"] == [0, 3] and record["training_seeds"] == [0]
    assert record["code_sha256"] == _freeze.package_digest()
    assert [c["name"] for c in record["claims"]] == [c.name for c in _freeze.CLAIMS]
    assert "Claims, each judged once" in (out / "FREEZE.md").read_text()
    for argv, message in (
            (["freeze", "--quick", "--seeds", "0", "--draws", "1", "--out", str(out)],
             "is written once"),
            (["navigation-v2", "--split", "test", "--quick", "--out", str(tmp_path / "r")],
             "the test split is locked"),
            (["navigation-v2", "--split", "test", "--quick", "--envs", "forest", "--seed", "1",
              "--freeze",
              str(out / "freeze.json"), "--out", str(tmp_path / "r")], "not a frozen draw"),
            (["radius", "--split", "test", "--quick", "--envs", "forest", "--freeze",
              str(out / "freeze.json"),
              "--out", str(tmp_path / "r")], "radius is not a frozen command"),
            (["navigation-v2", "--split", "test", "--envs", "forest", "--freeze",
              str(out / "freeze.json"),
              "--out", str(tmp_path / "r")], "config differs")):
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err
    run = tmp_path / "draw3"
    assert main(["tracking", "--split", "test", "--quick", "--envs", "forest", "--seed", "3",
                 "--seeds", "0", "--workers", "1", "--freeze", str(out / "freeze.json"),
                 "--out", str(run), "--quiet"]) == 0
    result = json.loads((run / "tracking" / "results.json").read_text())
    assert (result["split"], result["seed"]) == ("test", 3)
    assert result["worlds"][0]["seed"] == world_seed(3, result["worlds"][0]["env"], 0,
                                                     split="test")
    (out / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="not a freeze record"):
        _freeze.load_freeze(out / "bad.json")


def _run(rates: dict, envs: dict, errors: dict) -> dict:
    success = {planner: {"overall": {"success_rate": rate},
                         **{env: {"success_rate": value}
                            for env, value in envs.get(planner, {}).items()}}
               for planner, rate in rates.items()}
    return {"navigation-v2": {"envs": list(envs["iKap"]), "success": {"mpc": success}},
            "tracking": {"mean_error": {measure: {controller: {
                planner: {"overall": value} for planner, value in by_planner.items()}
                for controller, by_planner in by_controller.items()}
                for measure, by_controller in errors.items()}}}


def test_claims_are_judged_on_the_mean_over_runs():
    runs = [_run({"iKap": 0.94, "iPlanner": 0.5, "straight": 0.4, "blind-iKap": 0.45,
                  "oracle": 1.0},
                 {"iKap": {"forest": 0.9, "indoor": 0.82}},
                 {"time": {"pid": {"iKap": 0.08, "iPlanner": 0.1},
                           "mpc": {"iKap": 0.09, "iPlanner": 0.1}},
                  "rms": {"pid": {"iKap": 0.1, "iPlanner": 0.1}}}),
            _run({"iKap": 0.88, "iPlanner": 0.6, "straight": 0.4, "blind-iKap": 0.6,
                  "oracle": 0.98},
                 {"iKap": {"forest": 0.7, "indoor": 0.84}},
                 {"time": {"pid": {"iKap": 0.06, "iPlanner": 0.1},
                           "mpc": {"iKap": 0.09, "iPlanner": 0.1}},
                  "rms": {"pid": {"iKap": 0.09, "iPlanner": 0.1}}})]
    record, _, _ = _record()
    rows = {row["name"]: row for row in _freeze.judge_claims(record, runs)}
    assert rows["v2_success"]["value"] == pytest.approx(0.91) and rows["v2_success"]["holds"]
    assert rows["v2_every_env"]["value"] == pytest.approx(0.8) and rows["v2_every_env"]["holds"]
    assert rows["v2_every_env"]["parts"] == pytest.approx([0.8, 0.83])
    assert rows["v2_near_oracle"]["value"] == pytest.approx(0.08)
    assert rows["v2_above_straight"]["value"] == pytest.approx(0.51)
    assert rows["v2_above_blind"]["value"] == pytest.approx(0.385)
    assert not rows["v2_above_blind"]["holds"]
    assert rows["table1_time"]["parts"] == pytest.approx([-30.0, -10.0])
    assert rows["table1_time"]["holds"]
    assert rows["table1_rms"]["value"] == pytest.approx(-5.0) and rows["table1_rms"]["holds"]
    assert "does not hold" in _freeze.claims_markdown(list(rows.values()), len(runs))


def test_claims_read_the_draws_folders_and_refuse_other_splits(tmp_path):
    record, _, _ = _record()
    for command in record["commands"]:
        path = tmp_path / "d0" / command / "results.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({"split": "eval", "seed": 0}))
    with pytest.raises(ValueError, match="not a run of a frozen test draw"):
        _freeze.read_runs([tmp_path / "d0"], record)
    with pytest.raises(ValueError, match="cannot read"):
        _freeze.read_runs([tmp_path / "missing"], record)
