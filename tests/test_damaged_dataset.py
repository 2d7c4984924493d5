"""Damaged datasets through every reader: NavigationDataset, `data info` and
a resumed `generate`. A damaged manifest is refused with a one-line error
naming the file and the field (nothing written); a damaged, missing or
foreign file is named by the loader, reported by `data info` and made again
by a resume, which ends byte-identical to a clean run and leaves every
healthy file untouched."""

import json
import shutil
from pathlib import Path

import pytest

from _damage import bit_flipped, expect_cli_error, expect_error, expect_result, truncated
from ikap_drake.data import DatasetError, NavigationDataset, generate, main
from ikap_drake.data._cli import summarize
from ikap_drake.systems import DepthCameraConfig
from ikap_drake.training import TrainConfig, train

KIND = "dataset"
# The smallest dataset the CLI makes, with two shards: 1 world, 2 frames, 16x9 depth.
SMALL = dict(envs=("garage",), frames_per_env=2, worlds_per_env=1,
             camera=DepthCameraConfig(width=16, height=9), world_size=8.0, shard_size=1,
             progress=False)
SHARD0, SHARD1 = "shards/garage_000_000.npz", "shards/garage_000_001.npz"
WORLD, ESDF = "worlds/garage_000.json", "worlds/garage_000_esdf.npz"


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("clean") / "data"
    generate(root, **SMALL)
    return root


@pytest.fixture(scope="module")
def other(tmp_path_factory) -> Path:
    """A dataset of another seed: the source of foreign files."""
    root = tmp_path_factory.mktemp("other") / "data"
    generate(root, **{**SMALL, "seed": 1})
    return root


def edit_manifest(change):
    """A damage that rewrites the manifest's JSON with ``change(manifest)``."""
    def damage(root: Path, other: Path) -> None:
        manifest = json.loads((root / "manifest.json").read_text())
        change(manifest)
        (root / "manifest.json").write_text(json.dumps(manifest))
    return damage


def edit_bytes(change):
    """A damage that replaces the manifest's bytes by ``change(bytes)``."""
    def damage(root: Path, other: Path) -> None:
        (root / "manifest.json").write_bytes(change((root / "manifest.json").read_bytes()))
    return damage


def dropped(path: str):
    """Deletes the field at ``path`` ("shards.0.file")."""
    *parents, last = path.split(".")

    def change(manifest):
        for key in parents:
            manifest = manifest[int(key) if key.isdigit() else key]
        del manifest[int(last) if last.isdigit() else last]
    return edit_manifest(change)


def set_field(path: str, value):
    *parents, last = path.split(".")

    def change(manifest):
        for key in parents:
            manifest = manifest[int(key) if key.isdigit() else key]
        manifest[int(last) if last.isdigit() else last] = value
    return edit_manifest(change)


def flip_in(text: bytes, bit: int = 0):
    """Flips a bit of the first byte of ``text`` in the manifest."""
    return edit_bytes(lambda data: bit_flipped(data, data.index(text), bit))


# name: (damage, strings the one-line error holds)
MANIFEST_VARIANTS = {
    "truncated": (edit_bytes(truncated), ("manifest.json", "not valid JSON")),
    "bit-flipped brace": (edit_bytes(lambda d: bit_flipped(d, 0)), ("manifest.json", "JSON")),
    "bit-flipped format": (flip_in(b"ikap_drake.dataset"), ("manifest.json", "format")),
    "bit-flipped file name": (flip_in(b"garage_000_001.npz"), ("manifest.json", "shards[1].file")),
    "not JSON": (edit_bytes(lambda d: b"\x00\xffnot json"), ("manifest.json", "JSON")),
    "a JSON list": (edit_bytes(lambda d: b"[]"), ("manifest.json", "format")),
    "version 3": (set_field("version", 3), ("manifest.json", "version 3")),
    "version a string": (set_field("version", "2"), ("manifest.json", "version '2'")),
    "settings wrong type": (set_field("settings", [1]), ("manifest.json", "settings")),
    "camera width a string": (set_field("settings.camera.width", "16"),
                              ("manifest.json", "settings", "width")),
    "world size NaN": (set_field("settings.world_size", float("nan")),
                       ("manifest.json", "world_size")),
    "esdf resolution negative": (set_field("settings.esdf_resolution", -0.05),
                                 ("manifest.json", "esdf_resolution")),
    "shards empty": (set_field("shards", []), ("manifest.json", "shards", "2 shards", "got 0")),
    "shards an object": (set_field("shards", {}), ("manifest.json", "shards")),
    "a shard listed twice": (edit_manifest(lambda m: m["shards"].append(m["shards"][0])),
                             ("manifest.json", "shards", "got 3")),
    "shards reordered": (edit_manifest(lambda m: m["shards"].reverse()),
                         ("manifest.json", "shards[0]")),
    "a shard a string": (set_field("shards.0", "x"), ("manifest.json", "shards[0]")),
    "frame count a float": (set_field("shards.1.num_frames", 1.0),
                            ("manifest.json", "shards[1].num_frames")),
    "world seed changed": (set_field("worlds.0.seed", 1), ("manifest.json", "worlds[0].seed")),
    "digest not hex": (set_field("shards.0.sha256", 5), ("manifest.json", "shards[0].sha256")),
    "num_frames a string": (set_field("num_frames", "2"), ("manifest.json", "num_frames")),
    **{f"missing {key}": (dropped(key), ("manifest.json", key.replace(".0.", "[0].")
                                         .replace(".1.", "[1].")))
       for key in ("format", "version", "settings", "camera", "depth_encoding", "goal_kinds",
                   "num_frames", "worlds", "shards", "shards.1.file", "shards.0.sha256",
                   "shards.1.identity", "worlds.0.esdf_file", "worlds.0.seed")},
}


