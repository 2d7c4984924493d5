import argparse

import pytest

from ikap_drake.cli_types import (env_names, float_in, int_in, non_negative_int, output_dir,
                                  positive_float, positive_int, resolution, torch_device)


@pytest.mark.parametrize("parse, text, value", [
    (positive_int, "3", 3), (non_negative_int, "0", 0), (positive_float, "0.25", 0.25),
    (resolution, " 640x360 ", (640, 360)), (env_names, "indoor, forest", ("indoor", "forest")),
])
def test_valid_values_parse(parse, text, value):
    assert parse(text) == value


@pytest.mark.parametrize("parse, text, message", [
    (positive_int, "0", "must be a positive integer"),
    (positive_int, "2.5", "expected a positive integer"),
    (non_negative_int, "-1", "must be a non-negative integer"),
    (positive_float, "nan", "must be a positive number"),
    (positive_float, "-3", "must be a positive number"),
    (positive_float, "far", "expected a positive number"),
    (resolution, "640", "must be WIDTHxHEIGHT"),
    (resolution, "0x90", "must be WIDTHxHEIGHT"),
    (env_names, "forest,moon", "among forest, garage, indoor, campus"),
    (env_names, "forest,forest", "distinct"),
    (env_names, " , ", "distinct"),
    (int_in(1, 10), "11", r"must be a positive integer in \[1, 10\], got '11'"),
    (int_in(0, 3), "x", r"expected an integer in \[0, 3\]"),
    (float_in(8, 200), "1e6", r"must be a number in \[8, 200\], got '1e6'"),
    (float_in(8, 200), "inf", r"must be a number in \[8, 200\]"),
    (torch_device, "foo", "device must be one this machine has: cpu"),
    (output_dir, "/proc/x", "cannot write into '/proc/x'"),
])
def test_invalid_values_name_what_is_valid(parse, text, message):
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        parse(text)


def test_argparse_reports_a_usage_error(capsys):
    parser = argparse.ArgumentParser()
    parser.add_argument("--camera", type=resolution)
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(["--camera", "big"])
    assert exit_info.value.code == 2
    assert "argument --camera: resolution must be WIDTHxHEIGHT" in capsys.readouterr().err


def test_output_dir_creates_a_writable_folder_and_refuses_files(tmp_path):
    assert output_dir(str(tmp_path / "a" / "b")) == tmp_path / "a" / "b"
    assert (tmp_path / "a" / "b").is_dir() and not list((tmp_path / "a" / "b").iterdir())
    (tmp_path / "file").write_text("x")
    with pytest.raises(argparse.ArgumentTypeError, match="is a file"):
        output_dir(str(tmp_path / "file"))
    assert torch_device("cpu") == "cpu" and int_in(1, 10)("10") == 10
