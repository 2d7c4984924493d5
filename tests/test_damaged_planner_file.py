"""Damaged planner files: each variant of a small saved planner gives a
one-line PlannerFileError naming the file and the entry, or loads correctly
(older versions, reordered entries), and nothing already written changes."""

import io
import math
import struct
from contextlib import nullcontext
from pathlib import Path

import pytest
import torch
from _damage import bit_flipped, expect_error, expect_result, raw, torch_edited, truncated

import ikap_drake
from ikap_drake._files import tensor_digest
from ikap_drake.planning import (FILE_VERSION, Planner, PlannerFileError, PlannerNetwork,
                                 load_planner, preset, save_planner)
from ikap_drake.planning._planner import _state_sha256
from ikap_drake.profile import LEGACY_PROFILE

KIND = "planner file"
SHIPPED = Path(ikap_drake.__file__).parent / "checkpoints" / "ikap_cpu.pt"
CONFIG = preset("cpu", stem_channels=8, stage_channels=(8, 8, 16, 16), goal_channels=4,
                head_channels=(16, 8), fc_features=(32, 16), fear_features=8)
METADATA = {"seed": 3, "lr": 0.002, "data": "default"}
DEPTH = torch.rand(2, 1, 90, 160, generator=torch.Generator().manual_seed(0)) * 12
GOALS = torch.tensor([[3.0, 1.0], [8.0, -2.0]])


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """(the bytes of a small version-3 planner file, its Planner)."""
    torch.manual_seed(0)
    planner = Planner(PlannerNetwork(CONFIG), kind="ikap", metadata=METADATA)
    path = save_planner(tmp_path_factory.mktemp("good") / "planner.pt", planner, "ikap",
                        METADATA)
    return path.read_bytes(), planner


def sealed(payload: dict) -> dict:
    """``payload`` with the version-3 checksum that fits its other entries."""
    rest = {key: value for key, value in payload.items() if key != "sha256"}
    return {**rest, "sha256": tensor_digest(rest)}


def version_2(payload: dict) -> dict:
    """A version-2 file of the same planner (the checksum over the weights only)."""
    rest = {key: value for key, value in payload.items() if key != "sha256"}
    return {**rest, "version": 2, "state_sha256": _state_sha256(rest["state_dict"])}


def version_1(payload: dict) -> dict:
    """A version-1 file of the same planner (no profile, no checksum)."""
    return {key: value for key, value in payload.items()
            if key not in ("sha256", "profile")} | {"version": 1}


def edited(change, seal=sealed):
    """A variant that edits the payload and applies ``seal`` (None: the stored
    checksum is kept)."""
    return torch_edited(change, seal)


def first_weight(payload: dict) -> torch.Tensor:
    return payload["state_dict"]["perception.stem.weight"]


def flipped_float(value: float, byte: int):
    """Flips bit 0 of byte ``byte`` of the one pickled double ``value`` in the file."""
    def damage(data: bytes) -> bytes:
        pattern = b"G" + struct.pack(">d", value)
        assert data.count(pattern) == 1
        return bit_flipped(data, data.index(pattern) + 1 + byte)
    return damage


def flipped_weights(data: bytes) -> bytes:
    """Flips a bit inside the largest weight tensor's stored bytes."""
    payload = torch.load(io.BytesIO(data), weights_only=True)
    largest = max(payload["state_dict"].values(), key=torch.Tensor.numel)
    offset = data.index(largest.numpy().tobytes()[:64])
    return bit_flipped(data, offset + largest.numel() * 2, bit=6)


def flipped_checksum(data: bytes) -> bytes:
    stored = torch.load(io.BytesIO(data), weights_only=True)["sha256"].encode()
    return bit_flipped(data, data.index(stored) + 10)


def set_entry(name, value):
    return edited(lambda payload: payload.update({name: value}))


def set_field(entry, name, value, seal=sealed):
    return edited(lambda payload: payload[entry].update({name: value}), seal)


def set_weight(name, spoil, seal=sealed):
    return edited(lambda payload: payload["state_dict"].update(
        {name: spoil(payload["state_dict"][name])}), seal)


def with_nan(tensor):
    tensor = tensor.clone()
    tensor.view(-1)[3] = math.nan
    return tensor


def with_inf(tensor):
    tensor = tensor.clone()
    tensor.view(-1)[0] = -math.inf
    return tensor


def directory(path: Path, data: bytes) -> None:
    path.mkdir()


