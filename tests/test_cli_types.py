import argparse

import pytest

from ikap_drake.cli_types import (env_names, non_negative_int, positive_float, positive_int,
                                  resolution)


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