@pytest.mark.parametrize("name", MANIFEST_VARIANTS)
def test_a_damaged_manifest_is_refused_by_every_reader(name, clean, tmp_path):
    damage, names = MANIFEST_VARIANTS[name]
    root = tmp_path / "data"
    shutil.copytree(clean, root)
    damage(root, None)
    for call in (lambda: NavigationDataset(root), lambda: summarize(root),
                 lambda: generate(root, **SMALL)):
        expect_error(KIND, call, *names, errors=(DatasetError,), guard=[root, clean])


def copy_from_other(file: str, sha_field: str, identity_field: str | None = None):
    """Puts ``other``'s ``file`` in place with its SHA-256 (and identity) recorded."""
    def damage(root: Path, other: Path) -> None:
        shutil.copyfile(other / file, root / file)
        mine, theirs = (json.loads((r / "manifest.json").read_text()) for r in (root, other))
        for entry, source in zip(mine["worlds"] + mine["shards"],
                                 theirs["worlds"] + theirs["shards"]):
            if file in entry.values():
                entry[sha_field] = source[sha_field]
                if identity_field:
                    entry[identity_field] = source[identity_field]
        (root / "manifest.json").write_text(json.dumps(mine))
    return damage


def swap_shards(root: Path, other: Path) -> None:
    """Swaps the two shards and their records' SHA-256 and identity."""
    a, b = (root / SHARD0).read_bytes(), (root / SHARD1).read_bytes()
    (root / SHARD0).write_bytes(b)
    (root / SHARD1).write_bytes(a)
    manifest = json.loads((root / "manifest.json").read_text())
    first, second = manifest["shards"]
    for key in ("sha256", "identity"):
        first[key], second[key] = second[key], first[key]
    (root / "manifest.json").write_text(json.dumps(manifest))


def on_file(file: str, change):
    def damage(root: Path, other: Path) -> None:
        (root / file).write_bytes(change((root / file).read_bytes()))
    return damage


def flip_digest(shard: int):
    """Flips a bit of the manifest's SHA-256 of ``shard`` (a digit: still hex)."""
    def damage(root: Path, other: Path) -> None:
        data = (root / "manifest.json").read_bytes()
        sha = json.loads(data)["shards"][shard]["sha256"]
        digit = next(k for k, c in enumerate(sha) if c.isdigit())
        (root / "manifest.json").write_bytes(bit_flipped(data, data.index(sha.encode()) + digit))
    return damage


def deleted(file: str):
    return lambda root, other: (root / file).unlink()


