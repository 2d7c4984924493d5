"""benchmarks/render.py times the meshes, the primitives, the ground alone and
the meshes moved beyond the camera's range, and ends with its JSON line."""

import json
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "render.py"


def test_benchmark_times_every_renderer_and_the_moved_meshes_leave_the_ground():
    result = subprocess.run([sys.executable, str(BENCHMARK), "--worlds", "garage", "--frames",
                             "4", "--rounds", "1", "--world-size", "12"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    row = summary["rows"]["garage"]
    assert set(row["ms_per_frame"]) == {"meshes", "primitives", "ground", "beyond range"}
    assert all(ms > 0 for ms in row["ms_per_frame"].values())
    assert row["beyond_range_is_ground"] is True
    assert row["depth_p99_difference_m"] < 0.005 and row["hit_mismatch_share"] < 1e-3
