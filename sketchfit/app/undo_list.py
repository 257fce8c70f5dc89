"""The session's undo history as a list, and going back (or forward) to any state in it.

Edit > History shows one row per state: the state the history starts from, then one row per
command, the commands still undoable first and the undone (redoable) ones after them.  Going to
row ``k`` is plain undo or redo, repeated: the session's own commands and events do the work, so
what the history view does can be undone like anything else (going back then redoing returns to
exactly the same state).

:class:`sketchfit.session.history.UndoHistory` keeps its two stacks private and exposes only
the top texts; :func:`history_rows` reads the stacks' texts (read only).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["HistoryRow", "history_rows", "current_row", "go_to_row", "ORIGIN_TEXT"]

#: the text of the first row: the state before the oldest command kept
ORIGIN_TEXT = "Opened"


@dataclass(frozen=True)
class HistoryRow:
    """One state of the history: the command that led to it, and whether it is undone."""

    text: str
    undone: bool


def history_rows(session) -> list[HistoryRow]:
    """Every state the history can reach, oldest first: ``[origin, done..., undone...]``.

    Row ``i`` is the state after ``i`` commands (row 0: before any kept command); the current
    state is row :func:`current_row`.
    """
    done = [HistoryRow(c.text, False) for c in session._undo]
    undone = [HistoryRow(c.text, True) for c in reversed(session._redo)]
    return [HistoryRow(ORIGIN_TEXT, False), *done, *undone]


def current_row(session) -> int:
    """The row of the current state: how many commands are done."""
    return len(session._undo)


def go_to_row(session, row: int) -> int:
    """Undo or redo until the session is in the state of ``row`` (clipped); returns the steps taken."""
    row = max(0, min(int(row), len(session._undo) + len(session._redo)))
    steps = 0
    while current_row(session) > row and session.undo():
        steps += 1
    while current_row(session) < row and session.redo():
        steps += 1
    return steps
