"""Damaged world JSON files: ``load_world`` gives a one-line error naming the
file and the field (or, where the damage is harmless, the saved world) and
leaves the folder as it was."""

import copy
import json

import pytest

from _damage import bit_flipped, expect_error, expect_result, truncated
from ikap_drake.worlds import World, load_world, make_world, save_world

KIND = "world JSON"
WORLD = make_world("campus", 3, size=14.0)  # obstacles[0] is a box, obstacles[1] a cylinder
TEXT = WORLD.to_json()
DATA = json.loads(TEXT)
assert (DATA["obstacles"][0]["type"], DATA["obstacles"][1]["type"]) == ("box", "cylinder")


def edited(edit):
    """The saved world's JSON after ``edit(data)`` changed its (copied) dict."""
    data = copy.deepcopy(DATA)
    edit(data)
    return json.dumps(data, indent=1).encode()


def replaced(old: str, new: str) -> bytes:
    """The saved JSON text with its first ``old`` replaced by ``new``."""
    assert old in TEXT
    return TEXT.replace(old, new, 1).encode()


def box(field, value):
    return edited(lambda d: d["obstacles"][0].__setitem__(field, value))


def cylinder(field, value):
    return edited(lambda d: d["obstacles"][1].__setitem__(field, value))


SEED = f'"seed": {WORLD.seed}'
RADIUS = f'"radius": {WORLD.obstacles[1].radius!r}'  # the first radius is obstacles[1]'s

# (name, file bytes, strings the error names besides the file)
ERRORS = [
    ("empty", b"", ["not valid JSON"]),
    ("truncated", truncated(TEXT.encode()), ["not valid JSON"]),
    ("bit flipped in a key", bit_flipped(TEXT.encode(), TEXT.index('"radius"') + 3),
     ["obstacles[1] has unknown field(s) raeius", "valid fields"]),
    ("bit flipped to a non-UTF-8 byte", bit_flipped(TEXT.encode(), TEXT.index("campus"), 7),
     ["not UTF-8"]),
    ("not UTF-8", b"\xff\xfe" + TEXT.encode("utf-16-le"), ["not UTF-8"]),
    ("byte-order mark", b"\xef\xbb\xbf" + TEXT.encode(), ["not valid JSON"]),
    ("nested too deep", b"[" * 100_000, ["not valid JSON"]),
    ("a list", b"[]", ["not an ikap_drake.world description"]),
    ("a number", b"3", ["not an ikap_drake.world description"]),
    ("other format", edited(lambda d: d.update(format="ikap_drake.dataset")),
     ["not an ikap_drake.world description", "'ikap_drake.dataset'"]),
    ("version 2", edited(lambda d: d.update(version=2)), ["unsupported world format version 2"]),
    ("version true", edited(lambda d: d.update(version=True)), ["version True"]),
    ("seed missing", edited(lambda d: d.pop("seed")), ["missing the field(s) seed"]),
    ("obstacles missing", edited(lambda d: d.pop("obstacles")), ["missing the field(s) obstacles"]),
    ("extra key", edited(lambda d: d.update(colour="red")),
     ["unknown field(s) colour", "valid fields: bounds, family"]),
    ("seed 1e400", replaced(SEED, '"seed": 1e400'), ["seed must be a non-negative integer", "inf"]),
    ("seed negative", edited(lambda d: d.update(seed=-1)), ["seed must be a non-negative integer"]),
    ("seed a string", edited(lambda d: d.update(seed="3")), ["seed must be", "'3'"]),
    ("seed a fraction", edited(lambda d: d.update(seed=3.5)), ["seed must be", "3.5"]),
    ("family a number", edited(lambda d: d.update(family=5)), ["family must be a non-empty"]),
    ("bounds infinite", edited(lambda d: d.update(bounds=[-7.0, -7.0, float("inf"), 7.0])),
     ["bounds must be 4 finite numbers", "inf"]),
    ("bounds NaN", replaced('  -7.0,\n  7.0', '  NaN,\n  7.0'),
     ["bounds must be 4 finite numbers"]),
    ("bounds unordered", edited(lambda d: d.update(bounds=[7.0, -7.0, -7.0, 7.0])),
     ["bounds must be (x_min, y_min, x_max, y_max) with max > min"]),
    ("bounds of 3", edited(lambda d: d.update(bounds=[-7.0, -7.0, 7.0])),
     ["bounds must be 4 finite numbers"]),
    ("bounds huge", edited(lambda d: d.update(bounds=[-1e7, -1e7, 1e7, 1e7])),
     ["bounds must lie within 200 m of the origin"]),
    ("obstacles an object", edited(lambda d: d.update(obstacles={"0": d["obstacles"][0]})),
     ["obstacles must be a list", "dict"]),
    ("obstacles an int", edited(lambda d: d.update(obstacles=3)), ["obstacles must be a list"]),
    ("obstacles a string", edited(lambda d: d.update(obstacles="trees")),
     ["obstacles must be a list"]),
    ("obstacle an int", edited(lambda d: d["obstacles"].insert(2, 7)),
     ["obstacles[2] must be a JSON object, got int"]),
    ("obstacle a list", edited(lambda d: d["obstacles"].append([1.0, 2.0])),
     ["obstacles[10] must be a JSON object, got list"]),
    ("obstacle type unknown", cylinder("type", "sphere"),
     ["obstacles[1].type must be one of box, cylinder", "'sphere'"]),
    ("radius negative", cylinder("radius", -0.4), ["obstacles[1].radius must be a positive"]),
    ("radius huge int", replaced(RADIUS, '"radius": 1' + "0" * 400),
     ["obstacles[1].radius must be a positive"]),
    ("radius missing", edited(lambda d: d["obstacles"][1].pop("radius")),
     ["obstacles[1] is missing the field(s) radius"]),
    ("height absurd", cylinder("height", 1e300), ["obstacles[1].height", "at most 400 m"]),
    ("centre NaN", cylinder("center", [float("nan"), 1.0]),
     ["obstacles[1].center must be 2 finite numbers"]),
    ("centre of one", cylinder("center", [1.0]), ["obstacles[1].center must be 2 finite numbers"]),
    ("centre far away", cylinder("center", [5000.0, 0.0]),
     ["obstacles[1] must lie within 200 m of the origin"]),
    ("size of two", box("size", [1.6, 0.5]), ["obstacles[0].size must be 3 finite numbers"]),
    ("size zero", box("size", [0.0, 0.5, 0.45]), ["obstacles[0].size[0] must be a positive"]),
    ("size absurd", box("size", [1e9, 1e9, 1.0]), ["obstacles[0].size[0]", "at most 400 m"]),
    ("yaw a string", box("yaw", "north"), ["obstacles[0].yaw must be a finite number"]),
    ("yaw infinite", box("yaw", float("-inf")), ["obstacles[0].yaw must be a finite number"]),
    ("obstacle extra key", box("colour", "red"), ["obstacles[0] has unknown field(s) colour"]),
    ("tag a number", box("tag", 7), ["obstacles[0].tag must be a non-empty"]),
]

