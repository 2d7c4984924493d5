"""The ray backend (``ikap_drake._backends``) against the local one: the same
dataset bytes and episode records, a run resumed on the other backend, a
worker killed mid-task, a driver killed with SIGKILL, the one-line errors.
One local Ray instance (2 CPUs, 127.0.0.1) serves the module."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from ikap_drake import _backends  # noqa: E402
from ikap_drake._backends import LOOPBACK, RayBackend  # noqa: E402
from ikap_drake.data import _cli as data_cli  # noqa: E402
from ikap_drake.data import _generate, generate  # noqa: E402
from ikap_drake.data._manifest import GenerationSettings, plan_manifest  # noqa: E402
from ikap_drake.evaluation import _cli as evaluation_cli  # noqa: E402
from ikap_drake.systems import DepthCameraConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATASET = dict(envs=("forest", "garage"), frames_per_env=24, worlds_per_env=3, shard_size=4,
               world_size=12.0, camera=DepthCameraConfig(width=32, height=18), progress=False)
WORKERS = {"local": 1, "ray": 2}  # the local side in this process (no spawn)
EVALUATION = ["navigation", "--quick", "--split", "dev", "--envs", "forest",
              "--navigation-pairs", "forest=1", "--max-time", "2", "--planners",
              f"iKap={ROOT / 'ikap_drake/checkpoints/ikap_cpu.pt'}", "straight", "--quiet"]


@pytest.fixture(scope="module")
def address():
    """The GCS address of the module's local Ray instance, started as the
    backend starts one."""
    backend = RayBackend(2)
    backend.start()
    try:
        assert ray.util.get_node_ip_address() == LOOPBACK
        yield ray.get_runtime_context().gcs_address
    finally:
        backend.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The dataset of the local backend, one process."""
    root = tmp_path_factory.mktemp("reference") / "d"
    generate(root, **DATASET)
    return root


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*")
            if p.is_file() and p.name != ".ikap_drake.lock"}


def test_the_local_instance_listens_on_loopback_only(address):
    assert address.startswith(f"{LOOPBACK}:")
    ports = {int(address.rsplit(":", 1)[1])}
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            host, port = local.split(":")
            if state == "0A" and int(port, 16) in ports:  # LISTEN
                assert host in ("0100007F", "0000000000000000FFFF00000100007F"), line


def test_a_dataset_made_on_ray_is_byte_identical(address, reference, tmp_path):
    generate(tmp_path / "d", workers=2, backend="ray", **DATASET)
    assert _files(tmp_path / "d") == _files(reference)


@pytest.mark.parametrize("first, second", [("local", "ray"), ("ray", "local")])
def test_a_run_interrupted_on_one_backend_resumes_on_the_other(address, reference, tmp_path,
                                                               monkeypatch, first, second):
    root, written = tmp_path / "d", []
    write_manifest = _generate.write_manifest

    def interrupted(folder, manifest):
        write_manifest(folder, manifest)
        written.append(1)
        if len(written) == 6:
            raise KeyboardInterrupt

    monkeypatch.setattr(_generate, "write_manifest", interrupted)
    with pytest.raises(KeyboardInterrupt):
        generate(root, workers=WORKERS[first], backend=first, **DATASET)
    monkeypatch.undo()
    manifest = json.loads((root / "manifest.json").read_text())
    kept = {s["file"]: (root / s["file"]).stat().st_mtime_ns for s in manifest["shards"]
            if s["sha256"] is not None}
    assert 0 < len(kept) < len(manifest["shards"])
    generate(root, workers=WORKERS[second], backend=second, **DATASET)
    assert _files(root) == _files(reference)
    assert {file: (root / file).stat().st_mtime_ns for file in kept} == kept


def _exits_on_its_first_attempt(job):
    """Kills its worker process the first time, then makes the world's files."""
    marker, task = job
    if not os.path.exists(marker):
        Path(marker).touch()
        os._exit(1)
    return _generate._world_bytes(task)


def _fails(job):
    Path(job).open("a").write("ran\n")
    raise ValueError(f"job {Path(job).name} cannot run: no such world")


@pytest.fixture
def by_value():
    """This module's functions travel to the workers by value (they cannot
    import it)."""
    module = sys.modules[__name__]
    ray.cloudpickle.register_pickle_by_value(module)
    yield
    ray.cloudpickle.unregister_pickle_by_value(module)


def test_a_worker_killed_mid_task_is_retried_and_gives_the_same_files(address, reference,
                                                                     tmp_path, by_value):
    settings = GenerationSettings(**{key: value for key, value in DATASET.items()
                                     if key != "progress"})
    task = _generate._world_tasks(plan_manifest(settings), settings)[1]
    marker = tmp_path / "attempted"
    with RayBackend(1, "ikap_drake.data._generate:_init_worker", (None,)) as backend:
        [(_, files)] = backend.map_unordered(_exits_on_its_first_attempt, [(str(marker), task)])
    assert marker.exists() and files
    assert {file: data for file, data in files} == {
        file: data for file, data in _files(reference).items()
        if Path(file).name.startswith(task.name)}


