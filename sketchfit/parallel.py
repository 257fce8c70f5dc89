"""Two-thread helpers for the large-array passes (projection, depth buffers, mixtures).

:func:`run_shared` runs zero-argument calls on a small shared thread pool; :func:`chunked` and
:func:`flatnonzero32` split a pass over an array into chunks for it; :func:`one_blas_thread`
keeps OpenBLAS off the second core for the thin matrix products.  numpy's and OpenCV's passes
release the GIL, so two threads gain on the 2-core machines sketchfit targets while the GUI
keeps its thread.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import sys
import threading

import numpy as np

_CONTROLLER = None
_CONTROLLER_MODULES = -1  # len(sys.modules) when _CONTROLLER looked for the BLAS libraries
_POOL = None
_POOL_PREFIX = "sketchfit-mixture"
#: Threads of the shared passes: measured on a 2-core machine, 1M points, 3 views' strokes new:
#: the exact mixture pass took 145 ms with one, 125 ms with two.
EXACT_THREADS = max(1, min(2, os.cpu_count() or 1))


def run_shared(calls: list, threads: int = EXACT_THREADS) -> list:
    """Run the zero-argument ``calls`` on up to ``threads`` threads (this one included), each
    taking the next call when it finishes one; returns their results in order.  Exceptions
    propagate (the first one, after every started call has ended)."""
    calls = list(calls)
    # (serial inside a pool thread: a call there must not wait on work queued behind itself)
    if threads <= 1 or len(calls) <= 1 or threading.current_thread().name.startswith(_POOL_PREFIX):
        return [c() for c in calls]
    results: list = [None] * len(calls)
    errors: list = []
    counter = itertools.count()
    lock = threading.Lock()

    def worker():
        while not errors:
            with lock:
                i = next(counter)
            if i >= len(calls):
                return
            try:
                results[i] = calls[i]()
            except BaseException as e:  # re-raised in the caller's thread
                errors.append(e)

    futs = [_pool(threads).submit(worker) for _ in range(min(threads, len(calls)) - 1)]
    worker()
    for f in futs:
        if not f.cancel():  # (one still queued behind other work has nothing left to do)
            f.result()
    if errors:
        raise errors[0]
    return results


def _pool(threads: int):
    global _POOL
    if _POOL is None or _POOL._max_workers < threads - 1:
        from concurrent.futures import ThreadPoolExecutor

        _POOL = ThreadPoolExecutor(max(1, threads - 1), thread_name_prefix=_POOL_PREFIX)
    return _POOL


def one_blas_thread():
    """A context limiting every loaded BLAS library to one thread, for its duration (process-wide).

    Its threads on thin (rows x 4) products gain no time and spin the second core (measured: same
    wall time, twice the CPU), which the GUI needs; on the ellipsoid refinement's (n, 9) SVDs they
    were ~60x slower, and on the curve fits' EM 10-20x.  One ThreadpoolController is kept: finding
    the BLAS libraries costs ~3 ms a call, setting the limit microseconds.  It is found again when
    modules were imported since (scipy.linalg loads its own OpenBLAS beside numpy's: a controller
    found before that would leave scipy's threads on).  Without threadpoolctl: no limit.
    """
    global _CONTROLLER, _CONTROLLER_MODULES
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        return contextlib.nullcontext()
    loaded = len(sys.modules)
    if _CONTROLLER is None or loaded != _CONTROLLER_MODULES:
        _CONTROLLER, _CONTROLLER_MODULES = ThreadpoolController(), loaded
    return _CONTROLLER.limit(limits=1, user_api="blas")


def chunked(n: int, chunk: int, fn, per_call: int = 16) -> None:
    """``fn(a)`` for every chunk start ``a`` in [0, n), on two threads (each call takes ``per_call``
    chunks).  The chunks must write disjoint slices of their outputs."""
    starts = list(range(0, n, chunk))
    groups = [starts[k : k + per_call] for k in range(0, len(starts), per_call)]
    run_shared([lambda g=g: [fn(a) for a in g] for g in groups])


def flatnonzero32(mask: np.ndarray, chunk: int = 1 << 18) -> np.ndarray:
    """``np.flatnonzero(mask)`` as int32 (int64 from 2^31 elements), in chunks on two threads.

    numpy's int64 result is 8 bytes per hit: at 10M points that transient alone
    was 76 MiB of the selection's peak memory.  Counted per chunk first, so each
    chunk writes its own slice of the result.
    """
    mask = np.asarray(mask).reshape(-1)
    n = len(mask)
    if n >= 2**31:
        return np.flatnonzero(mask)
    starts = list(range(0, n, chunk))
    counts = run_shared([lambda a=a: int(np.count_nonzero(mask[a : a + chunk])) for a in starts])
    offs = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    out = np.empty(int(offs[-1]), np.int32)

    def fill(c):
        a, k0, k1 = starts[c], int(offs[c]), int(offs[c + 1])
        if k1 > k0:
            out[k0:k1] = np.flatnonzero(mask[a : a + chunk])
            out[k0:k1] += a

    run_shared([lambda c=c: fill(c) for c in range(len(starts))])
    return out
