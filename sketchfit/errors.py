"""Errors that reach the user.

Every problem with the user's input (a scene, a session, a PLY file, a
command-line argument) is raised as :class:`InputError`, which names the file
and the field (or line) at fault.  The command line prints ``str(err)`` as one
line on stderr and exits with status 2; the GUI shows it in a dialog.  Nothing
else should escape to the user as a traceback.
"""

from __future__ import annotations

from os import PathLike


class SketchfitError(Exception):
    """Base class of sketchfit's own errors."""


#: line breaks (str.splitlines's) shown escaped, so that an error is one line whatever it quotes
_ONE_LINE = {ord(c): repr(c)[1:-1] for c in "\n\r\v\f\x1c\x1d\x1e\x85\u2028\u2029"}


class InputError(SketchfitError, ValueError):
    """Bad user input: names the file and the field (or line) at fault.

    Parameters
    ----------
    path : str or PathLike or None
        The file (or folder) the problem is in.
    message : str
        What is wrong and, where it helps, what was expected.
    field : str, optional
        The field, key, line (``"line 12"``) or element (``"strokes[3].points"``).
    """

    def __init__(self, path: str | PathLike | None, message: str, field: str | None = None):
        self.path = None if path is None else str(path)
        self.field = field
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [p for p in (self.path, self.field) if p]
        # One line, always: a name or value quoted from a file may hold a line break.
        return ": ".join(parts + [self.message]).translate(_ONE_LINE)


class Cancelled(SketchfitError):
    """Raised inside long work when the user (or a GUI worker) cancels it."""


def short_value(value: object, limit: int = 60) -> str:
    """A value as the user wrote it (JSON-like), truncated to ``limit`` characters, for messages."""
    import json

    try:
        text = json.dumps(value, ensure_ascii=False)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
