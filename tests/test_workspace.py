"""The workspace without a window: what the sketching window does, driven by a synchronous runner.

On the bundled example (examples/postbox, copied): opening a scene and its session, a stroke's
live selection (the level-of-detail preview, then the whole cloud; the cache on undo and redo),
fitting and staleness, failures said in the window's terms, the autosave's timing and content,
and recovery without re-fitting.  No Qt is imported here.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sketchfit.app import SyncRunner, Workspace, jobs
from sketchfit.app.messages import fit_failure
from sketchfit.app.runner import Latest
from sketchfit.app.staleness import FitRecords
from sketchfit.errors import Cancelled
from sketchfit.session.fits import fits_path
from tests.conftest import EXAMPLE


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("workspace") / "postbox"
    shutil.copytree(EXAMPLE, d)
    return d


@pytest.fixture(scope="module")
def scene(scene_dir):
    return jobs.load(scene_dir)[0]


@pytest.fixture(scope="module")
def body_strokes(scene_dir) -> list[dict]:
    """The example session's strokes of its first pen (the post box's body, a cylinder)."""
    d = json.loads((scene_dir / "session.json").read_text())
    g = d["primitives"][0]["groups"][0]
    return [s for s in d["strokes"] if s["group"] == g]


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    """Autosaves of unsaved sessions go to $XDG_CACHE_HOME: a fresh one per test."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


class Recorder:
    """Every event a workspace emits."""

    def __init__(self, ws: Workspace):
        self.events = []
        ws.events.connect(self.events.append)

    def clear(self) -> None:
        self.events.clear()

    def of(self, *types: str) -> list:
        return [e for e in self.events if e.type in types]

    def types(self) -> list[str]:
        return [e.type for e in self.events]

    def selections(self) -> list[str]:
        return [
            e.type for e in self.of("selection_preview", "selection_shown", "selection_cleared", "selection_failed")
        ]


def make(scene_dir=None, scene=None, **kw):
    runner = kw.pop("runner", None) or SyncRunner()
    ws = Workspace(runner, **kw)
    rec = Recorder(ws)
    if scene is not None:
        ws.install(scene_dir, None, scene)
    return ws, runner, rec


def draw(ws: Workspace, stroke: dict):
    """Turn to the stroke's photo and draw it with the current pen."""
    ws.set_frame(ws.scene.image_names.index(stroke["image"]))
    return ws.add_stroke(ws.current_image, np.asarray(stroke["points"], float), None, float(stroke["width"]))


# ----------------------------------------------------------------------------- opening


def test_open_scene_and_session_fits_its_primitives(scene_dir):
    ws, runner, rec = make()
    ws.open_scene(scene_dir, scene_dir / "session.json")
    types = rec.types()
    assert types.index("scene_changed") < types.index("frame_changed") < types.index("scene_loaded")
    assert ws.session.path == scene_dir / "session.json" and ws.session.strokes and not ws.session.dirty
    assert ws.current_image in set(ws.session.marked_images()), "opens on a photo with strokes"
    assert ws.current_group in ws.session.groups
    # The session's primitives are fitted on opening, each once.
    assert runner.submitted[0] == "load"
    assert runner.submitted.count("fit") == len(ws.session.primitives) == 2
    assert [e.index for e in rec.of("fit_done")] == [0, 1]
    assert all(p.result is not None and p.result.ok for p in ws.session.primitives)
    assert ws.stale() == set() and not ws.busy and not ws.running


def test_broken_scene_is_reported_and_the_open_one_stays(scene_dir, scene, tmp_path):
    ws, runner, rec = make(scene_dir, scene)
    (tmp_path / "not_a_scene").mkdir()
    ws.open_scene(tmp_path / "not_a_scene")
    failed = rec.of("load_failed")
    assert failed and "not_a_scene" in failed[0].text
    assert rec.of("error")[-1].title == "Cannot open the scene"
    assert ws.scene is scene and ws.scene_path == scene_dir and not ws.busy


# ----------------------------------------------------------------------------- the live selection


