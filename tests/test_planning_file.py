import math

import pytest
import torch

from ikap_drake._files import tensor_digest
from ikap_drake.planning import (FILE_FORMAT, Planner, PlannerFileError, PlannerNetwork,
                                 load_planner, preset, save_planner)
from ikap_drake.profile import DEFAULT_PROFILE, LEGACY_PROFILE


@pytest.fixture
def network():
    torch.manual_seed(0)
    return PlannerNetwork(preset("cpu"))


@pytest.fixture
def saved(tmp_path, network):
    return save_planner(tmp_path / "planner.pt", network, "ikap", {"seed": 3})


def test_round_trip_gives_identical_outputs(tmp_path, network):
    planner = Planner(network, num_poses=31)
    path = save_planner(tmp_path / "sub" / "planner.pt", planner, "iplanner",
                        {"seed": 7, "data": "default", "epochs": [1, 2]})
    loaded = load_planner(path)
    assert loaded.kind == "iplanner" and loaded.num_poses == 31
    assert loaded.metadata == {"seed": 7, "data": "default", "epochs": [1, 2]}
    assert loaded.config == planner.config
    depth = torch.rand(2, 1, 180, 320) * 11
    goal = torch.tensor([[4.0, 1.0], [2.0, -3.0]])
    for a, b in zip(loaded.plan(depth, goal), planner.plan(depth, goal)):
        assert torch.equal(a, b)
    assert [p.name for p in path.parent.iterdir()] == ["planner.pt"]  # no temp left


def test_saving_overwrites_and_network_and_planner_write_the_same(tmp_path, network):
    path = tmp_path / "planner.pt"
    save_planner(path, Planner(network), "ikap")
    first = torch.load(path, weights_only=True)
    save_planner(path, network, "ikap")
    second = torch.load(path, weights_only=True)
    assert first.keys() == second.keys() and first["config"] == second["config"]
    assert first["format"] == FILE_FORMAT and first["metadata"] == {}
    assert all(torch.equal(first["state_dict"][k], v)
               for k, v in second["state_dict"].items())


def test_truncated_file(tmp_path, saved):
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 2])
    with pytest.raises(PlannerFileError, match="truncated, corrupted"):
        load_planner(saved)


def test_garbage_file(tmp_path):
    path = tmp_path / "planner.pt"
    path.write_bytes(b"this is not a torch file" * 10)
    with pytest.raises(PlannerFileError, match="not a readable torch file"):
        load_planner(path)


def test_pickled_module_is_refused(tmp_path, network):
    path = tmp_path / "module.pt"
    torch.save(network, path)
    with pytest.raises(PlannerFileError, match="pickled code") as error:
        load_planner(path)
    # torch's reason (the blocked global) is kept, its advice to load with
    # weights_only=False (unsafe for an untrusted file) is not.
    assert "PlannerNetwork" in str(error.value) and "weights_only" not in str(error.value)


@pytest.mark.parametrize("payload", [{"state_dict": {}}, [1, 2],
                                     {"format": "ikap_drake.checkpoint"}])
def test_not_a_planner_file(tmp_path, payload):
    path = tmp_path / "other.pt"
    torch.save(payload, path)
    with pytest.raises(PlannerFileError, match="not a planner file"):
        load_planner(path)


def edit(path, **changes):
    """Changes entries of a planner file and records the checksum that fits."""
    payload = torch.load(path, weights_only=True)
    payload.update(changes)
    del payload["sha256"]
    torch.save({**payload, "sha256": tensor_digest(payload)}, path)
    return payload


def test_wrong_version(saved):
    edit(saved, version=4)
    with pytest.raises(PlannerFileError, match="version 4; this code reads versions 1, 2, 3"):
        load_planner(saved)


def test_profile_round_trips(tmp_path, network):
    profile = DEFAULT_PROFILE.replace(model="bicycle", turning_radius=2.0, max_speed=1.2,
                                      radius=0.4, horizon=30, dt=0.05)
    path = save_planner(tmp_path / "p.pt", Planner(network, profile=profile), "ikap")
    loaded = load_planner(path)
    assert loaded.profile == profile and loaded.num_poses == 31


