"""The session model: values, queries, undoable commands, events, dirty tracking."""

from __future__ import annotations

import gc
import logging

import numpy as np
import pytest

from sketchfit.errors import InputError
from sketchfit.fitting.result import FitResult
from sketchfit.session import (
    DEFAULT_PALETTE,
    EVENT_TYPES,
    Event,
    EventEmitter,
    Group,
    Primitive,
    Session,
    Stroke,
)


def make_stroke(rng, image="a.jpg", group=0, n=5, pressure=False, width=None):
    pts = rng.uniform(0, 640, size=(n, 2))
    return Stroke(
        image=image,
        group=group,
        width=width if width is not None else float(rng.uniform(2, 20)),
        points=pts,
        pressure=rng.uniform(0, 1, n) if pressure else None,
    )


@pytest.fixture
def session():
    rng = np.random.default_rng(0)
    s = Session()
    s.add_stroke(make_stroke(rng, "a.jpg", 0))
    s.add_stroke(make_stroke(rng, "b.jpg", 0, pressure=True))
    s.add_stroke(make_stroke(rng, "a.jpg", 1))
    s.add_stroke(make_stroke(rng, "c.jpg", 2))
    s.add_primitive("cylinder", [0])
    s.add_primitive("extrude", [1, 2], params={"samples": 50})
    s.clear_history()
    s.mark_saved()
    return s


def state(s: Session):
    """Everything a command may change, comparable with == (strokes bit for bit)."""
    return (s.strokes, dict(s.groups), s.primitives, tuple(id(p.result) for p in s.primitives))


class Recorder:
    def __init__(self, s: Session):
        self.events: list[Event] = []
        s.events.connect(self)

    def __call__(self, e: Event) -> None:
        self.events.append(e)

    @property
    def types(self) -> list[str]:
        return [e.type for e in self.events]

    def clear(self) -> None:
        self.events.clear()


# --------------------------------------------------------------------------- values


def test_stroke_converts_and_freezes():
    s = Stroke(image="x.jpg", group=np.int64(3), width=4, points=[[1, 2], [3, 4]], pressure=[0.0, 1.0])
    assert s.points.dtype == np.float64 and s.points.shape == (2, 2)
    assert s.group == 3 and type(s.group) is int and s.width == 4.0
    with pytest.raises(ValueError):
        s.points[0, 0] = 5.0
    with pytest.raises(AttributeError):
        s.image = "y.jpg"
    # bitwise equality: -0.0 differs from 0.0
    a = Stroke("x.jpg", 0, 1.0, [[0.0, 1.0]])
    b = Stroke("x.jpg", 0, 1.0, [[-0.0, 1.0]])
    assert a != b and a == Stroke("x.jpg", 0, 1.0, [[0.0, 1.0]])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(image="", group=0, width=1.0, points=[[0, 0]]), "image"),
        (dict(image="a", group=True, width=1.0, points=[[0, 0]]), "group"),
        (dict(image="a", group=1.5, width=1.0, points=[[0, 0]]), "group"),
        (dict(image="a", group=0, width=0.0, points=[[0, 0]]), "width"),
        (dict(image="a", group=0, width=float("nan"), points=[[0, 0]]), "width"),
        (dict(image="a", group=0, width=1.0, points=np.zeros((0, 2))), "points"),
        (dict(image="a", group=0, width=1.0, points=[[0, np.inf]]), "points"),
        (dict(image="a", group=0, width=1.0, points=[[0, 0, 0]]), "points"),
        (dict(image="a", group=0, width=1.0, points=[[0, 0]], pressure=[1.5]), "pressure"),
        (dict(image="a", group=0, width=1.0, points=[[0, 0]], pressure=[0.5, 0.5]), "pressure"),
    ],
)
def test_stroke_rejects_bad_values(kwargs, field):
    with pytest.raises(InputError) as err:
        Stroke(**kwargs)
    assert err.value.field == field


def test_stroke_hash_follows_equality():
    a = Stroke("x.jpg", 0, 1.0, [[0.5, 1.0], [2.0, 3.0]], extra={"k": 1})
    b = Stroke("x.jpg", 0, 1.0, np.array([[0.5, 1.0], [2.0, 3.0]]))
    assert a == b.replace(extra={"k": 1}) and hash(a) == hash(b)
    assert len({a, b.replace(extra={"k": 1}), b.replace(group=1)}) == 2


def test_primitive_params_become_plain_json():
    p = Primitive("cylinder", np.array([2]), params={"axis": np.array([0.0, 0.0, 1.0]), "n": np.int64(5)})
    assert p.groups == (2,) and type(p.groups[0]) is int
    assert p.params == {"axis": [0.0, 0.0, 1.0], "n": 5} and type(p.params["n"]) is int


