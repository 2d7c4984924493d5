"""The runner (determinism, workers, resumable cache) and the command line:
each command's --quick run, valid JSON, reproducibility, clear errors."""

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ikap_drake.evaluation import (COMMANDS, OUTCOMES, SEED_COMMANDS, Episode, Leg,
                                   NavigateRecord, NavigateTask, Runner, SequenceRecord,
                                   SequenceTask, TrackingConfig, TrackingError, TrackRecord,
                                   TrackTask, WorldSpec, main, planner_spec,
                                   shipped_planner_specs)
from ikap_drake import _workers
from ikap_drake.evaluation import _planners
from ikap_drake.evaluation import _runner as runner_module
from ikap_drake.evaluation._report import _SPLIT_WORLDS
from ikap_drake.evaluation._scenarios import SPLITS
from ikap_drake.evaluation._tasks import record_from_dict
from ikap_drake.planning import Planner, PlannerNetwork, preset, save_planner
from ikap_drake.worlds import Cylinder, World

OPEN = World("test_field", 0, (-8.0, -8.0, 8.0, 8.0), (Cylinder((3.0, 1.5), 0.4, 2.0),))


def _strict_json(path: Path):
    def refuse(constant):
        raise ValueError(f"{path} holds {constant}: not strict JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.fixture(scope="module")
def planner_files(tmp_path_factory):
    """Two small untrained planners (fixed seeds), of kinds iplanner and ikap."""
    folder = tmp_path_factory.mktemp("planners")
    files = {}
    for seed, kind in ((1, "iplanner"), (2, "ikap")):
        torch.manual_seed(seed)
        files[kind] = save_planner(folder / f"{kind}.pt", Planner(PlannerNetwork(preset("cpu"))),
                                   kind=kind, metadata={"config": {"planner": kind,
                                                                   "turning_radius": 1.46}})
    return files


@pytest.fixture(scope="module")
def quick_run(planner_files, tmp_path_factory):
    """One `all --quick` run on two envs, shared by the tests below."""
    out = tmp_path_factory.mktemp("evaluation")
    argv = ["all", "--quick", "--envs", "forest,indoor", "--workers", "1", "--quiet", "--out",
            str(out), "--planners",
            f"iPlanner={planner_files['iplanner']}", f"iKap={planner_files['ikap']}"]
    assert main(argv) == 0
    return out, argv


def _without_wall_times(record) -> dict:
    return {k: v for k, v in record.to_dict().items() if k not in ("wall_time", "timings")}


def test_tasks_are_validated_floats_and_give_their_key_dicts():
    assert TrackTask(np.array([1, 2, 0.5]), (3, 4)).to_dict() == \
        {"kind": "track", "X_WB": [1.0, 2.0, 0.5], "p_WG": [3.0, 4.0]}
    assert NavigateTask((0, 0, 0), (1, 1), 5).to_dict() == \
        {"kind": "navigate", "X_WB": [0.0, 0.0, 0.0], "p_WG": [1.0, 1.0], "max_time": 5.0}
    assert SequenceTask((0, 0, 0), [(1, 1), (2, 0)], 3).to_dict() == \
        {"kind": "sequence", "X_WB": [0.0, 0.0, 0.0], "goals": [[1.0, 1.0], [2.0, 0.0]],
         "max_time": 3.0}
    for make, message in ((lambda: TrackTask((0, 0), (1, 1)), "X_WB must be 3 finite"),
                          (lambda: TrackTask((0, 0, 0), (1, math.nan)), "p_WG must be 2"),
                          (lambda: NavigateTask((0, 0, 0), (1, 1), 0), "max_time must be"),
                          (lambda: SequenceTask((0, 0, 0), (), 1), "at least one"),
                          (lambda: SequenceTask((0, 0, 0), [(1, "x")], 1), "a goal must be")):
        with pytest.raises(ValueError, match=message):
            make()


def test_records_round_trip_their_cache_lines():
    legs = (Leg((1.0, 2.0), "reached_goal", "reached_goal: 0.4 m", 3.5, 4.25, 1.5, 1),
            Leg((3.0, -1.0), "collision", "collision: 0.2 m", 0.75, 1.0, 1.25, 0))
    records = [
        TrackRecord(TrackingError(0.1, 0.2, 0.05, 0.3), ((0.0, 0.0, 0.0), (1.0, 0.5, 0.1)),
                    ((0.0, 0.0), (1.0, 0.5)), 1.2, 0.4, 0.35, 0.01, 1.4, 0.2),
        NavigateRecord("timeout", "timeout: 6.0 s passed", 6.0, 1.5, 2.0, 3.0, 60, 1.4, 0.3, 0,
                       {"render": 0.5}, ((0.0, 0.0), (0.5, 0.1))),
        SequenceRecord(legs, ((0.0, 0.0), (4.0, 2.0)), (((0.0, 0.0), (1.0, 1.0)),), 2.5)]
    for record in records:
        line = json.loads(json.dumps(record.to_dict()))
        assert record_from_dict(line) == record
        assert json.dumps(type(record).from_dict(line).to_dict()) == json.dumps(line)
    assert records[2].to_dict()["reached"] == records[2].reached == 1
    assert list(records[0].to_dict()) == ["error", "plan", "executed", "plan_length",
                                          "plan_clearance", "executed_clearance",
                                          "collision_probability", "peak_speed", "wall_time"]
    with pytest.raises(ValueError, match="needs the fields"):
        TrackRecord.from_dict({**records[0].to_dict(), "extra": 1})
    with pytest.raises(ValueError, match="legs reached"):
        SequenceRecord.from_dict({**records[2].to_dict(), "reached": 2})
    with pytest.raises(ValueError, match="not an episode record"):
        record_from_dict({"wall_time": 1.0})


def test_keys_hold_a_code_fingerprint_blind_to_docstrings_and_comments(planner_files,
                                                                      monkeypatch):
    plain = "LIMIT = 2\n\n\ndef f(x):\n    return x + LIMIT\n"
    documented = ('"""Module."""\nLIMIT = 2\n"""The limit."""\n\n\ndef f(x):  # adds it\n'
                  '    """x + LIMIT."""\n    return (x\n            + LIMIT)\n')
    assert runner_module._code(plain) == runner_module._code(documented)
    assert runner_module._code(plain) != runner_module._code(plain.replace("+", "-"))
    fingerprint = runner_module.code_fingerprint()
    assert len(fingerprint) == 64 and runner_module.code_fingerprint() is fingerprint
    episode = Episode(WorldSpec.of(OPEN), planner_spec("iKap", planner_files["ikap"]),
                      TrackingConfig().loop("pid"), TrackTask((0.0, 0.0, 0.0), (5.0, 0.0)))
    key = episode.key()
    monkeypatch.setattr(runner_module, "code_fingerprint", lambda: "0" * 64)
    assert episode.key() != key


def test_episodes_do_not_depend_on_their_job_or_the_workers(planner_files, tmp_path):
    spec = planner_spec("iKap", planner_files["ikap"])
    world = WorldSpec.of(OPEN)
    loop = TrackingConfig().loop("mpc")
    episodes = [Episode(world, spec, loop, TrackTask((x, 0.0, 0.3 * x), (x + 4.0, 1.0)))
                for x in (-2.0, 1.0)]
    episodes.append(Episode(world, spec, TrackingConfig().loop("pid", plant="dubins"),
                            NavigateTask((0.0, -3.0, 0.0), (4.0, -3.0), max_time=1.0)))
    with Runner(workers=1, progress=False) as runner:
        together = runner.run(episodes)
    with Runner(workers=1, progress=False) as runner:
        alone = runner.run(episodes[1:2])
    assert _without_wall_times(alone[0]) == _without_wall_times(together[1])
    with Runner(workers=2, progress=False) as runner:  # spawned workers
        spread = runner.run(episodes)
    assert [_without_wall_times(r) for r in spread] == [_without_wall_times(r) for r in together]
    error = together[0].error
    assert error.closest <= error.time <= error.rms <= error.max
    assert len(together[0].plan) == len(together[0].executed) == 26


def test_worker_pools_are_replaced_without_losing_jobs(planner_files, monkeypatch):
    """With one job per worker and pool, five jobs need three fresh pools of
    two workers; every record comes back, equal to a single process's."""
    monkeypatch.setattr(runner_module, "JOBS_PER_WORKER", 1)
    monkeypatch.setitem(runner_module._CHUNK, "track", 1)  # one episode per job
    spec = planner_spec("iPlanner", planner_files["iplanner"])
    loop = TrackingConfig().loop("pid")
    episodes = [Episode(WorldSpec.of(OPEN), spec, loop, TrackTask((0.0, y, 0.0), (5.0, y)))
                for y in (-2.0, -1.0, 0.0, 1.0, 2.0)]
    pools = []
    original = _workers.ProcessPoolExecutor

    def counting_pool(*args, **kwargs):
        pools.append(original(*args, **kwargs))
        return pools[-1]

    monkeypatch.setattr(_workers, "ProcessPoolExecutor", counting_pool)
    with Runner(workers=2, progress=False) as runner:
        records = runner.run(episodes)
    assert len(pools) == 3
    with Runner(workers=1, progress=False) as runner:
        expected = runner.run(episodes)
    assert [_without_wall_times(r) for r in records] == [_without_wall_times(r) for r in expected]


def test_the_cache_resumes_and_survives_a_cut_line(planner_files, tmp_path):
    spec = planner_spec("iPlanner", planner_files["iplanner"])
    loop = TrackingConfig().loop("pid")
    episodes = [Episode(WorldSpec.of(OPEN), spec, loop, TrackTask((0.0, y, 0.0), (5.0, y)))
                for y in (-1.0, 1.0)]
    cache = tmp_path / "episodes.jsonl"
    with Runner(cache=cache, progress=False) as runner:
        first = runner.run(episodes[:1])
    with cache.open("a") as file:
        file.write('{"key": "cut sh')  # a kill in the middle of a line
    with Runner(cache=cache, progress=False) as runner:
        both = runner.run(episodes)
        assert (runner.stats.cached, runner.stats.run) == (1, 1)
    assert both[0] == first[0]
    with Runner(cache=cache, progress=False) as runner:
        assert runner.run(episodes) == both and runner.stats.run == 0
    with Runner(cache=cache, restart=True, progress=False) as runner:
        runner.run(episodes[:1])
        assert runner.run(episodes[:1]) == runner.run(episodes[:1])  # run once, then served
        assert runner.stats.run == 1
    with Runner(cache=cache, progress=False) as runner:  # the rerun's record, the other kept
        assert runner.run(episodes)[1] == both[1] and runner.stats.run == 0


def test_all_quick_writes_every_result_as_strict_json(quick_run):
    out, _ = quick_run
    for command in COMMANDS:
        result = _strict_json(out / command / "results.json")
        assert result["command"] == command and result["seed"] == 0
        assert [p["name"] for p in result["planners"]] == ["iPlanner", "iKap"]
        assert result["baseline"] == "iPlanner"
        assert (out / command / "table.md").read_text().startswith(f"## {command}")
        assert all(png.read_bytes()[:4] == b"\x89PNG" for png in (out / command).glob("*.png"))
    tracking = _strict_json(out / "tracking" / "results.json")
    assert len(tracking["pairs"]) == 2 and len(tracking["per_pair"]) == 2 * 2 * 3
    assert [p["env"] for p in tracking["pairs"]] == ["forest", "indoor"]
    for controller in ("pid", "mpc", "mpc-dev"):  # mpc-dev: the dev-tuned MPC
        means = tracking["mean_error"]["time"][controller]
        for name in ("iPlanner", "iKap"):
            rows = [r["error_time"] for r in tracking["per_pair"]
                    if r["planner"] == name and r["loop"] == controller]
            assert means[name]["overall"] == pytest.approx(np.mean(rows), abs=1e-4)
        reduction = tracking["reduction"][controller]["iKap"]["overall"]
        assert reduction == pytest.approx(100 * (means["iKap"]["overall"] /
                                                 means["iPlanner"]["overall"] - 1))
    navigation = _strict_json(out / "navigation" / "results.json")
    for name in ("iPlanner", "iKap"):
        overall = navigation["success"]["mpc"][name]["overall"]
        assert sum(overall["outcomes"].values()) == overall["episodes"] == 2
        assert set(overall["outcomes"]) == set(OUTCOMES)
    assert all(e["outcome"] in OUTCOMES for e in navigation["episodes"])
    by_detour = navigation["success_by_detour"]["mpc"]["iKap"].values()
    assert sum(b["episodes"] for b in by_detour) == 2
    assert sum(b["successes"] for b in by_detour) == \
        navigation["success"]["mpc"]["iKap"]["overall"]["successes"]
    radius = _strict_json(out / "radius" / "results.json")
    assert radius["turning_radii"] == [1.46, 3.0]
    # The radius sweep at 1.46 m reuses Table I's episodes: the same numbers.
    assert radius["curves"]["mpc"]["iKap"]["overall"][0] == \
        tracking["mean_error"]["time"]["mpc"]["iKap"]["overall"]
    transfer = _strict_json(out / "transfer" / "results.json")
    assert {(r["plant"], r["controller"]) for r in transfer["rows"]} == \
        {(p, c) for p in ("dubins", "bicycle") for c in ("pid", "mpc")}
    qualitative = _strict_json(out / "qualitative" / "results.json")
    assert [s["scene"]["name"] for s in qualitative["scenes"]] == ["star", "uturn", "obstacles"]
    report = (out / "report.md").read_text()
    assert "Table I" in report and "Table II" in report and "0.2084" in report
    assert set(_SPLIT_WORLDS) == set(SPLITS)  # the report says what each split's worlds are
    assert f"split `eval`: {_SPLIT_WORLDS['eval']}" in report
    summary = _strict_json(out / "summary.json")
    assert summary["timings"]["all"]["episodes_run"] > 0


def test_report_computes_the_summaries_again_from_the_records_alone(quick_run, tmp_path):
    out, _ = quick_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns("episodes.jsonl"))
    assert main(["report", "--out", str(copy)]) == 0
    for command in ("navigation", "navigation-v2"):  # the same summaries, bit for bit
        assert _strict_json(copy / command / "results.json") == \
            _strict_json(out / command / "results.json")
        assert (copy / command / "table.md").read_text() == \
            (out / command / "table.md").read_text()
    fresh, again = (_strict_json(folder / "tracking" / "results.json") for folder in (out, copy))
    for label, planners in fresh["reduction"].items():  # from errors rounded to 0.01 mm
        for planner, row in planners.items():
            redone = again["reduction"][label][planner]
            assert redone["overall_ci95"] == pytest.approx(row["overall_ci95"], abs=0.5)
            assert {k: v for k, v in redone.items() if k != "overall_ci95"} == \
                {k: v for k, v in row.items() if k != "overall_ci95"}
    assert "computed again from its records by `python -m ikap_drake.evaluation report" in \
        (copy / "report.md").read_text()


