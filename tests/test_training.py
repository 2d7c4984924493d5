import json
import math
import os
import shutil
import subprocess
import sys

import pytest
import torch
from torch.utils.data import DataLoader

from ikap_drake._files import tensor_digest
from ikap_drake.data import NavigationDataset, generate
from ikap_drake.kinematics import KinematicBicycle
from ikap_drake.planning import Planner, PlannerNetwork, load_planner
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.training import (CheckpointError, TrainConfig, TrainingDiverged,
                                 UpperLevelObjective, load_checkpoint, train)
from ikap_drake.training import _loop
from ikap_drake.training._state import CHECKPOINT_KEYS, RunState


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "tiny"
    generate(root, envs=("forest", "indoor"), frames_per_env=40, worlds_per_env=2, seed=0,
             progress=False)
    return root


@pytest.fixture(scope="module")
def batch(tiny_data):
    dataset = NavigationDataset(tiny_data)
    return next(iter(DataLoader(dataset, batch_size=8, shuffle=False)))


def tiny_config(tiny_data, out, **changes):
    return TrainConfig(data=str(tiny_data), out=str(out), batch_size=8, epochs=1,
                       val_items=8, threads=1, warmup_steps=2, **changes)


def make_planner(config, seed=0):
    torch.manual_seed(seed)
    return Planner(PlannerNetwork(config.planner_config), num_poses=config.profile.num_poses)


def graph_names(tensor):
    seen, stack, names = set(), [tensor.grad_fn], set()
    while stack:
        node = stack.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        names.add(type(node).__name__)
        stack.extend(next_node for next_node, _ in node.next_functions)
    return names


@pytest.mark.parametrize("planner", ["ikap", "iplanner"])
def test_a_few_steps_lower_the_loss_on_a_fixed_batch(batch, planner):
    config = TrainConfig(planner=planner)
    model, objective = make_planner(config), UpperLevelObjective(config)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        loss = objective(model(batch["depth"], batch["goal_B"]), batch)["total"].mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.9 * losses[0]


def test_gradients_reach_every_parameter_through_the_mpc(batch):
    config = TrainConfig()
    model, objective = make_planner(config), UpperLevelObjective(config)
    plan = model(batch["depth"], batch["goal_B"])
    # only the MPC trajectory carries this loss back to the network
    states = objective.mpc(plan.reference).states
    (states[..., :2] ** 2).sum().backward()
    for name, parameter in model.named_parameters():
        if "fear" in name:  # the collision head does not shape the path
            continue
        assert parameter.grad is not None and torch.isfinite(parameter.grad).all(), name
        assert parameter.grad.abs().sum() > 0, name
    model.zero_grad()
    objective(model(batch["depth"], batch["goal_B"]), batch)["total"].mean().backward()
    for name, parameter in model.named_parameters():
        assert torch.isfinite(parameter.grad).all() and parameter.grad.abs().sum() > 0, name


def test_objective_is_the_weighted_sum_of_its_terms(batch):
    config = TrainConfig(alpha=0.3, beta=1.7, gamma=0.9, gamma_goal=2.0, gamma_straight=0.4,
                         gamma_tracking=1.3)
    terms = UpperLevelObjective(config)(make_planner(config)(batch["depth"], batch["goal_B"]),
                                        batch)
    expected = 0.3 * terms["fear"] + 1.7 * terms["environment"] + 0.9 * (
        2.0 * terms["goal"] + 0.4 * terms["straight"] + 1.3 * terms["tracking"])
    torch.testing.assert_close(terms["total"], expected)
    assert (terms["tracking"] > 0).all()


def test_iplanner_mode_has_no_mpc_in_its_graph(batch):
    for planner, has_mpc in (("iplanner", False), ("ikap", True)):
        config = TrainConfig(planner=planner)
        total = UpperLevelObjective(config)(
            make_planner(config)(batch["depth"], batch["goal_B"]), batch)["total"].sum()
        assert ("_ImplicitMPCBackward" in graph_names(total)) == has_mpc, planner
    terms = UpperLevelObjective(TrainConfig(planner="iplanner"))(
        make_planner(config)(batch["depth"], batch["goal_B"]), batch)
    assert (terms["tracking"] == 0).all()


