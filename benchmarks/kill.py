"""kill -9 of the long-running commands: orphans, damaged files, lost work and
the end result against an uninterrupted run.

For each command, ``--kills`` (default 20) SIGKILLs of the parent process at
seeded random moments, each followed by a resume (the same command again):

- ``generate``: ``python -m ikap_drake.data generate --workers 2`` on a small
  dataset (2 envs x 160 frames, 2 worlds each, 32 shards of 10 frames). The
  kill moment is uniform between the start and the wall time of an
  uninterrupted run, so kills land in the interpreter's start-up, in the
  workers' start-up and while shards are written. The kills go to one
  dataset directory (kill, resume, kill, ...); a resume that finishes before
  its kill completes the directory, which is compared and replaced by a fresh
  one. After the last kill the directory is finished. Every finished
  directory (manifest, shards, worlds) must be byte-identical to the
  uninterrupted run; "unrecorded or corrupted files" counts files under
  shards/ and worlds/ that the final manifest does not list or whose SHA-256
  differs from it, and leftover temporary files.
- ``evaluation``: ``python -m ikap_drake.evaluation navigation --quick --envs
  forest --navigation-pairs forest=3 --max-time 3 --workers 2`` (the two
  shipped planners, 6 closed-loop episodes of at most 3 simulated seconds in
  4 jobs), killed and resumed the same way, but a quarter of the kills land
  in the start-up (before the workers of an uninterrupted run are spawned),
  the others at a random moment within a quarter of the uninterrupted run's
  wall time after the next episode is cached (a uniform moment of the whole
  run would rarely come after the first one). After each kill, episodes.jsonl
  is read back: damaged lines, intact records (which may never decrease: a
  recorded episode is never lost). The finished results.json and the cached
  records must equal the uninterrupted run's, wall-time fields
  (``wall_time``, ``timings``, ``timing``, ``episode_wall_time_s``) and the
  command line excluded, and no temporary file may be left.
- ``training``: ``python -m ikap_drake.training --threads 1`` on a tiny
  dataset (2 envs x 200 frames) with a small config (batch 8, 4 epochs of 50
  steps, ``checkpoint_seconds`` 3), killed at a random step (uniform over the
  next ``--training-span`` steps from the step resumed from, then a random
  fraction of the median step) and resumed with ``--resume`` (or afresh when no
  checkpoint exists yet). Steps lost per kill = the last step the progress
  bar showed minus the step of the checkpoint the resume starts from. The
  interval in force is the step schedule (steps 1, 2, 4, 8, ..., each
  epoch's end) or ``checkpoint_seconds``: lost seconds (from the checkpoint's
  writing, or from the killed run's start at that step, to the kill) may
  reach checkpoint_seconds plus the longest step within an epoch of the
  uninterrupted run (checkpoint write included). The
  finished run's weights and optimiser state are compared with an
  uninterrupted run's, bit for bit.

Orphans: every descendant of the killed parent (spawned workers and
multiprocessing's resource tracker), seen by polling /proc every 50 ms while
it ran, still alive ``--orphan-wait`` seconds (default 5) after the kill.
Files changed: the output directory's files (size, mtime) from that moment
to 1 s later (or until the last descendant is gone). Linux only (/proc).
Prints a progress line per kill, a table and a final JSON line.

    python benchmarks/kill.py                    # 20 kills each, ~30 min on 2 cores
    python benchmarks/kill.py --kills 5 --commands generate training --seed 1
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ikap_drake.cli_types import float_in, int_in, non_negative_int

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
COMMANDS = ("generate", "evaluation", "training")
POLL_S = 0.05
# Wall-time fields of the evaluation's records and results: never equal twice.
VOLATILE = {"wall_time", "timings", "timing", "episode_wall_time_s", "command_line"}
TRAIN_CONFIG = {"batch_size": 8, "epochs": 4, "val_items": 8, "warmup_steps": 2,
                "checkpoint_seconds": 3}


# --------------------------------------------------------------------------- processes

def _process_table() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, state) of every process."""
    table = {}
    for entry in os.scandir("/proc"):
        if entry.name.isdigit():
            try:
                with open(f"/proc/{entry.name}/stat") as file:
                    fields = file.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            table[int(entry.name)] = (int(fields[1]), fields[0])
    return table