def test_primitive_validation():
    with pytest.raises(InputError, match="unknown primitive kind"):
        Primitive(kind="pyramid", groups=[0])
    with pytest.raises(InputError, match="2 group numbers for extrude"):
        Primitive(kind="extrude", groups=[0])
    with pytest.raises(InputError, match="1 group number for plane"):
        Primitive(kind="plane", groups=[0, 1])
    with pytest.raises(InputError) as err:
        Primitive(kind="plane", groups=["a"])
    assert err.value.field == "groups[0]"
    with pytest.raises(InputError):
        Group(id=0, name="g", color="red")


# --------------------------------------------------------------------------- groups and queries


def test_group_created_on_first_use_with_distinct_palette_colours():
    s = Session()
    rec = Recorder(s)
    colours = [s.group(g).color for g in range(len(DEFAULT_PALETTE))]
    assert colours == list(DEFAULT_PALETTE)
    assert len(set(DEFAULT_PALETTE)) == len(DEFAULT_PALETTE) == 12
    assert s.group(3) is s.groups[3]  # second call: the same group
    assert rec.types == ["group_added"] * 12
    assert not s.can_undo and not s.dirty  # picking a pen is not an edit
    # past the palette: colours cycle instead of failing
    assert s.group(12).color in DEFAULT_PALETTE


def test_queries(session):
    s = session
    assert [st.image for st in s.strokes_of_group(0)] == ["a.jpg", "b.jpg"]
    assert [st.group for st in s.strokes_on_image("a.jpg")] == [0, 1]
    assert s.groups_on_image("a.jpg") == [0, 1]
    assert s.groups_on_image("zzz.jpg") == []
    assert s.images_of_group(0) == ["a.jpg", "b.jpg"]
    assert s.marked_images() == ["a.jpg", "b.jpg", "c.jpg"]
    assert s.find_strokes(lambda st: st.pressure is not None) == [1]
    assert sorted(s.groups) == [0, 1, 2]
    with pytest.raises(TypeError):
        s.groups[5] = Group(5, "x", "#000000")  # read-only view


# --------------------------------------------------------------------------- commands


def _commands():
    """(name, command on the fixture session, expected event types)."""
    rng = np.random.default_rng(7)
    new_stroke = make_stroke(rng, "d.jpg", 5, pressure=True)
    result = FitResult(kind="cylinder", ok=True, params={"radius": 1.0})
    return [
        (
            "add_stroke new group",
            lambda s: s.add_stroke(new_stroke),
            ["group_added", "stroke_added", "strokes_changed"],
        ),
        (
            "add_stroke at index",
            lambda s: s.add_stroke(make_stroke(rng, "a.jpg", 0), index=1),
            ["stroke_added", "strokes_changed"],
        ),
        ("erase indices", lambda s: s.erase_strokes([3, 0]), ["stroke_removed", "stroke_removed", "strokes_changed"]),
        (
            "erase predicate",
            lambda s: s.erase_strokes(lambda st: st.image == "a.jpg"),
            ["stroke_removed", "stroke_removed", "strokes_changed"],
        ),
        ("clear_group", lambda s: s.clear_group(0), ["stroke_removed", "stroke_removed", "strokes_changed"]),
        ("add_group", lambda s: s.add_group("handle"), ["group_added"]),
        ("rename_group", lambda s: s.rename_group(1, "rim"), ["group_changed"]),
        ("set_group_color", lambda s: s.set_group_color(1, "#123456"), ["group_changed"]),
        ("remove_group", lambda s: (s.delete_primitive(0), s.remove_group(0)), None),
        (
            "add_primitive new groups",
            lambda s: s.add_primitive("interpolate", [7, 8], name="skirt"),
            ["group_added", "group_added", "primitive_added"],
        ),
        (
            "add_primitive with its fit (one step)",
            lambda s: s.add_primitive("cylinder", [0], result=result),
            ["primitive_added"],
        ),
        ("set_primitive_result", lambda s: s.set_primitive_result(0, result), ["primitive_changed"]),
        (
            "update_primitive",
            lambda s: s.update_primitive(1, name="spout", params={"samples": 80}),
            ["primitive_changed"],
        ),
        ("update_primitive kind", lambda s: s.update_primitive(0, kind="plane"), ["primitive_changed"]),
        ("delete_primitive", lambda s: s.delete_primitive(0), ["primitive_removed"]),
    ]


