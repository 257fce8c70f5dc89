"""Progress, cancellation and the command line's messages, shared by the CLI and the GUI.

Long functions take ``progress: Progress | None``.  They call
``progress.update(fraction, message)`` now and then; that call raises
:class:`sketchfit.errors.Cancelled` once ``progress.cancel()`` was called
(from any thread), so work stops at the next checkpoint and leaves nothing
half-written.  The CLI passes a :class:`TqdmProgress` (one line on stderr:
percentage, bar, elapsed time, ETA, the latest message); the GUI passes a
:class:`Progress` whose ``callback`` emits a Qt signal.

The command line's verbosity (``-q`` / ``-v`` on every command) is set once, by
:func:`set_verbosity`, and read here: :class:`TqdmProgress` shows no bar when quiet,
:func:`detail` prints only when verbose, sketchfit's loggers log at DEBUG when
verbose, and :class:`ErrorsOnly` is the stderr filter ``sketchfit.cli`` installs
when quiet, so that modules that print their own notes need no flag of their own.
"""

from __future__ import annotations

import functools
import io
import logging
import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO

from sketchfit.errors import Cancelled

#: verbosity levels: ``-q`` (errors only), the default, ``-v`` (timings, DEBUG logging)
QUIET, NORMAL, VERBOSE = -1, 0, 1
#: every line the command line prints about a failure starts with this (errors, stops, cancellations)
ERROR_PREFIX = "sketchfit:"

_verbosity = NORMAL


class Progress:
    """A progress sink with cooperative cancellation.

    Parameters
    ----------
    callback : callable(fraction: float, message: str), optional
        Called on every update, from the worker's thread.
    """

    def __init__(self, callback: Callable[[float, str], None] | None = None):
        self._callback = callback
        self._cancel = threading.Event()
        self.fraction = 0.0
        self.message = ""

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def check(self) -> None:
        """Raise :class:`Cancelled` if cancellation was requested."""
        if self._cancel.is_set():
            raise Cancelled("cancelled")

    def update(self, fraction: float, message: str = "") -> None:
        """Report ``fraction`` in [0, 1] done; raises Cancelled if cancelled."""
        self.check()
        self.fraction = float(min(max(fraction, 0.0), 1.0))
        if message:
            self.message = message
        if self._callback is not None:
            self._callback(self.fraction, self.message)

    def sub(self, start: float, stop: float) -> SubProgress:
        """A view that maps [0, 1] onto [start, stop] of this progress."""
        return SubProgress(self, start, stop)


class SubProgress(Progress):
    def __init__(self, parent: Progress, start: float, stop: float):
        super().__init__()
        self._parent, self._start, self._stop = parent, start, stop

    def cancel(self) -> None:
        self._parent.cancel()

    @property
    def cancelled(self) -> bool:
        return self._parent.cancelled

    def check(self) -> None:
        self._parent.check()

    def update(self, fraction: float, message: str = "") -> None:
        f = float(min(max(fraction, 0.0), 1.0))
        self._parent.update(self._start + f * (self._stop - self._start), message)


#: the bar's layout: ``fit  42%|######    | 00:12 elapsed, ETA 00:16 - primitive 2/3: selecting``.
#: tqdm's own ``{postfix}`` is not used: it prepends ", " (the old "| , primitive 2/2").
BAR_FORMAT = "{desc} {percentage:3.0f}%|{bar:16}| {elapsed} elapsed, ETA {remaining}{message}"
#: separates the timings from the message
MESSAGE_SEPARATOR = " - "
#: the line is redrawn at most this often (seconds): updates come from inner loops
REDRAW_S = 0.2


@functools.cache
def _bar_class():
    """tqdm with a ``{message}`` field, cut so that the line fits the terminal (one line, never wrapped)."""
    from tqdm import tqdm

    class _Bar(tqdm):
        message = ""

        @property
        def format_dict(self):
            d = super().format_dict
            text = self.message
            if text:
                ncols = d.get("ncols")
                if ncols:
                    # the line without the message, then what is left of the terminal's width
                    fixed = len(self.format_meter(**{**d, "message": ""}))
                    room = ncols - 1 - fixed - len(MESSAGE_SEPARATOR)
                    text = "" if room < 4 else (text if len(text) <= room else text[: room - 3] + "...")
            d["message"] = MESSAGE_SEPARATOR + text if text else ""
            return d

    return _Bar


