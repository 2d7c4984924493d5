import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

import ikap_drake.data._generate as generate_module
from ikap_drake.data import (DEPTH_NO_RETURN, DEPTH_TOO_CLOSE, GOAL_FREE_SPACE, GOAL_TRAJECTORY,
                             DatasetError, ExplorationConfig, NavigationDataset, decode_depth,
                             encode_depth, generate, main, plan_frames, read_manifest,
                             split_by_world, world_seed)
from ikap_drake.kinematics import se2_step, transform_points, wrap_angle
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
from ikap_drake.worlds import compute_esdf, crop_esdf, make_world, sample_esdf

# A tiny dataset: 2 envs x 2 worlds x 3 frames, 2 frames per shard, 32x18 depth.
TINY = dict(envs=("forest", "indoor"), frames_per_env=6, seed=5, worlds_per_env=2,
            camera=DepthCameraConfig(width=32, height=18), world_size=12.0, shard_size=2,
            progress=False)


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("reference") / "data"
    generate(root, **TINY)
    return root


def test_depth_encoding_round_trips_with_exact_sentinels():
    depth = np.array([0.0, np.inf, 0.1, 1.2344, 9.9996, 70.0, 0.0002], dtype=np.float32)
    counts = encode_depth(depth)
    assert counts.dtype == np.uint16
    assert counts[0] == DEPTH_TOO_CLOSE and counts[1] == DEPTH_NO_RETURN
    assert counts[5] == 65534 and counts[6] == 1  # clipped inside the valid counts
    back = decode_depth(counts)
    assert back[0] == 0 and np.isinf(back[1])
    np.testing.assert_allclose(back[2:5], depth[2:5], atol=0.0005 + 1e-6)
    with pytest.raises(ValueError, match="NaN or negative"):
        encode_depth(np.array([np.nan]))


def test_world_seeds_are_a_documented_function_of_seed_env_and_index():
    seeds = {world_seed(s, env, i) for s in (0, 1) for env in ("forest", "garage")
             for i in range(5)}
    assert len(seeds) == 20 and max(seeds) < 2 ** 52
    assert world_seed(3, "forest", 2) == world_seed(3, "forest", 2)
    assert world_seed(3, "forest", 2) != world_seed(3, "forest", 2, split="eval")
    import hashlib
    expected = int(hashlib.sha256(b"ikap_drake/train/3/forest/2").hexdigest()[:13], 16)
    assert world_seed(3, "forest", 2) == expected


def test_exploration_is_kinematically_feasible_and_goals_are_where_they_claim():
    config = ExplorationConfig()
    world = make_world("forest", 4, size=14.0)
    esdf = compute_esdf(world)
    plan = plan_frames(world, esdf, 40, np.random.default_rng(0), config)
    assert plan.X_WB.shape == (40, 3) and plan.goals_B.shape == (40, 2, 2)
    for trajectory in plan.trajectories:
        X = torch.as_tensor(trajectory)
        turn = wrap_angle(X[1:, 2] - X[:-1, 2])
        # Yaw rate within the Dubins limit v / R_min ...
        assert turn.abs().max() <= config.speed * config.dt / config.turning_radius
        # ... and every step is an exact constant-twist arc at the set speed.
        again = se2_step(X[:-1], torch.full_like(turn, config.speed), turn / config.dt,
                         config.dt)
        torch.testing.assert_close(again, X[1:], atol=1e-9, rtol=0)
        assert esdf.distance(trajectory[:, :2]).min() >= config.robot_radius
    goals_W = transform_points(torch.as_tensor(plan.X_WB),
                               torch.as_tensor(plan.goals_B, dtype=torch.float64)).numpy()
    reach = np.linalg.norm(plan.goals_B, axis=-1)
    on_trajectory = plan.goal_kind == GOAL_TRAJECTORY
    assert on_trajectory[:, 0].all() and (plan.goal_kind[:, 1] == GOAL_FREE_SPACE).mean() > 0.8
    for f, g in zip(*np.nonzero(on_trajectory)):
        trajectory = plan.trajectories[plan.trajectory_id[f]]
        assert np.linalg.norm(trajectory[:, :2] - goals_W[f, g], axis=1).min() < 1e-5
        assert reach[f, g] <= config.goal_distance[1] + 1e-6
    free = plan.goal_kind == GOAL_FREE_SPACE
    assert (esdf.distance(goals_W[free]) >= config.robot_radius + config.planning_margin).all()
    assert (reach[free] >= config.goal_distance[0]).all()
    bearing = np.arctan2(plan.goals_B[..., 1], plan.goals_B[..., 0])[free]
    assert np.abs(bearing).max() <= math.radians(config.free_goal_fov_deg) / 2 + 1e-6


