"""The live selection: the current pen's points, re-selected whenever its strokes change.

On a cloud bigger than the 3D view's level of detail the pen lift first selects on the
level-of-detail points (tens of milliseconds, shown at once as a preview), then on the whole
cloud.  Requests are coalesced (:class:`~sketchfit.app.runner.Latest`: one job at a time, only
the newest waiting), and the last few full selections are cached by their strokes, so undo and
redo show a selection again without computing it.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from typing import TYPE_CHECKING, Any

from sketchfit.app import jobs
from sketchfit.app.runner import Latest
from sketchfit.errors import InputError

if TYPE_CHECKING:
    from sketchfit.app.workspace import Workspace

#: full selections kept for undo / redo / switching pens
CACHE_SIZE = 12


class LiveSelection:
    """The live selection of a :class:`~sketchfit.app.workspace.Workspace` (it emits the
    ``selection_*`` events on the workspace's emitter).

    Attributes
    ----------
    cache : OrderedDict
        ``key -> (weights (n,) float32, count, SelectionResult)``, oldest first; a key is
        ``(group, mode, strokes)`` with the strokes themselves (immutable values).
    key : tuple or None
        The key of the selection wanted now.
    last_preview : (key, SelectionResult) or None
    count : int
        Points selected by the last full selection shown.
    seconds : float
        Worker time of the last full selection.
    """

    def __init__(self, workspace: Workspace):
        self.ws = workspace
        self.selector = Latest(workspace.runner, "selection")
        self.previewer = Latest(workspace.runner, "preview")
        # Projection and depth buffer of the photo the user turns to, before the first stroke on it.
        self.warmer = Latest(workspace.runner, "warm-view")
        self.selector.result.connect(self._on_selection)
        self.selector.error.connect(self._on_error)
        self.selector.idle.connect(lambda: self.ws._running_changed())
        self.previewer.result.connect(self._on_preview)
        self.previewer.error.connect(lambda key, e: self._start_full(key))
        self.cache: OrderedDict = OrderedDict()
        self.key: tuple | None = None
        self._full_wanted: tuple | None = None
        self._lift_t: float | None = None
        self.last_preview: tuple | None = None
        self.count = 0
        self.seconds = float("nan")

    @property
    def busy(self) -> bool:
        return self.selector.busy or self.previewer.busy or self._full_wanted is not None

    def reset(self) -> None:
        """Forget the waiting requests and the cache (a new scene or session)."""
        for lat in (self.selector, self.previewer, self.warmer):
            lat.clear()
        self._full_wanted = None
        self.cache.clear()
        self.key = None

    def pen_lifted(self) -> None:
        """A stroke was drawn or erased now: the latency of the next selection counts from here."""
        self._lift_t = time.perf_counter()

    def _latency(self) -> float:
        return time.perf_counter() - self._lift_t if self._lift_t is not None else 0.0

    def warm(self, name: str) -> None:
        ws = self.ws
        if ws.context is not None:
            self.warmer.request(name, jobs.warm_view, ws.context, name, ws.lod_context)

    def request(self) -> None:
        """Select the current pen's points again (a cache hit is shown at once)."""
        ws = self.ws
        if ws.scene is None:
            return
        g = ws.current_group
        strokes = ws.session.strokes_of_group(g)
        if not strokes:
            self.key = None
            self.count = 0
            ws.events.emit("selection_cleared", group=g)
            return
        key = (g, jobs.selection_mode(ws.session, g), tuple(strokes))
        self.key = key
        if key in self.cache:
            self.cache.move_to_end(key)
            self._show(key, *self.cache[key])
            return
        snap = jobs.snapshot(ws.session)
        if ws.lod_context is not None:
            # The preview first (tens of ms); it starts the full selection when it is done.
            self._full_wanted = (key, snap, g)
            self.previewer.request(key, jobs.select_preview, ws.lod_scene, snap, g, ws.lod_context)
        else:
            self.selector.request(key, jobs.select, ws.scene, snap, g, ws.context)
        ws._running_changed()

    def _on_preview(self, key, value, seconds: float) -> None:
        if value is None:  # the marked views' depth buffers are not built yet: no preview
            self._start_full(key)
            return
        weights, count, res = value
        self.last_preview = (key, res)
        if key == self.key and key not in self.cache:
            self.ws.events.emit(
                "selection_preview", group=key[0], weights=weights, count=count, result=res, latency=self._latency()
            )
        self._start_full(key)

    def _start_full(self, key) -> None:
        want = self._full_wanted
        if want is None or want[0] != key:
            return  # superseded: the newer preview starts its own full selection
        self._full_wanted = None
        _, snap, g = want
        self.selector.request(key, jobs.select, self.ws.scene, snap, g, self.ws.context)

    def _on_selection(self, key, value, seconds: float) -> None:
        weights, count, res = value
        self.seconds = seconds
        self.cache[key] = (weights, count, res)
        while len(self.cache) > CACHE_SIZE:
            self.cache.popitem(last=False)
        if key == self.key:
            self._show(key, weights, count, res)

    def _show(self, key, weights, count, res) -> None:
        self.count = count
        latency = self._latency()
        self._lift_t = None
        self.ws.events.emit("selection_shown", group=key[0], weights=weights, count=count, result=res, latency=latency)

    def _on_error(self, key, e: Any) -> None:
        self.ws._running_changed()
        if key != self.key:
            return
        why = str(e) if isinstance(e, InputError) else f"{type(e).__name__}: {e}"
        self.ws.events.emit(
            "selection_failed",
            group=key[0],
            value=str(e),
            text=f"The selection of {self.ws.pen_name(key[0])} failed: {why}",
            advice="undo the last stroke (Ctrl+Z) or draw it again, perhaps on another photo",
        )