class TqdmProgress(Progress):
    """The command line's progress: one line on stderr, redrawn in place, removed when done.

    Parameters
    ----------
    desc : str
        What is running (``"fit"``, ``"densify"``); the line's first word.
    disable : bool or None
        True: no bar; None (default): a bar only when stderr is a terminal and the
        command line is not quiet (``-q``); False: always a bar.
    file : text stream, optional
        Where the bar is drawn (default ``sys.stderr``).
    ncols : int, optional
        The line's width (default: the terminal's); a longer message is cut to fit.
    """

    def __init__(
        self, desc: str = "", disable: bool | None = None, file: TextIO | None = None, ncols: int | None = None
    ):
        super().__init__()
        if disable is None and _verbosity <= QUIET:
            disable = True
        self._bar = _bar_class()(
            total=1000,
            desc=desc,
            unit="",
            leave=False,
            bar_format=BAR_FORMAT,
            disable=disable,
            file=file,
            ncols=ncols,
            mininterval=REDRAW_S,
        )
        self._drawn = -REDRAW_S

    def update(self, fraction: float, message: str = "") -> None:
        super().update(fraction, message)
        self._bar.n = int(self.fraction * 1000)
        self._bar.message = " ".join(self.message.split())  # one line, whatever the message holds
        now = time.monotonic()
        if now - self._drawn >= REDRAW_S or self.fraction >= 1.0:  # a terminal redrawn 5 times a second
            self._drawn = now
            self._bar.refresh()

    def close(self) -> None:
        self._bar.close()


def report(progress: Progress | None, fraction: float, message: str = "") -> None:
    """``progress.update`` that accepts ``None``."""
    if progress is not None:
        progress.update(fraction, message)


# ------------------------------------------------------------------------ verbosity
def verbosity() -> int:
    """The command line's verbosity: :data:`QUIET`, :data:`NORMAL` or :data:`VERBOSE`."""
    return _verbosity


def set_verbosity(level: int) -> None:
    """Set the command line's verbosity (``sketchfit.cli`` does, from ``-q`` / ``-v``).

    Also the level of the ``sketchfit`` loggers: ERROR when quiet, WARNING by default,
    DEBUG when verbose, printed on stderr as ``sketchfit: LEVEL: logger: message``.
    """
    global _verbosity
    _verbosity = max(QUIET, min(VERBOSE, int(level)))
    log = logging.getLogger("sketchfit")
    log.setLevel({QUIET: logging.ERROR, NORMAL: logging.WARNING, VERBOSE: logging.DEBUG}[_verbosity])
    if not any(isinstance(h, _StderrHandler) for h in log.handlers):
        h = _StderrHandler()
        h.setFormatter(logging.Formatter(f"{ERROR_PREFIX} %(levelname)s: %(name)s: %(message)s"))
        log.addHandler(h)


class _StderrHandler(logging.StreamHandler):
    """A handler on whatever ``sys.stderr`` is when a record is emitted (tests and -q replace it)."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # logging.StreamHandler.__init__ assigns it
        pass


def detail(message: str) -> None:
    """Print ``message`` on stderr only when the command line is verbose (``-v``): timings, counts."""
    if _verbosity >= VERBOSE:
        print(message, file=sys.stderr)


class ErrorsOnly(io.TextIOBase):
    """A text stream that passes on only the lines that start with :data:`ERROR_PREFIX`.

    ``sketchfit -q`` runs a command with ``sys.stderr`` set to this over the real stderr:
    ``sketchfit: error: ...`` (and ``sketchfit: stopped by ...``) get through, the notes
    modules print on their own (``wrote ...``, a line per primitive, ``left out ...``)
    do not.  Lines are judged whole: text is held until its newline (or :meth:`close`).
    """

    def __init__(self, target: TextIO):
        super().__init__()
        self._target = target
        self._pending = ""

    def writable(self) -> bool:
        return True

    def isatty(self) -> bool:
        return False

    def write(self, s: str) -> int:
        text = self._pending + s
        *lines, self._pending = text.split("\n")
        for line in lines:
            self._forward(line + "\n")
        return len(s)

    def _forward(self, line: str) -> None:
        if line.lstrip("\r").startswith(ERROR_PREFIX):
            self._target.write(line.lstrip("\r"))

    def flush(self) -> None:
        self._target.flush()

    def close(self) -> None:
        """Judge the last, unfinished line; the target stays open."""
        if self._pending:
            self._forward(self._pending)
            self._pending = ""
        self.flush()
        super().close()