def _descendants(root: int) -> set[int]:
    table = _process_table()
    children: dict[int, list[int]] = {}
    for pid, (ppid, state) in table.items():
        if state != "Z":
            children.setdefault(ppid, []).append(pid)
    found, stack = set(), [root]
    while stack:
        for child in children.get(stack.pop(), ()):
            if child not in found:
                found.add(child)
                stack.append(child)
    return found


def _alive(pids) -> set[int]:
    alive = set()
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as file:
                state = file.read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.add(pid)
    return alive


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    found = {}
    for path in folder.rglob("*"):
        try:
            if path.is_file():
                stat = path.stat()
                found[str(path.relative_to(folder))] = (stat.st_size, stat.st_mtime_ns)
        except OSError:
            pass
    return found


class _Run:
    """One run of a command whose descendants are polled while it runs."""

    def __init__(self, command: list[str], log: Path, env: dict, parse_step: bool = False):
        self.log = log
        self.steps: list[tuple[float, int]] = []  # (monotonic time, step shown)
        self.started = time.monotonic()
        self._file = log.open("ab")
        self.process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=self._file,
                                        stderr=subprocess.PIPE if parse_step else self._file)
        self.seen: set[int] = set()
        self.first_child_at: float | None = None  # seconds after the start
        self.killed_at: float | None = None  # monotonic
        self.killed_wall: float | None = None  # time.time(), against file times
        self._reader = None
        if parse_step:
            self._reader = threading.Thread(target=self._read_steps, daemon=True)
            self._reader.start()

    def _read_steps(self) -> None:
        """Records (time, step) whenever the progress bar shows a new step.
        tqdm writes each refresh as one ``\\r...`` piece, so the piece still
        open at the end of a read is parsed too (a number followed by ``/`` is
        complete)."""
        pattern = re.compile(rb"train \w+:[^\r\n]*?\|\s*(\d+)/(\d+)")
        buffer = b""
        for chunk in iter(lambda: self.process.stderr.read1(4096), b""):
            now = time.monotonic()
            self._file.write(chunk)
            pieces = re.split(rb"[\r\n]", buffer + chunk)
            buffer = pieces[-1]
            for piece in pieces:
                match = pattern.search(piece)
                if match and (not self.steps or int(match[1]) != self.steps[-1][1]):
                    self.steps.append((now, int(match[1])))

    @property
    def step(self) -> int | None:
        return self.steps[-1][1] if self.steps else None

    def poll(self) -> bool:
        """Collects descendants; True while the parent runs."""
        if self.process.poll() is not None:
            return False
        self.seen |= _descendants(self.process.pid)
        if self.seen and self.first_child_at is None:
            self.first_child_at = time.monotonic() - self.started
        return self.process.poll() is None

    def wait_until(self, condition, timeout: float = 1800.0) -> bool:
        """Polls until ``condition()`` (True) or the parent's exit (False)."""
        deadline = time.monotonic() + timeout
        while self.poll():
            if condition():
                return True
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.log.name}: no progress within {timeout:.0f} s")
            time.sleep(POLL_S)
        return False

    def kill(self) -> None:
        self.seen |= _descendants(self.process.pid)
        self.process.send_signal(signal.SIGKILL)
        self.killed_at, self.killed_wall = time.monotonic(), time.time()
        self.process.wait()
        self.close()

    def finish(self) -> int:
        code = self.process.wait()
        self.close()
        return code

    def close(self) -> None:
        if self._reader is not None:
            self._reader.join(timeout=10)
        self._file.close()

    def tail(self) -> str:
        return self.log.read_bytes()[-1500:].decode(errors="replace")


