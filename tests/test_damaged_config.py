"""Config files a user damages, through ``training --config`` and
``Config.load``: the checks of the flags apply to every value, and each bad
file gives one line naming the file or field and what is valid."""

import contextlib
import io
import json

import pytest

from _damage import bit_flipped, expect_error, expect_result, truncated
from ikap_drake.configs import MAX_NESTING
from ikap_drake.training import TrainConfig
from ikap_drake.training._cli import config_from_args

KIND = "config file"
GOOD = {"epochs": 2, "seed": 3, "network": {"num_keypoints": 4}}


def _parse(argv: list[str]) -> TrainConfig:
    """config_from_args; its usage error (exit 2) as a ValueError of its last line."""
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        try:
            return config_from_args(argv)
        except SystemExit as exit_:
            if exit_.code != 2:
                raise
    raise ValueError(stderr.getvalue().strip().splitlines()[-1])


# (variant, file name, contents, what the message must name). Each is tried
# through --config FILE; the JSON ones also inline.
BAD_FILES = [
    ("device foo", "c.json", json.dumps({"device": "foo"}), "device must be a torch device"),
    ("seed 1.5", "c.json", json.dumps({"seed": 1.5}), "seed must be an integer >= 0"),
    ("seed -1", "c.json", json.dumps({"seed": -1}), "seed must be an integer >= 0"),
    ("workers 1.5", "c.json", json.dumps({"workers": 1.5}), "workers must be an integer >= 0"),
    ("data 5", "c.json", json.dumps({"data": 5}), "data must be a folder path or None"),
    ("out a list", "c.json", json.dumps({"out": ["a"]}), "out must be a folder path or None"),
    ("data empty", "c.json", json.dumps({"data": " "}), "data must be a folder path or None"),
    ("epochs 0", "c.json", json.dumps({"epochs": 0}), "epochs must be an integer >= 1"),
    ("lr nan", "c.yaml", "lr: .nan\n", "lr must be a positive number"),
    ("lr a string", "c.json", json.dumps({"lr": "fast"}), "lr must be a positive number"),
    ("warmup 2.5", "c.json", json.dumps({"warmup_steps": 2.5}), "warmup_steps must be an integer"),
    ("network 5", "c.json", json.dumps({"network": 5}), "network must be an object"),
    ("network unknown", "c.json", json.dumps({"network": {"layers": 3}}), "layers"),
    ("unknown field", "c.json", json.dumps({"epoch": 3}), "unknown field(s) epoch"),
    ("a list", "c.json", json.dumps([1, 2]), "expected a mapping of fields"),
    ("a number", "c.yaml", "5\n", "expected a mapping of fields"),
    ("empty", "c.yaml", "", "expected a mapping of fields"),
    ("self-referencing YAML", "c.yaml", "a: &x [*x]\n", f"more than {MAX_NESTING} levels"),
    ("self-referencing mapping", "c.yaml", "network: &x {n: *x}\n",
     f"more than {MAX_NESTING} levels"),
    ("deep YAML", "c.yaml", "a: " + "[" * 10000 + "]" * 10000 + "\n",
     f"more than {MAX_NESTING} levels"),
    ("deep JSON", "c.json", '{"a": ' + "[" * 100000 + "]" * 100000 + "}",
     f"more than {MAX_NESTING} levels"),
    ("truncated JSON", "c.json", truncated(json.dumps(GOOD).encode(), 0.6).decode(),
     "is not valid JSON"),
    ("bit-flipped JSON", "c.json", bit_flipped(json.dumps(GOOD).encode(), 1, 1).decode(),
     "is not valid JSON"),
    ("a YAML tag", "c.yaml", "!!python/object:os.system {}\n", "is not valid YAML"),
    ("YAML syntax", "c.yaml", "epochs: [1\n", "is not valid YAML"),
]


@pytest.mark.parametrize("variant, name, text, message", BAD_FILES,
                         ids=[case[0] for case in BAD_FILES])
def test_a_damaged_training_config_gives_one_line(tmp_path, variant, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    expect_error(KIND, lambda: _parse(["--config", str(path)]), "--config", message,
                 guard=[tmp_path])
    if name.endswith(".json") and text.lstrip().startswith("{") and "truncated" not in variant \
            and "bit" not in variant:
        expect_error(KIND, lambda: _parse(["--config", text]), "--config", message)
    expect_error(KIND, lambda: TrainConfig.load(path), message.split(" must")[0],
                 guard=[tmp_path])


def test_files_that_cannot_be_read_give_one_line(tmp_path):
    (tmp_path / "binary.yaml").write_bytes(b"\xff\xfe\x00")
    for path in (tmp_path / "binary.yaml", tmp_path / "missing.json", tmp_path):
        expect_error(KIND, lambda: _parse(["--config", str(path)]), "cannot read config file",
                     guard=[tmp_path])


def test_the_flags_and_set_refuse_what_the_file_refuses(tmp_path):
    for argv, message in ((["--set", "seed=-1"], "seed"), (["--set", "workers=1.5"], "workers"),
                          (["--set", "device=foo"], "device"), (["--seed", "-1"], "--seed")):
        expect_error(KIND, lambda: _parse(argv), message)


def test_a_good_file_loads_the_same_through_every_path(tmp_path):
    (tmp_path / "c.json").write_text(json.dumps(GOOD))
    (tmp_path / "c.yaml").write_text("epochs: 2\nseed: 3\nnetwork:\n  num_keypoints: 4\n")
    expected = TrainConfig(**GOOD)
    for argv in (["--config", str(tmp_path / "c.json")], ["--config", str(tmp_path / "c.yaml")],
                 ["--config", json.dumps(GOOD)]):
        expect_result(KIND, lambda: _parse(argv), lambda config: config == expected,
                      guard=[tmp_path])