def test_stroke_previews_on_the_lod_cloud_then_selects_all_and_undo_hits_the_cache(scene_dir, scene, body_strokes):
    ws, runner, rec = make(scene_dir, scene)
    lod = ws.display[1]
    assert lod is not None and len(lod) < len(scene.points)
    for k, st in enumerate(body_strokes[:2]):
        rec.clear()
        draw(ws, st)
        assert rec.selections() == ["selection_preview", "selection_shown"], f"stroke {k}"
        preview, full = rec.of("selection_preview", "selection_shown")
        assert preview.weights.shape == (len(lod),) and full.weights.shape == (len(scene.points),)
        assert full.count == full.result.n_selected > 100 and preview.result.n_selected > 10
        # The preview is the full selection on the level-of-detail points.
        assert (preview.result.mask == full.result.mask[lod]).mean() >= 0.99
        assert full.latency >= preview.latency >= 0
    assert ws.selection.count == full.count
    # Undo and redo: the selections of those strokes again, from the cache (no job runs).
    one_stroke = ws.selection.cache[next(iter(ws.selection.cache))]
    n = len(runner.submitted)
    rec.clear()
    ws.session.undo()
    assert rec.selections() == ["selection_shown"] and rec.of("selection_shown")[0].count == one_stroke[1]
    ws.session.redo()
    assert rec.selections() == ["selection_shown", "selection_shown"]
    assert rec.of("selection_shown")[-1].count == full.count
    assert runner.submitted[n:] == []
    # A new pen has no strokes: nothing is selected.
    rec.clear()
    ws.new_group()
    assert rec.selections() == ["selection_cleared"] and rec.of("pen_changed")


def test_requests_coalesce_while_a_selection_runs(scene_dir, scene, body_strokes):
    runner = SyncRunner(eager=False)
    ws, _, rec = make(runner=runner)
    ws.install(scene_dir, None, scene)
    runner.run_pending()
    st = body_strokes[0]
    ws.set_frame(ws.scene.image_names.index(st["image"]))
    for dx in (0.0, 3.0, 6.0):  # three strokes while the first preview waits
        ws.add_stroke(ws.current_image, np.asarray(st["points"], float) + dx, None, float(st["width"]))
    assert ws.busy and ws.running_text() == "Selecting…"
    runner.run_pending()
    prev = ws.selection.previewer
    assert prev.requested == 3 and prev.ran == 2, "the first, then only the newest waiting one"
    assert ws.selection.selector.ran == 1, "the full selection of the superseded strokes never starts"
    shown = rec.of("selection_shown")
    assert len(shown) == 1 and shown[0].result is ws.selection.cache[ws.selection.key][2]
    assert len(ws.selection.key[2]) == 3 and not ws.busy


# ----------------------------------------------------------------------------- fitting


def test_fit_then_a_new_stroke_makes_it_stale_and_export_writes_it(scene_dir, scene, body_strokes, tmp_path):
    ws, runner, rec = make(scene_dir, scene)
    for st in body_strokes[:2]:
        draw(ws, st)
    ws.fit("cylinder")
    done = rec.of("fit_done")[-1]
    assert done.index == 0 and done.result.ok, done.result.reason
    assert abs(float(done.result.params["radius"]) - 0.25) < 0.01
    assert ws.session.primitives[0].result is done.result and ws.session.undo_text == "Fit cylinder"
    assert rec.of("status")[-1].text.startswith("Cylinder: r = ")
    assert ws.stale() == set()
    draw(ws, body_strokes[2])
    assert ws.stale() == {0}, "a stroke of its pen after the fit"
    ws.session.undo()
    assert ws.stale() == set(), "the strokes it was fitted on again"
    ws.session.redo()
    assert ws.stale() == {0}
    # Re-fitting runs with "fitting" shown, and clears the mark.
    states = []
    ws.events.connect(lambda e: states.append(set(ws.fitting)), "fit_state_changed")
    ws.refit(0)
    assert states[0] == {0} and states[-1] == set()
    assert ws.stale() == set() and ws.session.primitives[0].result is rec.of("fit_done")[-1].result
    # Export: the FORMATS.md files of what is on screen.
    out = tmp_path / "export"
    ws.export_to(out)
    assert rec.of("export_done")[-1].text == str(out)
    report = json.loads((out / "report.json").read_text())
    assert [p["kind"] for p in report["primitives"]] == ["cylinder"]
    assert (out / "primitives" / "000_cylinder.ply").is_file()


