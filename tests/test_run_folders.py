"""Run folders: one writer at a time (locks of training, evaluation and data
generate), --restart that keeps other commands' episodes, damaged
episode-cache lines, and training's interrupts."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from _damage import expect_result
from ikap_drake._files import LOCK_NAME, FolderInUse, lock_folder
from ikap_drake.data import DatasetError, generate
from ikap_drake.evaluation import main
from ikap_drake.evaluation._runner import _read_cache
from ikap_drake.evaluation._tasks import record_from_dict
from ikap_drake.training import TrainConfig, train
from ikap_drake.training import _cli as training_cli

ROOT = Path(__file__).resolve().parents[1]


def _holder(folder: Path, what: str = "evaluation") -> subprocess.Popen:
    """A process that holds ``folder``'s lock as ``what`` until it is killed."""
    process = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from ikap_drake._files import lock_folder\n"
         "with lock_folder(sys.argv[1], sys.argv[2]):\n    print('held', flush=True); time.sleep(600)",
         str(folder), what], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "held"
    return process


def test_a_folder_has_one_holder_and_a_dead_holders_lock_is_taken_over(tmp_path):
    folder = tmp_path / "run"
    with lock_folder(folder, "training") as path:
        assert path == folder / LOCK_NAME and path.read_text() == f"{os.getpid()} training\n"
        with pytest.raises(FolderInUse, match=f"in use: process {os.getpid()} \\(training\\) holds"):
            with lock_folder(folder):
                pass
    assert not (folder / LOCK_NAME).exists()
    holder = _holder(folder)
    try:
        with pytest.raises(FolderInUse, match=f"process {holder.pid} \\(evaluation\\)"):
            with lock_folder(folder):
                pass
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert (folder / LOCK_NAME).read_text() == f"{holder.pid} evaluation\n"  # left by the kill
    with lock_folder(folder) as path:  # taken over: the kernel dropped the dead one's lock
        assert path.read_text() == f"{os.getpid()} command\n"
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="cannot write the folder"):
        with lock_folder(tmp_path / "file" / "run"):
            pass


def test_a_second_training_into_a_folder_in_use_is_refused(tmp_path):
    out = tmp_path / "run"
    config = TrainConfig(data=str(tmp_path / "no-data"), out=str(out))
    holder = _holder(out, "training")
    try:
        with pytest.raises(FolderInUse, match=f"{out} is in use: process {holder.pid} \\(training\\)"):
            train(config, progress=False)
        line = subprocess.run(
            [sys.executable, "-m", "ikap_drake.training", "--out", str(out), "--data",
             str(tmp_path / "no-data"), "--quiet"], cwd=ROOT, capture_output=True, text=True,
            timeout=120)
        assert line.returncode == 1 and "Traceback" not in line.stderr, line.stderr
        assert line.stderr.strip().splitlines()[-1].startswith(f"error: {out} is in use: "
                                                              f"process {holder.pid}")
    finally:
        holder.kill()
        holder.wait()
    assert sorted(path.name for path in out.iterdir()) == [LOCK_NAME]  # nothing written


def test_an_evaluation_into_a_folder_in_use_exits_1_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "eval"
    holder = _holder(out)
    try:
        assert main(["tracking", "--quick", "--envs", "forest", "--workers", "1", "--quiet",
                     "--out", str(out)]) == 1
    finally:
        holder.kill()
        holder.wait()
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and error[0].startswith(f"error: {out} is in use: process "
                                                   f"{holder.pid} (evaluation) holds")
    assert sorted(path.name for path in out.iterdir()) == [LOCK_NAME]


def test_a_second_generate_into_a_dataset_in_use_is_refused(tmp_path):
    out = tmp_path / "data"
    holder = _holder(out, "data generate")
    try:
        with pytest.raises(DatasetError, match=f"{out} is in use: process {holder.pid} "
                                               f"\\(data generate\\)"):
            generate(out, envs=("forest",), frames_per_env=10, worlds_per_env=1, progress=False)
    finally:
        holder.kill()
        holder.wait()
    assert sorted(path.name for path in out.iterdir()) == [LOCK_NAME]


@pytest.mark.parametrize("checkpoint", [False, True])
def test_an_interrupted_training_exits_130_saying_how_to_go_on(tmp_path, monkeypatch, capsys,
                                                               checkpoint):
    out = tmp_path / "run"
    if checkpoint:
        out.mkdir()
        (out / "checkpoint.pt").write_bytes(b"")

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(training_cli, "train", interrupted)
    with pytest.raises(SystemExit) as exit_:
        training_cli.main(["--out", str(out), "--quiet"])
    assert exit_.value.code == 130
    message = capsys.readouterr().err.strip()
    if checkpoint:
        assert message.endswith(f"continue with: python -m ikap_drake.training --out {out} "
                                f"--quiet --resume")
    else:
        assert message == (f"interrupted; no checkpoint was written yet; start again with: "
                           f"python -m ikap_drake.training --out {out} --quiet")


def _cache_keys(cache: Path) -> dict:
    return {entry["key"]: entry["record"] for entry in map(json.loads, cache.open())}


