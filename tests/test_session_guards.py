"""Session inputs that used to crash or be accepted as nonsense, the eraser, and autosaved fits."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sketchfit.errors import InputError
from sketchfit.session import Session, Stroke, load_autosave, load_session, save_autosave, validate_against_images
from sketchfit.session.erase import erase_from_stroke, erase_from_strokes
from sketchfit.session.fits import fits_path
from sketchfit.session.io import MAX_JSON_DEPTH

BASE = {
    "format": "sketchfit-session",
    "version": 1,
    "strokes": [{"image": "a.jpg", "group": 0, "width": 8.0, "points": [[10.0, 10.0], [50.0, 20.0]]}],
    "primitives": [{"kind": "cylinder", "groups": [0]}],
}


def _write(path, doc):
    path.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return path


@pytest.mark.parametrize("width", [1e-300, 5e-324, 0.1, 1e300, 2e4])
def test_absurd_stroke_widths_are_refused_naming_the_field(tmp_path, width):
    doc = json.loads(json.dumps(BASE))
    doc["strokes"][0]["width"] = width
    with pytest.raises(InputError) as e:
        load_session(_write(tmp_path / "s.json", doc))
    assert e.value.field == "strokes[0].width" and "0.25 to 10000 pixels" in str(e.value)
    assert str(tmp_path / "s.json") in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(InputError):
        Stroke("a.jpg", 0, width, [[0.0, 0.0]])


@pytest.mark.parametrize("depth", [MAX_JSON_DEPTH, 900, 950, 980, 20000])
def test_deep_json_is_refused_without_recursion(tmp_path, depth):
    text = (
        '{"format": "sketchfit-session", "version": 1, "strokes": [], "primitives": [], "deep": '
        + "[" * depth
        + "]" * depth
        + "}"
    )
    with pytest.raises(InputError, match=f"nested deeper than {MAX_JSON_DEPTH} levels") as e:
        load_session(_write(tmp_path / "s.json", text))
    assert "\n" not in str(e.value)


def test_nesting_just_inside_the_limit_is_kept(tmp_path):
    depth = MAX_JSON_DEPTH - 2  # the top object and the "deep" key's list make two levels
    text = (
        '{"format": "sketchfit-session", "version": 1, "strokes": [], "primitives": [], "deep": '
        + "[" * depth
        + "]" * depth
        + "}"
    )
    s = load_session(_write(tmp_path / "s.json", text))
    v, n = s.extra["deep"], 1
    while v:
        v, n = v[0], n + 1
    assert n == depth


def test_stroke_far_outside_its_photo_is_refused():
    s = Session(
        [
            Stroke("a.jpg", 0, 8.0, [[10.0, 10.0], [50.0, 20.0]]),
            Stroke("a.jpg", 0, 8.0, [[10.0, 10.0], [-5.0, 620.0], [4000.0, 20.0]]),
        ]
    )
    validate_against_images(s, ["a.jpg"], sizes={"a.jpg": (4000, 3000)})
    with pytest.raises(InputError) as e:
        validate_against_images(s, ["a.jpg"], "s.json", sizes={"a.jpg": (800, 600)})
    assert e.value.field == "strokes[1].points[2]" and "800x600" in str(e.value)


# ----------------------------------------------------------------------------- the eraser


def test_eraser_cuts_only_what_it_passes_over():
    st = Stroke("a.jpg", 3, 6.0, [[0.0, 0.0], [100.0, 0.0], [200.0, 0.0]], pressure=[0.2, 0.6, 1.0], extra={"note": 1})
    pieces = erase_from_stroke(st, [[100.0, -30.0], [100.0, 30.0]], 10.0)
    assert len(pieces) == 2
    a, b = pieces
    # The ends and the untouched samples are kept exactly; the cut lands at the eraser's edge (r/3).
    assert a.points[0].tolist() == [0.0, 0.0] and b.points[-1].tolist() == [200.0, 0.0]
    assert 90.0 - 10 / 3 <= a.points[-1, 0] <= 90.0 and 110.0 <= b.points[0, 0] <= 110.0 + 10 / 3
    assert np.allclose(a.points[:, 1], 0) and np.allclose(b.points[:, 1], 0)
    # Pressure is interpolated at the cut; group, width and unknown keys are kept.
    assert a.pressure[0] == 0.2 and 0.2 < a.pressure[-1] < 0.6 and b.pressure[-1] == 1.0
    assert {p.group for p in pieces} == {3} and {p.width for p in pieces} == {6.0}
    assert all(p.extra == {"note": 1} for p in pieces)


def test_eraser_leaves_grazed_and_far_strokes_alone():
    near = Stroke("a.jpg", 0, 12.0, [[0.0, 0.0], [200.0, 0.0]])
    far = Stroke("a.jpg", 0, 12.0, [[0.0, 500.0], [200.0, 500.0]])
    # The eraser's disc (r = 10) passes 14 px from the centre line: it touches the ink's edge only.
    assert erase_from_stroke(near, [[50.0, 14.0], [150.0, 14.0]], 10.0)[0] is near
    assert erase_from_strokes([(0, near), (1, far)], [[50.0, 14.0], [150.0, 14.0]], 10.0) == {}
    # Over the whole stroke: gone.
    assert erase_from_stroke(near, [[-20.0, 0.0], [220.0, 0.0]], 10.0) == []
    # A long segment crossed in its middle is shortened, not kept or dropped whole.
    pieces = erase_from_stroke(near, [[100.0, -50.0], [100.0, 50.0]], 5.0)
    assert len(pieces) == 2 and pieces[0].points[-1, 0] > 90 and pieces[1].points[0, 0] < 110


def test_cut_strokes_is_one_undo_step_in_drawing_order():
    s = Session()
    a = Stroke("a.jpg", 0, 8.0, [[0.0, 0.0], [200.0, 0.0]])
    b = Stroke("a.jpg", 1, 8.0, [[0.0, 50.0], [200.0, 50.0]])
    c = Stroke("a.jpg", 1, 8.0, [[0.0, 90.0], [200.0, 90.0]])
    for x in (a, b, c):
        s.add_stroke(x)
    cuts = erase_from_strokes(list(enumerate(s.strokes)), [[100.0, -10.0], [100.0, 60.0]], 10.0)
    assert sorted(cuts) == [0, 1]
    assert s.cut_strokes(cuts) == [0, 1, 2, 3]
    assert len(s.strokes) == 5 and s.strokes[4] is c and [x.group for x in s.strokes] == [0, 0, 1, 1, 1]
    assert s.undo_text == "Erase"
    s.undo()
    assert s.strokes == (a, b, c) and s.strokes[0] is a
    s.redo()
    assert len(s.strokes) == 5
    assert s.cut_strokes({}) == []


# ----------------------------------------------------------------------------- autosaved fits


def _fit_result(seed=0):
    import trimesh

    from sketchfit.fitting.result import FitResult

    m = trimesh.creation.cylinder(radius=0.25, height=1.0, sections=24)
    rng = np.random.default_rng(seed)
    return FitResult(
        "cylinder",
        True,
        params={
            "point": rng.normal(size=3),
            "axis": np.array([0.0, 0.0, 1.0]),
            "radius": 0.2491234567,
            "extent": [-0.5, 0.5],
        },
        n_points=5231,
        rms=0.0042,
        mesh=m,
        extra={"selections": [rng.integers(0, 10_000, 300)], "advice": "ok", "big": np.zeros(9)},
    )


def test_autosave_keeps_the_fits_exactly(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    s = Session([Stroke("a.jpg", 0, 8.0, [[1.0, 2.0], [3.0, 4.0]])], path=tmp_path / "s.json")
    s.add_primitive("cylinder", [0], result=_fit_result())
    s.add_primitive("plane", [0])  # not fitted: no result
    r0 = s.primitives[0].result
    place = save_autosave(s, scene=tmp_path, stale=[0])
    assert place == tmp_path / "s.autosave.json" and fits_path(place).is_file()
    rec = load_autosave(place, tmp_path / "s.json")
    assert "sketchfit_autosave" not in rec.extra and rec.dirty and rec.path == tmp_path / "s.json"
    r = rec.primitives[0].result
    assert r is not None and r.ok and r.kind == "cylinder"
    assert r.params["radius"] == r0.params["radius"] and np.array_equal(r.params["point"], r0.params["point"])
    assert r.rms == r0.rms and r.n_points == r0.n_points
    assert np.array_equal(r.mesh.vertices, r0.mesh.vertices) and np.array_equal(r.mesh.faces, r0.mesh.faces)
    assert np.array_equal(r.extra["selections"][0], r0.extra["selections"][0])
    assert r.extra["stale_at_autosave"] is True and "big" not in r.extra
    assert rec.primitives[1].result is None


def test_autosave_results_not_matching_are_ignored(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    s = Session([Stroke("a.jpg", 0, 8.0, [[1.0, 2.0], [3.0, 4.0]])], path=tmp_path / "s.json")
    s.add_primitive("cylinder", [0], result=_fit_result(1))
    place = save_autosave(s, scene=tmp_path)
    fp = fits_path(place)
    keep = fp.read_bytes()
    s.set_primitive_result(0, _fit_result(2))
    save_autosave(s, scene=tmp_path)  # a new result: a new results file and token
    fp.write_bytes(keep)  # as if a crash had left the older file
    assert load_autosave(place).primitives[0].result is None
    fp.write_bytes(b"not an npz")
    assert load_autosave(place).primitives[0].result is None
