"""Background work for the window: nothing heavy runs on the GUI thread.

:class:`TaskRunner` is the window's :class:`sketchfit.app.runner.Runner`: it
runs a callable in a :class:`QThreadPool` (or, for the fitting stack, in
process-lifetime daemon threads) and delivers its result (or exception) back
to the GUI thread through the :class:`Task`'s Qt signals (queued connections,
so slots always run on the GUI thread).  Coalescing a stream of requests (the
live selection) is :class:`sketchfit.app.runner.Latest`, on top of any runner.
"""

from __future__ import annotations

import queue
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

from PySide6.QtCore import QObject, QRunnable, QThreadPool, Signal

from sketchfit.progress import Progress


class _Signals(QObject):
    finished = Signal(object)  # the callable's return value
    failed = Signal(object, str)  # the exception, its formatted traceback
    progress = Signal(float, str)  # fraction in [0, 1], message


class _Job(QRunnable):
    def __init__(self, fn: Callable[..., Any], args: tuple, kwargs: dict, signals: _Signals):
        super().__init__()
        self.setAutoDelete(False)  # the runner holds the Python reference
        self.fn, self.args, self.kwargs, self.signals = fn, args, kwargs, signals

    def run(self) -> None:
        try:
            result = self.fn(*self.args, **self.kwargs)
        except BaseException as e:  # everything goes back to the GUI thread
            self.signals.failed.emit(e, traceback.format_exc())
        else:
            self.signals.finished.emit(result)


class Task(QObject):
    """One submitted job: connect to ``finished``, ``failed``, ``progress``; ``cancel()`` it.

    ``progress`` is a :class:`sketchfit.progress.Progress` whose updates are
    re-emitted as the ``progress`` signal (on the GUI thread).
    """

    finished = Signal(object)
    failed = Signal(object, str)
    progress_changed = Signal(float, str)
    done = Signal()  # after finished or failed, in every case

    def __init__(self, name: str, parent: QObject | None = None):
        super().__init__(parent)
        self.name = name
        self.started_at = time.perf_counter()
        self.elapsed = 0.0
        self._signals = _Signals()
        self.progress = Progress(lambda f, m: self._signals.progress.emit(f, m))
        self._signals.finished.connect(self._on_finished)
        self._signals.failed.connect(self._on_failed)
        self._signals.progress.connect(self.progress_changed)
        self.running = True

    @property
    def cancelled(self) -> bool:
        return self.progress.cancelled

    def cancel(self) -> None:
        self.progress.cancel()

    def _on_finished(self, result: Any) -> None:
        self.running = False
        self.elapsed = time.perf_counter() - self.started_at
        self.finished.emit(result)
        self.done.emit()

    def _on_failed(self, exc: BaseException, tb: str) -> None:
        self.running = False
        self.elapsed = time.perf_counter() - self.started_at
        self.failed.emit(exc, tb)
        self.done.emit()


class _DaemonPool:
    """Process-lifetime daemon threads for the fitting stack's work.

    Why not QThreadPool: Embree (trimesh's ray caster, used by trimming and
    colouring) keeps per-thread state that its static destructors free again
    at process exit; a worker thread that has already ended makes that a
    double free (``malloc_consolidate(): unaligned fastbin chunk``, abort).
    Threads that live until the process exits avoid it, so fits, closure and
    export run here.  Shared by every window of the process.
    """

    _instance: _DaemonPool | None = None
    _lock = threading.Lock()

    def __init__(self, n: int):
        self.jobs: queue.Queue = queue.Queue()
        self.busy = 0
        self.threads = [
            threading.Thread(target=self._loop, name=f"sketchfit-worker-{k}", daemon=True) for k in range(n)
        ]
        for t in self.threads:
            t.start()

    @classmethod
    def get(cls, n: int = 2) -> _DaemonPool:
        with cls._lock:
            if cls._instance is None:
                cls._instance = _DaemonPool(n)
            return cls._instance

    def _loop(self) -> None:
        while True:
            job = self.jobs.get()
            self.busy += 1
            try:
                job.run()
            finally:
                self.busy -= 1
                self.jobs.task_done()

    def idle(self) -> bool:
        return self.busy == 0 and self.jobs.empty()


class TaskRunner(QObject):
    """Runs callables in worker threads; keeps every live job referenced.

    Parameters
    ----------
    threads : int
        QThreadPool threads for light jobs (loading, photos, live selection).
        More than the machine's cores on purpose: a long closure must never
        make a live selection wait behind it.
    heavy_threads : int
        Daemon threads for the fitting stack (``heavy=True``): see :class:`_DaemonPool`.
    """

    def __init__(self, threads: int = 4, heavy_threads: int = 2, parent: QObject | None = None):
        super().__init__(parent)
        self.pool = QThreadPool(self)
        self.pool.setMaxThreadCount(threads)
        self.heavy = _DaemonPool.get(heavy_threads)
        self._live: dict[Task, _Job] = {}

    def submit(
        self,
        name: str,
        fn: Callable[..., Any],
        *args: Any,
        with_progress: bool = False,
        heavy: bool = False,
        **kwargs: Any,
    ) -> Task:
        """Run ``fn(*args, **kwargs)`` in a worker (``progress=task.progress`` added if asked)."""
        task = Task(name, self)
        if with_progress:
            kwargs["progress"] = task.progress
        job = _Job(fn, args, kwargs, task._signals)
        self._live[task] = job
        task.done.connect(lambda t=task: self._live.pop(t, None))
        if heavy:
            self.heavy.jobs.put(job)
        else:
            self.pool.start(job)
        return task

    @property
    def tasks(self) -> list[Task]:
        return [t for t in self._live if t.running]

    def cancel_all(self) -> None:
        for t in list(self._live):
            t.cancel()

    def wait(self, msecs: int = 10000) -> bool:
        """Block until every job ended (used on close; cancel first); True if they did."""
        t_end = time.perf_counter() + msecs / 1000
        ok = self.pool.waitForDone(msecs)
        while not self.heavy.idle() and time.perf_counter() < t_end:
            time.sleep(0.01)
        return ok and self.heavy.idle()
