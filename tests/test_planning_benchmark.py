import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "planner.py"


def run(*args):
    return subprocess.run([sys.executable, str(BENCHMARK), *args], capture_output=True,
                          text=True, timeout=120)


def test_benchmark_runs_and_ends_with_json():
    result = run("--presets", "cpu", "--threads", "1", "--warmup", "1", "--repeats", "3",
                 "--cpu-raw", "320x180")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert lines[2].startswith("| preset | raw | input")
    summary = json.loads(lines[-1])
    (row,) = summary["results"]
    assert (row["preset"], row["raw"], row["input"], row["runs"]) == ("cpu", "320x180",
                                                                      "160x90", 3)
    assert 0 < row["median_ms"] <= row["p90_ms"] <= row["max_ms"]
    assert summary["cpu_1_thread"]["median_ms"] == row["median_ms"]


def test_benchmark_rejects_bad_resolution():
    result = run("--cpu-raw", "640")
    assert result.returncode == 2 and "must be WIDTHxHEIGHT" in result.stderr
    assert "--paper-raw" in run("--help").stdout