@pytest.mark.parametrize("mpc_threads", [1, None])
def test_the_mpc_solves_on_its_own_thread_count(batch, monkeypatch, mpc_threads):
    """The objective's MPC (training and validation) runs on ``mpc_threads``
    torch threads and gives the network its threads back afterwards."""
    config = TrainConfig(mpc_threads=mpc_threads)
    plan = make_planner(config)(batch["depth"], batch["goal_B"])
    objective, seen = UpperLevelObjective(config), []
    solve = objective.mpc.forward
    monkeypatch.setattr(objective.mpc, "forward",
                        lambda *args: seen.append(torch.get_num_threads()) or solve(*args))
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        objective(plan, batch)
        objective.metrics(plan, batch)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)
    assert seen == [mpc_threads or 2] * 2
    with pytest.raises(ValueError, match="mpc_threads must be an integer >= 1"):
        TrainConfig(mpc_threads=0)


def test_mpc_solver_and_compile_reach_the_objectives_mpc():
    default = UpperLevelObjective(TrainConfig()).mpc
    assert default.solver == "compiled" and not default.compile
    batched = UpperLevelObjective(TrainConfig(mpc_solver="batched")).mpc
    assert batched.solver == "batched" and not batched.compile
    assert UpperLevelObjective(TrainConfig(mpc_solver="batched", mpc_compile=True)).mpc.compile
    with pytest.raises(ValueError, match="mpc_compile must be true or false"):
        TrainConfig(mpc_solver="batched", mpc_compile="fast")
    with pytest.raises(ValueError, match="mpc_solver"):
        TrainConfig(mpc_solver="fast")
    with pytest.raises(ValueError, match="set mpc_solver=batched with it"):
        TrainConfig(mpc_compile=True)


def test_mpc_line_search_and_warm_start_reach_the_objectives_mpc():
    default = UpperLevelObjective(TrainConfig()).mpc
    assert (default.line_search, default.warm_start) == ("closed-loop", "reference-lqr")
    plain = UpperLevelObjective(TrainConfig(mpc_line_search="open-loop",
                                            mpc_warm_start="arcs")).mpc
    assert (plain.line_search, plain.warm_start) == ("open-loop", "arcs")
    with pytest.raises(ValueError, match="mpc_line_search must be one of"):
        TrainConfig(mpc_line_search="wolfe")
    with pytest.raises(ValueError, match="mpc_warm_start must be one of"):
        TrainConfig(mpc_warm_start="pursuit")


def test_train_writes_the_run_directory(tiny_data, tmp_path):
    summary = train(tiny_config(tiny_data, tmp_path / "run"), progress=False)
    run = tmp_path / "run"
    for name in ("checkpoint.pt", "planner.pt", "metrics.csv", "loss_curves.png",
                 "summary.md", "summary.json", "config.json"):
        assert (run / name).is_file(), name
    assert summary["steps"] == summary["train_items"] // 8
    header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    for column in ("train_fear", "val_environment", "val_tracked_collision_rate",
                   "val_tracking_residual"):
        assert column in header
    planner = load_planner(run / "planner.pt")
    assert planner.kind == "ikap"
    checkpoint = load_checkpoint(run / "checkpoint.pt")
    assert checkpoint["step"] == summary["steps"] and checkpoint["epoch"] == 1
    assert TrainConfig.from_dict(json.loads((run / "config.json").read_text())) == \
        tiny_config(tiny_data, run)
    # Where the steps' time went: every phase took time, and together no
    # more than the run.
    split = summary["step_seconds"]
    assert set(split) == {"data", "network", "mpc", "costs", "backward"}
    assert all(seconds > 0 for seconds in split.values()), split
    assert sum(split.values()) * summary["steps"] < summary["seconds"]
    assert "Wall time per step: data" in (run / "summary.md").read_text()


def test_a_bicycle_profile_trains_through_the_bicycles_mpc_and_is_recorded(tiny_data,
                                                                          tmp_path):
    profile = DEFAULT_PROFILE.replace(model="bicycle", turning_radius=0.73, wheelbase=0.4)
    config = tiny_config(tiny_data, tmp_path / "run", profile=profile, max_steps=2)
    objective = UpperLevelObjective(config)
    assert isinstance(objective.mpc.model, KinematicBicycle)
    assert objective.mpc.model.max_steering == pytest.approx(math.atan(0.4 / 0.73))
    summary = train(config, progress=False)
    assert summary["steps"] == 2 and summary["step_seconds"]["mpc"] > 0
    planner = load_planner(tmp_path / "run" / "planner.pt")
    assert planner.profile == profile
    assert TrainConfig.from_dict(summary["config"]).profile.model == "bicycle"
    assert "Robot: bicycle, R_min 0.73 m, wheelbase 0.4 m" in \
        (tmp_path / "run" / "summary.md").read_text()