def test_a_failing_task_raises_its_own_one_line_error_once(address, tmp_path, by_value):
    job = tmp_path / "world_7"
    with pytest.raises(ValueError) as here:
        _fails(str(job))
    with RayBackend(2) as backend, pytest.raises(ValueError) as there:
        list(backend.map_unordered(_fails, [str(job)]))
    assert str(there.value) == str(here.value) == "job world_7 cannot run: no such world"
    assert job.read_text() == "ran\nran\n"  # here, and once there: not retried


def test_episode_records_on_ray_equal_the_local_ones_and_share_the_cache(address, tmp_path,
                                                                        capsys):
    def records(out: Path) -> dict:
        rows = {}
        for line in (out / "episodes.jsonl").read_text().splitlines():
            entry = json.loads(line)
            rows[entry["key"]] = {k: v for k, v in entry["record"].items()
                                  if k not in ("wall_time", "timings")}
        return rows

    local, remote = tmp_path / "local", tmp_path / "ray"
    assert evaluation_cli.main([*EVALUATION, "--workers", "1", "--out", str(local)]) == 0
    assert evaluation_cli.main([*EVALUATION, "--workers", "2", "--backend", "ray",
                                "--out", str(remote)]) == 0
    assert len(records(local)) == 2 and records(remote) == records(local)
    results = [json.loads((out / "navigation" / "results.json").read_text())
               for out in (local, remote)]
    for result in results:
        for key in ("command_line", "workers", "timing", "episode_wall_time_s"):
            result.pop(key)
        for episode in result["episodes"]:
            episode.pop("wall_time")
    assert results[0] == results[1]
    capsys.readouterr()
    assert evaluation_cli.main([*EVALUATION, "--backend", "ray", "--out", str(local)]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["episodes_cached"] == 2


def _task_workers() -> set[int]:
    """Ray worker processes running one of this package's tasks."""
    found = set()
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and (entry / "cmdline").read_bytes().startswith(b"ray::_call"):
                found.add(int(entry.name))
        except OSError:
            continue
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_a_driver_killed_with_sigkill_resumes_from_what_it_wrote(address, reference, tmp_path):
    out = tmp_path / "d"
    command = [sys.executable, "-m", "ikap_drake.data", "generate", "--envs", "forest,garage",
               "--frames", "24", "--worlds-per-env", "3", "--shard-size", "4",
               "--world-size", "12", "--resolution", "32x18", "--workers", "2",
               "--backend", "ray", "--address", address, "--out", str(out), "--quiet"]
    driver = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE)
    try:
        deadline, finished = time.monotonic() + 180, []
        while time.monotonic() < deadline and not finished:
            assert driver.poll() is None, driver.stderr.read().decode()[-2000:]
            try:
                shards = json.loads((out / "manifest.json").read_text())["shards"]
                finished = [s["file"] for s in shards if s["sha256"] is not None]
            except (OSError, ValueError):
                pass
            time.sleep(0.05)
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=10)
    finally:
        if driver.poll() is None:
            driver.kill()
    manifest = json.loads((out / "manifest.json").read_text())
    kept = {s["file"]: (out / s["file"]).stat().st_mtime_ns for s in manifest["shards"]
            if s["sha256"] is not None}
    assert 0 < len(kept) < len(manifest["shards"]), "finished before the kill; make it bigger"
    deadline = time.monotonic() + 10
    while _task_workers() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _task_workers(), "the killed driver's tasks still run"
    generate(out, workers=2, backend="ray", **DATASET)  # the same command, in this process
    assert _files(out) == _files(reference)
    assert {file: (out / file).stat().st_mtime_ns for file in kept} == kept


def test_a_worker_with_other_versions_refuses_in_one_line():
    driver = {**_backends.environment(), "torch": "0.0.1"}
    with pytest.raises(ValueError) as refused:
        _backends._check_environment(driver)
    message = str(refused.value)
    assert "\n" not in message and "torch" in message and "(driver 0.0.1)" in message
    assert 'pip install -e ".[ray]"' in message
    _backends._check_environment(_backends.environment())


@pytest.mark.parametrize("main, args", [
    (data_cli.main, ["generate", "--frames", "4", "--backend", "ray", "--quiet", "--out"]),
    (evaluation_cli.main, [*EVALUATION, "--backend", "ray", "--out"])])
def test_the_ray_backend_without_ray_is_a_one_line_error(tmp_path, monkeypatch, capsys, main,
                                                         args):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails
    with pytest.raises(SystemExit) as exit:
        main([*args, str(tmp_path / "out")])
    assert exit.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.endswith('error: the ray backend needs ray: pip install -e ".[ray]"'), error
    assert not (tmp_path / "out" / "manifest.json").exists()


def test_the_benchmark_runs_at_its_smallest_size(address):
    """Its dataset rows, one worker (the episode rows run the evaluation
    command the test above runs)."""
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "ray_backend.py"),
                             "--quick", "--workers", "1", "--jobs", "data", "--address", address],
                            cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["same_manifest"] and set(summary["rows"]) == {"local_1", "ray_1"}
    assert all(row["shards_per_s"] > 0 for row in summary["rows"].values())
    assert summary["driver_writes"]["files"] == 1200