def a_huge_horizon(payload):
    payload["profile"]["horizon"] = 10 ** 9
    payload["config"]["num_poses"] = 10 ** 9 + 1


def damaged_version_2(payload):
    payload = version_2(payload)
    first_weight(payload).mul_(2)
    return payload


def nan_weights_version_2(payload):
    payload["state_dict"]["head.trunk.0.weight"] = with_nan(
        payload["state_dict"]["head.trunk.0.weight"])
    return version_2(payload)


def drop(name):
    def change(payload):
        del payload[name]
    return change


def drop_weight(payload):
    del payload["state_dict"]["head.goal_encoder.bias"]


STEM = "'perception.stem.weight'"

# name, how the variant is written, what its error names besides the path
ERRORS = [
    ("truncated to half", raw(truncated), ["not a readable torch file"]),
    ("truncated by a byte", raw(lambda data: data[:-1]), ["not a readable torch file"]),
    ("empty file", raw(lambda data: b""), ["not a readable torch file"]),
    ("garbage", raw(lambda data: b"not a torch file " * 64), ["not a readable torch file"]),
    ("bit flipped in the weights", raw(flipped_weights), ["damaged", "checksum"]),
    ("bit flipped in R_min (1.46 -> 2.2e-5)", raw(flipped_float(1.46, 0)),
     ["damaged", "checksum"]),
    ("bit flipped in dt's last bit", raw(flipped_float(0.1, 7)), ["damaged", "checksum"]),
    ("bit flipped in the metadata", raw(flipped_float(0.002, 7)), ["damaged", "checksum"]),
    ("bit flipped in the checksum", raw(flipped_checksum), ["damaged", "checksum"]),
    ("a directory", directory, ["cannot read the planner file", "Is a directory"]),
    ("not a dict", edited(lambda payload: [payload], seal=None), ["not a planner file"]),
    ("foreign format", set_entry("format", "ikap_drake.training"),
     ["not a planner file", "'ikap_drake.training'"]),
    ("version 4", set_entry("version", 4), ["version 4", "reads versions 1, 2, 3"]),
    ("version a string", set_entry("version", "3"), ["version '3'"]),
    ("no profile", edited(drop("profile")), ["lacks the entries ['profile']"]),
    ("no checksum", edited(drop("sha256"), seal=None), ["lacks the entries ['sha256']"]),
    ("an unknown entry", set_entry("optimizer", {}), ["unknown entries ['optimizer']"]),
    ("metadata a list", set_entry("metadata", [1, 2]), ["metadata must be a dict", "list"]),
    ("metadata an int", set_entry("metadata", 7), ["metadata must be a dict", "int"]),
    ("metadata holding a tensor", set_field("metadata", "seed", torch.ones(2)),
     ["metadata must be a JSON-serialisable dict", "Tensor"]),
    ("kind an int", set_entry("kind", 5), ["kind must be a non-empty string", "got 5"]),
    ("config a list", set_entry("config", [1, 2]), ["invalid config", "mapping", "list"]),
    ("config field of the wrong type", set_field("config", "stem_kernel", "5"),
     ["invalid config", "stem_kernel", "positive int"]),
    ("config field unknown", set_field("config", "attention_heads", 4),
     ["invalid config", "attention_heads"]),
    ("profile a string", set_entry("profile", "dubins"), ["invalid robot profile", "str"]),
    ("horizon 1e9", edited(a_huge_horizon), ["invalid robot profile", "horizon", "10000"]),
    ("R_min out of range", set_field("profile", "turning_radius", 2e-7),
     ["invalid robot profile", "turning_radius", "[1e-06, 1e+06] meters"]),
    ("dt NaN", set_field("profile", "dt", math.nan), ["invalid robot profile", "dt"]),
    ("horizon other than the config's", set_field("profile", "horizon", 30),
     ["horizon 30", "num_poses 26"]),
    ("NaN weights, valid checksum", set_weight("perception.stem.weight", with_nan),
     [STEM, "NaN or infinite"]),
    ("inf weights, valid checksum", set_weight("head.fear_mlp.2.bias", with_inf),
     ["'head.fear_mlp.2.bias'", "NaN or infinite"]),
    ("weights of another shape", set_weight("perception.stem.weight", lambda t: t[:4]),
     [STEM, "shape (4, 1, 5, 5)", "the network's config gives (8, 1, 5, 5)"]),
    ("weights of an int dtype", set_weight("perception.stem.weight", torch.Tensor.int),
     [STEM, "floating-point", "torch.int32"]),
    ("a weight not a tensor", set_weight("perception.stem.weight", lambda t: t.tolist()),
     [STEM, "floating-point tensor", "list"]),
    ("a weight missing", edited(drop_weight), ["lacks 'head.goal_encoder.bias'"]),
    ("a sparse weight", set_weight("perception.stem.weight", torch.Tensor.to_sparse, seal=None),
     ["cannot compute its checksum", "dense tensors"]),
    ("state_dict a list", set_entry("state_dict", [1.0]), ["state_dict must be a mapping"]),
    ("checksum a tensor", edited(lambda payload: payload.update(sha256=torch.zeros(4)),
                                 seal=None), ["damaged", "checksum"]),
    ("version 2, weights damaged", edited(damaged_version_2, seal=None),
     ["damaged: its weights do not match the checksum"]),
    ("version 2, NaN weights, valid checksum", edited(nan_weights_version_2, seal=None),
     ["'head.trunk.0.weight'", "NaN or infinite"]),
    ("version 2, metadata a list",
     edited(lambda payload: {**version_2(payload), "metadata": [1]}, seal=None),
     ["metadata must be a dict"]),
    ("version 1, metadata an int",
     edited(lambda payload: {**version_1(payload), "metadata": 1}, seal=None),
     ["metadata must be a dict"]),
]