def test_generation_is_byte_deterministic_and_the_manifest_is_portable(reference, tmp_path):
    again = tmp_path / "again"
    generate(again, **TINY)
    assert tree(again) == tree(reference)
    manifest_text = (reference / "manifest.json").read_text()
    assert str(reference) not in manifest_text and "time" not in manifest_text
    manifest = read_manifest(reference)
    assert manifest["num_frames"] == 12 and len(manifest["shards"]) == 8
    assert [w["seed"] for w in manifest["worlds"]] == [
        world_seed(5, env, i) for env in ("forest", "indoor") for i in range(2)]
    assert all(s["sha256"] for s in manifest["shards"])


def test_worker_processes_write_the_same_bytes(reference, tmp_path):
    parallel = tmp_path / "parallel"
    generate(parallel, workers=2, **TINY)
    assert tree(parallel) == tree(reference)


def test_loader_round_trip_matches_an_independent_rendering(reference):
    dataset = NavigationDataset(reference, esdf_extent=6.0, esdf_resolution=0.1)
    assert len(dataset) == 24 and dataset.num_frames == 12
    item = dataset[5]
    assert item["depth"].shape == (1, 18, 32) and item["depth"].dtype == torch.float32
    assert item["goal_B"].shape == (2,) and item["X_WB"].shape == (3,)
    assert item["esdf"].shape == (1, 60, 60) and item["esdf_origin_W"].shape == (2,)
    assert item["esdf_resolution"].shape == () and isinstance(item["world_id"], int)
    world = dataset.world(item["world_id"])
    assert world == make_world(world.family, world.seed, size=12.0)
    shard = np.load(reference / read_manifest(reference)["shards"][1]["file"])
    X_WB = shard["X_WB"][0]  # item 5 = frame 2 (second shard, first frame), goal 1
    rendered = DepthRenderer(world, dataset.camera).render(X_WB)
    depth = item["depth"][0].numpy()
    np.testing.assert_array_equal(np.isinf(depth), np.isinf(rendered))
    np.testing.assert_array_equal(depth == 0, rendered == 0)
    finite = np.isfinite(rendered)
    np.testing.assert_allclose(depth[finite], rendered[finite], atol=0.0005 + 1e-6)
    np.testing.assert_allclose(item["goal_B"].numpy(), shard["goals_B"][0, 1])
    esdf = compute_esdf(world)
    crop = crop_esdf(esdf, X_WB[:2], extent=6.0, resolution=0.1)
    np.testing.assert_allclose(item["esdf"][0].numpy(), crop.values)
    np.testing.assert_allclose(item["esdf_origin_W"].numpy(), crop.origin_W, atol=1e-5)
    # Default collation, then a batched grid_sample lookup at the robot positions.
    batch = next(iter(DataLoader(dataset, batch_size=4)))
    assert batch["depth"].shape == (4, 1, 18, 32) and batch["world_id"].shape == (4,)
    distance = sample_esdf(batch["esdf"], batch["esdf_origin_W"], batch["esdf_resolution"],
                           batch["X_WB"][:, None, :2])
    expected = [dataset.esdf(int(w)).distance(p[:2].numpy())
                for w, p in zip(batch["world_id"], batch["X_WB"])]
    np.testing.assert_allclose(distance[:, 0].numpy(), expected, atol=1e-3)
    assert (distance > 0.3 - 1e-3).all()  # the robot stands in free space


def test_an_interrupted_run_resumes_without_touching_finished_shards(reference, tmp_path,
                                                                     monkeypatch):
    root = tmp_path / "resumed"
    calls = []
    write_file = generate_module.write_file

    def interrupt_on_fifth(path, data):
        calls.append(path)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return write_file(path, data)

    monkeypatch.setattr(generate_module, "write_file", interrupt_on_fifth)
    with pytest.raises(KeyboardInterrupt):
        generate(root, **TINY)
    monkeypatch.undo()
    manifest = read_manifest(root)
    finished = [s["file"] for s in manifest["shards"] if s["sha256"]]
    assert len(finished) == 2  # world files, two shards, then the interruption
    with pytest.raises(DatasetError, match="incomplete"):
        NavigationDataset(root)
    before = {f: (root / f).stat().st_mtime_ns for f in finished}
    generate(root, **TINY)
    assert {f: (root / f).stat().st_mtime_ns for f in finished} == before
    assert tree(root) == tree(reference)
    # A corrupted shard is noticed on re-run and regenerated.
    victim = root / finished[0]
    victim.write_bytes(victim.read_bytes()[:-10] + b"0123456789")
    generate(root, **TINY)
    assert tree(root) == tree(reference)


