"""Damaged training checkpoints: each variant gives a one-line CheckpointError
naming the file and the entry, on load and on resume, or loads correctly
(version 1, reordered entries), and nothing already written changes."""

import io
import math
import struct
from pathlib import Path

import pytest
import torch
from _damage import bit_flipped, expect_error, expect_result, raw, torch_edited, truncated

from ikap_drake._files import tensor_digest
from ikap_drake.training import CheckpointError, TrainConfig, load_checkpoint, train
from ikap_drake.training._state import RunState

KIND = "checkpoint"
NETWORK = {"stem_channels": 8, "stage_channels": [8, 8, 16, 16], "goal_channels": 4,
           "head_channels": [16, 8], "fc_features": [32, 16], "fear_features": 8}
BEST_VAL = 1.2345


def config(out: Path) -> TrainConfig:
    return TrainConfig(out=str(out), network=NETWORK, batch_size=8, epochs=1)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """The bytes of a small checkpoint after one optimiser step."""
    run = tmp_path_factory.mktemp("good")
    torch.manual_seed(0)
    state = RunState.new(config(run), config(run).planner_config, total_steps=10,
                         device=torch.device("cpu"))
    sum(p.square().sum() for p in state.network.parameters()).backward()
    state.optimizer.step()
    state.scheduler.step()
    state.step, state.batch_in_epoch, state.best_val = 1, 1, BEST_VAL
    state.history.append({"epoch": 0, "val_total": BEST_VAL})
    state.save(run / "checkpoint.pt", config(run))
    return (run / "checkpoint.pt").read_bytes()


def sealed(checkpoint: dict) -> dict:
    """``checkpoint`` with the digest that fits its other entries."""
    rest = {key: value for key, value in checkpoint.items() if key != "sha256"}
    return {**rest, "sha256": tensor_digest(rest)}


def version_1(checkpoint: dict) -> dict:
    """The same checkpoint as version 1 wrote it (no digest)."""
    return {key: value for key, value in checkpoint.items() if key != "sha256"} | {"version": 1}


def edited(change, seal=sealed):
    """A variant that edits the checkpoint and applies ``seal`` (None: the stored
    checksum is kept)."""
    return torch_edited(change, seal)


def setting(*keys_and_value):
    """Sets ``checkpoint[k1][k2]...`` to the last argument."""
    *keys, last, value = keys_and_value

    def change(checkpoint):
        entry = checkpoint
        for key in keys:
            entry = entry[key]
        entry[last] = value
    return change


def deleting(key):
    def change(checkpoint):
        del checkpoint[key]
    return change


def spoiled_weight(name, spoil):
    def change(checkpoint):
        checkpoint["state_dict"][name] = spoil(checkpoint["state_dict"][name])
    return change


def with_nan(tensor):
    tensor = tensor.clone()
    tensor.view(-1)[1] = math.nan
    return tensor


def nan_moment(checkpoint):
    state = checkpoint["optimizer"]["state"][2]
    state["exp_avg"] = with_nan(state["exp_avg"])


def without_a_term(checkpoint):
    del checkpoint["epoch_sums"]["fear"]


def flipped_best_val(data: bytes) -> bytes:
    pattern = b"G" + struct.pack(">d", BEST_VAL)
    return bit_flipped(data, data.index(pattern) + 3)


def flipped_weights(data: bytes) -> bytes:
    weights = torch.load(io.BytesIO(data), weights_only=True)["state_dict"]
    largest = max(weights.values(), key=torch.Tensor.numel)
    return bit_flipped(data, data.index(largest.numpy().tobytes()[:64]) + 100, bit=5)


def directory(path: Path, data: bytes) -> None:
    path.mkdir()


def nothing(path: Path, data: bytes) -> None:
    pass


STEM = "'perception.stem.weight'"

