"""A user's controller block: in the loop, by import path in the config and
the evaluation, refused with one line where a port is missing."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from ikap_drake.diagrams import (ClosedLoopConfig, build_closed_loop, controller_label,
                                 run_episode)
from ikap_drake.evaluation import main
from ikap_drake.evaluation._runner import controller_fingerprint
from ikap_drake.paths import ReferencePath
from ikap_drake.systems import TRACKER, Outcome, PidTracker
from ikap_drake.worlds import Cylinder, World

ROOT = Path(__file__).resolve().parents[1]
OPEN = World("test_field", 0, (-10.0, -10.0, 10.0, 10.0), (Cylinder((3.0, 4.0), 0.4, 2.0),))
PURE_PURSUIT = "custom_controller:PurePursuit"


@pytest.fixture
def examples(monkeypatch):
    """examples/ on sys.path, as when the example runs: custom_controller importable."""
    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    sys.modules.pop("custom_controller", None)
    import custom_controller
    return custom_controller


class _Partial(LeafSystem):
    """A tracker with only some of the ports."""

    def __init__(self, reference=True, actuation_size=2):
        super().__init__()
        self.DeclareVectorInputPort("state", 3)
        if reference:
            self.DeclareAbstractInputPort("reference_path", Value(ReferencePath.empty()))
        self.DeclareVectorOutputPort("actuation", actuation_size,
                                     lambda context, output: output.SetZero())


class _Counting(PidTracker):
    """The PID with a count of the profiling hook's calls."""

    def __init__(self, model):
        super().__init__(model)
        self.resets = 0

    def reset_profiling(self):
        super().reset_profiling()
        self.resets += 1


def _episode(loop):
    return run_episode(loop, X_WB_start=(0.0, 0.0, 0.0), p_WG=(6.0, 1.0), max_time=8.0)


def test_a_user_leafsystem_drives_the_loop_as_block_factory_and_import_path(examples):
    factory = build_closed_loop(world=OPEN, controller=examples.PurePursuit)
    block = build_closed_loop(world=OPEN, controller=examples.PurePursuit(
        factory.plant.model, lookahead=0.6))
    named = build_closed_loop(world=OPEN, config=ClosedLoopConfig(controller=PURE_PURSUIT))
    results = [_episode(loop) for loop in (factory, block, named)]
    assert all(result.outcome == Outcome.REACHED_GOAL for result in results)
    assert np.array_equal(results[0].path, results[1].path)
    assert np.array_equal(results[0].path, results[2].path)
    # The actuation is logged at the block's own update period (50 Hz).
    assert np.allclose(np.diff(results[0].input_times[:3]), 0.02)
    assert results[0].timings["controller"] == 0.0  # no timer: none reported
    assert controller_label(PURE_PURSUIT) == "PurePursuit" and controller_label("mpc") == "MPC"


def test_the_profiling_hook_is_called_before_every_episode():
    loop = build_closed_loop(world=OPEN, controller=_Counting)
    first, second = _episode(loop), _episode(loop)
    assert loop.controller.resets == 2
    assert np.array_equal(first.path, second.path) and first.timings["controller"] > 0


@pytest.mark.parametrize("controller, message", [
    (_Partial(reference=False), "lacks the input port 'reference_path'; a tracker has inputs "
                                "state (3), reference_path (abstract); output actuation (2)"),
    (_Partial(actuation_size=3), "output port 'actuation' is a vector of 3"),
    (lambda model: 5, "must be a Drake System"),
    (lambda model: 1 / 0, "failed to build for the DubinsCar: ZeroDivisionError"),
    ("pid", "must be a tracker block, a factory model -> block or None"),
])
def test_a_block_without_the_trackers_ports_is_refused_naming_the_port(controller, message):
    with pytest.raises(ValueError) as error:
        build_closed_loop(world=OPEN, controller=controller)
    assert message in str(error.value) and "\n" not in str(error.value)


@pytest.mark.parametrize("name, message", [
    ("purepursuit", "controller must be one of pid, mpc or the import path"),
    ("nosuch.module:Tracker", "cannot import nosuch.module: ModuleNotFoundError"),
    ("custom_controller:Nothing", "custom_controller has no Nothing"),
    ("custom_controller:main", "failed to build"),
])
def test_a_bad_controller_name_gives_one_line(examples, name, message):
    with pytest.raises(ValueError, match=message):
        build_closed_loop(world=OPEN, config=ClosedLoopConfig(controller=name))


def test_the_evaluation_takes_a_user_controller_by_import_path(examples, tmp_path, capsys):
    out = tmp_path / "eval"
    argv = ["navigation-v2", "--quick", "--envs", "forest", "--planners", "straight",
            "--controllers", "mpc", PURE_PURSUIT, "--workers", "1", "--quiet", "--out",
            str(out)]
    assert main(argv) == 0
    result = json.loads((out / "navigation-v2" / "results.json").read_text())
    assert result["controllers"] == ["mpc", PURE_PURSUIT]
    assert set(result["success"]) == {"mpc", PURE_PURSUIT}
    assert result["success"][PURE_PURSUIT]["straight"]["overall"]["episodes"] == 1
    assert "| straight | PurePursuit |" in (out / "navigation-v2" / "table.md").read_text()
    assert main(argv) == 0  # cached: the controller's code is in the key
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["episodes_run"] == 0
    with pytest.raises(SystemExit) as exit_:
        main([*argv[:6], "--controllers", "nosuch:X", *argv[9:]])
    assert exit_.value.code == 2
    assert "cannot import nosuch" in capsys.readouterr().err.strip().splitlines()[-1]


def test_a_user_controllers_code_is_in_its_episodes_key(tmp_path, monkeypatch):
    module = tmp_path / "my_tracker.py"
    module.write_text("from custom_controller import PurePursuit\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    before = controller_fingerprint("my_tracker:PurePursuit")
    module.write_text("from custom_controller import PurePursuit  # changed\n")
    controller_fingerprint.cache_clear()
    assert controller_fingerprint("my_tracker:PurePursuit") != before
    assert TRACKER.describe() == ("inputs state (3), reference_path (abstract); output "
                                  "actuation (2)")


def test_the_example_runs_at_its_smallest_size(examples, tmp_path):
    assert examples.main(["--quick", "--out", str(tmp_path), "--workers", "1"]) == 0
    for command in ("tracking", "navigation-v2"):
        result = json.loads((tmp_path / command / "results.json").read_text())
        assert result["config"]["controllers"] == ["pid", "mpc", PURE_PURSUIT]
