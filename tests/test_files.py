import os
import subprocess
import sys

import pytest
import torch

from ikap_drake._files import load_weights_only, remove_stale_temporaries, write_atomic


def dead_pid() -> int:
    """The pid of a process that has exited."""
    return int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True).stdout)


class _RunsCode:
    def __reduce__(self):
        return (os.getpid, ())


def test_write_atomic_replaces_whole_files_and_leaves_no_temporaries(tmp_path):
    path = write_atomic(tmp_path / "new" / "out.bin", b"first")
    write_atomic(path, b"second")
    assert path.read_bytes() == b"second" and sorted(p.name for p in path.parent.iterdir()) \
        == ["out.bin"]


def test_write_atomic_names_its_temporary_file_by_the_writing_process(tmp_path, monkeypatch):
    during = []
    fsync = os.fsync

    def spy(descriptor):
        during.extend(p.name for p in tmp_path.iterdir() if p.name != "out.bin")
        fsync(descriptor)

    monkeypatch.setattr(os, "fsync", spy)
    write_atomic(tmp_path / "out.bin", b"data")
    assert len(during) == 1 and during[0].startswith(f".out.bin.{os.getpid()}.") \
        and during[0].endswith(".tmp")


def test_remove_stale_temporaries_removes_only_those_of_gone_processes(tmp_path):
    gone = dead_pid()
    stale = [tmp_path / f".out.bin.{gone}.abcd1234.tmp", tmp_path / f".x.{gone}.k_9.tmp"]
    kept = [tmp_path / f".out.bin.{os.getpid()}.abcd1234.tmp",  # a write in progress
            tmp_path / f".out.bin.{os.getppid()}.abcd1234.tmp",
            tmp_path / "out.bin", tmp_path / f"out.{gone}.abc.tmp", tmp_path / ".out.bin.tmp",
            tmp_path / f".out.bin.x{gone}.abc.tmp"]
    for path in stale + kept:
        path.write_bytes(b"partial")
    (tmp_path / f".dir.{gone}.abc.tmp").mkdir()
    kept.append(tmp_path / f".dir.{gone}.abc.tmp")
    assert sorted(remove_stale_temporaries(tmp_path)) == sorted(stale)
    assert sorted(tmp_path.iterdir()) == sorted(kept)
    assert remove_stale_temporaries(tmp_path / "missing") == []


def test_load_weights_only_round_trip(tmp_path):
    torch.save({"w": torch.arange(3)}, tmp_path / "ok.pt")
    assert torch.equal(load_weights_only(tmp_path / "ok.pt")["w"], torch.arange(3))
    with pytest.raises(FileNotFoundError):
        load_weights_only(tmp_path / "missing.pt")


@pytest.mark.parametrize("make, reason", [
    (lambda path: path.write_bytes(b"garbage" * 20), "Unsupported operand"),
    (lambda path: torch.save({"x": _RunsCode()}, path), "posix.getpid"),
    (lambda path: torch.save(torch.nn.Linear(2, 2), path), "Linear"),
])
def test_unreadable_files_give_torch_reason_without_its_unsafe_advice(tmp_path, make, reason):
    path = tmp_path / "bad.pt"
    make(path)
    with pytest.raises(ValueError) as error:
        load_weights_only(path)
    message = str(error.value)
    assert reason in message and "weights_only" not in message and "\n" not in message


def test_truncated_file_names_the_archive_error(tmp_path):
    path = tmp_path / "cut.pt"
    torch.save({"w": torch.zeros(1000)}, path)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match="zip archive"):
        load_weights_only(path)


def test_tensor_digest_sees_every_byte_dtype_and_value_but_not_key_order():
    from ikap_drake._files import tensor_digest

    state = {"w": torch.arange(6, dtype=torch.float32).view(2, 3), "step": 3,
             "nested": [torch.ones(2, dtype=torch.bfloat16), {"lr": 0.1, "name": None}]}
    digest = tensor_digest(state)
    assert digest == tensor_digest(dict(reversed(list(state.items()))))
    assert len(digest) == 64
    changed = [{**state, "w": state["w"].double()}, {**state, "step": 4},
               {**state, "w": state["w"].view(3, 2)}, {**state, "nested": state["nested"][:1]}]
    flipped = state["w"].clone()
    flipped.view(torch.int32)[1, 1] ^= 1  # one bit of one weight
    changed.append({**state, "w": flipped})
    assert all(tensor_digest(other) != digest for other in changed)