def test_iplanner_steps_spend_no_time_in_the_mpc(tiny_data, tmp_path):
    summary = train(tiny_config(tiny_data, tmp_path / "run", planner="iplanner", max_steps=2),
                    progress=False)
    assert summary["step_seconds"]["mpc"] == 0.0
    assert summary["step_seconds"]["network"] > 0


def test_killed_run_resumes_to_the_same_weights(tiny_data, tmp_path, monkeypatch):
    config = dict(checkpoint_seconds=1e-9)  # a checkpoint after every step
    train(tiny_config(tiny_data, tmp_path / "straight", **config), progress=False)
    reference = load_checkpoint(tmp_path / "straight" / "checkpoint.pt")

    calls = {"n": 0}
    original = UpperLevelObjective.__call__

    def interrupted(self, plan, batch):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # killed in the middle of step 3
        return original(self, plan, batch)

    monkeypatch.setattr(UpperLevelObjective, "__call__", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_config(tiny_data, tmp_path / "killed", **config), progress=False)
    partial = load_checkpoint(tmp_path / "killed" / "checkpoint.pt")
    assert partial["step"] == 2 and partial["batch_in_epoch"] == 2
    assert partial["optimizer"]["state"][0]["step"].item() == 2
    monkeypatch.setattr(UpperLevelObjective, "__call__", original)
    with pytest.raises(ValueError, match="pass --resume"):
        train(tiny_config(tiny_data, tmp_path / "killed", **config), progress=False)
    train(tiny_config(tiny_data, tmp_path / "killed", **config), resume=True, progress=False)
    resumed = load_checkpoint(tmp_path / "killed" / "checkpoint.pt")
    assert resumed["step"] == reference["step"]
    for key, value in reference["state_dict"].items():
        torch.testing.assert_close(resumed["state_dict"][key], value, rtol=1e-5, atol=1e-6)
    assert resumed["optimizer"]["state"][0]["step"] == reference["optimizer"]["state"][0]["step"]


def test_a_resume_removes_the_temporary_files_of_killed_writes(tiny_data, tmp_path):
    run = tmp_path / "run"
    train(tiny_config(tiny_data, run, max_steps=1), progress=False)
    gone = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True).stdout)
    stale = run / f".checkpoint.pt.{gone}.a1b2c3d4.tmp"  # a kill -9 during the write
    stale.write_bytes(b"cut short")
    train(tiny_config(tiny_data, run, max_steps=2), resume=True, progress=False)
    assert not stale.exists() and load_checkpoint(run / "checkpoint.pt")["step"] == 2
    assert not list(run.glob(".*.tmp"))


def test_run_state_round_trips_through_its_checkpoint_file(tiny_data, tmp_path):
    config = tiny_config(tiny_data, tmp_path / "run")
    cpu = torch.device("cpu")
    torch.manual_seed(0)
    state = RunState.new(config, config.planner_config, total_steps=10, device=cpu)
    sum(p.square().sum() for p in state.network.parameters()).backward()
    state.optimizer.step()  # so that AdamW and the schedule have state
    state.scheduler.step()
    state.step, state.epoch, state.batch_in_epoch, state.best_val = 7, 1, 3, 1.25
    state.epoch_sums["fear"] = 0.5
    state.history.append({"epoch": 0, "val_total": 1.25})
    state.save(tmp_path / "checkpoint.pt", config)
    checkpoint = load_checkpoint(tmp_path / "checkpoint.pt")
    assert list(checkpoint) == ["format", "version", *CHECKPOINT_KEYS]  # the file format

    restored = RunState.from_checkpoint(checkpoint, config, total_steps=10, device=cpu)
    assert restored.elapsed == checkpoint["elapsed"] > 0

    def contents(run_state):
        saved = run_state.to_checkpoint(config)
        del saved["elapsed"], saved["sha256"]
        return tensor_digest(saved)

    assert contents(restored) == contents(state)
    restored.next_epoch()
    assert (restored.epoch, restored.batch_in_epoch, restored.epoch_sums["fear"]) == (2, 0, 0)


