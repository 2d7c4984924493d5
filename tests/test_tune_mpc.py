"""The dev tuning of the MPC's weights on the straight and oracle references."""

import pytest

from ikap_drake.evaluation import tune_mpc
from ikap_drake.evaluation._config import TrackingConfig, TrackingPairsConfig
from ikap_drake.evaluation._experiments import run_tracking
from ikap_drake.evaluation._planners import control_spec
from ikap_drake.evaluation._runner import Runner


def test_the_lowest_objective_wins_and_ties_go_to_the_larger_input_weight():
    assert tune_mpc.choose({(0.1, 0.01): 1.0, (0.1, 0.1): 1.2, (1.0, 0.001): 0.9}) == (1.0, 0.001)
    assert tune_mpc.choose({(0.1, 0.01): 1.0, (0.1, 0.1): 1.004, (1.0, 0.001): 1.2}) == (0.1, 0.1)
    assert tune_mpc.choose({(0.01, 0.1): 1.0, (1.0, 0.1): 1.0}) == (1.0, 0.1)


def test_a_candidate_tracks_as_table_one_does_and_the_choice_is_the_argmin(monkeypatch):
    monkeypatch.setattr(tune_mpc, "Q_YAW", (0.1,))
    monkeypatch.setattr(tune_mpc, "R_INPUT", (0.01, 1.0))
    with Runner(workers=1, cache=None, progress=False) as runner:
        result = tune_mpc.run(runner, 1, envs=("forest",))
        table_one = run_tracking(
            runner, [control_spec(name) for name in tune_mpc.REFERENCES],
            TrackingConfig(pairs=TrackingPairsConfig(envs=("forest",), pairs_per_env=1),
                           controllers=("mpc",)), seed=0, split="dev")
    rows = {row["label"]: row for row in result["candidates"]}
    training = rows[tune_mpc.candidate_label(0.1, 0.01)]  # the evaluation MPC's weights
    for name in tune_mpc.REFERENCES:
        assert training["e_time"][name]["overall"] == pytest.approx(
            table_one["mean_error"]["time"]["mpc"][name]["overall"], abs=1e-12)
    by_pair = {}
    for row in result["per_pair"]:
        by_pair.setdefault(row["loop"], {}).setdefault(row["planner"], {}).setdefault(
            row["env"], []).append(row["error_time"])
    objective = {label: sum(sum(sum(v) / len(v) for v in envs.values()) / len(envs)
                            for envs in references.values()) / len(references)
                 for label, references in by_pair.items()}
    assert result["chosen"]["label"] == min(objective, key=objective.get)
    assert rows[result["chosen"]["label"]]["objective"] == pytest.approx(
        objective[result["chosen"]["label"]], abs=1e-4)
    assert result["split"] == "dev" and len(result["pairs"]) == 1
    assert "Chosen: **" in tune_mpc.markdown(result)
