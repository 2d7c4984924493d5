import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "closed_loop.py"


def test_benchmark_runs_its_rows_and_the_planner_alone_and_ends_with_json():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--controllers", "mpc",
                             "--repeats", "1", "--duration", "1", "--world-size", "12"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert lines[-2].startswith("The planner alone, same process:")
    summary = json.loads(lines[-1])
    assert set(summary["rows"]) == {"mpc + scripted planner (baseline)",
                                    "mpc + cpu planner + depth"}
    row = summary["rows"]["mpc + cpu planner + depth"]
    assert row["simulated_seconds"] == [1.0] and row["realtime_factor"] > 0
    assert set(row["ms_per_call"]) == {"render", "network", "controller"}
    assert len(summary["planner_alone_ms"]) == 2 and min(summary["planner_alone_ms"]) > 0
    assert summary["planner"].endswith("ikap_cpu.pt") and summary["detours"] is True


def test_benchmark_names_a_missing_planner_file():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--planner", "no/such.pt"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 1
    assert "closed_loop.py:" in result.stderr and "no/such.pt" in result.stderr
    assert "Traceback" not in result.stderr
