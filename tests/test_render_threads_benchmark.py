"""benchmarks/render_threads.py runs one child per setting and ends with its JSON line."""

import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "render_threads.py"


def test_benchmark_times_both_rasteriser_settings_on_the_same_images():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--worlds", "garage", "--frames",
                             "3", "--repeats", "1", "--rounds", "1", "--world-size", "12"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["identical"] is True
    row = summary["rows"]["garage"]
    assert set(row["ms_per_frame"]) == {"cpus", "0"}
    assert all(ms > 0 for ms in row["ms_per_frame"].values())
    assert row["speedup"] == row["ms_per_frame"]["cpus"] / row["ms_per_frame"]["0"]
