"""SPL's shortest path on a real closed-loop run: no success drives less."""

import json

from ikap_drake.evaluation import main

GOAL_TOLERANCE = 0.5  # the monitor's default: an episode ends within it of the goal
CELL = 0.1  # the geodesic grid's cell: its length is within one of the continuous one


def test_every_success_drives_at_least_the_shortest_path_into_the_goal_disc(tmp_path):
    assert main(["navigation", "--quick", "--envs", "forest,garage,indoor,campus",
                 "--navigation-pairs", "forest=2,garage=2,indoor=2,campus=2",
                 "--planners", "oracle", "--workers", "1", "--quiet",
                 "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "navigation" / "results.json").read_text())
    pairs = {pair["id"]: pair for pair in result["pairs"]}
    successes = [e for e in result["episodes"] if e["outcome"] == "reached_goal"]
    assert len(successes) >= 6  # of 8
    for pair in pairs.values():
        assert pair["distance"] - 1e-9 <= pair["geodesic_length"] <= pair["path_length"] + 1e-9
    for episode in successes:
        # Any path into the goal's disc is at least the geodesic less the tolerance.
        shortest = pairs[episode["pair"]]["geodesic_length"] - GOAL_TOLERANCE
        assert episode["path_length"] >= shortest - CELL, episode["pair"]
    for planner, cell in result["success"]["mpc"].items():
        overall = cell["overall"]
        if overall["successes"]:
            assert overall["driven_over_shortest"] >= 1.0 - CELL / 2, planner
            assert 0 < overall["spl"] <= overall["success_rate"]
            assert 0 < overall["sct"] <= overall["success_rate"]