@pytest.mark.parametrize("name, command, types", _commands(), ids=[c[0] for c in _commands()])
def test_undo_redo_restores_exact_state(session, name, command, types):
    s = session
    s.set_primitive_result(1, FitResult(kind="extrude", ok=False, reason="too few points"))
    before = state(s)
    before_strokes = s.strokes
    rec = Recorder(s)
    command(s)
    if types is not None:
        assert [t for t in rec.types if t not in ("undo_changed", "dirty_changed")] == types
    assert "undo_changed" in rec.types
    after = state(s)
    assert after != before
    assert s.can_undo and s.undo_text

    n_commands = 2 if name == "remove_group" else 1
    for _ in range(n_commands):
        assert s.undo()
    assert state(s) == before
    # the very same stroke objects come back, in place (views may key on identity)
    assert all(a is b for a, b in zip(s.strokes, before_strokes, strict=True))
    assert s.can_redo and s.redo_text
    for _ in range(n_commands):
        assert s.redo()
    assert state(s) == after
    assert not s.can_redo


def test_event_indices_mirror_the_list(session):
    """Applying the fine-grained events to a copy reproduces the model's list."""
    s = session
    mirror = list(s.strokes)

    def on_event(e):
        if e.type == "stroke_added":
            mirror.insert(e.index, e.stroke)
        elif e.type == "stroke_removed":
            assert mirror.pop(e.index) is e.stroke

    s.events.connect(on_event, types=["stroke_added", "stroke_removed"])
    rng = np.random.default_rng(3)
    s.add_stroke(make_stroke(rng), index=2)
    s.erase_strokes([0, 2, 4])
    s.undo()
    s.clear_group(0)
    s.undo()
    s.undo()
    s.redo()
    assert mirror == list(s.strokes)


def test_payloads(session):
    s = session
    rec = Recorder(s)
    s.rename_group(1, "rim")
    (e,) = [e for e in rec.events if e.type == "group_changed"]
    assert e.group.id == 1 and e.group.name == "rim" and e.changes == ("name",) and e.source is s
    rec.clear()
    s.erase_strokes([1, 3])
    (e,) = [e for e in rec.events if e.type == "strokes_changed"]
    assert e.indices == (1, 3)
    assert [e.index for e in rec.events if e.type == "stroke_removed"] == [3, 1]
    rec.clear()
    r = FitResult(kind="cylinder", ok=True)
    s.set_primitive_result(0, r)
    (e,) = [e for e in rec.events if e.type == "primitive_changed"]
    assert e.index == 0 and e.primitive.result is r and e.changes == ("result",)


def test_erase_nothing_is_no_command(session):
    rec = Recorder(session)
    assert session.erase_strokes(lambda st: False) == []
    assert session.clear_group(99) == []
    assert rec.types == [] and not session.can_undo
    with pytest.raises(IndexError):
        session.erase_strokes([10])


def test_validation_on_add(session):
    s = session
    before = state(s)
    with pytest.raises(InputError, match="unknown primitive kind"):
        s.add_primitive("pyramid", [0])
    with pytest.raises(InputError, match="profile curve, path curve"):
        s.add_primitive("extrude", [0])
    with pytest.raises(InputError):
        s.update_primitive(0, kind="extrude")  # one group is not enough for extrude
    with pytest.raises(TypeError):
        s.update_primitive(0, visible=False)
    with pytest.raises(ValueError, match="used by primitive"):
        s.remove_group(0)
    with pytest.raises(InputError):
        s.set_group_color(0, "blue")
    with pytest.raises(ValueError, match="exists"):
        s.add_group(id=1)
    assert state(s) == before and not s.can_undo


def test_update_primitive_kind_and_groups_together(session):
    s = session
    s.update_primitive(0, kind="interpolate", groups=[0, 9])
    assert s.primitives[0].kind == "interpolate" and s.primitives[0].groups == (0, 9)
    assert 9 in s.groups
    s.undo()
    assert s.primitives[0].kind == "cylinder" and 9 not in s.groups


def test_remove_group_brings_strokes_back_in_place(session):
    s = session
    s.delete_primitive(1)  # frees groups 1 and 2
    before = state(s)
    removed = s.remove_group(1)
    assert removed == [2] and 1 not in s.groups and s.strokes_of_group(1) == []
    s.undo()
    assert state(s) == before


def test_redo_brings_back_the_same_new_group(session):
    s = session
    rng = np.random.default_rng(2)
    s.add_stroke(make_stroke(rng, group=9))
    g9 = s.groups[9]
    s.undo()
    assert s.group(20).color == g9.color  # a new pen takes the free palette colour ...
    s.redo()  # ... but the redone stroke's group is as it was
    assert s.groups[9] is g9


def test_erase_with_mask(session):
    s = session
    mask = np.array([True, False, False, True])
    assert s.erase_strokes(mask) == [0, 3]
    assert [st.image for st in s.strokes] == ["b.jpg", "a.jpg"]
    with pytest.raises(IndexError):
        s.erase_strokes(np.array([True]))