def _after_kill(run: _Run, out: Path, orphan_wait: float) -> dict:
    """Orphans ``orphan_wait`` s after the kill, when the last one is gone,
    and files changed from then on."""
    while _alive(run.seen) and time.monotonic() - run.killed_at < orphan_wait:
        time.sleep(POLL_S)
    orphans = _alive(run.seen)
    before = _files(out) if out.exists() else {}
    checked = time.monotonic()
    while _alive(run.seen) and time.monotonic() - run.killed_at < 120:
        time.sleep(POLL_S)
    gone = time.monotonic() - run.killed_at
    leftover = _alive(run.seen)
    for pid in leftover:  # never let one run into the next measurement
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    time.sleep(max(0.0, 1.0 - (time.monotonic() - checked)))
    after = _files(out) if out.exists() else {}
    changed = sorted(name for name in set(before) | set(after)
                     if before.get(name) != after.get(name))
    return {"descendants": len(run.seen), "orphans": len(orphans),
            "gone_after_s": round(gone, 2), "alive_after_120_s": len(leftover),
            "files_changed": changed}


def _environment(**extra) -> dict:
    path = os.environ.get("PYTHONPATH")
    return {**os.environ, "PYTHONPATH": str(ROOT) + (os.pathsep + path if path else ""),
            "PYTHONUNBUFFERED": "1", **extra}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _log(message: str) -> None:
    print(message, flush=True)


# --------------------------------------------------------------------------- generate

def _generate_command(out: Path) -> list[str]:
    return [PYTHON, "-m", "ikap_drake.data", "generate", "--envs", "forest,garage",
            "--frames", "160", "--worlds-per-env", "2", "--shard-size", "10", "--seed", "3",
            "--workers", "2", "--out", str(out), "--quiet"]


def _dataset_defects(out: Path) -> list[str]:
    """Files under shards/ and worlds/ the manifest does not record (or with
    another SHA-256), recorded files missing, and leftover temporary files."""
    manifest = json.loads((out / "manifest.json").read_text())
    recorded = {shard["file"]: shard["sha256"] for shard in manifest["shards"]}
    for world in manifest["worlds"]:
        recorded[world["world_file"]] = world["world_sha256"]
        recorded[world["esdf_file"]] = world["esdf_sha256"]
    defects = []
    for path in sorted(out.rglob("*")):
        if not path.is_file():
            continue
        name = str(path.relative_to(out))
        if name.endswith(".tmp"):
            defects.append(f"{name}: temporary file left")
        elif name != "manifest.json" and name not in recorded:
            defects.append(f"{name}: not in the manifest")
        elif name in recorded and recorded[name] != _sha(path):
            defects.append(f"{name}: SHA-256 differs from the manifest")
    defects += [f"{name}: recorded, missing" for name in recorded if not (out / name).is_file()]
    return defects


def _tree(out: Path) -> dict[str, str]:
    return {str(p.relative_to(out)): _sha(p) for p in sorted(out.rglob("*")) if p.is_file()}


