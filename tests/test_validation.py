"""The shared checks of numeric settings and the configs that use them."""

import math

import numpy as np
import pytest

from ikap_drake._validation import check_non_negative, check_positive
from ikap_drake.evaluation import QualitativeConfig
from ikap_drake.systems import MpcTrackerConfig, PidTrackerConfig


def test_the_checks_accept_finite_numbers():
    check_positive("Owner", a=1, b=0.5, c=np.float64(2.0))
    check_non_negative("Owner", a=0, b=0.0, c=3.5)


@pytest.mark.parametrize("value", [0, -1.0, math.inf, math.nan, True, None, "1"])
def test_check_positive_names_the_owner_the_setting_and_the_value(value):
    with pytest.raises(ValueError) as error:
        check_positive("Owner", good=1.0, bad=value)
    assert str(error.value) == f"Owner: bad must be a positive number, got {value!r}"


@pytest.mark.parametrize("value", [-1e-9, math.inf, math.nan, False, None])
def test_check_non_negative_names_the_owner_the_setting_and_the_value(value):
    with pytest.raises(ValueError) as error:
        check_non_negative("Owner", bad=value)
    assert str(error.value) == f"Owner: bad must be a non-negative number, got {value!r}"


@pytest.mark.parametrize("config, message", [
    (lambda: PidTrackerConfig(period=0.0),
     "PidTrackerConfig: period must be a positive number, got 0.0"),
    (lambda: PidTrackerConfig(kd=-1.0),
     "PidTrackerConfig: kd must be a non-negative number, got -1.0"),
    (lambda: MpcTrackerConfig(tolerance=math.nan),
     "MpcTrackerConfig: tolerance must be a positive number, got nan"),
    (lambda: QualitativeConfig(planner_period=-0.5),
     "QualitativeConfig: planner_period must be a positive number, got -0.5"),
    (lambda: QualitativeConfig.from_dict({"wheelbase": -0.5}),
     "RobotProfile: wheelbase must be a positive number, got -0.5"),
])
def test_the_configs_report_bad_settings_through_the_checks(config, message):
    with pytest.raises(ValueError) as error:
        config()
    assert str(error.value) == message


def test_a_bool_is_not_a_number_for_the_trackers_either():
    with pytest.raises(ValueError, match="PidTrackerConfig: kp must be a non-negative number, "
                                         "got True"):
        PidTrackerConfig(kp=True)
    with pytest.raises(ValueError, match="MpcTrackerConfig: dt must be a positive number, "
                                         "got True"):
        MpcTrackerConfig(dt=True)
