"""The shipped planners of each training seed, and the summary over
training seeds on hand-made evaluation folders."""

import json
from pathlib import Path

import numpy as np
import pytest

from ikap_drake.evaluation import (SHIPPED_SEEDS, default_planner_specs, main, seed_summary,
                                   shipped_planner_specs)
from ikap_drake.evaluation._report import seeds_claims
from ikap_drake.evaluation._planners import is_grid_oracle
from ikap_drake.planning import load_planner

ROOT = Path(__file__).resolve().parents[1]
ENVS = ["forest", "indoor"]


def test_each_shipped_seed_is_the_file_its_committed_evaluation_used():
    assert SHIPPED_SEEDS == (0, 1, 2)
    assert [s.name for s in default_planner_specs()] == \
        ["iPlanner", "iKap", "straight", "blind-iKap", "oracle"]
    assert default_planner_specs() == shipped_planner_specs(0)
    controls = {}
    for seed in SHIPPED_SEEDS:
        specs = shipped_planner_specs(seed)
        assert [s.name for s in specs] == ["iPlanner", "iKap", "straight", "blind-iKap", "oracle"]
        for spec in specs[:2]:  # the file's own training record says the seed and the kind
            assert load_planner(spec.path).metadata["config"]["seed"] == seed
            assert spec.kind == spec.name.lower()
        assert specs[3].file_sha256 == specs[1].sha256  # blind-iKap feeds this seed's iKap
        controls[seed] = [specs[2].sha256, specs[4].sha256]
        folder = ROOT / "results/evaluation" / ("" if seed == 0 else f"seed{seed}")
        committed = json.loads((folder / "navigation-v2/results.json").read_text())
        recorded = {p["name"]: p for p in committed["planners"]}
        assert list(recorded) == [s.name for s in specs]
        assert [recorded[s.name]["sha256"] for s in specs[:4]] == [s.sha256 for s in specs[:4]]
        oracle = recorded["oracle"]  # today's, or the grid oracle it was when recorded
        assert oracle["sha256"] == specs[4].sha256 or is_grid_oracle(oracle)
    assert controls[0] == controls[1] == controls[2]  # straight and oracle: one identity
    assert [s.name for s in shipped_planner_specs(1, controls=False)] == ["iPlanner", "iKap"]
    with pytest.raises(ValueError, match="training seeds 0, 1, 2, got 3"):
        shipped_planner_specs(3)


def _write(folder, command, result):
    (folder / command).mkdir(parents=True, exist_ok=True)
    (folder / command / "results.json").write_text(json.dumps(
        {"seed": 0, "split": "eval", "envs": ENVS, "pairs": [{"id": "forest-0-0"}],
         "baseline": "iPlanner", **result}))


def _cell(successes, episodes):
    return {"successes": successes, "episodes": episodes}


def _run(folder, reductions, ikap_successes, oracle=(10, 9), digests=None):
    """A run whose iKap changes the error by ``reductions`` (forest, indoor,
    overall; %) and reaches ``ikap_successes`` (forest, indoor) of 10 each,
    the oracle ``oracle``; ``digests``: {planner: sha256} for its
    ``planners`` list (None: a folder without one)."""
    forest, indoor, overall = reductions
    _write(folder, "tracking", {"reduction": {"mpc": {"iKap": {
        "forest": forest, "indoor": indoor, "overall": overall}}}})
    f, i = ikap_successes
    o_f, o_i = oracle
    planners = {} if digests is None else {"planners": [
        {"name": name, "sha256": sha256} for name, sha256 in digests.items()]}
    _write(folder, "navigation-v2", {**planners, "success": {"mpc": {
        "iKap": {"forest": _cell(f, 10), "indoor": _cell(i, 10), "overall": _cell(f + i, 20)},
        "oracle": {"forest": _cell(o_f, 10), "indoor": _cell(o_i, 10),
                   "overall": _cell(o_f + o_i, 20)}}}})
    return folder


@pytest.fixture
def runs(tmp_path):
    return {"s0": _run(tmp_path / "s0", (-50.0, -30.0, -40.0), (9, 7)),
            "s1": _run(tmp_path / "s1", (-20.0, 5.0, -10.0), (8, 4))}


def test_the_summary_gives_each_seed_the_mean_and_the_spread_and_pools_nothing(runs):
    summary = seed_summary(runs)
    ikap = summary["navigation-v2"]["mpc"]["iKap"]["overall"]
    assert ikap["per_seed"] == {"s0": [16, 20], "s1": [12, 20]}
    assert ikap["rate"] == pytest.approx({"mean": 0.7, "min": 0.6, "max": 0.8})
    assert set(ikap) == {"per_seed", "rate", "same_in_every_run"}  # no pooled interval
    oracle = summary["navigation-v2"]["mpc"]["oracle"]["indoor"]
    assert oracle["per_seed"] == {"s0": [9, 10], "s1": [9, 10]}
    tracking = summary["tracking"]["mpc"]["iKap"]
    assert tracking["per_seed"] == {"s0": -40.0, "s1": -10.0}
    assert tracking["overall"] == pytest.approx({"mean": -25.0, "min": -40.0, "max": -10.0})
    assert tracking["envs_lower_every_seed"] == 1  # indoor is +5 % in s1
    assert "navigation" not in summary  # in neither folder