# name, how the variant is written, what its error names besides the path
ERRORS = [
    ("truncated to half", raw(truncated), ["not a readable training checkpoint"]),
    ("empty file", raw(lambda data: b""), ["not a readable training checkpoint"]),
    ("bit flipped in the weights", raw(flipped_weights), ["damaged", "SHA-256"]),
    ("bit flipped in best_val", raw(flipped_best_val), ["damaged", "SHA-256"]),
    ("a directory", directory, ["cannot read the checkpoint", "Is a directory"]),
    ("no file", nothing, ["no checkpoint at"]),
    ("not a dict", edited(lambda checkpoint: [checkpoint], seal=None),
     ["not an ikap_drake training checkpoint"]),
    ("version 3", edited(setting("version", 3)), ["checkpoint version 3"]),
    ("version a tensor", edited(setting("version", torch.tensor([2, 2]))),
     ["checkpoint version Tensor"]),
    ("a sparse weight", edited(spoiled_weight("perception.stem.weight", torch.Tensor.to_sparse),
                               seal=None),
     ["damaged"]),
    ("digest a tensor", edited(setting("sha256", torch.zeros(2)), seal=None), ["damaged"]),
    ("no optimizer", edited(deleting("optimizer")), ["lacks optimizer"]),
    ("an unknown entry", edited(setting("metadata", {})), ["unknown entries ['metadata']"]),
    ("config a list", edited(setting("config", [1])), ["config is invalid", "mapping"]),
    ("config dt=1e-300", edited(setting("config", "dt", 1e-300)),
     ["config is invalid", "dt must lie in [1e-06, 1e+06] seconds"]),
    ("model_args an int", edited(setting("model_args", 3)), ["model_args is invalid", "int"]),
    ("model_args of another network", edited(setting("model_args", "goal_channels", 8)),
     ["'head.goal_encoder.weight'", "shape (4, 2)", "the network's config gives (8, 2)"]),
    ("NaN weights, valid digest", edited(spoiled_weight("perception.stem.weight", with_nan)),
     [STEM, "NaN or infinite"]),
    ("weights a list", edited(setting("state_dict", [])), ["state_dict must be a mapping"]),
    ("NaN optimizer moment", edited(nan_moment), ["optimizer: state 2 'exp_avg'", "NaN"]),
    ("optimizer moment of another shape",
     edited(setting("optimizer", "state", 0, "exp_avg_sq", torch.zeros(3))),
     ["optimizer: state 0 'exp_avg_sq'", "shape (8, 1, 5, 5)"]),
    ("optimizer a list", edited(setting("optimizer", [])), ["optimizer must be an AdamW"]),
    ("optimizer groups without params",
     edited(setting("optimizer", "param_groups", 0, "params", [0, 1])),
     ["param_groups must list the network's"]),
    ("optimizer params an int", edited(setting("optimizer", "param_groups", 0, "params", 3)),
     ["optimizer must be an AdamW"]),
    ("optimizer lr a string", edited(setting("optimizer", "param_groups", 0, "lr", "fast")),
     ["param_group needs finite lr"]),
    ("scheduler a list", edited(setting("scheduler", [])), ["scheduler must be a LambdaLR"]),
    ("step negative", edited(setting("step", -1)), ["step must be an integer >= 0, got -1"]),
    ("epoch a float", edited(setting("epoch", 1.0)), ["epoch must be an integer >= 0"]),
    ("epoch_sums without a term", edited(without_a_term), ["epoch_sums must map each of"]),
    ("best_val NaN", edited(setting("best_val", math.nan)), ["best_val must be a finite"]),
    ("history a dict", edited(setting("history", {})), ["history must be a list"]),
    ("elapsed NaN", edited(setting("elapsed", math.nan)), ["elapsed must be a non-negative"]),
    ("version 1, NaN weights",
     edited(lambda checkpoint: version_1(sealed(checkpoint)) | {"state_dict": {
         **checkpoint["state_dict"], "perception.stem.weight": with_nan(
             checkpoint["state_dict"]["perception.stem.weight"])}}, seal=None),
     [STEM, "NaN or infinite"]),
]


@pytest.mark.parametrize("write, names", [variant[1:] for variant in ERRORS],
                         ids=[variant[0] for variant in ERRORS])
def test_damaged_checkpoint_gives_a_one_line_error(tmp_path, good, write, names):
    path = tmp_path / "checkpoint.pt"
    write(path, good)
    expect_error(KIND, lambda: load_checkpoint(path), str(path), *names,
                 errors=(CheckpointError,), guard=[tmp_path])


def test_resuming_from_a_damaged_checkpoint_names_it_and_writes_nothing(tmp_path, good):
    run = tmp_path / "run"
    run.mkdir()
    edited(nan_moment)(run / "checkpoint.pt", good)
    expect_error(KIND, lambda: train(config(run), resume=True, progress=False),
                 str(run / "checkpoint.pt"), "optimizer: state 2 'exp_avg'",
                 errors=(CheckpointError,), guard=[tmp_path])
    assert [path.name for path in run.iterdir()] == ["checkpoint.pt"]


def restores(checkpoint, reference) -> bool:
    """Whether ``checkpoint`` restores the run state that ``reference`` does."""
    def contents(saved):
        run = RunState.from_checkpoint(saved, config(Path("run")), total_steps=10,
                                       device=torch.device("cpu"))
        state = run.to_checkpoint(config(Path("run")))
        del state["elapsed"], state["sha256"]
        return tensor_digest(state)
    return contents(checkpoint) == contents(reference)


RESULTS = [
    ("version 2 as saved", raw(lambda data: data)),
    ("version 2, entries in another order",
     edited(lambda checkpoint: dict(reversed(checkpoint.items())), seal=None)),
    ("version 1 (no digest)", edited(version_1, seal=None)),
]


@pytest.mark.parametrize("write", [variant[1] for variant in RESULTS],
                         ids=[variant[0] for variant in RESULTS])
def test_valid_checkpoints_load_and_restore_the_run(tmp_path, good, write):
    path = tmp_path / "checkpoint.pt"
    write(path, good)
    (tmp_path / "good.pt").write_bytes(good)
    reference = load_checkpoint(tmp_path / "good.pt")
    rng = torch.get_rng_state()  # checking draws no random numbers
    expect_result(KIND, lambda: (load_checkpoint(path), torch.get_rng_state()),
                  lambda loaded: torch.equal(loaded[1], rng) and restores(loaded[0], reference),
                  guard=[tmp_path])
