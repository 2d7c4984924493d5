"""benchmarks/render_settings.py runs one child per setting and ends with its JSON line."""

import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "render_settings.py"


def test_benchmark_times_both_rasteriser_settings_on_the_same_images():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--worlds", "garage", "--frames",
                             "3", "--repeats", "1", "--rounds", "1", "--world-size", "12"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["settings"] == ["vtk:cpus", "vtk:0"]
    assert summary["identical"] == {"vtk:cpus": True, "vtk:0": True}
    row = summary["rows"]["garage"]
    assert all(ms > 0 for ms in row["ms_per_frame"].values())
    assert row["speedup"]["vtk:0"] == row["ms_per_frame"]["vtk:cpus"] / row["ms_per_frame"]["vtk:0"]
    assert row["agreement"]["vtk:0"] == {"depth_p99_difference_m": 0.0, "hit_mismatch_share": 0.0}


def test_benchmark_names_a_bad_setting():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--settings", "vulkan:0"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "expected ENGINE:THREADS with ENGINE one of vtk, gl" in result.stderr