def test_resume_refuses_a_different_configuration(tiny_data, tmp_path):
    train(tiny_config(tiny_data, tmp_path / "run", max_steps=1), progress=False)
    with pytest.raises(CheckpointError, match="lr: 0.002 there, 0.01 now"):
        train(tiny_config(tiny_data, tmp_path / "run", max_steps=2, lr=0.01), resume=True,
              progress=False)


def spoil_call(monkeypatch, cls, name: str, call: int, spoil) -> None:
    """Makes the ``call``-th call of ``cls.name`` return ``spoil(result)``."""
    original, calls = getattr(cls, name), {"n": 0}

    def spoiled(self, *args):
        result = original(self, *args)
        calls["n"] += 1
        return spoil(result) if calls["n"] == call else result

    monkeypatch.setattr(cls, name, spoiled)


def test_non_finite_loss_stops_with_a_clear_message_and_keeps_the_checkpoint(
        tiny_data, tmp_path, monkeypatch):
    spoil_call(monkeypatch, UpperLevelObjective, "__call__", 2,
               lambda terms: {**terms, "total": terms["total"] * math.nan})
    with pytest.raises(TrainingDiverged, match="non-finite loss at step 1"):
        train(tiny_config(tiny_data, tmp_path / "run", checkpoint_seconds=1e-9),
              progress=False)
    checkpoint = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert checkpoint["step"] == 1
    assert all(torch.isfinite(v).all() for v in checkpoint["state_dict"].values())


def test_corrupted_checkpoints_give_clear_errors(tiny_data, tmp_path):
    train(tiny_config(tiny_data, tmp_path / "run", max_steps=1), progress=False)
    path = tmp_path / "run" / "checkpoint.pt"
    good = path.read_bytes()
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupted"):
        load_checkpoint(path)
    torch.save({"something": "else"}, path)
    with pytest.raises(CheckpointError, match="not an ikap_drake training checkpoint"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "missing.pt")


def test_config_json_round_trip_and_errors(tmp_path):
    config = TrainConfig(planner="iplanner", network={"num_keypoints": 4},
                         mpc_state_weight=(2.0, 2.0, 0.5))
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    with pytest.raises(ValueError, match="unknown field.*bogus"):
        TrainConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match="planner must be one of ikap, iplanner"):
        TrainConfig(planner="dwa")
    with pytest.raises(ValueError, match="batch_size must be an integer >= 1"):
        TrainConfig(batch_size=0)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        TrainConfig.load(bad)


def run_cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "ikap_drake.training", *args],
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})


def test_cli_help_and_bad_arguments():
    result = run_cli("--help")
    assert result.returncode == 0 and "--resume" in result.stdout and "torchrun" in result.stdout
    result = run_cli("--preset", "huge")
    assert result.returncode == 2 and "invalid choice: 'huge'" in result.stderr
    result = run_cli("--batch-size", "0", "--data", "nowhere")
    assert result.returncode == 2 and "batch_size must be an integer >= 1" in result.stderr
    result = run_cli("--data", "/nonexistent/data", "--out", "/tmp/ikap_no_run", "--quiet")
    assert result.returncode == 1 and "error:" in result.stderr


def test_cli_smoke_run_and_resume_of_a_corrupted_checkpoint(tiny_data, tmp_path):
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"val_items": 8, "warmup_steps": 1}))
    args = ("--data", str(tiny_data), "--out", str(tmp_path / "run"), "--batch-size", "8",
            "--max-steps", "2", "--threads", "1", "--config", str(config), "--quiet",
            "--set", "mpc_iterations=3", "--set", "mpc_state_weight=1,1,0.5")
    result = run_cli(*args)
    assert result.returncode == 0, result.stderr
    assert "2 steps" in result.stdout
    written = TrainConfig.load(tmp_path / "run" / "config.json")
    assert (written.mpc_iterations, written.mpc_state_weight, written.val_items) == (
        3, (1.0, 1.0, 0.5), 8)
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"garbage")
    result = run_cli(*args, "--resume")
    assert result.returncode == 1 and "truncated or corrupted" in result.stderr


@pytest.mark.skipif(shutil.which("torchrun") is None and not os.path.exists(
    os.path.join(os.path.dirname(sys.executable), "torchrun")), reason="torchrun missing")
