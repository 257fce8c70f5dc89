"""Which strokes each fit was made from, so that a fit whose strokes changed shows as stale.

A record belongs to the :class:`~sketchfit.fitting.result.FitResult` itself (held weakly, and
checked by identity, so a recycled ``id`` can never match another result), and it holds the
strokes the fit was submitted with (immutable values, compared as a multiset).  The record
travels with the result through undo and redo: a fit brought back by undo is stale exactly when
its strokes differ from the session's now.
"""

from __future__ import annotations

import weakref
from collections import Counter
from collections.abc import Iterable
from typing import Any

__all__ = ["FitRecords"]

#: the record of a fit that is stale whatever the strokes (recovered as stale from an autosave)
ALWAYS_STALE = None


class FitRecords:
    """``result -> the strokes it was fitted on``; a result without a record is never stale."""

    def __init__(self) -> None:
        self._records: dict[int, tuple[weakref.ref, Counter | None]] = {}

    def __len__(self) -> int:
        return len(self._records)

    def record(self, result: Any, strokes: Iterable | None) -> None:
        """Remember that ``result`` was fitted on ``strokes`` (None: stale until refitted)."""
        key = id(result)

        def gone(ref: weakref.ref, key: int = key) -> None:
            if self._records.get(key, (None,))[0] is ref:
                del self._records[key]

        self._records[key] = (weakref.ref(result, gone), None if strokes is None else Counter(strokes))

    def fitted_on(self, result: Any) -> Counter | None:
        """The strokes of ``result``'s record (None: no record, or stale for good)."""
        rec = self._records.get(id(result))
        return rec[1] if rec is not None and rec[0]() is result else None

    def is_stale(self, result: Any, strokes: Iterable) -> bool:
        """True when ``result`` has a record and ``strokes`` are not the ones it was fitted on."""
        rec = self._records.get(id(result))
        if rec is None or rec[0]() is not result:
            return False
        return rec[1] is ALWAYS_STALE or rec[1] != Counter(strokes)