def test_failed_fit_is_said_in_the_windows_terms(scene_dir, scene):
    ws, runner, rec = make(scene_dir, scene)
    v = ws.scene.views[0]
    ws.set_frame(0)
    # The top-left corner of the photo is empty sky: no cloud point projects under the stroke.
    xs = np.linspace(0.03, 0.08, 10) * v.camera.width
    ws.add_stroke(ws.current_image, np.column_stack([xs, np.full_like(xs, 0.03 * v.camera.height)]), None, 3.0)
    pen = ws.pen_name(ws.current_group)
    ws.fit("cylinder")
    assert rec.of("fit_done")[-1].index == -1 and not ws.session.primitives, "a failed fit adds nothing"
    notice = rec.of("notice")[-1]
    assert notice.kind == "error" and notice.text.startswith(f"Cylinder from {pen} was not fitted: ")
    assert "primitives[" not in notice.text and notice.text.count(pen) == 1
    assert "too few selected points" in notice.text and "draw more strokes" in notice.advice.lower()
    assert ws.last_fit_error.startswith(f"Cylinder from {pen}: ")
    assert rec.of("status")[-1].text == f"Cylinder from {pen}: fit failed (see the message above)"
    # Refused before any job: a two-curve kind without its second pen, a pen without strokes.
    n = len(runner.submitted)
    ws.fit("interpolate")
    assert "'with' box" in rec.of("fit_failed")[-1].advice
    ws.new_group()
    ws.fit("cylinder")
    failed = rec.of("fit_failed")[-1]
    assert "has no strokes" in failed.text and failed.advice == "draw on the photos with this pen first"
    assert runner.submitted[n:] == []


def test_fit_failure_names_pens_not_session_fields():
    names = {1: "body", 3: "wall"}.get
    head, text, advice = fit_failure("cylinder", "primitives[2]: group 3: too few selected points (4)", [3], names)
    assert (head, text) == ("Cylinder from wall", "too few selected points (4)") and "draw more strokes" in advice
    head, text, _ = fit_failure("extrude", "group 1 and group 3 do not meet", [1, 3], names)
    assert (head, text) == ("Extrude from body and wall", "body and wall do not meet")
    # The fitter's advice, when its reason ends with it too, is said once.
    _, text, advice = fit_failure(
        "plane",
        "primitives[0]: the points are curved: try a cylinder or an ellipsoid",
        [1],
        names,
        advice="try a cylinder or an ellipsoid",
    )
    assert (text, advice) == ("the points are curved", "try a cylinder or an ellipsoid")


# ----------------------------------------------------------------------------- autosave and recovery


def test_autosave_is_due_after_a_pause_or_a_few_delays_at_most(scene_dir, scene, tmp_path):
    now = [100.0]
    ws, runner, rec = make(scene_dir, scene, autosave_ms=500, clock=lambda: now[0])
    ws.set_frame(0)
    pts = np.array([[100.0, 100.0], [120.0, 110.0]])
    due = []
    ws.events.connect(lambda e: due.append(e.value), "autosave_scheduled")
    for t in (100.0, 100.4, 100.8, 101.2, 101.6):  # a change every 0.4 s: never a 0.5 s pause
        now[0] = t
        ws.add_stroke(ws.current_image, pts + t, None, 5.0)
    # Each change puts it off by a delay, but never past 3 delays after the first change.
    assert due[0] == 500 and due[-1] == 0 and min(due) == 0 and max(due) == 500
    assert [d for d in due if d < 500] == sorted((d for d in due if d < 500), reverse=True)
    assert ws.autosave() is not None and ws.last_autosave.is_file()
    now[0] = 200.0
    ws.add_stroke(ws.current_image, pts, None, 5.0)
    assert due[-1] == 500, "after an autosave, the next change starts a new wait"
    assert ws.save_to(tmp_path / "timing.json") and due[-1] is None and not ws.last_autosave.exists()


