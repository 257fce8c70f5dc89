"""How the workspace runs work: an injected runner, and a synchronous one for tests and scripts.

The workspace never starts a thread itself.  It hands each job to a :class:`Runner`:

``runner.submit(name, fn, *args, with_progress=False, heavy=False, **kwargs) -> Handle``
    runs ``fn(*args, **kwargs)`` somewhere (with ``progress=handle.progress`` added when
    ``with_progress``; ``heavy`` asks for the fitting stack's threads) and returns at once.

A :class:`Handle` has four signal-like members, each with ``connect(callback)``:
``finished(result)``, ``failed(exception, traceback_text)``, ``done()`` (after either) and
``progress_changed(fraction, message)``; and ``cancel()``.  Callbacks run on the thread that owns
the workspace, always ``finished``/``failed`` before ``done``.  The window's
:class:`sketchfit.gui.workers.TaskRunner` implements it with Qt signals and worker threads;
:class:`SyncRunner` runs each job on the spot (or when asked), for tests and scripts.

:class:`Latest` coalesces a stream of requests on any runner: one job at a time, only the
newest waiting request kept (the live selection while the artist draws).
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from typing import Any, Protocol

from sketchfit.errors import Cancelled
from sketchfit.progress import Progress

__all__ = ["Runner", "Handle", "Callbacks", "SyncRunner", "SyncHandle", "Latest"]


class _Connectable(Protocol):
    def connect(self, callback: Callable[..., Any]) -> Any: ...


class Handle(Protocol):
    """A submitted job (see the module docstring)."""

    name: str
    finished: _Connectable
    failed: _Connectable
    done: _Connectable
    progress_changed: _Connectable

    def cancel(self) -> None: ...


class Runner(Protocol):
    """Runs jobs for the workspace (see the module docstring)."""

    def submit(
        self,
        name: str,
        fn: Callable[..., Any],
        *args: Any,
        with_progress: bool = False,
        heavy: bool = False,
        **kwargs: Any,
    ) -> Handle: ...


class Callbacks:
    """A minimal signal: ``connect(cb)``, ``emit(*args)``.

    ``latch=True`` remembers the emitted arguments: a callback connected afterwards is called
    at once with them (as ``concurrent.futures`` calls a done-callback added to a finished
    future), so a job that finished before its callbacks were connected still reports.
    """

    def __init__(self, latch: bool = False):
        self._callbacks: list[Callable[..., Any]] = []
        self._latch = latch
        self._fired: tuple | None = None

    def connect(self, callback: Callable[..., Any]) -> None:
        self._callbacks.append(callback)
        if self._fired is not None:
            callback(*self._fired)

    def emit(self, *args: Any) -> None:
        if self._latch:
            self._fired = args
        for cb in list(self._callbacks):
            cb(*args)


class SyncHandle:
    """A job of :class:`SyncRunner`: ran (or will run) on the caller's thread."""

    def __init__(self, name: str, fn: Callable[..., Any], args: tuple, kwargs: dict):
        self.name = name
        self.finished, self.failed, self.done = Callbacks(True), Callbacks(True), Callbacks(True)
        self.progress_changed = Callbacks()
        self.progress = Progress(lambda f, m: self.progress_changed.emit(f, m))
        self.fn, self.args, self.kwargs = fn, args, kwargs
        self.running = True

    def cancel(self) -> None:
        self.progress.cancel()

    @property
    def cancelled(self) -> bool:
        return self.progress.cancelled

    def run(self) -> None:
        try:
            if self.progress.cancelled:
                raise Cancelled("cancelled")
            result = self.fn(*self.args, **self.kwargs)
        except BaseException as e:  # reported to the caller like a worker's
            self.running = False
            self.failed.emit(e, traceback.format_exc())
        else:
            self.running = False
            self.finished.emit(result)
        self.done.emit()


class SyncRunner:
    """A :class:`Runner` on the caller's thread.

    Parameters
    ----------
    eager : bool
        True: each job runs inside ``submit`` and reports to callbacks as they are connected.
        False: jobs wait until :meth:`run_pending` (to look at the state while they "run").

    Attributes
    ----------
    submitted : list of str
        The name of every job submitted, in order.
    """

    def __init__(self, eager: bool = True):
        self.eager = eager
        self.submitted: list[str] = []
        self.pending: list[SyncHandle] = []

    def submit(
        self,
        name: str,
        fn: Callable[..., Any],
        *args: Any,
        with_progress: bool = False,
        heavy: bool = False,
        **kwargs: Any,
    ) -> SyncHandle:
        h = SyncHandle(name, fn, args, kwargs)
        if with_progress:
            h.kwargs["progress"] = h.progress
        self.submitted.append(name)
        if self.eager:
            h.run()
        else:
            self.pending.append(h)
        return h

    def run_pending(self) -> int:
        """Run the waiting jobs, and those they submit, in order; returns how many ran."""
        n = 0
        while self.pending:
            self.pending.pop(0).run()
            n += 1
        return n

    def cancel_all(self) -> None:
        for h in self.pending:
            h.cancel()

    def wait(self, msecs: int = 0) -> bool:
        self.run_pending()
        return True


class Latest:
    """Coalesce requests on a runner: one job at a time, only the newest waiting request kept.

    ``request(key, fn, *args)`` starts at once when idle; otherwise it replaces the waiting
    request.  ``result(key, value, seconds)`` is emitted for every job that ran, ``error(key,
    exception)`` for every failure but a cancellation, ``idle()`` when nothing is left.
    """

    def __init__(self, runner: Runner, name: str):
        self.runner, self.name = runner, name
        self.result, self.error, self.idle = Callbacks(), Callbacks(), Callbacks()
        self._running: Handle | None = None
        self._pending: tuple | None = None
        self.requested = 0
        self.ran = 0

    @property
    def busy(self) -> bool:
        return self._running is not None or self._pending is not None

    def request(self, key: Any, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        self.requested += 1
        self._pending = (key, fn, args, kwargs, time.perf_counter())
        if self._running is None:
            self._start_pending()

    def clear(self) -> None:
        """Forget the waiting request (the running one still reports)."""
        self._pending = None

    def _start_pending(self) -> None:
        assert self._pending is not None  # (the callers check)
        key, fn, args, kwargs, t0 = self._pending
        self._pending = None
        self.ran += 1
        task = self.runner.submit(self.name, fn, *args, **kwargs)
        self._running = task
        task.finished.connect(lambda v, k=key, t=t0: self.result.emit(k, v, time.perf_counter() - t))
        task.failed.connect(lambda e, tb, k=key: None if isinstance(e, Cancelled) else self.error.emit(k, e))
        task.done.connect(self._on_done)

    def _on_done(self) -> None:
        self._running = None
        if self._pending is not None:
            self._start_pending()
        else:
            self.idle.emit()
