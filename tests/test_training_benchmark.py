"""benchmarks/training.py runs, under load, and ends with its JSON line."""

import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "training.py"


def test_benchmark_times_both_mpc_thread_settings_and_the_mpc_variants_under_load():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--batch", "8", "--threads", "1",
                             "--repeats", "1", "--load", "1", "--mpc-compile",
                             "--mpc-open-loop"],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert "MPC on network threads" in lines[0]
    summary = json.loads(lines[-1])
    assert summary["load"] == 1
    assert [(row["network"], row["threads"], row["batch"]) for row in summary["rows"]] == [
        ("initial", 1, 8), ("shipped", 1, 8)]
    for row in summary["rows"]:
        assert 0 < row["ikap_lower_level_forward_ms"] < row["ikap_step_ms"]
        assert 0 < row["ikap_shared_threads_lower_level_forward_ms"] \
            < row["ikap_shared_threads_step_ms"]
        assert row["ratio"] == row["ikap_step_ms"] / row["iplanner_step_ms"]
        assert 0 < row["ikap_compiled_lower_level_forward_ms"] < row["ikap_compiled_step_ms"]
        assert 0 < row["ikap_batched_lower_level_forward_ms"] < row["ikap_batched_step_ms"]
        assert row["compiled_speedup"] == row["ikap_batched_step_ms"] \
            / row["ikap_compiled_step_ms"]
        assert row["batched_slowdown"] == row["ikap_batched_step_ms"] / row["ikap_step_ms"]
        assert 0 < row["ikap_open_loop_lower_level_forward_ms"] < row["ikap_open_loop_step_ms"]
        assert row["open_loop_ratio"] == row["ikap_open_loop_step_ms"] / row["iplanner_step_ms"]