def test_version_1_file_loads_with_the_implied_profile_and_a_warning(saved, network):
    payload = torch.load(saved, weights_only=True)
    for key in ("profile", "sha256"):
        del payload[key]
    payload["version"] = 1
    torch.save(payload, saved)
    with pytest.warns(UserWarning, match="version-1 planner file without a robot profile"):
        loaded = load_planner(saved)
    assert loaded.profile == LEGACY_PROFILE.replace(horizon=25)
    assert loaded.profile.max_speed is None and math.isinf(loaded.profile.reach)
    far = torch.tensor([[40.0, 0.0]])  # no speed limit: the goal is not projected
    assert torch.equal(loaded.plan(torch.full((1, 90, 160), 4.0), far).goal, far)


def test_damaged_weights_are_refused(saved):
    payload = torch.load(saved, weights_only=True)
    name = next(iter(payload["state_dict"]))
    payload["state_dict"][name].view(-1)[:8] += 1.0  # flipped bits in one tensor
    torch.save(payload, saved)
    with pytest.raises(PlannerFileError, match="damaged: its contents do not match"):
        load_planner(saved)


def test_local_goal_never_beyond_reach(network):
    planner = Planner(network)
    reach = planner.profile.reach
    assert reach == pytest.approx(1.5 * 25 * 0.1)
    torch.manual_seed(1)
    goals = torch.randn(64, 2) * 20
    goals[0] = torch.tensor([1.0, 0.5])  # within reach: unchanged
    result = planner.plan(torch.full((64, 90, 160), 4.0), goals)
    distance = result.goal.norm(dim=-1)
    assert (distance <= reach * (1 + 1e-6)).all()
    assert torch.equal(result.goal[0], goals[0])
    far = goals.norm(dim=-1) > reach
    assert torch.allclose(distance[far], torch.full_like(distance[far], reach))
    directions = torch.nn.functional.cosine_similarity(result.goal, goals, dim=-1)
    assert torch.allclose(directions, torch.ones(64), atol=1e-6)


def test_unknown_config_field(saved):
    config = torch.load(saved, weights_only=True)["config"]
    edit(saved, config={**config, "attention_heads": 4})
    with pytest.raises(PlannerFileError, match="invalid config.*attention_heads"):
        load_planner(saved)


def test_missing_entry(saved):
    payload = torch.load(saved, weights_only=True)
    del payload["state_dict"]
    torch.save(payload, saved)
    with pytest.raises(PlannerFileError, match=r"lacks the entries \['state_dict'\]"):
        load_planner(saved)


def test_weights_that_do_not_fit_the_config(saved):
    config = torch.load(saved, weights_only=True)["config"]
    edit(saved, config={**config, "goal_channels": 8})
    with pytest.raises(PlannerFileError, match=r"'head.goal_encoder.weight' has shape "
                                               r"\(16, 2\), the network's config gives "
                                               r"\(8, 2\)"):
        load_planner(saved)


def test_missing_file_and_bad_arguments(tmp_path, network):
    with pytest.raises(FileNotFoundError):
        load_planner(tmp_path / "absent.pt")
    with pytest.raises(ValueError, match="JSON-serialisable"):
        save_planner(tmp_path / "p.pt", network, "ikap", {"tensor": torch.zeros(1)})
    with pytest.raises(ValueError, match="metadata must be a dict"):
        save_planner(tmp_path / "p.pt", network, "ikap", [1])
    with pytest.raises(ValueError, match="kind must be a non-empty string"):
        save_planner(tmp_path / "p.pt", network, "")
    with pytest.raises(ValueError, match="Planner or PlannerNetwork"):
        save_planner(tmp_path / "p.pt", torch.nn.Linear(2, 2), "ikap")
    assert list(tmp_path.iterdir()) == []


def test_failed_save_keeps_the_previous_file(saved, network, monkeypatch):
    def crash(payload, file):
        file.write(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(KeyboardInterrupt):
        save_planner(saved, network, "iplanner")
    monkeypatch.undo()
    assert load_planner(saved).kind == "ikap"
    assert [p.name for p in saved.parent.iterdir()] == [saved.name]


@pytest.mark.parametrize("goal", [None, "ahead", [[1.0, "x"]]])
def test_plan_refuses_goals_that_are_not_arrays(network, goal):
    with pytest.raises(ValueError, match="goal an array \\(B, 2\\) of meters"):
        Planner(network).plan(torch.full((1, 90, 160), 4.0), goal)