def test_a_planner_with_the_same_episodes_in_every_run_is_marked(tmp_path, capsys):
    """The oracle of one sha256 and the same successes in both runs has the
    same episodes in each; iKap (a sha256 per seed) does not."""
    one = {"iKap": "a" * 64, "oracle": "o" * 64}
    runs = {"s0": _run(tmp_path / "s0", (-5.0, -5.0, -5.0), (9, 7), digests=one),
            "s1": _run(tmp_path / "s1", (-5.0, -5.0, -5.0), (8, 4),
                       digests={**one, "iKap": "b" * 64})}
    table = seed_summary(runs)["navigation-v2"]["mpc"]
    oracle, ikap = table["oracle"], table["iKap"]
    assert oracle["overall"]["same_in_every_run"] and oracle["indoor"]["same_in_every_run"]
    assert oracle["overall"]["per_seed"] == {"s0": [19, 20], "s1": [19, 20]}
    assert not ikap["overall"]["same_in_every_run"]
    out = tmp_path / "out"
    assert main(["seeds", "--runs", f"s0={runs['s0']}", f"s1={runs['s1']}",
                 "--out", str(out)]) == 0
    markdown = (out / "seeds" / "table.md").read_text()
    assert ("| MPC | oracle | 19/20 | 19/20 | 95.0 % (95.0 to 95.0 %) (same episodes) |"
            in markdown)
    assert "| MPC | iKap | 16/20 | 12/20 | 70.0 % (60.0 to 80.0 %) |" in markdown
    assert "[" not in markdown.split("|", 1)[1]  # no interval-like brackets in the tables
    assert "`oracle`: the same planner (sha256) and successes in every run" in markdown
    assert json.loads((out / "seeds" / "results.json").read_text())["navigation-v2"]["mpc"][
        "oracle"]["overall"]["same_in_every_run"] is True
    # The same sha256 with other successes (another code), another sha256, or
    # no planners list (an old folder): not the same episodes.
    for name, oracle, digests in (("changed", (10, 8), one), ("other", (10, 9),
                                   {**one, "oracle": "p" * 64}), ("old", (10, 9), None)):
        runs["s1"] = _run(tmp_path / name, (-5.0, -5.0, -5.0), (8, 4), oracle, digests)
        cell = seed_summary(runs)["navigation-v2"]["mpc"]["oracle"]["overall"]
        assert not cell["same_in_every_run"], name
        assert cell["rate"]["mean"] == pytest.approx((19 + sum(oracle)) / 40), name


def test_the_claims_on_the_mean_over_seeds_say_what_holds_with_the_numbers(runs):
    summary = seed_summary(runs)
    assert seeds_claims(summary) == [
        "Seeds, Table I MPC: iKap's error is lower than iPlanner's in 1 of 2 envs in every "
        "seed (overall change, mean (min-max over seeds) -25.00 % (-40.00 to -10.00 %)); "
        "lower in every env for each seed **does not hold**.",
        "Seeds, navigation v2: iKap reaches 70.0 % on the mean over seeds (>= 90 % overall and "
        ">= 80 % in every env **does not hold**; below 80 % in indoor 55.0 %).",
        "Seeds, navigation v2: iKap 70.0 % vs oracle 95.0 % on the mean over seeds (-25.0 "
        "points; within 10 points **does not hold**)."]
    summary["tracking"]["mpc"]["iKap"]["envs_lower_every_seed"] = 2
    ikap = summary["navigation-v2"]["mpc"]["iKap"]
    for env, mean in (("overall", float(np.mean([0.85, 0.95]))), ("forest", 0.95),
                      ("indoor", 0.85)):
        ikap[env]["rate"]["mean"] = mean  # overall 89.99999999999999 %: 90 % to 1e-9
    for name, mean in (("straight", 0.5), ("blind-iKap", 0.51)):
        summary["navigation-v2"]["mpc"][name] = {
            env: {"rate": {"mean": mean}} for env in ("overall", *ENVS)}
    claims = seeds_claims(summary)
    assert [claim.rsplit("**", 2)[1] for claim in claims] == \
        ["holds", "holds", "holds", "holds", "does not hold"]  # thresholds met exactly count
    assert claims[-2:] == [
        "Seeds, navigation v2: iKap 90.0 % vs straight 50.0 % on the mean over seeds (+40.0 "
        "points; at least 40 points above **holds**).",
        "Seeds, navigation v2: iKap 90.0 % vs blind-iKap 51.0 % on the mean over seeds (+39.0 "
        "points; at least 40 points above **does not hold**)."]


def test_runs_of_different_evaluations_or_too_few_are_refused(runs, tmp_path):
    other = _run(tmp_path / "other", (-1.0, -1.0, -1.0), (1, 1))
    data = json.loads((other / "tracking" / "results.json").read_text())
    (other / "tracking" / "results.json").write_text(json.dumps({**data, "pairs": []}))
    with pytest.raises(ValueError, match="tracking: the pairs of run 'other' differ"):
        seed_summary({**runs, "other": other})
    with pytest.raises(ValueError, match="at least two runs"):
        seed_summary({"s0": runs["s0"]})
    with pytest.raises(ValueError, match="none of tracking, navigation, navigation-v2"):
        seed_summary({"a": tmp_path / "empty1", "b": tmp_path / "empty2"})


def test_the_seeds_command_writes_the_summary_and_its_tables(runs, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["seeds", "--runs", f"s0={runs['s0']}", f"s1={runs['s1']}",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "seeds" / "results.json").read_text())
    assert summary["command"] == "seeds" and set(summary["runs"]) == {"s0", "s1"}
    table = (out / "seeds" / "table.md").read_text()
    assert "| MPC | iKap | 16/20 | 12/20 | 70.0 % (60.0 to 80.0 %) |" in table
    assert "| MPC | iKap | -40.00 % | -10.00 % | -25.00 % (-40.00 to -10.00 %) | 1 of 2 |" in table
    with pytest.raises(SystemExit) as exit_info:
        main(["seeds", "--out", str(out)])
    assert exit_info.value.code == 2
    assert "seeds needs --runs" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["seeds", "--runs", "s0", "--out", str(out)])