def test_redo_after_implicit_group_creation(session):
    """An undone command whose group was re-created by group() still undoes cleanly."""
    s = session
    rng = np.random.default_rng(1)
    s.add_stroke(make_stroke(rng, group=7))
    s.undo()
    pen = s.group(7)  # the user picks pen 7 again
    s.redo()
    s.undo()
    assert s.groups[7] == pen  # the pen group existed before the redo


# --------------------------------------------------------------------------- dirty


def test_dirty_follows_history(session):
    s = session
    rec = Recorder(s)
    assert not s.dirty
    s.rename_group(0, "body")
    assert s.dirty
    s.undo()
    assert not s.dirty  # back at the saved state
    s.redo()
    assert s.dirty
    s.mark_saved()
    assert not s.dirty
    s.undo()
    assert s.dirty  # saved state is ahead, in the redo stack
    s.redo()
    assert not s.dirty
    assert [e.value for e in rec.events if e.type == "dirty_changed"] == [True, False, True, False, True, False]


def test_dirty_lost_branch_and_results(session):
    s = session
    s.rename_group(0, "body")
    s.mark_saved()
    s.undo()
    s.rename_group(0, "other")  # the saved state is on a discarded branch
    assert s.dirty
    s.undo()
    assert s.dirty  # "group 0" is not what was saved ("body")
    s.mark_saved()
    # a (re-)fit is undoable but results are not saved: no unsaved changes
    s.set_primitive_result(0, FitResult(kind="cylinder", ok=True))
    assert not s.dirty and s.can_undo and s.undo_text.startswith("Fit")
    s.undo()
    assert not s.dirty and s.primitives[0].result is None


def test_visibility_not_undoable_but_dirty(session):
    s = session
    rec = Recorder(s)
    s.set_group_visible(1, False)
    s.set_primitive_visible(0, False)
    assert not s.groups[1].visible and not s.primitives[0].visible
    assert not s.can_undo and s.dirty
    assert rec.types == ["group_changed", "dirty_changed", "primitive_changed"]
    s.mark_saved()
    assert not s.dirty


def test_history_limit_and_dirty():
    s = Session(history_limit=3)
    for g in range(5):
        s.add_group(f"g{g}")
    assert len(s.groups) == 5
    while s.undo():
        pass
    assert sorted(s.groups) == [0, 1]  # only 3 steps were kept
    assert s.dirty  # the saved (empty) state is out of reach
    s.mark_saved()
    assert not s.dirty


def test_replace_resets(session):
    rng = np.random.default_rng(4)
    other = Session([make_stroke(rng, group=4)], path="other.json")
    rec = Recorder(session)
    session.replace(other)
    assert rec.types[0] == "reset" and "undo_changed" in rec.types
    assert len(session.strokes) == 1 and sorted(session.groups) == [4]
    assert not session.can_undo and not session.dirty and str(session.path) == "other.json"


# --------------------------------------------------------------------------- events


def test_failing_callback_is_logged_and_others_still_run(session, caplog):
    s = session
    seen = []

    def broken(e):
        raise RuntimeError("view bug")

    s.events.connect(broken)
    s.events.connect(lambda e: seen.append(e.type))
    with caplog.at_level(logging.ERROR, logger="sketchfit.session.events"):
        s.rename_group(0, "body")
    assert "group_changed" in seen
    assert any("view bug" in (r.exc_text or "") or r.exc_info for r in caplog.records)
    assert s.groups[0].name == "body" and s.can_undo
    s.undo()
    assert s.groups[0].name == "group 0"


def test_callback_cannot_reenter(session, caplog):
    s = session
    rng = np.random.default_rng(5)

    def reenter(e):
        if e.type == "stroke_added":
            s.add_stroke(make_stroke(rng))

    s.events.connect(reenter)
    with caplog.at_level(logging.ERROR):
        s.add_stroke(make_stroke(rng))
    assert len(s.strokes) == 5  # the nested add was refused, not half-done
    assert any("event callbacks" in str(r.exc_info[1]) for r in caplog.records if r.exc_info)
    s.undo()
    assert len(s.strokes) == 4


def test_emitter_connect_filter_disconnect_weak():
    em = EventEmitter()
    got = []

    class View:
        def on(self, e):
            got.append(("view", e.type))

    v = View()
    em.connect(v.on, types="reset")
    f = em.connect(lambda e: got.append(("f", e.type)))
    em.emit(Event("reset"))
    em.emit(Event("undo_changed"))
    assert got == [("view", "reset"), ("f", "reset"), ("f", "undo_changed")]
    em.disconnect(f)
    del v
    gc.collect()
    em.emit(Event("reset"))  # the view is gone: no call, no error
    assert len(got) == 3 and len(em) == 0
    with pytest.raises(ValueError):
        em.connect(print, types="strok_added")
    with pytest.raises(ValueError):
        em.emit(Event("nope"))
    assert "stroke_added" in EVENT_TYPES and len(EVENT_TYPES) == 12