def test_corrupted_shards_give_clear_errors(reference, tmp_path):
    copy = tmp_path / "copy"
    for name, data in tree(reference).items():
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        (copy / name).write_bytes(data)
    shard = copy / read_manifest(copy)["shards"][3]["file"]
    shard.write_bytes(shard.read_bytes()[:100])
    with pytest.raises(DatasetError, match=f"{shard.name} is corrupted.*regenerate"):
        NavigationDataset(copy)


def test_bad_requests_are_clear_errors(reference, tmp_path):
    with pytest.raises(ValueError, match=r"unknown env names \['moon'\]; valid: campus, forest"):
        generate(tmp_path / "a", **{**TINY, "envs": ("forest", "moon")})
    with pytest.raises(ValueError, match="zero frames"):
        generate(tmp_path / "b", **{**TINY, "frames_per_env": 0})
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(DatasetError, match="not a directory"):
        generate(blocker, **TINY)
    with pytest.raises(DatasetError, match="cannot write to output directory"):
        generate(blocker / "sub", **TINY)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty and holds no ikap_drake dataset"):
        generate(foreign, **TINY)
    with pytest.raises(DatasetError, match="other settings .*frames_per_env"):
        generate(reference, **{**TINY, "frames_per_env": 8})
    with pytest.raises(DatasetError, match="not an ikap_drake dataset"):
        NavigationDataset(foreign)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_split_by_world_is_deterministic_and_disjoint(reference):
    dataset = NavigationDataset(reference, esdf_extent=2.0)
    train, val = split_by_world(dataset, val_fraction=0.5, seed=3)
    assert sorted(np.concatenate([train, val]).tolist()) == list(range(len(dataset)))
    worlds = dataset.item_world_ids
    assert not set(worlds[train]) & set(worlds[val])
    envs = {w["world_id"]: w["env"] for w in dataset.manifest["worlds"]}
    assert sorted(envs[w] for w in set(worlds[val])) == ["forest", "indoor"]
    again = split_by_world(dataset, val_fraction=0.5, seed=3)
    np.testing.assert_array_equal(again[1], val)
    assert {tuple(split_by_world(dataset, val_fraction=0.5, seed=s)[1]) for s in range(8)} != \
        {tuple(val)}


def test_cli_generates_and_summarises(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["generate", "--envs", "garage", "--frames", "2", "--worlds-per-env", "1",
                 "--resolution", "16x9", "--world-size", "12", "--out", str(out),
                 "--quiet"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    assert summary["complete"] and summary["frames"] == 2 and summary["resolution"] == "16x9"
    assert main(["info", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["envs"]["garage"]["frames_done"] == 2
    for argv, message in ((["generate", "--envs", "moon", "--out", str(out)], "envs must be distinct"),
                          (["generate", "--frames", "0", "--out", str(out)], "positive integer"),
                          (["generate", "--resolution", "big", "--out", str(out)], "WIDTHxHEIGHT"),
                          (["info", str(tmp_path)], "not an ikap_drake dataset")):
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_module_help_runs():
    result = subprocess.run([sys.executable, "-m", "ikap_drake.data", "generate", "--help"],
                            capture_output=True, text=True, check=True)
    assert "--worlds-per-env" in result.stdout and "PER ENV" in result.stdout


def test_a_dataset_written_before_a_field_was_added_resumes(reference, tmp_path):
    root = tmp_path / "older"
    shutil.copytree(reference, root)
    manifest_file = root / "manifest.json"
    manifest = json.loads(manifest_file.read_text())
    del manifest["settings"]["camera"]["render_engine"]  # as written before the field existed
    manifest_file.write_text(json.dumps(manifest))
    generate(root, **TINY)  # resumes: nothing to do, no settings mismatch
    with pytest.raises(DatasetError, match="other settings .*camera"):
        generate(root, **{**TINY, "camera": DepthCameraConfig(width=32, height=18,
                                                               render_engine="gl")})