def test_restart_runs_its_own_episodes_again_and_keeps_the_others(tmp_path):
    """navigation, then navigation-v2 twice, the second with --restart, into
    one folder: navigation's episodes stay cached (a third run of navigation
    runs none)."""
    out = tmp_path / "eval"
    options = ["--quick", "--envs", "forest", "--navigation-pairs", "forest=1", "--v2-pairs", "1",
               "--max-time", "2", "--planners", "straight", "--workers", "1", "--quiet",
               "--out", str(out)]
    assert main(["navigation", *options]) == 0
    navigation = _cache_keys(out / "episodes.jsonl")
    assert main(["navigation-v2", *options]) == 0
    v2 = {k: v for k, v in _cache_keys(out / "episodes.jsonl").items() if k not in navigation}
    assert main(["navigation-v2", "--restart", *options]) == 0
    timing = json.loads((out / "navigation-v2" / "results.json").read_text())["timing"]
    assert timing["episodes_run"] == len(v2) > 0
    cached = _cache_keys(out / "episodes.jsonl")
    assert {k: cached[k] for k in navigation} == navigation
    assert set(cached) == set(navigation) | set(v2)
    assert main(["navigation", *options]) == 0
    timing = json.loads((out / "navigation" / "results.json").read_text())["timing"]
    assert (timing["episodes_run"], timing["episodes_cached"]) == (0, len(navigation))


def _navigate_record(**changes) -> dict:
    return {"outcome": "reached_goal", "reason": "", "time": 4.2, "wall_time": 0.5,
            "path_length": 6.1, "goal_distance": 0.3, "num_plans": 42, "peak_speed": 1.9,
            "mean_speed": 1.4, "recoveries": 0, "timings": {"render": 0.1, "network": 0.2},
            "path": [[0.0, 0.0], [6.0, 0.5]], **changes}


def _track_record(**changes) -> dict:
    return {"error": {"time": 0.1, "rms": 0.12, "closest": 0.05, "max": 0.3},
            "plan": [[0.0, 0.0, 0.0], [1.0, 0.1, 0.1]], "executed": [[0.0, 0.0], [1.0, 0.1]],
            "plan_length": 1.0, "plan_clearance": 0.8, "executed_clearance": 0.7,
            "collision_probability": 0.2, "peak_speed": 1.5, "wall_time": 0.2, **changes}


def _sequence_record(**changes) -> dict:
    leg = {"goal": [1.0, 2.0], "outcome": "reached_goal", "reason": "", "time": 3.0,
           "path_length": 2.5, "peak_speed": 1.2, "recoveries": 0}
    return {"legs": [leg], "path": [[0.0, 0.0], [1.0, 2.0]], "plans": [[[0.0, 0.0]]],
            "wall_time": 0.4, "reached": 1, **changes}


# (variant, a cache line that parses, with a bad value). Every one is skipped
# on reading (its episode runs again); the good line beside it is kept.
BAD_LINES = [
    ("outcome unknown", _navigate_record(outcome="won")),
    ("outcome running", _navigate_record(outcome="running")),
    ("time negative", _navigate_record(time=-1.0)),
    ("time a string", _navigate_record(time="4.2")),
    ("time true", _navigate_record(time=True)),
    ("num_plans a float", _navigate_record(num_plans=4.5)),
    ("recoveries negative", _navigate_record(recoveries=-1)),
    ("reason a number", _navigate_record(reason=5)),
    ("timings a list", _navigate_record(timings=[0.1])),
    ("timings negative", _navigate_record(timings={"render": -1.0})),
    ("path 3 columns", _navigate_record(path=[[0.0, 0.0, 0.0]])),
    ("path a string", _navigate_record(path="0,0")),
    ("path with null", _navigate_record(path=[[0.0, None]])),
    ("a field missing", {k: v for k, v in _navigate_record().items() if k != "mean_speed"}),
    ("an extra field", _navigate_record(score=1)),
    ("error a number", _track_record(error=0.1)),
    ("error missing rms", _track_record(error={"time": 0.1, "closest": 0.0, "max": 0.3})),
    ("error negative", _track_record(error={"time": -0.1, "rms": 0.1, "closest": 0.0,
                                            "max": 0.3})),
    ("plan 2 columns", _track_record(plan=[[0.0, 0.0]])),
    ("probability 1.5", _track_record(collision_probability=1.5)),
    ("clearance a dict", _track_record(plan_clearance={})),
    ("legs empty", _sequence_record(legs=[], reached=0)),
    ("legs not a list", _sequence_record(legs={"a": 1})),
    ("leg goal 3 numbers", _sequence_record(legs=[{**_sequence_record()["legs"][0],
                                                   "goal": [1.0, 2.0, 3.0]}])),
    ("plans 3 columns", _sequence_record(plans=[[[0.0, 0.0, 0.0]]])),
    ("reached wrong", _sequence_record(reached=0)),
    ("record a list", [1, 2]),
]


@pytest.mark.parametrize("variant, record", BAD_LINES, ids=[case[0] for case in BAD_LINES])
def test_a_cache_line_with_bad_values_is_skipped_and_its_episode_runs_again(tmp_path, variant,
                                                                            record):
    with pytest.raises(ValueError) as error:
        record_from_dict(record)
    assert "\n" not in str(error.value) and str(error.value).split(":")[0] in (
        "TrackRecord", "NavigateRecord", "SequenceRecord", "Leg", "not an episode record")
    cache = tmp_path / "episodes.jsonl"
    good = json.dumps({"key": "good", "record": _navigate_record()})
    cache.write_text(good + "\n" + json.dumps({"key": "bad", "record": record}) + "\n")
    expect_result("episode cache line", lambda: _read_cache(cache),
                  lambda records: list(records) == ["good"], guard=[tmp_path])


def test_the_good_records_round_trip():
    for record in (_navigate_record(), _track_record(), _sequence_record()):
        assert record_from_dict(record).to_dict() == record