def _bench_generate(work: Path, kills: int, rng: random.Random, orphan_wait: float) -> dict:
    env = _environment()
    reference = work / "reference"
    start = time.monotonic()
    code = _Run(_generate_command(reference), work / "reference.log", env).finish()
    reference_s = time.monotonic() - start
    if code:
        raise RuntimeError(f"generate failed:\n{(work / 'reference.log').read_text()[-1500:]}")
    expected = _tree(reference)
    _log(f"generate: uninterrupted run {reference_s:.1f} s, {len(expected)} files")
    rows, finished, directory = [], [], 0

    def check_finished(out: Path, resumes: int) -> None:
        tree = _tree(out)
        differ = sorted(k for k in set(tree) | set(expected) if tree.get(k) != expected.get(k))
        finished.append({"dir": out.name, "resumes": resumes, "defects": _dataset_defects(out),
                         "identical": not differ, "differ": differ[:10]})
        _log(f"  {out.name} finished after {resumes} kill(s): identical "
             f"{'yes' if not differ else 'NO ' + str(differ[:3])}, "
             f"{len(finished[-1]['defects'])} unrecorded/corrupted file(s)")

    out, resumes = work / f"run{directory}", 0
    while len(rows) < kills:
        delay = rng.uniform(0.2, reference_s)
        run = _Run(_generate_command(out), work / f"{out.name}.log", env)
        if not run.wait_until(lambda: time.monotonic() - run.started >= delay):
            if run.finish():
                raise RuntimeError(f"generate failed:\n{run.tail()}")
            check_finished(out, resumes)
            directory += 1
            out, resumes = work / f"run{directory}", 0
            continue
        run.kill()
        row = {"at_s": round(run.killed_at - run.started, 2), "dir": out.name,
               **_after_kill(run, out, orphan_wait)}
        try:
            manifest = json.loads((out / "manifest.json").read_text())
            row["shards_recorded"] = sum(s["sha256"] is not None for s in manifest["shards"])
            row["manifest_readable"] = True
        except FileNotFoundError:
            row["shards_recorded"], row["manifest_readable"] = 0, None  # not written yet
        except (OSError, ValueError):
            row["shards_recorded"], row["manifest_readable"] = 0, False
        rows.append(row)
        resumes += 1
        _log(f"  generate kill {len(rows)}/{kills} at {row['at_s']:.1f} s ({out.name}): "
             f"{row['descendants']} descendant(s), {row['orphans']} alive after "
             f"{orphan_wait:g} s, last gone after {row['gone_after_s']:.2f} s, "
             f"{len(row['files_changed'])} file(s) changed after, "
             f"{row['shards_recorded']}/32 shards recorded")
    run = _Run(_generate_command(out), work / f"{out.name}.log", env)
    if run.finish():
        raise RuntimeError(f"generate failed:\n{run.tail()}")
    check_finished(out, resumes)
    return {"command": " ".join(_generate_command(Path("OUT"))[1:]),
            "uninterrupted_s": round(reference_s, 1), "kills": rows, "finished": finished,
            "orphans": sum(r["orphans"] for r in rows),
            "max_gone_after_s": max(r["gone_after_s"] for r in rows),
            "files_changed_after_kill": sum(len(r["files_changed"]) for r in rows),
            "manifest_unreadable": sum(r["manifest_readable"] is False for r in rows),
            "unrecorded_or_corrupted": sum(len(f["defects"]) for f in finished),
            "identical": all(f["identical"] for f in finished)}


# --------------------------------------------------------------------------- evaluation

def _evaluation_command(out: Path) -> list[str]:
    return [PYTHON, "-m", "ikap_drake.evaluation", "navigation", "--quick", "--envs", "forest",
            "--navigation-pairs", "forest=3", "--max-time", "3", "--workers", "2", "--out",
            str(out), "--quiet"]


def _strip(value):
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def _read_cache(path: Path) -> tuple[dict, int]:
    """(key -> record of the intact lines, damaged lines) of episodes.jsonl."""
    records, damaged = {}, 0
    if not path.exists():
        return records, damaged
    for line in path.read_bytes().splitlines():
        try:
            entry = json.loads(line.decode("utf-8"))
            if not isinstance(entry["record"], dict):
                raise TypeError
            records[entry["key"]] = entry["record"]
        except (UnicodeDecodeError, ValueError, KeyError, TypeError):
            damaged += 1
    return records, damaged