def test_same_seed_same_numbers_and_each_command_resumes(quick_run, tmp_path):
    out, argv = quick_run
    options = argv[argv.index("--envs"):argv.index("--envs") + 2] + \
        argv[argv.index("--planners"):]
    fresh = tmp_path / "fresh"
    assert main(["tracking", "--quick", "--workers", "1", "--quiet", "--out", str(fresh),
                 *options]) == 0
    first = _strict_json(out / "tracking" / "results.json")
    again = _strict_json(fresh / "tracking" / "results.json")
    assert again["per_pair"] == first["per_pair"] and again["pairs"] == first["pairs"]
    assert again["timing"]["episodes_run"] == 12  # 2 envs x 2 planners x PID, MPC, MPC (dev)
    for command in COMMANDS:  # every episode is in the shared cache now
        assert main([command, "--quick", "--workers", "1", "--quiet", "--out", str(out),
                     *options]) == 0
        assert _strict_json(out / command / "results.json")["timing"]["episodes_run"] == 0


def test_all_evaluates_each_training_seed_in_one_cache_and_summarises_them(tmp_path, capsys):
    """`all --seeds 0,1` on the shipped planners: seed 0 every command into
    OUT/, seed 1 the seed commands into OUT/seed1/, straight and oracle once."""
    out = tmp_path / "out"
    assert main(["all", "--seeds", "0,1", "--quick", "--envs", "forest", "--radii", "1.46",
                 "--workers", "1", "--quiet", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert printed["seeds"] == ["s0", "s1"]
    assert printed["commands"] == [*COMMANDS, *(f"seed1/{c}" for c in SEED_COMMANDS)]
    names = ["iPlanner", "iKap", "straight", "blind-iKap", "oracle"]
    specs = {seed: shipped_planner_specs(seed) for seed in (0, 1)}
    assert specs[0][1].sha256 != specs[1][1].sha256
    for command in SEED_COMMANDS:
        for seed, folder in ((0, out), (1, out / "seed1")):
            result = _strict_json(folder / command / "results.json")
            count = 5 if command in ("navigation", "navigation-v2") else 2
            assert [p["name"] for p in result["planners"]] == names[:count]
            assert [p["sha256"] for p in result["planners"]] == \
                [spec.sha256 for spec in specs[seed][:count]]
            assert all(p["training"]["seed"] == seed for p in result["planners"]
                       if p["control"] in (None, "blind"))
            assert (folder / command / "table.md").read_text().startswith(f"## {command}")
        if command != "tracking":  # straight and oracle: seed 0's records, wall time and all
            rows = [[e for e in _strict_json(folder / command / "results.json")["episodes"]
                     if e["planner"] in ("straight", "oracle")] for folder in (out, out / "seed1")]
            assert len(rows[0]) == 2 and rows[1] == rows[0]
    assert sorted(path.name for path in (out / "seed1").iterdir()) == sorted(SEED_COMMANDS)
    summary = _strict_json(out / "summary.json")
    for command in ("navigation", "navigation-v2"):  # 1 pair: 3 planners run, 2 from the cache
        timing = summary["timings"][f"seed1/{command}"]
        assert (timing["episodes_run"], timing["episodes_cached"]) == (3, 2)
    assert set(summary["seeds"]) == {"s0", "s1"}
    assert summary["seeds"]["s1"]["episodes_cached"] == 4
    seeds = _strict_json(out / "seeds" / "results.json")
    assert seeds["runs"] == {"s0": str(out), "s1": str(out / "seed1")}
    assert set(seeds) >= {"tracking", "navigation", "navigation-v2"}
    oracle, ikap = (seeds["navigation-v2"]["mpc"][name]["overall"] for name in ("oracle", "iKap"))
    assert oracle["same_in_every_run"] and not ikap["same_in_every_run"]
    assert "| MPC | iKap |" in (out / "seeds" / "table.md").read_text()
    report = (out / "report.md").read_text()
    assert "## Seeds" in report and "Seeds, navigation v2: iKap reaches" in report
    assert "Seeds, Table I MPC: iKap's error is lower than iPlanner's in" in report
    assert "[tracking](seed1/tracking/table.md)" in report
    # A single command takes --seeds too: every episode is cached now.
    assert main(["tracking", "--seeds", "0,1", "--quick", "--envs", "forest", "--workers", "1",
                 "--quiet", "--out", str(out)]) == 0
    assert json.loads(capsys.readouterr().out)["episodes_run"] == 0
    assert set(_strict_json(out / "seeds" / "results.json")) == {"command", "command_line",
                                                                 "runs", "tracking"}


@pytest.mark.parametrize("arguments, message", [
    (["all", "--seeds", "0,1"], "--seeds picks the training seeds of the shipped planners"),
    (["tracking", "--seeds", "0,3"], "among 0,1,2"),
    (["tracking", "--seeds", "1,1"], "distinct"),
    (["radius", "--seeds", "0"], "--seeds (training seeds of the shipped planners) runs with "
                                 "all, freeze, tracking, navigation, navigation-v2, not radius"),
])
def test_seeds_take_the_shipped_planners_of_the_seed_commands_only(arguments, message,
                                                                     planner_files, tmp_path,
                                                                     capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([*arguments, "--planners", f"p={planner_files['ikap']}", "--out",
              str(tmp_path / "out")])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    for arguments, message in ((["all", "--seeds", "1,2"], "all --seeds must include 0"),
                               (["seeds", "--seeds", "0,1", "--runs", "a=x", "b=y"],
                                "not seeds")):
        with pytest.raises(SystemExit):
            main([*arguments, "--out", str(tmp_path / "out")])
        assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("arguments, message", [
    (["moon"], "invalid choice"),
    (["tracking", "--workers", "0"], "must be a positive integer"),
    (["tracking", "--seed", "-1"], "non-negative integer"),
    (["tracking", "--pairs", "5"], "multiple of the number of envs"),
    (["radius", "--radii", "1,x"], "turning radii must be comma-separated"),
    (["navigation", "--navigation-pairs", "moon=3"], "ENV=COUNT"),
    (["tracking", "--envs", "forest,moon"], "envs must be distinct names"),
    (["tracking", "--planners", "a=/no/such/file.pt"], "does not exist"),
    (["tracking", "--planners", "bad name=x.pt"], "is not valid"),
    (["tracking", "--baseline", "nobody"], "is not among the planners"),
    (["tracking", "--split", "train"], "invalid choice"),
])
def test_invalid_arguments_give_clear_errors(arguments, message, planner_files, tmp_path,
                                             capsys):
    if "--planners" not in arguments:
        arguments = [*arguments, "--planners", f"p={planner_files['ikap']}",
                     f"q={planner_files['iplanner']}"]
    with pytest.raises(SystemExit) as exit_info:
        main([*arguments, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_duplicate_names_an_output_file_and_missing_shipped_files_are_refused(
        planner_files, tmp_path, capsys, monkeypatch):
    path = str(planner_files["ikap"])
    for arguments, message in (
            (["--planners", path, path], "must be unique"),
            (["--planners", path, "--out", str(planner_files["ikap"])], "is a file")):
        with pytest.raises(SystemExit):
            main(["tracking", "--quick", *arguments])
        assert message in capsys.readouterr().err
    monkeypatch.setattr(_planners, "CHECKPOINT_DIR", tmp_path / "empty")
    with pytest.raises(SystemExit):
        main(["tracking", "--quick", "--out", str(tmp_path / "out")])
    assert "shipped planner files" in capsys.readouterr().err


def test_the_module_runs_with_help():
    done = subprocess.run([sys.executable, "-m", "ikap_drake.evaluation", "--help"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0
    assert "Table I" in done.stdout and "--planners" in done.stdout
