"""The workspace's events: plain Python callbacks, like :mod:`sketchfit.session.events`.

The workspace emits, views subscribe (``workspace.events.connect(cb, types=...)``).  The
session's own events (strokes, groups, primitives) stay on ``session.events``; these are what the
workspace adds on top: the scene, the current photo and pen, the live selection, fits, jobs and
messages.

=======================  =====================================================================
``scene_changed``        a scene was installed; ``value``: True when only the cloud changed
                         (densify: same photos, same session)
``scene_loaded``         the opening finished (session, recovery and frame in place)
``load_failed``          ``text``: why the scene could not be opened
``frame_changed``        ``index``: the current photo
``pen_changed``          ``group``: the current pen (group id)
``selection_preview``    ``group``, ``weights`` (per level-of-detail point), ``latency`` (s)
``selection_shown``      ``group``, ``weights`` (per cloud point), ``count``, ``result``,
                         ``latency`` (s since the pen lift)
``selection_cleared``    the current pen has no strokes
``selection_failed``     ``text`` (notice), ``advice``, ``value`` (the short reason)
``fit_state_changed``    which primitives are being fitted or are stale changed
``fit_done``             ``index`` (-1: failed), ``result`` (FitResult or None)
``fit_failed``           ``text``, ``advice``: the failure in the window's terms
``closed_changed``       ``result``: the closure result now shown (None: none)
``closure_done``         ``result``: the ClosureResult, or None (failed, cancelled)
``export_done``          ``text``: the folder or file written, "" on failure
``reconstruct_done``     ``text``: the new scene folder, "" on failure
``densify_done``         ``result``: the DensifyResult, or None
``cloud_done``           ``text``: the cloud file now shown (File > Open Point Cloud), "" on
                         failure or Cancel
``running_changed``      the running jobs changed (:attr:`Workspace.running`)
``progress``             ``value``: fraction in [0, 1], ``text``: message, ``label``: the job
``autosave_scheduled``   ``value``: milliseconds until the autosave is due (None: not due)
``saved``                ``text``: the path written
``status``               ``text``, ``value``: how long to show it (ms)
``notice``               ``text``, ``kind`` ("error", "warning", "info"), ``advice``: stays
                         until dismissed
``error``                ``title``, ``text``: a failure the user must acknowledge
=======================  =====================================================================
"""

from __future__ import annotations

import logging
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

__all__ = ["WorkspaceEvent", "WorkspaceEvents", "WORKSPACE_EVENT_TYPES"]

logger = logging.getLogger(__name__)

WORKSPACE_EVENT_TYPES = frozenset(
    {
        "scene_changed",
        "scene_loaded",
        "load_failed",
        "frame_changed",
        "pen_changed",
        "selection_preview",
        "selection_shown",
        "selection_cleared",
        "selection_failed",
        "fit_state_changed",
        "fit_done",
        "fit_failed",
        "closed_changed",
        "closure_done",
        "export_done",
        "reconstruct_done",
        "densify_done",
        "cloud_done",
        "running_changed",
        "progress",
        "autosave_scheduled",
        "saved",
        "status",
        "notice",
        "error",
    }
)


@dataclass(frozen=True)
class WorkspaceEvent:
    """One change of the workspace (see the module docstring for each type's fields)."""

    type: str
    index: int | None = None
    group: int | None = None
    result: Any = None
    weights: Any = None
    count: int = 0
    latency: float = 0.0
    text: str = ""
    title: str = ""
    advice: str = ""
    kind: str = ""
    label: str = ""
    value: Any = None
    source: Any = None


class WorkspaceEvents:
    """Callbacks called with every :class:`WorkspaceEvent`, in the order they were connected.

    Bound methods are held weakly (a closed view stops receiving events), functions strongly;
    an exception in a callback is logged and the others still run.
    """

    def __init__(self, source: Any = None):
        self.source = source
        self._callbacks: list[tuple[Callable[[], Callable | None], frozenset | None]] = []

    def connect(
        self, callback: Callable[[WorkspaceEvent], Any], types: str | Iterable[str] | None = None
    ) -> Callable[[WorkspaceEvent], Any]:
        """Call ``callback(event)`` on every event (or only those of ``types``); returns it."""
        if types is not None:
            types = frozenset([types] if isinstance(types, str) else types)
            unknown = types - WORKSPACE_EVENT_TYPES
            if unknown:
                raise ValueError(f"unknown workspace event type(s) {sorted(unknown)}")
        self.disconnect(callback)
        if hasattr(callback, "__self__") and hasattr(callback, "__func__"):
            ref: Callable[[], Callable | None] = weakref.WeakMethod(callback)
        else:
            ref = lambda: callback  # noqa: E731
        self._callbacks.append((ref, types))
        return callback

    def disconnect(self, callback: Callable | None = None) -> None:
        """Stop calling ``callback`` (every callback if None)."""
        if callback is None:
            self._callbacks.clear()
            return
        self._callbacks = [(r, t) for r, t in self._callbacks if (cb := r()) is not None and cb != callback]

    def emit(self, type: str, **fields: Any) -> WorkspaceEvent:
        """Build the event and call the callbacks connected to its type."""
        if type not in WORKSPACE_EVENT_TYPES:
            raise ValueError(f"unknown workspace event type {type!r}")
        event = WorkspaceEvent(type, source=self.source, **fields)
        for ref, types in list(self._callbacks):
            cb = ref()
            if cb is None or (types is not None and type not in types):
                continue
            try:
                cb(event)
            except Exception:
                logger.exception("error in a workspace event callback %r for %r", cb, type)
        return event
