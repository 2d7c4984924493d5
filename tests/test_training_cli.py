"""`python -m ikap_drake.training`: the help."""

import re

from ikap_drake.training import TrainConfig
from ikap_drake.training._cli import _FLAG_FIELDS, _parser


def test_flag_help_shows_the_dataclass_defaults():
    actions = {action.dest: action for action in _parser()._actions}
    assert set(_FLAG_FIELDS) <= set(actions)
    for name in _FLAG_FIELDS:
        shown = re.fullmatch(r".*\(default: (.*)\)", actions[name].help, re.S)[1]
        default = getattr(TrainConfig, name)
        if default is None:
            assert not re.search(r"\d", shown), (name, shown)  # what None means, no number
        else:
            assert shown == str(default), (name, shown, default)
    assert "default" not in actions["config"].help