# (name, file bytes, what the loaded world is)
HARMLESS = [
    ("compact, unsorted", json.dumps(dict(reversed(DATA.items()))).encode(), WORLD),
    ("integers for floats", replaced('  -7.0,\n  -7.0,', '  -7,\n  -7,'), WORLD),
    ("tag left out", edited(lambda d: d["obstacles"][1].pop("tag")),
     World(WORLD.family, WORLD.seed, WORLD.bounds,
           (WORLD.obstacles[0], type(WORLD.obstacles[1])(WORLD.obstacles[1].center,
                                                         WORLD.obstacles[1].radius,
                                                         WORLD.obstacles[1].height),
            *WORLD.obstacles[2:]))),
]


@pytest.fixture
def folder(tmp_path):
    """A folder holding the saved world."""
    save_world(WORLD, tmp_path / "world.json")
    return tmp_path


@pytest.mark.parametrize("name, data, names", ERRORS, ids=[case[0] for case in ERRORS])
def test_a_damaged_world_file_is_a_one_line_error_naming_the_file_and_field(folder, name, data,
                                                                            names):
    path = folder / "damaged.json"
    path.write_bytes(data)
    message = expect_error(KIND, lambda: load_world(path), f"world file {path}: ", *names,
                           guard=[folder])
    assert message


@pytest.mark.parametrize("name, data, world", HARMLESS, ids=[case[0] for case in HARMLESS])
def test_harmless_changes_load_the_same_world(folder, name, data, world):
    path = folder / "edited.json"
    path.write_bytes(data)
    expect_result(KIND, lambda: load_world(path), lambda loaded: loaded == world, guard=[folder])


@pytest.mark.parametrize("name", ["a directory", "a missing file"])
def test_a_path_that_is_no_file_is_a_one_line_error(folder, name):
    path = folder if name == "a directory" else folder / "missing.json"
    expect_error(KIND, lambda: load_world(path), f"world file {path}: cannot be read",
                 guard=[folder])


def test_the_saved_world_loads_unchanged(folder):
    assert load_world(folder / "world.json").to_json() == TEXT
