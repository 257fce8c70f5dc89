"""The client side of a batch: a cluster, one task per run, retries, the progress bar and ``batch.json``.

- :func:`local_cluster`: this machine's default, a ``LocalCluster`` of worker *processes* with one
  thread each (the runs hold the GIL in places, and each run's libraries are held to one thread:
  :mod:`sketchfit.batch.worker`), so N workers use N cores and no more.  Its scheduler retries
  nothing itself (``allowed-failures`` 0) and hands a worker one task at a time
  (``worker-saturation`` 1.0): a dead worker takes only its own run down.
- :func:`run_batch`: submits :func:`sketchfit.batch.worker.execute` per run and collects the
  results as they come.  A run whose worker died (``KilledWorker``, a lost connection) or that
  failed on an unexpected error (exit 1: possibly the machine, not the input) is submitted once
  more, away from the worker it ran on; a run that failed on bad input (exit 2) is not, it would
  fail the same way.  ``OUT/batch.json`` is written at the end (atomically; also when the batch is
  stopped, with the runs not finished marked so), under ``OUT/.batch.json.lock``, so two batches
  cannot write into one folder at once.

Against a scheduler started elsewhere (``dask scheduler``), its own ``allowed-failures`` (3 by
default) applies before the client's one resubmission.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import secrets
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from sketchfit.batch.manifest import SUMMARY_NAME, RunSpec
from sketchfit.batch.worker import THREAD_ENV, Task, ThreadLimits, execute
from sketchfit.errors import InputError

#: seconds to wait for a running scheduler to answer, and for its first worker
CONNECT_TIMEOUT_S = 20.0
WORKER_WAIT_S = 120.0
#: a run is submitted at most this many times
MAX_ATTEMPTS = 2


def local_cluster(n_workers: int | None = None, *, quiet: bool = True):
    """A LocalCluster for batch runs: ``n_workers`` processes (default: the cores), one thread each.

    Its HTTP server (the dashboard, when bokeh is installed) listens on a free port, so that two
    batches on one machine do not compete for 8787.
    """
    import dask
    from distributed import LocalCluster

    n = int(n_workers or os.cpu_count() or 1)
    config = {
        "distributed.scheduler.allowed-failures": 0,
        "distributed.scheduler.worker-saturation": 1.0,
        # Dask sets MALLOC_TRIM_THRESHOLD_=65536 in its workers (less memory reported as unmanaged);
        # an explicit malloc threshold also turns off glibc's adaptive mmap threshold, so numpy's
        # large temporaries are mmapped and page-faulted afresh each time: project_points and a
        # z-buffer over 500k points took 19,000 page faults and 0.070 s of CPU a call with it,
        # 4,500 and 0.025 s without (as in a plain process, where the variable alone gives 19,000).
        "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    }
    with dask.config.set(config):
        return LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.CRITICAL if quiet else logging.WARNING,
            env=dict(THREAD_ENV),
        )


def connect(scheduler: str | None, n_workers: int | None, *, quiet: bool = True):
    """A Client on a new LocalCluster (``scheduler`` None) or on the scheduler at ``scheduler``.

    Returns ``(client, cluster or None)``; raises InputError naming ``--scheduler`` when the
    scheduler cannot be reached or no worker joins it within :data:`WORKER_WAIT_S`.
    """
    from distributed import Client

    if scheduler is None:
        cluster = local_cluster(n_workers, quiet=quiet)
        return Client(cluster), cluster
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as e:
        raise InputError(
            scheduler, f"cannot reach the Dask scheduler ({type(e).__name__}: {e})", "--scheduler"
        ) from None
    try:
        client.wait_for_workers(n_workers or 1, timeout=WORKER_WAIT_S)
    except TimeoutError:
        have = len(client.scheduler_info().get("workers", {}))
        client.close()
        raise InputError(
            scheduler, f"{have} worker(s) joined within {WORKER_WAIT_S:.0f} s, {n_workers or 1} wanted", "--scheduler"
        ) from None
    return client, None


def dashboard_link(client) -> str | None:
    """The dashboard's address when the scheduler serves one, else None.

    The scheduler's HTTP server is always there; the dashboard's pages only with bokeh (on the
    scheduler's machine), so the page itself is asked for.
    """
    import urllib.request

    with contextlib.suppress(Exception):
        if "dashboard" in client.scheduler_info().get("services", {}):
            link = str(client.dashboard_link)
            with urllib.request.urlopen(link, timeout=2) as r:
                if r.status == 200:
                    return link
    return None


def _submit(client, task: Task, avoid: str | None = None):
    kw: dict = {"pure": False, "key": f"sketchfit-run-{task.spec.index}-{task.attempt}-{secrets.token_hex(4)}"}
    if avoid is not None:
        others = [w for w in client.scheduler_info().get("workers", {}) if w != avoid]
        if others:
            kw.update(workers=others, allow_other_workers=True)
    return client.submit(execute, task, **kw)


def _lost(task: Task, t0: float, error: str) -> dict:
    return {
        "name": task.spec.name,
        "status": "failed",
        "exit_code": 1,
        "seconds": round(time.perf_counter() - t0, 3),
        "error": error,
        "attempts": task.attempt,
        "worker": None,
        "key": None,
    }


def _infra_error(e: BaseException) -> tuple[str, str | None]:
    """(one line, the worker it ran on) for an exception a future raised (the run's task never does)."""
    last = getattr(getattr(e, "last_worker", None), "address", None)
    line = f"{type(e).__name__}: {e}".splitlines()[0]
    if type(e).__name__ == "KilledWorker":
        line = f"the worker running it died ({line})"
    return line, last


def run_batch(
    specs: Sequence[RunSpec],
    out: str | os.PathLike,
    client,
    *,
    force: bool = False,
    quiet: bool = False,
    manifest: str | None = None,
) -> tuple[dict, int]:
    """Run every spec on ``client``'s cluster; write and return ``OUT/batch.json`` and the exit status.

    The exit status is 0 when every run succeeded (or was skipped as complete), 1 otherwise.
    """
    from distributed import as_completed
    from tqdm import tqdm

    from sketchfit.io.outdir import OutputFile

    summary_file = OutputFile(Path(out) / SUMMARY_NAME, option="--out")
    summary_file.open()  # before any work: a file in the way, a read-only disk, another batch in OUT
    out_root = str(Path(os.path.abspath(os.path.expanduser(os.fspath(out)))))
    results: dict[int, dict] = {}
    t_start = {s.index: time.perf_counter() for s in specs}
    bar = tqdm(
        total=len(specs), desc="batch", unit="run", file=sys.stderr, disable=True if quiet else None, leave=False
    )
    futures: dict = {}
    done = False
    try:
        client.register_plugin(ThreadLimits(), name=ThreadLimits.name)
        for s in specs:
            task = Task(s, out_root, force)
            futures[_submit(client, task)] = task
        pending = as_completed(list(futures))
        for fut in pending:
            task = futures.pop(fut)
            try:
                res = fut.result()
                worker = None
            except Exception as e:  # the worker died, or the connection to it
                error, worker = _infra_error(e)
                res = _lost(task, t_start[task.spec.index], error)
            if res["status"] == "failed" and res["exit_code"] == 1 and task.attempt < MAX_ATTEMPTS:
                again = Task(task.spec, out_root, force, task.attempt + 1)
                nf = _submit(client, again, avoid=worker)
                futures[nf] = again
                pending.add(nf)
                continue
            results[task.spec.index] = res
            bar.update(1)
            if res["status"] == "failed" and not quiet:
                bar.write(
                    f"sketchfit: {res['name']}: failed (exit {res['exit_code']}): {res['error']}", file=sys.stderr
                )
        done = True
    finally:
        bar.close()
        for fut in futures:
            fut.cancel()
        runs = []
        for s in specs:
            r = results.get(s.index)
            if r is None:
                r = _lost(Task(s, out_root), t_start[s.index], "not finished: the batch was stopped")
            runs.append(r)
        summary = {
            "format": "sketchfit-batch",
            "version": 1,
            "manifest": manifest,
            "out": out_root,
            "complete": done,
            "runs": runs,
        }
        try:
            summary_file.path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
            summary_file.commit()
        finally:
            summary_file.close()
    ok = all(r["status"] in ("ok", "skipped") for r in runs)
    return summary, 0 if ok else 1