@pytest.mark.parametrize("write, names", [variant[1:] for variant in ERRORS],
                         ids=[variant[0] for variant in ERRORS])
def test_damaged_planner_file_gives_a_one_line_error(tmp_path, good, write, names):
    path = tmp_path / "planner.pt"
    write(path, good[0])
    expect_error(KIND, lambda: load_planner(path), str(path), *names,
                 errors=(PlannerFileError,), guard=[tmp_path])


def same_planner(loaded: Planner, planner: Planner) -> bool:
    """The same weights, config, kind and metadata, and the same plans."""
    weights = loaded.network.state_dict()
    return (weights.keys() == planner.network.state_dict().keys()
            and all(torch.equal(weights[name], value)
                    for name, value in planner.network.state_dict().items())
            and loaded.config == planner.config and loaded.kind == planner.kind
            and loaded.metadata == planner.metadata
            and all(torch.equal(a, b) for a, b in zip(loaded.plan(DEPTH, GOALS),
                                                      planner.plan(DEPTH, GOALS))))


def reordered(payload: dict) -> dict:
    return dict(reversed(payload.items()))


# name, how the variant is written, the profile it loads with (None: the saved one)
RESULTS = [
    ("version 3 as saved", raw(lambda data: data), None),
    ("version 3, entries in another order", edited(reordered, seal=None), None),
    ("version 2 (weights checksum)", edited(version_2, seal=None), None),
    ("version 1 (no profile, no checksum)", edited(version_1, seal=None),
     LEGACY_PROFILE.replace(horizon=25)),
]


@pytest.mark.parametrize("write, profile", [variant[1:] for variant in RESULTS],
                         ids=[variant[0] for variant in RESULTS])
def test_older_and_reordered_planner_files_load_as_saved(tmp_path, good, write, profile):
    data, planner = good
    path = tmp_path / "planner.pt"
    write(path, data)
    expected = profile or planner.profile
    planner = Planner(planner.network, kind=planner.kind, metadata=planner.metadata,
                      profile=expected)
    warns = pytest.warns(UserWarning, match="version-1 planner file") if profile else nullcontext()
    with warns:
        expect_result(KIND, lambda: load_planner(path),
                      lambda loaded: loaded.profile == expected and same_planner(loaded, planner),
                      guard=[tmp_path])


def test_the_shipped_planners_are_version_3_files_that_resave_to_the_same_planner(tmp_path):
    for shipped_path in sorted(SHIPPED.parent.glob("*.pt")):
        shipped = load_planner(shipped_path)
        stored = torch.load(shipped_path, weights_only=True)
        assert stored["version"] == FILE_VERSION == 3 and shipped.profile.to_dict() == \
            stored["profile"]
        path = save_planner(tmp_path / "resaved.pt", shipped, shipped.kind, shipped.metadata)
        expect_result(KIND, lambda: load_planner(path),
                      lambda resaved: resaved.profile == shipped.profile
                      and same_planner(resaved, shipped), guard=[SHIPPED.parent])