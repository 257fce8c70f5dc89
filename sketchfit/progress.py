"""Progress and cancellation for long work, shared by the CLI and the GUI.

Long functions take ``progress: Progress | None``.  They call
``progress.update(fraction, message)`` now and then; that call raises
:class:`sketchfit.errors.Cancelled` once ``progress.cancel()`` was called
(from any thread), so work stops at the next checkpoint and leaves nothing
half-written.  The CLI passes a :class:`TqdmProgress` (a bar on stderr); the
GUI passes a :class:`Progress` whose ``callback`` emits a Qt signal.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from sketchfit.errors import Cancelled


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


class TqdmProgress(Progress):
    """A tqdm bar on stderr (the command line's progress)."""

    def __init__(self, desc: str = "", disable: bool | None = None):
        super().__init__()
        from tqdm import tqdm

        self._bar = tqdm(
            total=1000,
            desc=desc,
            unit="",
            leave=False,
            bar_format="{desc} {percentage:3.0f}%|{bar}| {postfix}",
            disable=disable,
        )

    def update(self, fraction: float, message: str = "") -> None:
        super().update(fraction, message)
        self._bar.n = int(self.fraction * 1000)
        if message:
            self._bar.set_postfix_str(message, refresh=False)
        self._bar.refresh()

    def close(self) -> None:
        self._bar.close()


def report(progress: Progress | None, fraction: float, message: str = "") -> None:
    """``progress.update`` that accepts ``None``."""
    if progress is not None:
        progress.update(fraction, message)
