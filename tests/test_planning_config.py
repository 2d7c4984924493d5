import dataclasses
import json

import pytest

from ikap_drake.planning import PRESETS, PlannerConfig, preset


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_json_and_yaml_round_trip(name, tmp_path):
    config = preset(name)
    text = json.dumps(config.to_dict())
    again = PlannerConfig.from_dict(json.loads(text))
    assert again == config
    for file_name in ("config.json", "config.yaml"):
        assert PlannerConfig.load(config.save(tmp_path / file_name)) == config
    assert isinstance(again.stage_channels, tuple)


def test_paper_preset_sizes():
    config = preset("paper")
    assert (config.input_channels, config.input_height, config.input_width) == (3, 360, 640)
    channels, h, w = config.feature_map_shape
    assert (channels, h * w) == (512, 240) and (h, w) == (12, 20)  # C and M
    assert config.head_output_shape == (256, 8, 16)  # iPlanner's fc1: 256 * 128 inputs
    assert config.goal_channels == 16 and config.num_keypoints == 5


def test_preset_overrides_and_errors():
    config = preset("cpu", num_keypoints=7, stage_channels=[8, 16, 32, 64], max_depth=8)
    assert config.num_keypoints == 7 and config.stage_channels == (8, 16, 32, 64)
    assert config.max_depth == 8.0 and isinstance(config.max_depth, float)
    assert preset("cpu").num_keypoints == 5  # the preset itself is untouched
    with pytest.raises(ValueError, match="valid presets: paper, cpu"):
        preset("tiny")
    with pytest.raises(ValueError, match=r"PlannerConfig: unknown field\(s\) keypoints"
                                         r".*valid fields: input_height"):
        preset("cpu", keypoints=3)


def test_unknown_field_in_dict_is_rejected_with_valid_names():
    values = {**preset("cpu").to_dict(), "dropout": 0.1}
    with pytest.raises(ValueError) as error:
        PlannerConfig.from_dict(values)
    assert "dropout" in str(error.value)
    for field in dataclasses.fields(PlannerConfig):
        assert field.name in str(error.value)


@pytest.mark.parametrize("overrides, message", [
    ({"num_keypoints": 0}, "num_keypoints must be a positive int"),
    ({"input_height": 90.5}, "input_height must be a positive int"),
    ({"normalize_depth": 1}, "normalize_depth must be a bool"),
    ({"max_depth": float("inf")}, "max_depth must be a positive finite number"),
    ({"resize": "bilinear"}, "resize must be one of"),
    ({"stage_blocks": (1, 1, 2)}, "equal lengths"),
    ({"stage_strides": (1, 0, 2, 1)}, "entries must be >= 1"),
    ({"head_kernels": "33"}, "sequence of non-negative ints"),
    ({"input_height": 20, "input_width": 30}, "feature map"),
])
def test_invalid_values_raise(overrides, message):
    with pytest.raises(ValueError, match=message):
        preset("cpu", **overrides)


def test_load_rejects_bad_files(tmp_path):
    (tmp_path / "bad.json").write_text("{input_height: 3")
    with pytest.raises(ValueError, match="bad.json is not valid JSON"):
        PlannerConfig.load(tmp_path / "bad.json")
    (tmp_path / "list.yaml").write_text("[1, 2]")
    with pytest.raises(ValueError, match="expected a mapping of fields, got list"):
        PlannerConfig.load(tmp_path / "list.yaml")
    with pytest.raises(ValueError, match="cannot read config file"):
        PlannerConfig.load(tmp_path / "missing.yaml")
