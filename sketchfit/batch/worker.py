"""One run of a batch, on the Dask worker that executes it: ``sketchfit fit`` itself, plus the run's record.

:func:`execute` is the task.  It fetches the run's inputs when they are URLs
(:mod:`sketchfit.batch.inputs`), computes the run's content key, skips the run when
``OUT/NAME`` holds a complete output of the same key, and otherwise calls ``fit``'s own
command handler (the ``func`` of the parsed ``fit`` arguments: :func:`sketchfit.pipeline.run_fit`
behind it), which writes ``OUT/NAME`` into a temporary folder and swaps it in whole.  Only
then is the record ``OUT/NAME/.sketchfit-batch.json`` written (atomically): a run killed
before it has no record and is run again.

It never raises for a run's own failure: the result says ``failed`` with ``fit``'s exit code
and its first error line.  Only the worker's death (or a lost connection) reaches the client
as an exception, which retries the run once (:mod:`sketchfit.batch.runner`).

Threads: a worker runs one run per thread slot (``threads_per_worker=1``), and every library
below it is held to one thread (:class:`ThreadLimits`, :func:`_solver_threads`), so N workers
on N cores do not oversubscribe them.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from distributed import WorkerPlugin

from sketchfit.batch.manifest import RunSpec
from sketchfit.errors import Cancelled, InputError

#: the run's record inside its output folder (hidden: not one of FORMATS.md's files)
RECORD_NAME = ".sketchfit-batch.json"
#: environment of a batch worker: one BLAS / OpenMP thread, and OpenMP threads that sleep when idle
THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OMP_WAIT_POLICY": "PASSIVE",
}
#: lines of a failed run's stderr kept in batch.json
LOG_LINES = 20


@dataclass
class Task:
    """What the client sends a worker for one run."""

    spec: RunSpec
    out_root: str
    force: bool = False
    attempt: int = 1


class ThreadLimits(WorkerPlugin):
    """A Dask worker plugin that readies a worker process for runs (``client.register_plugin``).

    - One BLAS / OpenMP thread: a LocalCluster's workers get :data:`THREAD_ENV` before they start;
      workers started by ``dask worker`` on other machines get it here, before sketchfit's
      libraries load (OpenMP reads its variables when its runtime loads), and the libraries
      already loaded are limited through threadpoolctl.
    - pymeshlab imported here, in the worker's main thread (where Dask calls ``setup``): imported
      first in one of the worker's task threads, a process that ran screened Poisson there aborted
      at exit ("malloc_consolidate(): unaligned fastbin chunk detected", in MeshLab's plugin
      manager's static destructor; measured with pymeshlab 2025.7, also outside Dask).
    """

    name = "sketchfit-worker-setup"

    def setup(self, worker=None) -> None:
        os.environ.update(THREAD_ENV)
        with contextlib.suppress(ImportError):
            from threadpoolctl import threadpool_limits

            threadpool_limits(limits=1)
        with contextlib.suppress(ImportError):
            import pymeshlab  # noqa: F401

    def teardown(self, worker=None) -> None:
        pass


_CORES_LOCK = threading.Lock()
_CORES_DEPTH = [0]  # nested or concurrent _solver_threads blocks in this process
_REAL_CPU_COUNT = os.cpu_count


@contextlib.contextmanager
def _solver_threads(n: int = 1):
    """``os.cpu_count()`` reads ``n`` meanwhile: ``fit`` gives its solver "every core" of the machine.

    ``run_fit`` sizes the Poisson solver's OpenMP threads by ``os.cpu_count()`` (headless, it may
    have them all), which in a worker is the machine, not the worker's share: two workers on two
    cores ran four solver threads.  The solver's explicit thread count overrides OMP_NUM_THREADS,
    so only this reaches it.  It also makes the closure reproducible: MeshLab's screened Poisson
    with 2 threads gave 4 different vertex hashes in 4 runs of the same input (200k samples,
    depth 8), with 1 thread the same bytes every time.  (To drop once ``run_fit`` takes the thread
    count from its arguments.)
    """
    with _CORES_LOCK:
        if _CORES_DEPTH[0] == 0:
            os.cpu_count = lambda: n
        _CORES_DEPTH[0] += 1
    try:
        yield
    finally:
        with _CORES_LOCK:
            _CORES_DEPTH[0] -= 1
            if _CORES_DEPTH[0] == 0:
                os.cpu_count = _REAL_CPU_COUNT


class _ThreadStreams(io.TextIOBase):
    """``sys.stdout`` / ``sys.stderr`` that write to the calling thread's buffer when it has one.

    A worker may run several runs at once (``dask worker --nthreads 2``): each run's messages are
    its own.  Threads without a buffer (Dask's) write to the real stream.
    """

    def __init__(self, real, local: threading.local):
        self._real, self._local = real, local

    def write(self, s: str) -> int:
        buf = getattr(self._local, "buf", None)
        return (buf if buf is not None else self._real).write(s)

    def flush(self) -> None:
        if getattr(self._local, "buf", None) is None:
            self._real.flush()

    def isatty(self) -> bool:
        return False if getattr(self._local, "buf", None) is not None else self._real.isatty()


_LOCAL = threading.local()
_ROUTED_LOCK = threading.Lock()


@contextlib.contextmanager
def _captured():
    """This thread's stdout and stderr into one StringIO, for the block's duration."""
    with _ROUTED_LOCK:
        for name in ("stdout", "stderr"):
            if not isinstance(getattr(sys, name), _ThreadStreams):
                setattr(sys, name, _ThreadStreams(getattr(sys, name), _LOCAL))
    buf = io.StringIO()
    _LOCAL.buf = buf
    try:
        yield buf
    finally:
        _LOCAL.buf = None


def _first_error(log: str) -> str | None:
    lines = [ln.strip() for ln in log.splitlines() if ln.strip()]
    for ln in lines:
        if ln.startswith("sketchfit: error:"):
            return ln[len("sketchfit: error:") :].strip()
    return lines[0] if lines else None


def read_record(folder: Path) -> dict | None:
    """The run's record in ``folder``, or None when there is none (or it is unreadable)."""
    try:
        d = json.loads((folder / RECORD_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) and d.get("format") == "sketchfit-batch-run" else None


def output_files(folder: Path) -> list[Path]:
    """Every file of a run's output folder but its record."""
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.name != RECORD_NAME)


def _complete(folder: Path, record: dict | None, key: str) -> bool:
    """True when ``folder`` is the complete output of the run with content key ``key``."""
    from sketchfit.batch.inputs import input_digests

    if record is None or record.get("key") != key or not isinstance(record.get("outputs"), dict):
        return False
    listed = record["outputs"]
    present = {str(p.relative_to(folder)) for p in output_files(folder)}
    if "report.json" not in listed or set(listed) != present:
        return False
    known = {str(folder / k): v for k, v in listed.items()}
    table, _ = input_digests([folder / k for k in listed], known)
    return all(table[str(folder / k)][2] == v[2] for k, v in listed.items())


def _result(task: Task, status: str, code: int, t0: float, error=None, key=None, log="") -> dict:
    tail = list(deque(log.splitlines(), maxlen=LOG_LINES)) if status == "failed" else []
    return {
        "name": task.spec.name,
        "status": status,
        "exit_code": code,
        "seconds": round(time.perf_counter() - t0, 3),
        "error": error,
        "attempts": task.attempt,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "key": key,
        **({"log": tail} if tail else {}),
    }


def execute(task: Task) -> dict:
    """Run (or skip) one run; returns its ``batch.json`` entry (never raises for the run's own failure)."""
    import argparse

    from sketchfit import __version__
    from sketchfit.batch.inputs import content_key, input_digests, localise, scene_files
    from sketchfit.io.atomic import atomic_write_text

    t0 = time.perf_counter()
    spec = task.spec
    out = Path(task.out_root) / spec.name
    key = None
    with _captured() as log, _solver_threads(1), _blas_limit():
        try:
            scene = localise(spec.scene, spec.storage_options, field="scene")
            session = localise(spec.session, spec.storage_options, field="session")
            cloud = localise(spec.cloud, spec.storage_options, field="cloud") if spec.cloud else None
            record = read_record(out)
            known = (record or {}).get("inputs") or {}
            roles: dict[str, tuple[str, str, list[Path]]] = {
                "scene": (spec.scene, scene, scene_files(scene, exclude=[task.out_root])),
                "session": (spec.session, session, [Path(session)]),
            }
            if spec.cloud is not None and cloud is not None:
                roles["cloud"] = (spec.cloud, cloud, [Path(cloud)])
            tables = {r: input_digests(files, known)[0] for r, (_loc, _root, files) in roles.items()}
            key = content_key(
                {r: (loc, root, tables[r]) for r, (loc, root, _f) in roles.items()}, spec.settings(), __version__
            )
            if not task.force and _complete(out, record, key):
                return _result(task, "skipped", 0, t0, key=key)
            args = argparse.Namespace(**vars(spec.args))
            args.scene, args.session, args.out, args.quiet = scene, session, str(out), True
            if cloud is not None:
                args.cloud = cloud
            code = int(args.func(args) or 0)
            if code != 0:
                error = _first_error(log.getvalue()) or f"sketchfit fit exited {code}"
                return _result(task, "failed", code, t0, error, key, log.getvalue())
            outputs, _ = input_digests(output_files(out))
            record = {
                "format": "sketchfit-batch-run",
                "version": 1,
                "name": spec.name,
                "key": key,
                "inputs": {p: v for t in tables.values() for p, v in t.items()},
                "outputs": {str(Path(p).relative_to(out)): v for p, v in outputs.items()},
                "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            }
            atomic_write_text(out / RECORD_NAME, json.dumps(record, indent=1) + "\n")
            return _result(task, "ok", 0, t0, key=key)
        except InputError as e:  # as sketchfit.cli.main: bad input is exit 2, one line
            print(f"sketchfit: error: {e}", file=sys.stderr)
            return _result(task, "failed", 2, t0, str(e), key, log.getvalue())
        except OSError as e:
            where = f"{e.filename}: " if e.filename is not None else ""
            msg = f"{where}{e.strerror or e}"
            print(f"sketchfit: error: {msg}", file=sys.stderr)
            return _result(task, "failed", 2, t0, msg, key, log.getvalue())
        except Cancelled:
            return _result(task, "failed", 1, t0, "cancelled", key, log.getvalue())
        except Exception as e:  # a bug: the run fails, the batch goes on, the client retries it once
            import traceback

            traceback.print_exc(file=sys.stderr)
            first = f"{type(e).__name__}: {e}".splitlines()[0]
            return _result(task, "failed", 1, t0, first, key, log.getvalue())


def _blas_limit():
    """One BLAS / OpenMP thread for the libraries already loaded in this process, for the block."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        return contextlib.nullcontext()
    return threadpool_limits(limits=1)
