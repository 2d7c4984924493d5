"""Bad command-line values, damaged caches and kill -9: clean exits, no
orphans, nothing lost."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from ikap_drake.evaluation._runner import _read_cache
from ikap_drake.evaluation._tasks import NavigateRecord

ROOT = Path(__file__).resolve().parents[1]
# The checkout's package, also for the scripts run by path.
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
NO_CUDA = not torch.cuda.is_available()

# (command, the argument and what the message must name). Every case fails
# while the arguments are parsed, before any work starts.
CLI_CASES = [
    (["-m", "ikap_drake.data", "generate", "--out", "{tmp}/d", "--frames", "1000000000000"],
     "--frames", "[1, 10000000]"),
    (["-m", "ikap_drake.data", "generate", "--out", "{tmp}/d", "--world-size", "1e6"],
     "--world-size", "[8, 200]"),
    (["-m", "ikap_drake.data", "generate", "--out", "{tmp}/d", "--workers", "0"],
     "--workers", "positive integer"),
    (["-m", "ikap_drake.data", "generate", "--out", "{tmp}/d", "--seed", "-1"],
     "--seed", "non-negative integer"),
    (["-m", "ikap_drake.training", "--device", "foo"], "--device", "cpu"),
    (["-m", "ikap_drake.training", "--config", '{"network": 5}'], "--config",
     "network must be an object"),
    (["-m", "ikap_drake.training", "--config", "{tmp}/missing.json"], "--config",
     "cannot read config file"),
    (["-m", "ikap_drake.training", "--seed", "-1"], "--seed", "non-negative integer"),
    (["-m", "ikap_drake.training", "--epochs", "0"], "--epochs", "positive integer"),
    (["-m", "ikap_drake.evaluation", "tracking", "--out", "/proc/x"], "--out",
     "writable folder"),
    (["-m", "ikap_drake.evaluation", "tracking", "--workers", "0"], "--workers",
     "positive integer"),
    (["-m", "ikap_drake.evaluation", "tracking", "--pairs", "0"], "--pairs",
     "positive integer"),
    (["examples/forest_closed_loop.py", "--planner", "{tmp}/garbage.pt"], "--planner",
     "'scripted', 'untrained' or a planner file"),
    (["examples/forest_closed_loop.py", "--out", "/proc/x"], "--out", "writable folder"),
    (["examples/forest_closed_loop.py", "--out", "{tmp}/garbage.pt"], "--out",
     "give a folder"),
    (["benchmarks/data.py", "--frames", "0"], "--frames", "positive integer"),
    (["benchmarks/data.py", "--repeats", "0"], "--repeats", "positive integer"),
    (["benchmarks/evaluation.py", "--pairs", "0"], "--pairs", "positive integer"),
    (["benchmarks/evaluation.py", "--workers", "0"], "--workers", "positive integer"),
    (["benchmarks/mpc.py", "--repeats", "0"], "--repeats", "positive integer"),
    (["benchmarks/training.py", "--repeats", "0"], "--repeats", "positive integer"),
    (["benchmarks/planner.py", "--max-seconds", "-1"], "--max-seconds", "positive number"),
    (["benchmarks/closed_loop.py", "--repeats", "0"], "--repeats", "positive integer"),
    (["benchmarks/kill.py", "--kills", "0"], "--kills", "[1, 1000]"),
    (["benchmarks/kill.py", "--orphan-wait", "1e9"], "--orphan-wait", "[0.1, 60]"),
    (["benchmarks/soak.py", "--episodes", "0"], "--episodes", "[1, 1000000]"),
    (["benchmarks/soak.py", "--duration", "-1"], "--duration", "[0.1, 600]"),
]
if NO_CUDA:
    CLI_CASES.append((["-m", "ikap_drake.training", "--device", "cuda"], "--device",
                      "this machine has: cpu"))


@pytest.mark.parametrize("args, argument, valid", CLI_CASES,
                         ids=[" ".join(case[0][-3:]) for case in CLI_CASES])
def test_bad_values_exit_2_with_a_message_naming_what_is_valid(tmp_path, args, argument,
                                                               valid):
    (tmp_path / "garbage.pt").write_bytes(b"not a planner")
    args = [arg.replace("{tmp}", str(tmp_path)) for arg in args]
    result = subprocess.run([sys.executable, *args], cwd=ROOT, env=ENV, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "Traceback" not in result.stderr, result.stderr[-2000:]
    message = result.stderr.strip().splitlines()[-1]
    assert argument in message and valid in message, message
    assert args[-1] in message or valid in message  # the value, or the valid range


def test_a_damaged_episode_cache_skips_the_damaged_lines(tmp_path):
    cache = tmp_path / "episodes.jsonl"
    good = {"key": "a", "record": NavigateRecord(
        "reached_goal", "reached_goal: 0.4 m", 3.0, 0.5, 3.2, 0.4, 30, 1.5, 1.1, 0, {},
        ((0.0, 0.0), (3.0, 1.0))).to_dict()}
    cache.write_bytes(b"\n".join([
        json.dumps(good).encode(), b"\xff\xfe garbage", b'{"key": "b", "record": 5}',
        b'{"key": "c"}', b"[1, 2]", b'{"key": "d", "record": {"wall_time": "x"}}',
        json.dumps({"key": "f", "record": {**good["record"], "path": 5}}).encode(),
        json.dumps({"key": "g", "record": {"wall_time": 0.5, "outcome": "x"}}).encode(),
        json.dumps({**good, "key": "e"}).encode()[:20]]))
    assert _read_cache(cache) == {"a": NavigateRecord.from_dict(good["record"])}


def _children(pid: int) -> set[int]:
    """Live (not zombie) processes whose parent is ``pid``."""
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                found.add(int(entry.name))
    return found


def _alive(pids) -> set[int]:
    alive = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.add(pid)
    return alive


def _generate_command(out: Path, workers: int) -> list[str]:
    return [sys.executable, "-m", "ikap_drake.data", "generate", "--envs", "forest,garage",
            "--frames", "160", "--worlds-per-env", "2", "--shard-size", "10", "--seed", "3",
            "--workers", str(workers), "--out", str(out), "--quiet"]


def _finished_shards(out: Path) -> int:
    try:
        manifest = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return 0
    return sum(shard["sha256"] is not None for shard in manifest["shards"])


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_kill_9_of_generate_leaves_no_orphans_and_resumes_to_the_same_dataset(tmp_path):
    """(~30-60 s: three generate runs, two of them with spawned workers.)"""
    killed = tmp_path / "killed"
    parent = subprocess.Popen(_generate_command(killed, 2), cwd=ROOT, env=ENV,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        workers = set()
        while time.monotonic() < deadline and _finished_shards(killed) < 2:
            workers |= _children(parent.pid)
            assert parent.poll() is None, parent.stderr.read().decode()[-2000:]
            time.sleep(0.05)
        workers |= _children(parent.pid)
        assert _finished_shards(killed) >= 2 and len(workers) >= 2, "no workers seen"
        total = len(json.loads((killed / "manifest.json").read_text())["shards"])
        assert _finished_shards(killed) < total, "finished before the kill; make it bigger"
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
    finally:
        if parent.poll() is None:
            parent.kill()
    deadline = time.monotonic() + 5
    while _alive(workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(workers), f"orphans survive the kill: {_alive(workers)}"
    files = {path: path.stat().st_mtime_ns for path in killed.rglob("*")}
    time.sleep(1.0)
    assert {path: path.stat().st_mtime_ns for path in killed.rglob("*")} == files

    subprocess.run(_generate_command(killed, 2), cwd=ROOT, env=ENV, check=True,
                   capture_output=True, timeout=300)
    straight = tmp_path / "straight"
    subprocess.run(_generate_command(straight, 1), cwd=ROOT, env=ENV, check=True,
                   capture_output=True, timeout=300)
    assert (killed / "manifest.json").read_bytes() == (straight / "manifest.json").read_bytes()
    for shard in (straight / "shards").iterdir():
        assert (killed / "shards" / shard.name).read_bytes() == shard.read_bytes()


def _evaluation_command(out: Path) -> list[str]:
    return [sys.executable, "-m", "ikap_drake.evaluation", "navigation", "--quick", "--envs",
            "forest", "--navigation-pairs", "forest=3", "--workers", "2", "--out", str(out),
            "--quiet"]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("command", ["generate", "evaluation"])
def test_kill_9_while_the_workers_start_leaves_no_orphans(tmp_path, command):
    """Workers killed with their parent while they still import torch and Drake
    (seconds) die at once, not when their imports end. (~10-20 s each.)"""
    out = tmp_path / "out"
    args = _generate_command(out, 2) if command == "generate" else _evaluation_command(out)
    parent = subprocess.Popen(args, cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        workers = set()
        # Two workers and multiprocessing's resource tracker, just spawned.
        while time.monotonic() < deadline and len(workers) < 3:
            workers |= _children(parent.pid)
            assert parent.poll() is None, parent.stderr.read().decode()[-2000:]
            time.sleep(0.02)
        assert len(workers) >= 3, "no workers seen"
        parent.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        parent.wait(timeout=10)
    finally:
        if parent.poll() is None:
            parent.kill()
    while _alive(workers) and time.monotonic() - killed < 30:
        time.sleep(0.05)
    gone = time.monotonic() - killed
    assert gone < 2.0, f"workers alive {gone:.1f} s after the kill: still importing?"


def _dead_pid() -> int:
    return int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True).stdout)


def test_a_resumed_generate_removes_the_temporary_files_of_killed_writes(tmp_path):
    """A kill -9 during an atomic write leaves its temporary file; the resume
    deletes it (kill.py found a ``.manifest.json.*.tmp`` after 15 kills)."""
    from ikap_drake.data import generate

    root = tmp_path / "d"
    settings = dict(envs=("forest",), frames_per_env=10, worlds_per_env=1, shard_size=10,
                    progress=False)
    generate(root, **settings)
    files = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    gone = _dead_pid()
    stale = [root / f".manifest.json.{gone}.a1b2c3d4.tmp",
             root / "shards" / f".forest_000_000.npz.{gone}.a1b2c3d4.tmp",
             root / "worlds" / f".forest_000.json.{gone}.a1b2c3d4.tmp"]
    live = root / f".manifest.json.{os.getpid()}.a1b2c3d4.tmp"  # a write in progress
    for path in stale + [live]:
        path.write_bytes(b"cut short")
    generate(root, **settings)
    assert not any(path.exists() for path in stale) and live.exists()
    live.unlink()
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == files
