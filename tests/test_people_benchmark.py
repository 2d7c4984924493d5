import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "people.py"


def test_benchmark_times_both_rows_in_one_run_and_ends_with_json():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--repeats", "1", "--duration",
                             "0.5", "--world-size", "10", "--camera", "32x18", "--people", "2"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert list(summary["wall_s"]) == ["static", "people"] and summary["people"] == 2
    for name in ("static", "people"):
        assert len(summary["wall_s"][name]) == 1 and summary["wall_s"][name][0] > 0
        assert summary["render_ms"][name][0] > 0
    assert len(summary["walk_ms"]) == 1 and summary["walk_ms"][0] > 0
    assert summary["wall_ratio"] > 0 and summary["render_ratio"] > 0
