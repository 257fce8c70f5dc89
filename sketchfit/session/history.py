"""The undo history under the session: commands, undo/redo and dirty tracking.

:class:`UndoHistory` is the base of :class:`sketchfit.session.model.Session`.  A mutation
is a :class:`Command` (its undo text and the two closures that apply and revert it) run by
:meth:`UndoHistory._execute`; ``undo()`` and ``redo()`` move it between the two stacks.

Dirty tracking
--------------
Every executed command gets a serial number; the history's position is the serial of the
last command on the undo stack (or the base, the oldest state still reachable).  ``dirty``
is relative to the position :meth:`UndoHistory._record_saved` recorded: undoing back to it
makes the session clean again, and commands with ``modifies_file=False`` (a re-fit) between
the two positions do not count.  Changes outside the history (visibility) set a flag that
only the next save clears.

The history emits ``undo_changed`` and ``dirty_changed`` through :meth:`UndoHistory._emit`,
which the subclass provides.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

__all__ = ["Command", "UndoHistory"]


@dataclass
class Command:
    """One undoable change: ``apply`` does it, ``revert`` takes it back (return values ignored)."""

    text: str
    apply: Callable[[], object]
    revert: Callable[[], object]
    modifies_file: bool = True
    serial: int = 0


class UndoHistory:
    """Undo/redo stacks of :class:`Command` with dirty tracking and a guard against re-entrant changes.

    Parameters
    ----------
    history_limit : int
        Most undo steps kept (0 or less: no limit).
    """

    def __init__(self, history_limit: int = 1000):
        self.history_limit = int(history_limit)
        self._undo: list[Command] = []
        self._redo: list[Command] = []
        self._serial = 0
        self._base = 0  # the position of the oldest state still reachable by undo
        self._saved = 0  # the position _record_saved() recorded
        self._unsaved = False  # a change outside the history (visibility) since the save
        self._busy = False

    def _emit(self, type: str, **payload: Any) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ undo / redo

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    @property
    def undo_text(self) -> str:
        """What :meth:`undo` would undo (``""`` if nothing), e.g. ``"Erase 3 strokes"``."""
        return self._undo[-1].text if self._undo else ""

    @property
    def redo_text(self) -> str:
        return self._redo[-1].text if self._redo else ""

    def undo(self) -> bool:
        """Undo the last command; False if there was nothing to undo."""
        if not self._undo:
            return False
        with self._changing():
            cmd = self._undo.pop()
            cmd.revert()
            self._redo.append(cmd)
        self._emit("undo_changed")
        return True

    def redo(self) -> bool:
        """Redo the last undone command; False if there was nothing to redo."""
        if not self._redo:
            return False
        with self._changing():
            cmd = self._redo.pop()
            cmd.apply()
            self._undo.append(cmd)
        self._emit("undo_changed")
        return True

    def clear_history(self) -> None:
        """Forget the undo/redo stacks (the dirty flag is kept)."""
        with self._changing():
            was_dirty = self.dirty
            self._undo.clear()
            self._redo.clear()
            self._serial += 1
            self._base = self._serial
            if was_dirty:
                self._unsaved = True
            else:
                self._saved = self._base
        self._emit("undo_changed")

    def _restart_history(self) -> None:
        """Empty both stacks and take the current state as the saved one (call inside :meth:`_changing`)."""
        self._undo.clear()
        self._redo.clear()
        self._serial += 1
        self._base = self._saved = self._serial

    # ------------------------------------------------------------------ dirty

    def _position(self) -> int:
        return self._undo[-1].serial if self._undo else self._base

    @property
    def dirty(self) -> bool:
        """True when the session differs from what was last saved (or loaded)."""
        if self._unsaved:
            return True
        saved = self._saved
        if saved == self._position():
            return False
        # The saved state is behind us (in the undo stack) or ahead (in the redo
        # stack); dirty if a command in between changes what is written.
        if saved == self._base:
            between = self._undo
        else:
            undo_serials = [c.serial for c in self._undo]
            redo_serials = [c.serial for c in self._redo]
            if saved in undo_serials:
                between = self._undo[undo_serials.index(saved) + 1 :]
            elif saved in redo_serials:
                between = self._redo[redo_serials.index(saved) :]
            else:  # on a discarded redo branch, or older than the history kept
                return True
        return any(c.modifies_file for c in between)

    def _record_saved(self) -> None:
        """Take the current position as the saved state (call inside :meth:`_changing`)."""
        self._saved = self._position()
        self._unsaved = False

    def mark_modified(self) -> None:
        """Make the session dirty without a command (e.g. it was recovered from an autosave)."""
        with self._changing():
            self._unsaved = True

    # ------------------------------------------------------------------ running commands

    def _check_busy(self) -> None:
        if self._busy:
            raise RuntimeError("the session cannot be changed from inside one of its event callbacks")

    @contextlib.contextmanager
    def _changing(self) -> Iterator[None]:
        # A callback that mutates the session while a change is being applied
        # would interleave with it; refuse (the emitter logs the error and the
        # change completes normally).
        if self._busy:
            raise RuntimeError("the session cannot be changed from inside one of its event callbacks")
        was_dirty = self.dirty
        self._busy = True
        try:
            yield
        finally:
            self._busy = False
        if self.dirty != was_dirty:
            self._emit("dirty_changed", value=self.dirty)

    def _execute(self, cmd: Command) -> None:
        with self._changing():
            cmd.apply()
            self._serial += 1
            cmd.serial = self._serial
            self._undo.append(cmd)
            self._redo.clear()
            if len(self._undo) > self.history_limit > 0:
                dropped = self._undo[: len(self._undo) - self.history_limit]
                del self._undo[: len(dropped)]
                self._base = dropped[-1].serial
        self._emit("undo_changed")
