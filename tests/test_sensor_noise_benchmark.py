import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "sensor_noise.py"


def test_benchmark_times_the_three_rows_in_one_run_and_ends_with_json():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--repeats", "1", "--duration",
                             "0.5", "--world-size", "10", "--camera", "32x18"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    rows = summary["rows"]
    assert list(rows) == ["clean", "realsense_d435i", "all models"]
    assert rows["clean"]["wall_ratio"] == 1.0 and rows["clean"]["render_ratio"] == 1.0
    for row in rows.values():
        assert row["simulated_s"] == [0.5] and row["wall_s"] > 0
    assert rows["realsense_d435i"]["render_ms"] > 0 and rows["all models"]["render_ms"] is None