def _last_json(log: Path) -> dict | None:
    for line in reversed(log.read_text(errors="replace").splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                return None
    return None


def _bench_evaluation(work: Path, kills: int, rng: random.Random, orphan_wait: float) -> dict:
    env = _environment()
    reference = work / "reference"
    run = _Run(_evaluation_command(reference), work / "reference.log", env)
    run.wait_until(lambda: False)
    code = run.finish()
    reference_s, spawn_s = time.monotonic() - run.started, run.first_child_at
    if code:
        raise RuntimeError(f"evaluation failed:\n{run.tail()}")
    expected_records = _strip(_read_cache(reference / "episodes.jsonl")[0])
    expected_result = _strip(json.loads((reference / "navigation" / "results.json").read_text()))
    _log(f"evaluation: uninterrupted run {reference_s:.1f} s (workers spawned after "
         f"{spawn_s:.1f} s), {len(expected_records)} episodes")
    rows, finished, directory = [], [], 0

    def check_finished(out: Path, resumes: int, log: Path, cached_before: int) -> None:
        records, damaged = _read_cache(out / "episodes.jsonl")
        result = _strip(json.loads((out / "navigation" / "results.json").read_text()))
        summary = _last_json(log) or {}
        same = _strip(records) == expected_records and result == expected_result
        temps = sorted(str(p.relative_to(out)) for p in out.rglob("*.tmp"))
        finished.append({"dir": out.name, "resumes": resumes, "identical": same,
                         "temporary_files": temps,
                         "records_identical": _strip(records) == expected_records,
                         "results_identical": result == expected_result,
                         "damaged_lines": damaged, "cached_read_back": summary.get(
                             "episodes_cached"), "cached_before": cached_before})
        _log(f"  {out.name} finished after {resumes} kill(s): identical "
             f"{'yes' if same else 'NO'}, {damaged} damaged line(s), the last resume read "
             f"{summary.get('episodes_cached')} of {cached_before} cached episodes, "
             f"{len(temps)} temporary file(s) left")

    out, resumes, log = work / f"run{directory}", 0, None
    while len(rows) < kills:
        # A quarter of the kills in the start-up (until the workers are
        # spawned in an uninterrupted run), the others a random moment within
        # a quarter of the run's wall time after the next episode is cached,
        # so that every resume makes progress.
        in_start_up = rng.random() < 0.25
        delay = rng.uniform(0.2, spawn_s) if in_start_up else rng.uniform(0, reference_s / 4)
        before, _ = _read_cache(out / "episodes.jsonl")
        log = work / f"{out.name}.{resumes}.log"
        run = _Run(_evaluation_command(out), log, env)
        if in_start_up:
            running = run.wait_until(lambda: time.monotonic() - run.started >= delay)
        else:
            running = run.wait_until(
                lambda: len(_read_cache(out / "episodes.jsonl")[0]) > len(before))
            cached = time.monotonic()
            running = running and run.wait_until(lambda: time.monotonic() - cached >= delay)
        if not running:
            if run.finish():
                raise RuntimeError(f"evaluation failed:\n{run.tail()}")
            check_finished(out, resumes, log, len(before))
            directory += 1
            out, resumes = work / f"run{directory}", 0
            continue
        run.kill()
        row = {"at_s": round(run.killed_at - run.started, 2), "dir": out.name,
               **_after_kill(run, out, orphan_wait)}
        records, damaged = _read_cache(out / "episodes.jsonl")
        row.update(records=len(records), damaged_lines=damaged,
                   records_lost=len(set(before) - set(records)),
                   records_added=len(set(records) - set(before)))
        rows.append(row)
        resumes += 1
        _log(f"  evaluation kill {len(rows)}/{kills} at {row['at_s']:.1f} s ({out.name}): "
             f"{row['descendants']} descendant(s), {row['orphans']} alive after "
             f"{orphan_wait:g} s, last gone after {row['gone_after_s']:.2f} s, "
             f"{len(row['files_changed'])} file(s) changed after, {row['records']}/6 "
             f"episodes cached (+{row['records_added']}), {damaged} damaged line(s)")
    before, _ = _read_cache(out / "episodes.jsonl")
    log = work / f"{out.name}.{resumes}.log"
    run = _Run(_evaluation_command(out), log, env)
    if run.finish():
        raise RuntimeError(f"evaluation failed:\n{run.tail()}")
    check_finished(out, resumes, log, len(before))
    return {"command": " ".join(_evaluation_command(Path("OUT"))[1:]),
            "uninterrupted_s": round(reference_s, 1), "kills": rows, "finished": finished,
            "orphans": sum(r["orphans"] for r in rows),
            "max_gone_after_s": max(r["gone_after_s"] for r in rows),
            "files_changed_after_kill": sum(len(r["files_changed"]) for r in rows),
            "damaged_lines": sum(r["damaged_lines"] for r in rows),
            "records_lost": sum(r["records_lost"] for r in rows),
            "temporary_files": sum(len(f["temporary_files"]) for f in finished),
            "resume_read_every_record": all(f["cached_read_back"] == f["cached_before"]
                                            for f in finished),
            "identical": all(f["identical"] for f in finished)}


# --------------------------------------------------------------------------- training

def _training_command(data: Path, out: Path, resume: bool) -> list[str]:
    return [PYTHON, "-m", "ikap_drake.training", "--data", str(data), "--out", str(out),
            "--threads", "1", "--config", json.dumps(TRAIN_CONFIG)] + \
        (["--resume"] if resume else [])


def _next_step_checkpoint(step: int, per_epoch: int, total: int) -> int:
    """The step of the next checkpoint after ``step`` by the step rules
    (powers of two, each epoch's end, the last step)."""
    power = 1
    while power <= step:
        power *= 2
    return min(power, (step // per_epoch + 1) * per_epoch, total)


def _weights(checkpoint: dict) -> dict:
    state = {f"model.{k}": v for k, v in checkpoint["state_dict"].items()}
    for index, value in checkpoint["optimizer"]["state"].items():
        state.update({f"optimizer.{index}.{k}": v for k, v in value.items()})
    return state


def _compare_weights(a: dict, b: dict) -> tuple[bool, float]:
    import torch

    if a.keys() != b.keys():
        return False, float("inf")
    worst, same = 0.0, True
    for key, value in a.items():
        other = b[key]
        if value.shape != other.shape or value.dtype != other.dtype:
            return False, float("inf")
        if not torch.equal(value, other):
            same = False
            worst = max(worst, (value.double() - other.double()).abs().max().item())
    return same, worst


def _bench_training(work: Path, kills: int, rng: random.Random, orphan_wait: float,
                    span: int) -> dict:
    import torch

    from ikap_drake.training import load_checkpoint

    torch.set_num_threads(1)
    env = _environment(TQDM_MININTERVAL="0", TQDM_MINITERS="1")  # a line per step
    data = work / "data"
    subprocess.run([PYTHON, "-m", "ikap_drake.data", "generate", "--envs", "forest,indoor",
                    "--frames", "200", "--worlds-per-env", "2", "--seed", "0", "--out",
                    str(data), "--quiet"], cwd=ROOT, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    reference = work / "reference"
    run = _Run(_training_command(data, reference, False), work / "reference.log", env,
               parse_step=True)
    if run.finish():
        raise RuntimeError(f"training failed:\n{run.tail()}")
    reference_s = time.monotonic() - run.started
    summary = json.loads((reference / "summary.json").read_text())
    total = summary["steps"]
    per_epoch = summary["train_items"] // TRAIN_CONFIG["batch_size"]
    shown = [(t, s) for t, s in run.steps]
    # Steps within an epoch (an epoch's end validates and writes logs and a
    # checkpoint anyway), timed checkpoint writes included.
    gaps = [t1 - t0 for (t0, s0), (t1, s1) in zip(shown, shown[1:])
            if s1 == s0 + 1 and s0 % per_epoch]
    longest_step, median_step = max(gaps), sorted(gaps)[len(gaps) // 2]
    expected = _weights(load_checkpoint(reference / "checkpoint.pt"))
    _log(f"training: uninterrupted run {reference_s:.1f} s, {total} steps ({per_epoch} per "
         f"epoch), median step {median_step:.2f} s, longest {longest_step:.2f} s")
    allowed_s = TRAIN_CONFIG["checkpoint_seconds"] + longest_step
    rows, finished, directory = [], [], 0

    def check_finished(out: Path, resumes: int) -> None:
        same, worst = _compare_weights(_weights(load_checkpoint(out / "checkpoint.pt")),
                                       expected)
        temps = sorted(str(p.relative_to(out)) for p in out.rglob("*.tmp"))
        finished.append({"dir": out.name, "resumes": resumes, "bit_identical": same,
                         "max_abs_difference": worst, "temporary_files": temps})
        _log(f"  {out.name} finished after {resumes} kill(s): weights and optimiser state "
             f"bit-identical {'yes' if same else f'NO (max |diff| {worst:.3g})'}, "
             f"{len(temps)} temporary file(s) left")

    out, resumes, resumed_from = work / f"run{directory}", 0, 0
    while len(rows) < kills:
        target = resumed_from + rng.randint(1, span)
        fraction = rng.random()
        checkpoint = out / "checkpoint.pt"
        run = _Run(_training_command(data, out, checkpoint.exists()),
                   work / f"{out.name}.log", env, parse_step=True)
        if run.wait_until(lambda: (run.step or 0) >= target):
            # A random moment within the step that follows (median length).
            pause, reached = fraction * median_step, time.monotonic()
            run.wait_until(lambda: time.monotonic() - reached >= pause)
        if run.process.poll() is not None:
            if run.finish():
                raise RuntimeError(f"training failed:\n{run.tail()}")
            check_finished(out, resumes)
            directory += 1
            out, resumes, resumed_from = work / f"run{directory}", 0, 0
            continue
        run.kill()
        killed_step = run.step or resumed_from
        row = {"at_s": round(run.killed_at - run.started, 2), "dir": out.name,
               "step_at_kill": killed_step, **_after_kill(run, out, orphan_wait)}
        try:
            state = load_checkpoint(checkpoint)
            row["resumed_from"], row["checkpoint_readable"] = state["step"], True
            # Work of this run since the checkpoint: from its writing, or from
            # this run's first display of the step it started from.
            written = checkpoint.stat().st_mtime - (run.killed_wall - run.killed_at)
            shown = next((t for t, step in run.steps if step == state["step"]), run.started)
            row["lost_seconds"] = round(run.killed_at - max(written, shown), 2)
        except FileNotFoundError:
            row["resumed_from"], row["checkpoint_readable"] = 0, None
            row["lost_seconds"] = round(run.killed_at - run.started, 2)
        except ValueError:
            row["resumed_from"], row["checkpoint_readable"] = 0, False
            row["lost_seconds"] = None
        row["steps_lost"] = killed_step - row["resumed_from"]
        row["step_interval"] = _next_step_checkpoint(row["resumed_from"], per_epoch,
                                                     total) - row["resumed_from"]
        row["within_interval"] = row["steps_lost"] <= row["step_interval"] or (
            row["lost_seconds"] is not None and row["lost_seconds"] <= allowed_s)
        row["temporary_files"] = len(list(out.rglob("*.tmp")))
        rows.append(row)
        resumes, resumed_from = resumes + 1, row["resumed_from"]
        _log(f"  training kill {len(rows)}/{kills} at step {killed_step} ({out.name}, "
             f"{row['at_s']:.1f} s): resumes from step {row['resumed_from']}, "
             f"{row['steps_lost']} step(s) lost ({row['lost_seconds']} s) against "
             f"{row['step_interval']} step(s) or {allowed_s:.1f} s, "
             f"{row['descendants']} descendant(s), {row['orphans']} orphan(s)")
    run = _Run(_training_command(data, out, (out / "checkpoint.pt").exists()),
               work / f"{out.name}.log", env, parse_step=True)
    if run.finish():
        raise RuntimeError(f"training failed:\n{run.tail()}")
    check_finished(out, resumes)
    return {"command": " ".join(_training_command(Path("DATA"), Path("OUT"), False)[1:]) +
            " [--resume]", "uninterrupted_s": round(reference_s, 1), "total_steps": total,
            "steps_per_epoch": per_epoch, "longest_step_s": round(longest_step, 2),
            "checkpoint_seconds": TRAIN_CONFIG["checkpoint_seconds"], "kills": rows,
            "finished": finished, "orphans": sum(r["orphans"] for r in rows),
            "files_changed_after_kill": sum(len(r["files_changed"]) for r in rows),
            "checkpoint_unreadable": sum(r["checkpoint_readable"] is False for r in rows),
            "max_steps_lost": max(r["steps_lost"] for r in rows),
            "max_lost_seconds": max(r["lost_seconds"] or 0 for r in rows),
            "all_within_interval": all(r["within_interval"] for r in rows),
            "max_temporary_files": max(r["temporary_files"] for r in rows),
            "identical": all(f["bit_identical"] for f in finished)}


# --------------------------------------------------------------------------- main

def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kills", type=int_in(1, 1000), default=20,
                        help="kill -9 cycles per command (default 20)")
    parser.add_argument("--commands", nargs="+", choices=COMMANDS, default=list(COMMANDS),
                        help="commands to kill (default all three)")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="seeds the kill moments (default 0)")
    parser.add_argument("--orphan-wait", type=float_in(0.1, 60), default=5.0,
                        help="seconds after the kill at which a live descendant counts as "
                             "an orphan (default 5)")
    parser.add_argument("--training-span", type=int_in(1, 1000), default=24,
                        help="training: kill within this many steps of the step resumed "
                             "from (default 24)")
    parser.add_argument("--keep", action="store_true",
                        help="keep the work directory (its path is printed)")
    args = parser.parse_args()
    if not Path("/proc/self/stat").exists():
        parser.error("needs Linux /proc")
    work = Path(tempfile.mkdtemp(prefix="ikap_kill_"))
    results, seconds = {}, {}
    try:
        for offset, name in enumerate(COMMANDS):
            if name not in args.commands:
                continue
            rng = random.Random(args.seed * 1000 + offset)
            folder = work / name
            folder.mkdir()
            start = time.monotonic()
            if name == "generate":
                results[name] = _bench_generate(folder, args.kills, rng, args.orphan_wait)
            elif name == "evaluation":
                results[name] = _bench_evaluation(folder, args.kills, rng, args.orphan_wait)
            else:
                results[name] = _bench_training(folder, args.kills, rng, args.orphan_wait,
                                                args.training_span)
            seconds[name] = results[name]["seconds"] = round(time.monotonic() - start, 1)
    finally:
        if args.keep:
            print(f"work directory kept: {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)

    print(f"\nkill -9, {args.kills} per command, seed {args.seed}; orphans: descendants alive "
          f"{args.orphan_wait:g} s after the kill")
    print("| command | kills | finished runs | orphans | last descendant gone (max s) "
          "| files changed after the kill | unrecorded or corrupted files | steps lost (max) "
          "| identical at the end | seconds |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- | ---: |")
    for name, r in results.items():
        gone = max(k["gone_after_s"] for k in r["kills"])
        if name == "generate":
            bad = str(r["unrecorded_or_corrupted"] + r["manifest_unreadable"])
            lost = "-"
        elif name == "evaluation":
            bad = (f"{r['damaged_lines']} damaged lines, {r['records_lost']} records lost, "
                   f"{r['temporary_files']} temporary files")
            lost = "-"
        else:
            bad = (f"{r['checkpoint_unreadable']} unreadable checkpoints, "
                   f"{r['max_temporary_files']} temporary files (max)")
            lost = (f"{r['max_steps_lost']} ({r['max_lost_seconds']:.1f} s); all within the "
                    f"interval: {'yes' if r['all_within_interval'] else 'NO'}")
        print(f"| {name} | {len(r['kills'])} | {len(r['finished'])} | {r['orphans']} | "
              f"{gone:.2f} | {r['files_changed_after_kill']} | {bad} | {lost} | "
              f"{'yes' if r['identical'] else 'NO'} | {r['seconds']:.0f} |")
    print(json.dumps({"benchmark": "kill", "kills": args.kills, "seed": args.seed,
                      "orphan_wait_s": args.orphan_wait, "results": results}))


if __name__ == "__main__":
    main()
