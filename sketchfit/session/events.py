"""A tiny event system: the session model emits, views subscribe.

The model never calls into widgets (napari's and ndv's rule): a view connects a
callback to ``session.events`` and redraws from the :class:`Event` it gets.
An exception in a callback is logged and the remaining callbacks still run, so
a broken view can never leave the model half-updated.

Event types (``Event.type``) and their payload:

=====================  =====================================================
``stroke_added``       ``index``, ``stroke`` (the list after insertion)
``stroke_removed``     ``index``, ``stroke`` (the list after removal)
``strokes_changed``    ``indices``: once per command that changed strokes,
                       after its ``stroke_added`` / ``stroke_removed``
                       events (for views that simply redraw everything)
``group_added``        ``group`` (a :class:`~sketchfit.session.model.Group`)
``group_changed``      ``group`` (the new value), ``changes`` (field names)
``group_removed``      ``group`` (the removed value)
``primitive_added``    ``index``, ``primitive``
``primitive_changed``  ``index``, ``primitive`` (new value), ``changes``
``primitive_removed``  ``index``, ``primitive`` (the removed value)
``reset``              everything was replaced (a file was opened)
``dirty_changed``      ``value``: the new ``session.dirty``
``undo_changed``       the undo/redo stacks changed (``can_undo``, texts)
=====================  =====================================================

Fine-grained events carry indices valid at the moment they are emitted: the
removals of one command come in descending index order, insertions in
ascending order, so a view can mirror the list by applying them one by one.
"""

from __future__ import annotations

import logging
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

__all__ = ["Event", "EventEmitter", "EVENT_TYPES"]

logger = logging.getLogger(__name__)

EVENT_TYPES = frozenset(
    {
        "stroke_added",
        "stroke_removed",
        "strokes_changed",
        "group_added",
        "group_changed",
        "group_removed",
        "primitive_added",
        "primitive_changed",
        "primitive_removed",
        "reset",
        "dirty_changed",
        "undo_changed",
    }
)


@dataclass(frozen=True)
class Event:
    """One change of the session model.

    Attributes
    ----------
    type : str
        One of :data:`EVENT_TYPES`.
    index : int or None
        Position of the stroke or primitive concerned.
    stroke : Stroke or None
    group : Group or None
        The group concerned (for group events; its ``id`` is the group number).
    primitive : Primitive or None
    indices : tuple of int
        For ``strokes_changed``: the stroke indices the command touched (in
        the list before removal / after insertion).
    changes : tuple of str
        For ``*_changed``: the names of the fields that changed.
    value : Any
        For ``dirty_changed``: the new dirty flag.
    source : Any
        The emitting object (the session).
    """

    type: str
    index: int | None = None
    stroke: Any = None
    group: Any = None
    primitive: Any = None
    indices: tuple = ()
    changes: tuple = ()
    value: Any = None
    source: Any = None


class EventEmitter:
    """Callbacks called with every :class:`Event`, in the order they were connected.

    Bound methods are held through weak references (as napari does), so a
    view that is garbage-collected silently stops receiving events instead of
    being kept alive by the model; plain functions and lambdas are held
    strongly.
    """

    def __init__(self, source: Any = None):
        self.source = source
        # (reference, types or None); reference() returns the callback or None if dead.
        self._callbacks: list[tuple[Callable[[], Callable | None], frozenset | None]] = []

    @staticmethod
    def _ref(callback: Callable) -> Callable[[], Callable | None]:
        if hasattr(callback, "__self__") and hasattr(callback, "__func__"):
            try:
                return weakref.WeakMethod(callback)
            except TypeError:  # builtin bound methods cannot be weakly referenced
                pass
        return lambda: callback

    def connect(
        self, callback: Callable[[Event], Any], types: str | Iterable[str] | None = None
    ) -> Callable[[Event], Any]:
        """Call ``callback(event)`` on every event (or only those of ``types``).

        Returns ``callback``, so it can be used as a decorator.  Connecting the
        same callback twice replaces the first connection.
        """
        if types is not None:
            types = frozenset([types] if isinstance(types, str) else types)
            unknown = types - EVENT_TYPES
            if unknown:
                raise ValueError(f"unknown event type(s) {sorted(unknown)}; expected some of {sorted(EVENT_TYPES)}")
        self.disconnect(callback)
        self._callbacks.append((self._ref(callback), types))
        return callback

    def disconnect(self, callback: Callable | None = None) -> None:
        """Stop calling ``callback`` (all callbacks if None). Unknown callbacks are ignored."""
        if callback is None:
            self._callbacks.clear()
            return
        self._callbacks = [(r, t) for r, t in self._callbacks if (cb := r()) is not None and cb != callback]

    def __len__(self) -> int:
        return sum(1 for r, _ in self._callbacks if r() is not None)

    def emit(self, event: Event) -> None:
        """Call the connected callbacks; a callback's exception is logged, not raised."""
        if event.type not in EVENT_TYPES:
            raise ValueError(f"unknown event type {event.type!r}")
        dead = False
        # Iterate over a copy: a callback may connect or disconnect.
        for ref, types in list(self._callbacks):
            cb = ref()
            if cb is None:
                dead = True
                continue
            if types is not None and event.type not in types:
                continue
            try:
                cb(event)
            except Exception:
                logger.exception("error in a session event callback %r for %r", cb, event.type)
        if dead:
            self._callbacks = [(r, t) for r, t in self._callbacks if r() is not None]
