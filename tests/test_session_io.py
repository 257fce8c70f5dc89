"""The session file: exact round trips, one clear error per bad field, atomic writes, autosaves."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from sketchfit.errors import InputError
from sketchfit.io.atomic import atomic_dir, atomic_path, atomic_write_bytes, atomic_write_text
from sketchfit.session import (
    Group,
    Primitive,
    Session,
    Stroke,
    autosave_path,
    discard_autosave,
    find_autosave,
    load_autosave,
    load_session,
    save_autosave,
    save_session,
    session_from_dict,
    session_to_dict,
    validate_against_images,
)

# FORMATS.md section 2, verbatim.
FORMATS_EXAMPLE = """\
{
  "format": "sketchfit-session",
  "version": 1,
  "strokes": [
    {"image": "0003.jpg", "group": 0, "width": 12.0,
     "points": [[412.5, 300.0], [415.0, 301.2], [419.8, 305.0]]}
  ],
  "primitives": [
    {"kind": "cylinder", "groups": [0]},
    {"kind": "extrude", "groups": [3, 4]}
  ]
}
"""


def rich_session(seed=0) -> Session:
    """Strokes with and without pressure, awkward floats, unknown keys at every level."""
    rng = np.random.default_rng(seed)
    awkward = np.array([[0.1, 1 / 3], [-0.0, 5e-324], [9999999.999999998, 2.0**-1074 * 3], [412.5, 300.0]])
    strokes = [
        Stroke("0003.jpg", 0, 12.0, awkward, extra={"t_ms": [0, 16, 33, 50], "tool": {"kind": "pen"}}),
        Stroke(
            "façade/ö.jpg",
            1,
            float(rng.uniform(1, 30)),
            rng.uniform(0, 4000, (50, 2)),
            pressure=np.r_[0.0, rng.uniform(0, 1, 48), 1.0],
        ),
        Stroke("0004.jpg", 1, 0.7, [[1.0, 2.0]]),  # one point: valid in the file
        Stroke("0004.jpg", 3, 3.0, rng.normal(500, 100, (7, 2)), pressure=rng.uniform(0, 1, 7)),
        Stroke("0005.jpg", 4, 3.0, rng.normal(500, 100, (7, 2))),
    ]
    primitives = [
        Primitive(
            "cylinder",
            [0],
            params={"prior": 0.25, "nested": {"a": [1, 2.5, None, True]}},
            name="body",
            extra={"note": "fitted twice"},
        ),
        Primitive("extrude", [3, 4], visible=False),
        Primitive("plane", [1]),
    ]
    groups = [
        Group(0, "body", "#e69f00"),
        Group(1, "lid rim", "#0072B2", visible=False, extra={"hotkey": "2"}),
        Group(3, "profile", "#332288"),
    ]
    return Session(
        strokes, primitives, groups, extra={"app": {"zoom": 2.5, "list": [1, "x", None, True]}, "comment": "ünïcode"}
    )


def assert_same(a: Session, b: Session) -> None:
    assert a.strokes == b.strokes  # Stroke equality is bit for bit
    for sa, sb in zip(a.strokes, b.strokes, strict=True):
        assert sa.points.tobytes() == sb.points.tobytes()
        assert (sa.pressure is None) == (sb.pressure is None)
        assert sa.pressure is None or sa.pressure.tobytes() == sb.pressure.tobytes()
    assert dict(a.groups) == dict(b.groups)
    assert a.primitives == b.primitives
    assert a.extra == b.extra


# --------------------------------------------------------------------------- round trips


def test_round_trip_is_exact(tmp_path):
    s = rich_session()
    path = tmp_path / "session.json"
    assert save_session(s, path) == path
    assert s.path == path and not s.dirty
    loaded = load_session(path)
    assert_same(s, loaded)
    assert loaded.path == path and not loaded.dirty and not loaded.can_undo
    # saving what was loaded writes the same bytes
    path2 = tmp_path / "again.json"
    save_session(loaded, path2)
    assert path2.read_bytes() == path.read_bytes()
    assert json.loads(path.read_text("utf-8"))["groups"][1] == {
        "id": 1,
        "name": "lid rim",
        "color": "#0072B2",
        "visible": False,
        "hotkey": "2",
    }


def test_round_trip_of_random_floats_bitwise(tmp_path):
    rng = np.random.default_rng(11)
    # Every exponent a pixel coordinate can have (|x| <= 1e7 is the accepted range), down to subnormals.
    pts = rng.uniform(-1, 1, (500, 2)) * 10.0 ** rng.integers(-320, 7, (500, 2))
    s = Session([Stroke("a.jpg", 0, float(rng.uniform(0.1, 50)), pts, pressure=rng.uniform(0, 1, 500))])
    save_session(s, tmp_path / "s.json")
    back = load_session(tmp_path / "s.json").strokes[0]
    assert back.points.tobytes() == pts.tobytes() and back.pressure.tobytes() == s.strokes[0].pressure.tobytes()


def test_formats_example_loads(tmp_path):
    path = tmp_path / "example.json"
    path.write_text(FORMATS_EXAMPLE, "utf-8")
    s = load_session(path)
    (st,) = s.strokes
    assert st.image == "0003.jpg" and st.group == 0 and st.width == 12.0 and st.pressure is None
    np.testing.assert_array_equal(st.points, [[412.5, 300.0], [415.0, 301.2], [419.8, 305.0]])
    assert [(p.kind, p.groups) for p in s.primitives] == [("cylinder", (0,)), ("extrude", (3, 4))]
    assert sorted(s.groups) == [0, 3, 4]  # groups referenced get default names/colours
    assert len({g.color for g in s.groups.values()}) == 3
    # written back, the documented keys are unchanged
    save_session(s, tmp_path / "out.json")
    out = json.loads((tmp_path / "out.json").read_text("utf-8"))
    original = json.loads(FORMATS_EXAMPLE)
    assert {k: out[k] for k in original} == original


def test_unknown_keys_survive_a_rewrite(tmp_path):
    doc = json.loads(FORMATS_EXAMPLE)
    doc["written_by"] = {"tool": "other", "v": [1, 2]}
    doc["strokes"][0]["layer"] = "ink"
    doc["strokes"][0]["times"] = [0.0, 0.5, 1.0]
    doc["primitives"][1]["future_option"] = {"twist": 0.5}
    doc["primitives"][0]["params"] = {"prior": 0.1}
    doc["groups"] = [{"id": 3, "name": "profile", "color": "#123456", "shortcut": "p"}]
    path = tmp_path / "s.json"
    path.write_text(json.dumps(doc), "utf-8")
    s = load_session(path)
    s.rename_group(0, "lid")  # edit, then save over it
    save_session(s)
    out = json.loads(path.read_text("utf-8"))
    assert out["written_by"] == doc["written_by"]
    assert out["strokes"][0]["layer"] == "ink" and out["strokes"][0]["times"] == [0.0, 0.5, 1.0]
    assert out["primitives"][1]["future_option"] == {"twist": 0.5}
    assert out["primitives"][0]["params"] == {"prior": 0.1}
    by_id = {g["id"]: g for g in out["groups"]}
    assert by_id[3] == {"id": 3, "name": "profile", "color": "#123456", "shortcut": "p"}
    assert by_id[0]["name"] == "lid"


def test_file_layout_one_item_per_line(tmp_path):
    s = rich_session()
    save_session(s, tmp_path / "s.json")
    lines = (tmp_path / "s.json").read_text("utf-8").splitlines()
    assert lines[0] == "{" and lines[1] == '  "format": "sketchfit-session",' and lines[2] == '  "version": 1,'
    assert sum(1 for ln in lines if ln.lstrip().startswith('{"image"')) == len(s.strokes)


def test_session_to_dict_is_plain_json():
    s = rich_session()
    d = session_to_dict(s)
    text = json.dumps(d, allow_nan=False)  # no numpy types, no NaN
    assert_same(session_from_dict(json.loads(text)), s)


# --------------------------------------------------------------------------- bad input


def _base() -> dict:
    return {
        "format": "sketchfit-session",
        "version": 1,
        "strokes": [
            {
                "image": "0003.jpg",
                "group": 0,
                "width": 12.0,
                "points": [[412.5, 300.0], [415.0, 301.2], [419.8, 305.0]],
            },
            {"image": "0004.jpg", "group": 1, "width": 5, "points": [[1, 2, 0.5], [3, 4, 1.0]]},
        ],
        "primitives": [{"kind": "cylinder", "groups": [0]}, {"kind": "extrude", "groups": [0, 1]}],
    }


def _set(path, value):
    """A mutation of the base document: set (or with value=DELETE, remove) one field."""

    def mutate(doc):
        *parents, last = path
        node = doc
        for k in parents:
            node = node[k]
        if value is DELETE:
            del node[last]
        else:
            node[last] = value
        return json.dumps(doc)  # NaN / Infinity become JSON literals

    return mutate


DELETE = object()

BAD = [
    # (id, mutation or raw text, field, fragment of the message)
    ("not json", '{"format": "sketchfit-session",\n  "version": 1,,}', "line 2 column 16", "not valid JSON"),
    ("truncated", '{"format": "sketchfit-session", "strokes": [', "line 1 column 45", "not valid JSON"),
    ("top level list", "[1, 2]", None, "JSON object"),
    ("top level string", '"hello"', None, "got a string"),
    ("format wrong", _set(["format"], "sketchfit-scene"), "format", 'got "sketchfit-scene"'),
    ("format missing", _set(["format"], DELETE), "format", "missing"),
    ("version newer", _set(["version"], 2), "version", "newer than this sketchfit"),
    ("version string", _set(["version"], "1"), "version", 'got "1"'),
    ("version zero", _set(["version"], 0), "version", "unsupported version 0"),
    ("version missing", _set(["version"], DELETE), "version", "missing"),
    ("strokes not list", _set(["strokes"], {"a": 1}), "strokes", "expected a list of strokes"),
    ("stroke not object", _set(["strokes", 1], [1, 2]), "strokes[1]", "expected a stroke object"),
    ("no points", _set(["strokes", 1, "points"], []), "strokes[1].points", "at least one point"),
    ("points missing", _set(["strokes", 0, "points"], DELETE), "strokes[0].points", "missing"),
    ("points not list", _set(["strokes", 0, "points"], "1,2"), "strokes[0].points", "expected a list"),
    (
        "point is a string",
        _set(["strokes", 0, "points", 2], "abc"),
        "strokes[0].points[2]",
        'expected [x, y] or [x, y, pressure] numbers, got "abc"',
    ),
    ("point too short", _set(["strokes", 0, "points", 1], [1.0]), "strokes[0].points[1]", "got [1.0]"),
    ("point too long", _set(["strokes", 0, "points", 1], [1, 2, 0.5, 4]), "strokes[0].points[1]", "[x, y]"),
    ("coordinate bool", _set(["strokes", 0, "points", 1], [1.0, True]), "strokes[0].points[1]", "numbers"),
    ("coordinate null", _set(["strokes", 0, "points", 0], [None, 1.0]), "strokes[0].points[0]", "numbers"),
    (
        "mixed pressure",
        _set(["strokes", 1, "points", 1], [3, 4]),
        "strokes[1].points[1]",
        "pressure on every point or on none",
    ),
    ("NaN coordinate", _set(["strokes", 0, "points", 1], [float("nan"), 1.0]), "strokes[0].points[1]", "finite"),
    ("Infinity coordinate", _set(["strokes", 0, "points", 2], [1.0, float("inf")]), "strokes[0].points[2]", "finite"),
    ("-Infinity coordinate", _set(["strokes", 0, "points", 0], [float("-inf"), 1.0]), "strokes[0].points[0]", "finite"),
    (
        "huge integer",
        '{"format": "sketchfit-session", "version": 1, "strokes": [{"image": "a", "group": 0, '
        '"width": 1, "points": [[1, 2], [1' + "0" * 400 + ", 2]]}]}",
        "strokes[0].points[1]",
        "finite",
    ),
    ("width zero", _set(["strokes", 0, "width"], 0), "strokes[0].width", "positive"),
    ("width negative", _set(["strokes", 1, "width"], -3.5), "strokes[1].width", "got -3.5"),
    ("width string", _set(["strokes", 0, "width"], "12"), "strokes[0].width", 'got "12"'),
    ("width NaN", _set(["strokes", 0, "width"], float("nan")), "strokes[0].width", "got NaN"),
    ("width missing", _set(["strokes", 0, "width"], DELETE), "strokes[0].width", "missing"),
    (
        "pressure above 1",
        _set(["strokes", 1, "points", 1], [3, 4, 1.5]),
        "strokes[1].points[1][2]",
        "in [0, 1], got 1.5",
    ),
    ("pressure negative", _set(["strokes", 1, "points", 0], [3, 4, -0.01]), "strokes[1].points[0][2]", "in [0, 1]"),
    ("group float", _set(["strokes", 1, "group"], 1.5), "strokes[1].group", "integer"),
    ("group string", _set(["strokes", 0, "group"], "0"), "strokes[0].group", 'got "0"'),
    ("group bool", _set(["strokes", 0, "group"], True), "strokes[0].group", "got true"),
    ("group missing", _set(["strokes", 0, "group"], DELETE), "strokes[0].group", "missing"),
    ("image number", _set(["strokes", 1, "image"], 3), "strokes[1].image", "got 3"),
    ("image empty", _set(["strokes", 1, "image"], ""), "strokes[1].image", "non-empty"),
    ("image missing", _set(["strokes", 0, "image"], DELETE), "strokes[0].image", "missing"),
    ("primitives not list", _set(["primitives"], "cylinder"), "primitives", "expected a list"),
    ("primitive not object", _set(["primitives", 0], "cylinder"), "primitives[0]", "primitive object"),
    (
        "unknown kind",
        _set(["primitives", 1, "kind"], "pyramid"),
        "primitives[1].kind",
        'unknown primitive kind "pyramid"',
    ),
    ("kind not string", _set(["primitives", 0, "kind"], 3), "primitives[0].kind", "unknown primitive kind 3"),
    ("kind missing", _set(["primitives", 0, "kind"], DELETE), "primitives[0].kind", "missing"),
    (
        "one group for extrude",
        _set(["primitives", 1, "groups"], [0]),
        "primitives[1].groups",
        "2 group numbers for extrude",
    ),
    (
        "two groups for cylinder",
        _set(["primitives", 0, "groups"], [0, 1]),
        "primitives[0].groups",
        "1 group number for cylinder",
    ),
    ("no groups", _set(["primitives", 0, "groups"], []), "primitives[0].groups", "got 0"),
    ("group name not int", _set(["primitives", 1, "groups"], [0, "b"]), "primitives[1].groups[1]", 'got "b"'),
    ("group float in primitive", _set(["primitives", 0, "groups"], [0.0]), "primitives[0].groups[0]", "integer"),
    ("groups not list", _set(["primitives", 0, "groups"], 0), "primitives[0].groups", "got 0"),
    ("groups missing", _set(["primitives", 0, "groups"], DELETE), "primitives[0].groups", "missing"),
    ("params not object", _set(["primitives", 0, "params"], [1, 2]), "primitives[0].params", "expected an object"),
    ("params NaN", _set(["primitives", 0, "params"], {"prior": float("nan")}), "primitives[0].params.prior", "NaN"),
    ("primitive name", _set(["primitives", 0, "name"], 5), "primitives[0].name", "string"),
    ("primitive visible", _set(["primitives", 0, "visible"], "no"), "primitives[0].visible", "true or false"),
    (
        "NaN in unknown stroke key",
        _set(["strokes", 0, "meta"], {"t": [1, float("nan")]}),
        "strokes[0].meta.t[1]",
        "NaN",
    ),
    ("NaN in unknown top key", _set(["zoom"], float("inf")), "zoom", "Infinity"),
    ("groups ext not list", _set(["groups"], {"0": "red"}), "groups", "expected a list"),
    ("groups ext colour", _set(["groups"], [{"id": 0, "color": "red"}]), "groups[0].color", "#rrggbb"),
    ("groups ext duplicate", _set(["groups"], [{"id": 0}, {"id": 0}]), "groups[1].id", "listed twice"),
    ("groups ext id missing", _set(["groups"], [{"name": "x"}]), "groups[0].id", "missing"),
    ("groups ext visible", _set(["groups"], [{"id": 0, "visible": 1}]), "groups[0].visible", "true or false"),
]


@pytest.mark.parametrize("bad, field, fragment", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_names_file_and_field(tmp_path, bad, field, fragment):
    path = tmp_path / "session.json"
    path.write_text(bad if isinstance(bad, str) else bad(_base()), "utf-8")
    with pytest.raises(InputError) as err:
        load_session(path)
    e = err.value
    assert e.path == str(path) and e.field == field
    msg = str(e)
    assert msg.startswith(f"{path}: " + (f"{field}: " if field else ""))
    assert fragment in msg, msg
    assert "\n" not in msg  # one line on stderr


def test_error_message_format_of_the_brief(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    doc = _base()
    doc["strokes"] = [doc["strokes"][0]] * 3 + [
        {"image": "a.jpg", "group": 0, "width": 2.0, "points": [[0, 0]] * 7 + ["abc"]}
    ]
    with open("session.json", "w") as f:
        json.dump(doc, f)
    with pytest.raises(InputError) as err:
        load_session("session.json")
    assert str(err.value) == (
        'session.json: strokes[3].points[7]: expected [x, y] or [x, y, pressure] numbers, got "abc"'
    )


def test_unreadable_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_session(tmp_path / "missing.json")
    with pytest.raises(InputError, match="is a folder"):
        load_session(tmp_path)
    (tmp_path / "latin1.json").write_bytes(b'{"format": "sketchfit-session", "x": "\xe9"}')
    with pytest.raises(InputError, match="not UTF-8"):
        load_session(tmp_path / "latin1.json")


def test_valid_edge_cases(tmp_path):
    doc = _base()
    doc["strokes"].append({"image": "x.jpg", "group": -2, "width": 0.25, "points": [[5, 6]]})
    doc["strokes"].append({"image": "x.jpg", "group": 2, "width": 1, "points": [[5, 6, 0], [7, 8, 1]]})
    del doc["primitives"]  # an empty session part is allowed
    path = tmp_path / "s.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(doc).encode())  # with a BOM
    s = load_session(path)
    assert s.strokes[2].points.shape == (1, 2) and s.strokes[2].group == -2
    assert s.primitives == ()
    np.testing.assert_array_equal(s.strokes[3].pressure, [0.0, 1.0])


def test_validate_against_images(tmp_path):
    s = load_session(_write(tmp_path / "session.json", _base()))
    validate_against_images(s, ["0003.jpg", "0004.jpg", "0005.jpg"])
    with pytest.raises(InputError) as err:
        validate_against_images(s, ["0003.jpg", "0004.JPG"])
    assert err.value.field == "strokes[1].image" and err.value.path == str(tmp_path / "session.json")
    assert '"0004.jpg"' in str(err.value) and 'did you mean "0004.JPG"' in str(err.value)
    with pytest.raises(InputError, match="the scene has 1 images") as err:
        validate_against_images(s, ["zzzzzz"], path="other.json")
    assert err.value.path == "other.json" and err.value.field == "strokes[0].image"
    with pytest.raises(InputError, match='did you mean "images/sub/0003.jpg"'):
        validate_against_images(s, ["images/sub/0003.jpg"])


def _write(path, doc):
    path.write_text(json.dumps(doc), "utf-8")
    return path


# --------------------------------------------------------------------------- atomic writes


def test_failed_save_keeps_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "session.json"
    s = rich_session()
    save_session(s, path)
    original = path.read_bytes()
    s.rename_group(0, "changed")
    assert s.dirty

    real_dumps = json.dumps
    calls = {"n": 0}

    def dumps_then_fail(*a, **k):  # fails after a few lines were written
        calls["n"] += 1
        if calls["n"] > 4:
            raise RuntimeError("disk on fire")
        return real_dumps(*a, **k)

    monkeypatch.setattr(json, "dumps", dumps_then_fail)
    with pytest.raises(RuntimeError, match="disk on fire"):
        save_session(s)
    monkeypatch.setattr(json, "dumps", real_dumps)
    assert calls["n"] > 4
    assert path.read_bytes() == original
    assert sorted(os.listdir(tmp_path)) == ["session.json"]
    assert s.dirty  # still unsaved

    def no_replace(src, dst):
        raise OSError("replace refused")

    monkeypatch.setattr(os, "replace", no_replace)
    with pytest.raises(OSError, match="replace refused"):
        save_session(s)
    monkeypatch.undo()
    assert path.read_bytes() == original
    assert sorted(os.listdir(tmp_path)) == ["session.json"]
    assert s.dirty
    save_session(s)
    assert not s.dirty and load_session(path).groups[0].name == "changed"


def test_atomic_path_keeps_suffix_and_mode(tmp_path):
    target = tmp_path / "mesh.ply"
    atomic_write_bytes(target, b"old")
    os.chmod(target, 0o640)
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".ply" and tmp.name.startswith(".")
        assert target.read_bytes() == b"old"  # not replaced until the block ends
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new"
    assert stat.S_IMODE(os.stat(target).st_mode) == 0o640
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise KeyboardInterrupt
    assert target.read_bytes() == b"new" and os.listdir(tmp_path) == ["mesh.ply"]
    atomic_write_text(tmp_path / "t.txt", "a\nb\n")
    assert (tmp_path / "t.txt").read_bytes() == b"a\nb\n"


def test_atomic_dir_new_and_existing(tmp_path):
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        assert not out.exists()
        (tmp / "primitives").mkdir()
        (tmp / "primitives" / "000_cylinder.ply").write_bytes(b"mesh0")
        (tmp / "report.json").write_text("{}")
    assert (out / "primitives" / "000_cylinder.ply").read_bytes() == b"mesh0"
    assert sorted(os.listdir(tmp_path)) == ["out"]

    (out / "keep.txt").write_text("user file")
    with atomic_dir(out) as tmp:
        (tmp / "primitives").mkdir()
        (tmp / "primitives" / "000_cylinder.ply").write_bytes(b"mesh0 v2")
        (tmp / "closed.ply").write_bytes(b"closed")
    assert (out / "primitives" / "000_cylinder.ply").read_bytes() == b"mesh0 v2"
    assert (out / "closed.ply").read_bytes() == b"closed"
    assert (out / "keep.txt").read_text() == "user file"
    assert sorted(os.listdir(tmp_path)) == ["out"]


def test_atomic_dir_failure_leaves_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(ValueError):
        with atomic_dir(out) as tmp:
            (tmp / "primitives").mkdir()
            (tmp / "primitives" / "000_cylinder.ply").write_bytes(b"half")
            raise ValueError("fit failed")
    assert os.listdir(tmp_path) == []  # no out/, no temporary folder

    out.mkdir()
    (out / "report.json").write_text("previous")
    before = sorted(os.listdir(out))
    with pytest.raises(ValueError):
        with atomic_dir(out) as tmp:
            (tmp / "report.json").write_text("new")
            raise ValueError("close failed")
    assert sorted(os.listdir(out)) == before and (out / "report.json").read_text() == "previous"
    assert os.listdir(tmp_path) == ["out"]


# --------------------------------------------------------------------------- autosave


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache" / "sketchfit" / "autosave"


def test_autosave_beside_saved_session(tmp_path, cache):
    path = tmp_path / "teapot.json"
    s = rich_session()
    save_session(s, path)
    assert autosave_path(path) == tmp_path / "teapot.autosave.json" == autosave_path(s)
    assert find_autosave(path) is None
    s.rename_group(0, "after the save")
    auto = save_autosave(s)
    assert auto == tmp_path / "teapot.autosave.json" and s.dirty
    os.utime(path, ns=(1_000_000_000, 1_000_000_000))  # the session is older
    assert find_autosave(path) == auto
    recovered = load_autosave(auto, path)
    assert recovered.dirty and recovered.path == path
    assert recovered.groups[0].name == "after the save"
    assert_same(recovered, s)
    os.utime(auto, ns=(500_000_000, 500_000_000))  # a stale autosave is not offered
    assert find_autosave(path) is None
    discard_autosave(path)
    assert not auto.exists() and not cache.exists()
    discard_autosave(path)  # nothing to discard: fine


def test_autosave_of_unsaved_session_goes_to_cache(tmp_path, cache):
    scene = tmp_path / "scene"
    scene.mkdir()
    s = rich_session()
    p = autosave_path(scene)
    assert p.parent == cache and p.suffix == ".json"
    assert autosave_path(scene=scene) == p != autosave_path(tmp_path / "other_scene")
    assert find_autosave(scene=scene) is None
    assert save_autosave(s, scene=scene) == p
    assert find_autosave(scene=scene) == p
    recovered = load_autosave(p)
    assert recovered.path is None and recovered.dirty
    assert_same(recovered, s)
    discard_autosave(scene=scene)
    assert find_autosave(scene=scene) is None


def test_autosave_falls_back_to_cache_when_folder_is_not_writable(tmp_path, cache, monkeypatch):
    import sketchfit.session.autosave as sio

    path = tmp_path / "s.json"
    s = rich_session()
    save_session(s, path)
    real = sio._write_atomic

    def read_only_folder(target, doc):
        if target.parent == tmp_path:
            raise PermissionError(13, "Permission denied", str(target))
        real(target, doc)

    monkeypatch.setattr(sio, "_write_atomic", read_only_folder)
    auto = save_autosave(s)
    assert auto.parent == cache and not (tmp_path / "s.autosave.json").exists()
    os.utime(path, ns=(1, 1))
    assert find_autosave(path) == auto
    discard_autosave(path)
    assert not auto.exists()
