"""The workspace: a scene, its session, and everything the window does with them, with no screen.

A :class:`Workspace` holds the scene and its selection contexts (the whole cloud's and the
level-of-detail one's), the session (one object for the workspace's lifetime: opening a file
calls ``session.replace``), the current photo and pen, the live selection, which fits are stale
or running, the closure result, and the autosave's timing.  It runs every job through an
injected :class:`~sketchfit.app.runner.Runner` and tells views what changed through
:attr:`Workspace.events` (:mod:`sketchfit.app.events`); it never calls into a widget.  The
window (:mod:`sketchfit.gui.main_window`) lays out the widgets and wires them to it; the tests
drive it with :class:`~sketchfit.app.runner.SyncRunner`.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sketchfit.app import jobs
from sketchfit.app.events import WorkspaceEvents
from sketchfit.app.live_selection import LiveSelection
from sketchfit.app.lod import LOD_POINTS, display_subsets
from sketchfit.app.long_work import LongWork
from sketchfit.app.messages import describe_result, fit_failure, kind_label
from sketchfit.app.runner import Handle, Runner
from sketchfit.app.staleness import FitRecords
from sketchfit.errors import Cancelled, InputError
from sketchfit.kinds import CURVE_KINDS
from sketchfit.session import (
    Primitive,
    Session,
    Stroke,
    discard_autosave,
    find_autosave,
    load_autosave,
    save_autosave,
    save_session,
)
from sketchfit.session.erase import erase_from_strokes

if TYPE_CHECKING:
    from sketchfit.closure import ClosureResult
    from sketchfit.scene import Scene
    from sketchfit.selection import SelectionContext

__all__ = ["Workspace", "scene_root_for", "AUTOSAVE_MS", "AUTOSAVE_MAX_WAIT"]

#: Delay after a change before the autosave is written.
AUTOSAVE_MS = 4000
#: While changes keep coming, the autosave waits at most this many autosave delays after the first one.
AUTOSAVE_MAX_WAIT = 3


def scene_root_for(path: Path) -> Path:
    """The scene folder for a file the user picked inside a COLMAP model (cameras.txt, ...)."""
    path = Path(path)
    if path.suffix.lower() == ".nvm" or path.is_dir():
        return path
    d = path.parent
    # scene/sparse/0/cameras.txt -> scene ; scene/sparse/cameras.txt -> scene
    for _ in range(3):
        if d.name == "sparse" or d.parent.name == "sparse":
            d = d.parent if d.name != "sparse" else d
            return d.parent
        d = d.parent
    return path.parent


class Workspace(LongWork):
    """One scene and its session, with the live selection, fits, jobs and autosave.

    Parameters
    ----------
    runner : Runner
        Runs the jobs (loading, selection, fitting, closure, export, ...).
    ask_recovery : callable(Path) -> bool, optional
        Asked whether to recover an autosave found on opening (default: no).
    defer : callable(callable), optional
        Runs a callable soon, once the current change is complete (the window: on the next
        event-loop turn, so that one command's events cost one re-selection); default: now.
    autosave_ms : int
        Delay after a change before the autosave is due.
    closure_depth : int
        Poisson depth of the closure.
    lod_points : int
        Size of the level-of-detail cloud the pen lift previews the selection on.
    clock : callable() -> float
        Seconds, for the autosave's timing (tests pass a fake one).

    Attributes
    ----------
    events : WorkspaceEvents
    session : Session
    scene : Scene or None
    scene_path : Path or None
    context, lod_context : SelectionContext or None
        The selection caches of the whole cloud and of the level-of-detail cloud.
    display : ((k,) int64, (m,) int64 or None) or None
        The points the 3D view draws at rest and at the level of detail.
    selection : LiveSelection
    records : FitRecords
        The strokes each fit was made from (:meth:`stale`).
    fitting : set of int
        Primitives being re-fitted now.
    tasks : dict of str to Handle or None
        The long jobs running (``close``, ``texture``, ``reconstruct``, ``densify``).
    running : dict of str to (text, with progress)
        What is running, for the status bar.
    """

    def __init__(
        self,
        runner: Runner,
        *,
        ask_recovery: Callable[[Path], bool] | None = None,
        defer: Callable[[Callable[[], Any]], Any] | None = None,
        autosave_ms: int = AUTOSAVE_MS,
        closure_depth: int = 8,
        lod_points: int = LOD_POINTS,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.runner = runner
        self.events = WorkspaceEvents(self)
        self.session = Session()
        self.ask_recovery = ask_recovery or (lambda path: False)
        self._defer = defer or (lambda fn: fn())
        self.autosave_ms = int(autosave_ms)
        self.closure_depth = int(closure_depth)
        self.lod_points = int(lod_points)
        self.clock = clock
        #: Dense stereo settings for densify (None: densify_scene's defaults).
        self.densify_resolution: int | None = None
        self.densify_neighbours: int | None = None
        self.scene: Scene | None = None
        self.scene_path: Path | None = None
        self.context: SelectionContext | None = None
        self.lod_scene: Scene | None = None
        self.lod_context: SelectionContext | None = None
        self.display: tuple | None = None
        self.current_group = 0
        self.frame_index = 0
        self.closed_result: ClosureResult | None = None
        self.records = FitRecords()
        self.fitting: set[int] = set()
        self.tasks: dict[str, Handle | None] = {}  # (None: submitted, its handle not returned yet)
        self.running: dict[str, tuple[str, bool]] = {}
        self.selection = LiveSelection(self)
        self.last_fit_error: str | None = None
        self.last_fit_advice = ""
        self.last_autosave: Path | None = None
        self.last_autosave_time: float | None = None
        self.load_s: float | None = None
        self._autosave_due: float | None = None
        self._selection_dirty = self._flush_pending = self._closed = False
        self._serial = itertools.count()
        self.session.events.connect(self._on_session_event)

    # ================================================================== small helpers

    def status(self, text: str, ms: int = 5000) -> None:
        self.events.emit("status", text=text, value=ms)

    def notice(self, text: str, kind: str = "error", advice: str = "") -> None:
        self.events.emit("notice", text=text, kind=kind, advice=advice)

    def error(self, title: str, text: str) -> None:
        self.events.emit("error", title=title, text=text)

    def pen_name(self, gid: int) -> str:
        g = self.session.groups.get(int(gid))
        return g.name if g is not None and g.name else f"pen {gid}"

    @property
    def scene_name(self) -> str:
        p = self.scene_path
        return "" if p is None else (p.name if p.name not in ("", ".") else str(p))

    @property
    def current_image(self) -> str | None:
        return None if self.scene is None else self.scene.views[self.frame_index].name

    # ================================================================== session events

    def _on_session_event(self, ev) -> None:
        t = ev.type
        if t == "dirty_changed":
            if ev.value:
                self._schedule_autosave()
            return
        if t == "undo_changed":
            return
        # Every change of an unsaved session is autosaved a few seconds after it (not only the first
        # after a save): strokes, pens, primitives, and the fits (recovery shows what was on screen).
        if self.session.dirty:
            self._schedule_autosave()
        groups = self.session.groups
        if t in ("group_removed", "reset") and self.current_group not in groups and groups:
            self.current_group = min(groups)
            self.events.emit("pen_changed", group=self.current_group)
        if t in ("strokes_changed", "reset") or (t == "group_changed" and "visible" not in ev.changes):
            self._selection_dirty = True
            if not self._flush_pending:
                self._flush_pending = True
                self._defer(self._flush)

    def _flush(self) -> None:
        self._flush_pending = False
        if self._selection_dirty and not self._closed:
            self._selection_dirty = False
            self.selection.request()

    # ================================================================== opening

    def open_scene(self, scene_path, session_path=None) -> Handle:
        """Load a scene (and a session) through the runner.

        A broken scene emits ``load_failed`` and leaves the current scene open; a broken
        session is reported (``error``) and the scene opens with an empty session.
        """
        scene_path = Path(scene_path)
        session_path = None if session_path is None else Path(session_path)
        self._set_running("load", f"Opening {scene_path.name}…")
        task = self.runner.submit("load", jobs.load, scene_path, session_path)
        task.finished.connect(lambda r: self.install(scene_path, session_path, *r))
        task.failed.connect(lambda e, tb: self._load_failed(scene_path, e))
        task.done.connect(lambda: self._set_running("load", None))
        return task

    def _load_failed(self, path: Path, e: BaseException) -> None:
        msg = str(e) if isinstance(e, (InputError, OSError)) else f"{path}: {type(e).__name__}: {e}"
        self.error("Cannot open the scene", msg)
        self.status(f"Could not open {path}", 8000)
        self.events.emit("load_failed", text=msg)

    def install(
        self, scene_path, session_path, scene, session: Session | None = None, error=None, keep_session: bool = False
    ) -> None:
        """Show a loaded scene with ``session`` (None: an empty one; ``error``: why the session
        could not be read); ``keep_session`` swaps only the scene (same photos, new cloud)."""
        t0 = time.perf_counter()
        self.selection.reset()
        self.scene, self.scene_path = scene, Path(scene_path)
        self.context = jobs.make_context(scene)
        self._set_closed(None)
        self.display = display_subsets(len(scene.points), lod_points=self.lod_points)
        lod = self.display[1]
        if lod is not None:
            nrm = scene.normals[lod] if scene.normals is not None else None
            self.lod_scene = scene.with_cloud(scene.points[lod], scene.colors[lod], nrm)
            self.lod_context = jobs.make_context(self.lod_scene, visibility_from=self.context)
        else:
            self.lod_scene = self.lod_context = None
        self.events.emit("scene_changed", value=keep_session)
        if keep_session:
            # The photos and the session did not change: keep the frame, the strokes and the undo
            # history; the primitives are refitted on the new cloud.
            self.set_frame(max(self.frame_index, 0))
            self.selection.request()
            self.status(
                f"Reloaded {self.scene_name}: {len(scene.points):,} "
                f"{'dense' if getattr(scene, 'dense', False) else 'sparse'} points",
                8000,
            )
            self.load_s = time.perf_counter() - t0
            self.fit_all()
            self.events.emit("scene_loaded")
            return
        new = session if session is not None else Session(path=None)
        if session is None and session_path is not None and error is None:
            new.path = Path(session_path)
        self.session.replace(new)
        if error is not None:
            self.error("Cannot open the session", str(error))
        self._offer_recovery()
        self.ensure_group()
        self.frame_index = -1
        self.set_frame(self._first_marked_frame())
        self.status(
            f"Opened {self.scene_name}: {len(scene.image_names)} photos, {len(scene.points):,} points"
            + (f", {len(self.session.strokes)} strokes" if self.session.strokes else ""),
            6000,
        )
        self.load_s = time.perf_counter() - t0
        self.fit_unfitted()
        self.events.emit("scene_loaded")

    def open_session(self, path) -> Handle | None:
        """Open a session file on the current scene (validated against its photos)."""
        if self.scene is None:
            self.error("No scene", "Open a scene first (Ctrl+O), then its session.")
            return None
        path = Path(path)
        self._set_running("load", f"Opening {path.name}…")
        task = self.runner.submit("load-session", jobs.load_session_for, self.scene, path)
        task.finished.connect(self.install_session)
        task.failed.connect(
            lambda e, tb: self.error(
                "Cannot open the session", str(e) if isinstance(e, (InputError, OSError)) else f"{path}: {e}"
            )
        )
        task.done.connect(lambda: self._set_running("load", None))
        return task

    def install_session(self, session: Session) -> None:
        """Put ``session`` on the current scene (recovery offered, unfitted primitives fitted)."""
        self.selection.reset()
        self._set_closed(None)
        self.session.replace(session)
        self._offer_recovery()
        self.ensure_group()
        self.set_frame(self._first_marked_frame())
        self.status(f"Opened {session.path.name if session.path else 'session'}", 5000)
        self.fit_unfitted()

    def _first_marked_frame(self) -> int:
        assert self.scene is not None  # (called once a scene is installed)
        marked = set(self.session.marked_images())
        return next((i for i, n in enumerate(self.scene.image_names) if n in marked), 0)

    # ================================================================== autosave, recovery, saving

    def _schedule_autosave(self) -> None:
        """Due a few seconds after the last change; while changes keep coming (a long drawing
        session), at the latest a few delays after the first unsaved one."""
        now = self.clock()
        if self._autosave_due is None:
            self._autosave_due = now + AUTOSAVE_MAX_WAIT * self.autosave_ms / 1000.0
        remaining_ms = int(max(0.0, self._autosave_due - now) * 1000)
        self.events.emit("autosave_scheduled", value=min(self.autosave_ms, remaining_ms))

    def autosave(self) -> Path | None:
        """Write the autosave now (when it is due), with the primitives' fits and which are
        stale, so that a recovery brings back exactly what was on screen."""
        self._autosave_due = None
        if not self.session.dirty or self.scene_path is None:
            return None
        try:
            path = save_autosave(self.session, scene=self.scene_path, stale=self.stale())
        except (OSError, ValueError) as e:
            self.notice(f"Autosave failed: {e}. Save the session (Ctrl+S) to keep your work.")
            return None
        self.last_autosave = path
        self.last_autosave_time = time.time()
        return path

    def _offer_recovery(self) -> None:
        path = find_autosave(self.session.path, scene=self.scene_path)
        if path is None:
            return
        try:
            if self.ask_recovery(path):
                self.recover(path)
            else:
                self.discard_autosaves()
        except InputError as e:
            self.error("Cannot recover the autosave", str(e))

    def recover(self, path) -> int:
        """Take the autosave ``path`` as the session; returns how many fits came back.

        The fits come back as they were on screen (not re-fitted: the numbers stay); one whose
        strokes had changed before the autosave stays stale until it is fitted again.
        """
        rec = load_autosave(path, self.session.path)
        n_kept = 0
        for p in rec.primitives:
            r = p.result
            if r is not None:
                n_kept += 1
                stale = r.extra.pop("stale_at_autosave", False)
                self.records.record(r, None if stale else [s for s in rec.strokes if s.group in p.groups])
        self.session.replace(rec)
        self.session.mark_modified()
        kept = f"; {n_kept} fit{'s' if n_kept != 1 else ''} as they were" if n_kept else ""
        self.notice(f"Recovered the autosaved work (not saved yet){kept}. Save it with Ctrl+S.", kind="info")
        return n_kept

    def discard_autosaves(self) -> None:
        try:
            if self.session.path:
                discard_autosave(self.session.path, scene=self.scene_path)
            discard_autosave(None, scene=self.scene_path)
        except OSError:
            pass

    def save_to(self, path) -> bool:
        """Write the session atomically to ``path``; on failure nothing is lost and it stays dirty."""
        old_path = self.session.path
        try:
            save_session(self.session, path)
        except (OSError, ValueError, InputError) as e:
            self.error("Cannot save", f"{path}: {e}")
            return False
        self._autosave_due = None
        self.events.emit("autosave_scheduled", value=None)
        for target in {old_path, self.session.path} - {None}:
            try:
                discard_autosave(target, scene=self.scene_path)
            except OSError:
                pass
        self.discard_autosaves()
        self.events.emit("saved", text=str(path))
        self.status(f"Saved {path}", 4000)
        return True

    # ================================================================== photos and pens

    def set_frame(self, i: int) -> None:
        """Turn to photo ``i`` (clipped to the scene's), and warm its selection data."""
        if self.scene is None or not self.scene.views:
            return
        i = int(np.clip(i, 0, len(self.scene.views) - 1))
        self.frame_index = i
        self.events.emit("frame_changed", index=i)
        self.selection.warm(self.scene.views[i].name)

    def step_frame(self, step: int) -> None:
        """The next (``step`` 1) or previous (-1) photo."""
        self.set_frame(self.frame_index + step)

    def ensure_group(self) -> None:
        """There is a pen, and the current one exists."""
        if not self.session.groups:
            self.session.group(0)
        if self.current_group not in self.session.groups:
            self.current_group = min(self.session.groups)
        self.events.emit("pen_changed", group=self.current_group)

    def set_current_group(self, gid: int) -> None:
        if gid not in self.session.groups:
            return
        self.current_group = int(gid)
        self.events.emit("pen_changed", group=self.current_group)
        self.selection.request()

    def pick_pen(self, k: int) -> None:
        """Make the ``k``-th pen (1-based, in id order) current, if there is one."""
        ids = sorted(self.session.groups)
        if 0 < k <= len(ids):
            self.set_current_group(ids[k - 1])

    def clear_pen(self) -> None:
        """Erase every stroke of the current pen (undoable)."""
        self.session.clear_group(self.current_group)

    def new_group(self) -> int:
        """A new pen in the next colour, made current; returns its id."""
        g = self.session.add_group()
        self.set_current_group(g.id)
        return g.id

    def shown_strokes(self, image: str | None) -> list[tuple[int, Stroke]]:
        """``(index, stroke)`` of the strokes drawn on ``image`` by visible pens."""
        groups = self.session.groups
        return [
            (i, s)
            for i, s in enumerate(self.session.strokes)
            if s.image == image and groups.get(s.group) is not None and groups[s.group].visible
        ]

    def add_stroke(self, image: str | None, points: np.ndarray, pressure, width: float) -> Stroke | None:
        """A stroke of the current pen on ``image`` (points (n, 2) in photo pixels)."""
        if self.scene is None or not image:
            return None
        self.selection.pen_lifted()
        self.session.group(self.current_group)
        stroke = Stroke(image, self.current_group, float(width), points, pressure)
        self.session.add_stroke(stroke)
        return stroke

    def erase(self, image: str | None, points: np.ndarray, radius: float) -> tuple[int, int]:
        """Erase the ink under the path ``points`` (photo pixels) on ``image``, leaving the rest of
        each stroke; returns (strokes erased whole, strokes cut)."""
        cuts = erase_from_strokes(self.shown_strokes(image), points, radius)
        if not cuts:
            return 0, 0
        self.selection.pen_lifted()
        self.session.cut_strokes(cuts)
        gone = sum(1 for v in cuts.values() if not v)
        cut = len(cuts) - gone
        what = ", ".join(
            t
            for t in (f"{gone} stroke{'s' if gone > 1 else ''} erased" if gone else "", f"{cut} cut" if cut else "")
            if t
        )
        self.status(f"Eraser on {image}: {what} (Ctrl+Z undoes)", 3000)
        return gone, cut

    # ================================================================== fitting

    def _strokes_of(self, groups: Iterable[int]) -> list[Stroke]:
        groups = set(groups)
        return [s for s in self.session.strokes if s.group in groups]

    def stale(self) -> set[int]:
        """The primitives whose strokes changed after their fit."""
        return {
            i
            for i, p in enumerate(self.session.primitives)
            if p.result is not None and self.records.is_stale(p.result, self._strokes_of(p.groups))
        }

    def fit(self, kind: str, second: int | None = None) -> Handle | None:
        """Fit ``kind`` to the current pen (and ``second`` for the two-curve kinds).

        The primitive is added only when the fit succeeds; a failed fit is reported
        (``fit_failed``, ``notice``) and changes nothing.
        """
        if self.scene is None:
            return None
        g = self.current_group
        groups = [g]
        if kind in CURVE_KINDS:
            if second is None or second == g:
                self._fit_failed(kind, "pick a second pen for a two-curve kind (the 'with' box)")
                return None
            groups.append(int(second))
        missing = [x for x in groups if not self.session.strokes_of_group(x)]
        if missing:
            self._fit_failed(kind, f"{self.pen_name(missing[0])} has no strokes: draw on the photos first")
            return None
        snap = jobs.snapshot(self.session, Primitive(kind=kind, groups=tuple(groups)))
        return self._start_fit(kind, groups, snap, len(snap.primitives) - 1, None)

    def refit(self, index: int) -> Handle | None:
        """Fit primitive ``index`` again on the current strokes (its result is replaced on success)."""
        if self.scene is None or not 0 <= index < len(self.session.primitives):
            return None
        p = self.session.primitives[index]
        return self._start_fit(p.kind, list(p.groups), jobs.snapshot(self.session), index, p)

    def fit_all(self) -> list:
        """Fit every primitive of the session again."""
        return [self.refit(i) for i in range(len(self.session.primitives))]

    def fit_unfitted(self) -> list:
        """Fit the primitives that have no result yet (a recovered autosave brings its fits back
        as they were, and those are not re-fitted)."""
        return [self.refit(i) for i, p in enumerate(self.session.primitives) if p.result is None]

    def _start_fit(self, kind, groups, snap, index, existing) -> Handle:
        key = f"fit{next(self._serial)}"
        self._set_running(key, f"Fitting {kind_label(kind).lower()}…")
        if existing is not None:
            self.fitting.add(index)
            self.events.emit("fit_state_changed")
        strokes = self._strokes_of(groups)

        def done() -> None:
            self._set_running(key, None)
            self.fitting.discard(index)
            self.events.emit("fit_state_changed")

        task = self.runner.submit(
            "fit", jobs.fit, self.scene, snap, index, self.context, with_progress=True, heavy=True
        )
        task.finished.connect(lambda r: self._on_fit(kind, groups, index, existing, strokes, r))
        task.failed.connect(lambda e, tb: self._on_fit(kind, groups, index, existing, strokes, e))
        task.done.connect(done)
        return task

    def _on_fit(self, kind, groups, index, existing, strokes, result) -> None:
        if isinstance(result, BaseException):
            if isinstance(result, Cancelled):
                self.status("Fit cancelled", 4000)
                return
            reason = str(result) if isinstance(result, InputError) else f"{type(result).__name__}: {result}"
            self._fit_failed(kind, reason, groups=groups)
            self.events.emit("fit_done", index=-1, result=None)
            return
        if not result.ok:
            self._fit_failed(
                kind, result.reason or "the fit failed", groups=groups, advice=(result.extra or {}).get("advice", "")
            )
            self.events.emit("fit_done", index=-1, result=result)
            return
        i: int | None
        if existing is None:
            # One undo step for the whole fit: the primitive arrives with its result.
            self.records.record(result, strokes)
            i = self.session.add_primitive(kind, groups, result=result)
        else:
            prims = self.session.primitives
            i = index if index < len(prims) and prims[index] is existing else None
            if i is None:  # the primitive was edited or deleted meanwhile: find it again
                i = next((k for k, q in enumerate(prims) if q.kind == kind and list(q.groups) == groups), None)
            if i is None:
                self.status("The primitive was deleted while it was being fitted", 5000)
                return
            self.records.record(result, strokes)
            self.session.set_primitive_result(i, result)
        text, _ = describe_result(self.session.primitives[i])
        self.status(f"{kind_label(kind)}: {text}", 8000)
        self.events.emit("fit_state_changed")
        self.events.emit("fit_done", index=i, result=result)

    def _fit_failed(self, kind: str, reason: str, groups=(), advice: str = "") -> None:
        head, text, advice = fit_failure(kind, reason, list(groups), self.pen_name, advice)
        self.last_fit_error = f"{head}: {text}"
        self.last_fit_advice = advice
        self.notice(f"{head} was not fitted: {text}", kind="error", advice=advice)
        self.status(f"{head}: fit failed (see the message above)", 6000)
        self.events.emit("fit_failed", title=head, text=text, advice=advice)

    def delete_primitive(self, index: int) -> None:
        if 0 <= index < len(self.session.primitives):
            p = self.session.delete_primitive(index)
            self.status(f"Deleted {p.label} (Ctrl+Z brings it back)", 4000)

    def shutdown(self) -> None:
        """Start nothing more (the runner's owner cancels and waits for what runs)."""
        self._closed = True
        self.selection.reset()