def test_recovery_brings_the_fits_back_without_refitting(scene_dir, scene, body_strokes, tmp_path):
    ws, runner, rec = make(scene_dir, scene)
    for st in body_strokes[:2]:
        draw(ws, st)
    ws.fit("cylinder")
    draw(ws, body_strokes[2])  # after the fit: stale
    path = ws.autosave()
    assert path is not None and ws.last_autosave == path and fits_path(path).is_file()
    saved = json.loads(path.read_text())
    assert len(saved["strokes"]) == 3 and [p["kind"] for p in saved["primitives"]] == ["cylinder"]
    # The window after a crash: a new workspace on the same scene is offered the autosave.
    asked = []
    ws2, runner2, rec2 = make(ask_recovery=lambda p: asked.append(p) or True)
    ws2.install(scene_dir, None, scene)
    assert asked == [path] and ws2.session.dirty
    assert "fit" not in runner2.submitted, "recovered fits are not re-fitted"
    assert [s.points.tolist() for s in ws2.session.strokes] == [s.points.tolist() for s in ws.session.strokes]
    r, r2 = ws.session.primitives[0].result, ws2.session.primitives[0].result
    assert r2.report_params() == r.report_params() and r2.rms == r.rms and r2.n_points == r.n_points
    assert ws2.stale() == {0}, "stale when autosaved: still stale"
    assert "Recovered" in rec2.of("notice")[-1].text and "1 fit as they were" in rec2.of("notice")[-1].text
    ws2.refit(0)
    assert ws2.stale() == set()
    # A fit that was not stale comes back not stale; declining a recovery discards the autosave.
    ws.session.undo()
    assert ws.stale() == set()
    path = ws.autosave()
    ws3, runner3, _ = make(ask_recovery=lambda p: True)
    ws3.install(scene_dir, None, scene)
    assert ws3.stale() == set() and ws3.session.primitives[0].result.ok and "fit" not in runner3.submitted
    ws4, _, _ = make(ask_recovery=lambda p: False)
    ws4.install(scene_dir, None, scene)
    assert not ws4.session.strokes and not path.exists()


# ----------------------------------------------------------------------------- the pieces


def test_sync_runner_reports_like_a_worker():
    r = SyncRunner()
    got = []
    h = r.submit("ok", lambda x, progress: progress.update(0.5, "half") or x * 2, 21, with_progress=True)
    h.finished.connect(got.append)  # connected after the job ran: still called
    h.done.connect(lambda: got.append("done"))
    assert got == [42, "done"]
    h = r.submit("bad", lambda: 1 / 0)
    h.failed.connect(lambda e, tb: got.append((type(e), "ZeroDivisionError" in tb)))
    assert got[-1] == (ZeroDivisionError, True)
    later = SyncRunner(eager=False)
    h = later.submit("slow", lambda progress: progress.update(1.0), with_progress=True)
    h.cancel()
    h.failed.connect(lambda e, tb: got.append(type(e)))
    assert later.run_pending() == 1 and got[-1] is Cancelled


def test_latest_runs_the_first_and_the_newest_request():
    r = SyncRunner(eager=False)
    lat = Latest(r, "x")
    out = []
    lat.result.connect(lambda key, value, s: out.append((key, value)))
    for k in range(4):
        lat.request(k, lambda k=k: k * 10)
    assert lat.busy
    r.run_pending()
    assert out == [(0, 0), (3, 30)] and not lat.busy


def test_fit_records_follow_the_result_not_its_id():
    from sketchfit.fitting.result import FitResult
    from sketchfit.session import Stroke

    a = Stroke("1.jpg", 0, 5.0, [[0.0, 0.0], [1.0, 1.0]])
    b = Stroke("1.jpg", 0, 5.0, [[5.0, 0.0], [6.0, 1.0]])
    recs = FitRecords()
    r = FitResult("cylinder", True)
    recs.record(r, [a])
    assert not recs.is_stale(r, [a]) and recs.is_stale(r, [a, b])
    assert not recs.is_stale(FitResult("cylinder", True), [b]), "another result has no record"
    del r
    assert len(recs) == 0, "the record goes with its result"
    r = FitResult("plane", True)
    recs.record(r, None)
    assert recs.is_stale(r, [a]), "recovered as stale: stale until re-fitted"