def test_ddp_with_two_cpu_processes_matches_one_process(tiny_data, tmp_path):
    """gloo, 2 processes x 4 items == 1 process x 8 items, step for step."""
    torchrun = os.path.join(os.path.dirname(sys.executable), "torchrun")
    common = ["--data", str(tiny_data), "--batch-size", "8", "--max-steps", "2",
              "--threads", "1", "--quiet", "--config"]
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"val_items": 8, "warmup_steps": 1}))
    result = subprocess.run(
        [torchrun if os.path.exists(torchrun) else "torchrun", "--standalone",
         "--nproc_per_node=2", "-m", "ikap_drake.training", *common, str(config), "--out",
         str(tmp_path / "ddp")], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    single = run_cli(*common, str(config), "--out", str(tmp_path / "single"))
    assert single.returncode == 0, single.stderr
    ddp = load_checkpoint(tmp_path / "ddp" / "checkpoint.pt")
    one = load_checkpoint(tmp_path / "single" / "checkpoint.pt")
    assert ddp["step"] == one["step"] == 2
    # AdamW's early steps are ~lr * sign(gradient): for the rare weight whose
    # gradient is ~0 the all-reduce's rounding can flip them, each step by at
    # most (1 - beta1) / sqrt(1 - beta2) lr ~ 3.2 lr; a sharding error would
    # move most weights.
    lr = TrainConfig().lr
    for key, value in one["state_dict"].items():
        difference = (ddp["state_dict"][key] - value).abs()
        off = difference > 1e-4 + 1e-3 * value.abs()
        assert off.float().mean() < 1e-3, f"{key}: {int(off.sum())} of {off.numel()} differ"
        assert difference.max() <= 2 * 3.2 * lr, key


def test_checkpoint_loading_uses_weights_only(tiny_data, tmp_path, monkeypatch):
    calls = []
    original = torch.load

    def spy(*args, **kwargs):
        calls.append(kwargs.get("weights_only"))
        return original(*args, **kwargs)

    train(tiny_config(tiny_data, tmp_path / "run", max_steps=1), progress=False)
    monkeypatch.setattr(_loop.torch, "load", spy)
    load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert calls == [True]


def test_a_kill_before_the_first_timed_checkpoint_keeps_the_early_steps(
        tiny_data, tmp_path, monkeypatch):
    original = UpperLevelObjective.__call__
    calls = {"n": 0}

    def killed(self, plan, batch):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt  # in step 4, long before checkpoint_seconds (60 s)
        return original(self, plan, batch)

    monkeypatch.setattr(UpperLevelObjective, "__call__", killed)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_config(tiny_data, tmp_path / "run"), progress=False)
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["step"] == 2  # steps 1, 2, 4, ...


def test_damaged_checkpoints_are_refused_naming_the_file(tiny_data, tmp_path):
    train(tiny_config(tiny_data, tmp_path / "run", max_steps=1), progress=False)
    path = tmp_path / "run" / "checkpoint.pt"
    good = bytearray(path.read_bytes())
    damaged = bytearray(good)
    for offset in range(len(good) // 3, len(good) // 3 + 8):  # inside the weights
        damaged[offset] ^= 0xFF
    path.write_bytes(bytes(damaged))
    with pytest.raises(CheckpointError, match=f"{path}.*(damaged|corrupted)"):
        load_checkpoint(path)
    path.write_bytes(bytes(good))
    checkpoint = torch.load(path, weights_only=True)
    checkpoint["state_dict"][next(iter(checkpoint["state_dict"]))].view(-1)[0] += 1e-3
    torch.save(checkpoint, path)  # a plausible file whose digest no longer fits
    with pytest.raises(CheckpointError, match="do not match the SHA-256 digest"):
        load_checkpoint(path)


def test_non_finite_plan_is_reported_as_divergence_with_the_step(
        tiny_data, tmp_path, monkeypatch):
    spoil_call(monkeypatch, Planner, "forward", 3,
               lambda plan: plan._replace(reference=plan.reference * math.inf))
    with pytest.raises(TrainingDiverged, match="non-finite plan .* at step 2"):
        train(tiny_config(tiny_data, tmp_path / "run"), progress=False)
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["step"] == 2


def test_cli_resume_of_an_unreadable_checkpoint_gives_a_message(tiny_data, tmp_path):
    (tmp_path / "run" / "checkpoint.pt").mkdir(parents=True)
    result = run_cli("--data", str(tiny_data), "--out", str(tmp_path / "run"), "--resume",
                     "--quiet")
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "cannot read the checkpoint" in result.stderr and "checkpoint.pt" in result.stderr