# name: (damage, {file: the problem data info reports}, what the loader's error says)
FILE_VARIANTS = {
    "shard deleted": (deleted(SHARD1), {SHARD1: "missing"}, "is missing"),
    "shard truncated": (on_file(SHARD1, truncated), {SHARD1: "corrupted"}, "is corrupted"),
    "shard bit-flipped": (on_file(SHARD0, lambda d: bit_flipped(d, len(d) // 2)),
                          {SHARD0: "corrupted"}, "is corrupted"),
    "shard empty": (on_file(SHARD0, lambda d: b""), {SHARD0: "corrupted"}, "is corrupted"),
    "foreign shard with its SHA-256": (copy_from_other(SHARD1, "sha256"),
                                       {SHARD1: "foreign"}, "belongs to another dataset"),
    "foreign shard with its SHA-256 and identity": (
        copy_from_other(SHARD1, "sha256", "identity"), {SHARD1: "foreign"},
        "belongs to another dataset"),
    "shards swapped with their records": (swap_shards, {SHARD0: "foreign", SHARD1: "foreign"},
                                          "belongs to another dataset"),
    "shard identity cleared": (set_field("shards.0.identity", None), {SHARD0: "foreign"},
                               "belongs to another dataset"),
    "recorded SHA-256 bit-flipped": (flip_digest(1), {SHARD1: "corrupted"}, "is corrupted"),
    "ESDF deleted": (deleted(ESDF), {ESDF: "missing"}, "is missing"),
    "ESDF truncated": (on_file(ESDF, truncated), {ESDF: "corrupted"}, "is corrupted"),
    "foreign ESDF with its SHA-256": (copy_from_other(ESDF, "esdf_sha256"), {ESDF: "foreign"},
                                      "belongs to another dataset"),
    "world file bit-flipped": (on_file(WORLD, lambda d: bit_flipped(d, 10)),
                               {WORLD: "corrupted"}, "is corrupted"),
    "world file deleted": (deleted(WORLD), {WORLD: "missing"}, "is missing"),
}


@pytest.mark.parametrize("name", FILE_VARIANTS)
def test_a_damaged_file_is_named_reported_and_made_again(name, clean, other, tmp_path):
    damage, problems, says = FILE_VARIANTS[name]
    root = tmp_path / "data"
    shutil.copytree(clean, root)
    damage(root, other)
    victims = sorted(problems)
    expect_error(KIND, lambda: NavigationDataset(root), victims[0], says,
                 errors=(DatasetError,), guard=[root, clean, other])
    expect_result(KIND, lambda: summarize(root),
                  lambda s: s["problems"] == problems and not s["complete"]
                  and s["frames_done"] == 2 - sum(v.startswith("shards") for v in victims),
                  guard=[root, clean, other])
    healthy = {f: (root / f).stat().st_mtime_ns for f in (SHARD0, SHARD1, WORLD, ESDF)
               if f not in problems}
    expect_result(KIND, lambda: generate(root, **SMALL),
                  lambda _: tree(root) == tree(clean) and healthy == {
                      f: (root / f).stat().st_mtime_ns for f in healthy},
                  guard=[clean, other])
    assert NavigationDataset(root).num_frames == 2


def test_a_foreign_shard_with_its_own_sha256_is_refused_and_replaced(clean, other, tmp_path):
    """A shard of another dataset whose SHA-256 is written into the manifest
    is neither loaded (with this dataset's ESDF) nor kept by a resume."""
    root = tmp_path / "data"
    shutil.copytree(clean, root)
    copy_from_other(SHARD1, "sha256")(root, other)
    with pytest.raises(DatasetError, match="garage_000_001.npz belongs to another dataset"):
        NavigationDataset(root)
    generate(root, **SMALL)
    assert (root / SHARD1).read_bytes() == (clean / SHARD1).read_bytes()


@pytest.mark.parametrize("name", ["foreign shard with its SHA-256", "shard deleted"])
def test_training_gets_the_loaders_errors(name, clean, other, tmp_path):
    damage, problems, says = FILE_VARIANTS[name]
    root = tmp_path / "data"
    shutil.copytree(clean, root)
    damage(root, other)
    config = TrainConfig(data=str(root), out=str(tmp_path / "run"), batch_size=2, epochs=1,
                         val_items=2, threads=1)
    expect_error(KIND, lambda: train(config, progress=False), *problems, says,
                 errors=(DatasetError,), guard=[root])


def test_an_unfinished_shard_is_incomplete_and_resumed(clean, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(clean, root)
    set_field("shards.1.sha256", None)(root, None)
    expect_error(KIND, lambda: NavigationDataset(root), "incomplete", "re-run",
                 errors=(DatasetError,), guard=[root])
    expect_result(KIND, lambda: summarize(root),
                  lambda s: s["problems"] == {SHARD1: "unfinished"} and s["frames_done"] == 1)
    expect_result(KIND, lambda: generate(root, **SMALL), lambda _: tree(root) == tree(clean))


def test_a_version_1_manifest_loads_with_a_warning_and_a_resume_upgrades_it(clean, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(clean, root)

    def to_version_1(manifest):
        manifest["version"] = 1
        for entry in manifest["worlds"] + manifest["shards"]:
            for key in ("identity", "world_identity", "esdf_identity"):
                entry.pop(key, None)
    edit_manifest(to_version_1)(root, None)
    with pytest.warns(UserWarning, match="format version 1, which records no file identities"):
        dataset = expect_result(KIND, lambda: NavigationDataset(root),
                                lambda d: d.num_frames == 2, guard=[root])
    assert len(dataset) == 4
    expect_result(KIND, lambda: generate(root, **SMALL), lambda _: tree(root) == tree(clean))


def test_data_info_exit_status_and_messages(clean, tmp_path, capsys):
    """The CLI: 1 and the damaged files named for a damaged dataset, 2 and
    a one-line error for a damaged manifest."""
    damaged = tmp_path / "damaged"
    shutil.copytree(clean, damaged)
    (damaged / SHARD1).unlink()
    expect_cli_error(KIND, ["-m", "ikap_drake.data", "info", str(damaged)],
                     "1 file(s) not finished and verified", f"{SHARD1} missing",
                     guard=[damaged])
    set_field("shards", [])(damaged, None)
    with pytest.raises(SystemExit) as exit_info:
        main(["info", str(damaged)])
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert exit_info.value.code == 2 and "field shards must list the 2 shards" in error
