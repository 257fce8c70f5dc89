"""Output locations that cannot be broken: checked before any work, owned by one run, replaced whole.

Every command that writes for the user (``fit``, ``select``, ``baseline``,
``densify``, ``reconstruct``; the GUI's File > Export) goes through
:class:`OutputDir` (a folder) or :class:`OutputFile` (one file):

1. **Checked before any work** (:meth:`open`): the target is not a file where
   a folder is wanted (or the reverse), its parent is a folder, the folder it
   lands in is writable (``os.access``, then for real: the lock file and the
   temporary folder are created right away, which also catches read-only file
   systems and root on a read-only mount), and the disk has at least
   ``min_free`` bytes free (:data:`MIN_FREE_BYTES`).  Every failure is an
   :class:`~sketchfit.errors.InputError` naming the path: one line, exit 2.
2. **Owned by one run**: ``PARENT/.NAME.lock`` is held with ``fcntl.flock``
   for the whole run (the kernel releases it when the process dies, even on
   SIGKILL); it holds ``{"pid", "host", "started"}`` so that a second run is
   refused with a message naming the holder.  The holder unlinks the file
   while it still holds the lock; a run that locked a file which is no longer
   the one at the path (it lost that race) opens the path again.  Nested
   opens of the same target in one thread (``run_reconstruct`` then
   ``reconstruct_scene``'s :func:`~sketchfit.io.atomic.atomic_dir`) share the lock.
3. **Leftovers of killed runs are repaired** as soon as the lock is held (no
   live sketchfit process can own them then): temporary folders and files
   ``.NAME.tmp-*`` (and, for files, ``.STEM.tmp-*.SUFFIX`` from
   :func:`~sketchfit.io.atomic.atomic_path` and ``.NAME.*.tmp`` from
   :mod:`sketchfit.io.ply`) are deleted; a ``.NAME.old-*`` folder with no
   ``NAME`` beside it (a crash between the two renames of the fallback below)
   is renamed back to ``NAME``, otherwise deleted.
4. **Replaced whole** (``replace=True``, what ``fit --out`` uses): the work is
   written into ``.NAME.tmp-XXXX`` beside the target; :meth:`commit` swaps it
   with the old folder in one ``renameat2(RENAME_EXCHANGE)`` (atomic: readers
   see the old folder or the new one, never neither nor a mixture), then
   deletes the old one.  Where the exchange is unavailable (not Linux, or a
   file system without it) the old folder is renamed aside to
   ``.NAME.old-XXXX``, the new one renamed in, the old one deleted: atomic per
   rename; a crash between the two leaves no ``NAME`` and the complete
   ``.NAME.old-XXXX``, which the next run into ``NAME`` renames back (step 3).
   Only a folder that looks like a sketchfit output is replaced: empty, or
   holding a ``report.json`` that is a sketchfit report; never the file
   system's root, the home folder, a folder holding the current folder or one
   of the run's inputs, nor a mount point.  Anything else is refused before
   any work, and checked again just before the swap.
   ``replace=False`` merges instead (each file replaced atomically, others
   left alone): ``baseline --out DIR``, ``reconstruct --out SCENE``.

Stopping on signals: :func:`stop_on_signals` (installed by ``sketchfit.cli.main``)
turns SIGTERM and SIGINT into :class:`Terminated` (a ``KeyboardInterrupt``)
raised in the main thread, and cancels every :func:`watch`\\ ed progress, so the
work unwinds through the ``with`` blocks that remove the temporary folder and
release the lock.  A signal during the final swap (:func:`critical`) is acted
on just after it.  Further signals while unwinding are ignored.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import secrets
import shutil
import signal
import socket
import sys
import threading
import time
import weakref
from os import PathLike
from pathlib import Path

from sketchfit.errors import InputError

try:  # pragma: no cover - always there on Linux and macOS
    import fcntl
except ImportError:  # pragma: no cover - Windows: no lock, the rest still holds
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "MIN_FREE_BYTES",
    "OutputDir",
    "OutputFile",
    "Terminated",
    "critical",
    "lock_path",
    "stop_on_signals",
    "stop_requested",
    "watch",
]

#: Refuse to start when the output's disk has less than this free (the bundled example's outputs are
#: ~12 MB; a 10M-point selection is ~270 MB, which no fixed figure covers: ENOSPC is still caught).
MIN_FREE_BYTES = 50 * 2**20


def lock_path(target: str | PathLike) -> Path:
    """``PARENT/.NAME.lock``: the lock file of the output ``target``."""
    t = _absolute(target)
    return t.with_name(f".{t.name}.lock")


def _absolute(path: str | PathLike) -> Path:
    # Symlinks resolved: the folder replaced (and locked) is the real one, not a link to it.
    return Path(os.path.abspath(os.path.expanduser(os.fspath(path)))).resolve()


def _why(e: OSError) -> str:
    return e.strerror or str(e)


# ----------------------------------------------------------------------------------------- lock
_HELD: dict[str, list] = {}  # lock path -> [thread ident, depth, fd]
_HELD_GUARD = threading.Lock()


class OutputLock:
    """``flock`` on ``PARENT/.NAME.lock`` for the output ``target`` (see the module's docstring)."""

    def __init__(self, target: str | PathLike, shown: str | PathLike | None = None):
        self.target = _absolute(target)
        self.shown = str(shown if shown is not None else target)
        self.path = lock_path(self.target)
        self._held = False

    def acquire(self) -> bool:
        """Take the lock; raises InputError naming the holder when another run has it.

        Returns False when this thread already held it (a nested open), True otherwise.
        """
        key = str(self.path)
        me = threading.get_ident()
        with _HELD_GUARD:
            held = _HELD.get(key)
            if held is not None and held[0] == me:
                held[1] += 1
                self._held = True
                return False
        if fcntl is None:  # pragma: no cover
            self._held = True
            with _HELD_GUARD:
                _HELD[key] = [me, 1, None]
            return True
        for _ in range(100):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                holder = _read_holder(fd)
                os.close(fd)
                if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise InputError(
                        self.shown,
                        f"another sketchfit run ({holder}) is writing this output; "
                        "wait for it to finish or choose another output",
                    ) from None
                raise
            try:
                st, now = os.fstat(fd), os.stat(self.path)
                same = (st.st_dev, st.st_ino) == (now.st_dev, now.st_ino)
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the previous holder unlinked it after we opened it: take the new one
        else:  # pragma: no cover
            raise OSError(errno.EAGAIN, "could not take the output lock", str(self.path))
        info = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        os.ftruncate(fd, 0)
        os.write(fd, (json.dumps(info) + "\n").encode())
        with _HELD_GUARD:
            _HELD[key] = [me, 1, fd]
        self._held = True
        return True

    def release(self) -> None:
        if not self._held:
            return
        self._held = False
        key = str(self.path)
        with _HELD_GUARD:
            held = _HELD.get(key)
            if held is None:
                return
            held[1] -= 1
            if held[1] > 0:
                return
            del _HELD[key]
        fd = held[2]
        if fd is None:  # pragma: no cover
            return
        # Unlink while still holding it: whoever opened the old file re-checks its inode (acquire).
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        os.close(fd)


def _read_holder(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        d = json.loads(os.read(fd, 4096).decode("utf-8", "replace") or "{}")
        return f"pid {d['pid']} on {d.get('host', '?')}, started {d.get('started', '?')}"
    except (OSError, ValueError, KeyError, TypeError):
        return "pid unknown"


# --------------------------------------------------------------------------------- the outputs
class _Output:
    """What :class:`OutputDir` and :class:`OutputFile` share: the checks, the lock, the repair."""

    is_dir = True

    def __init__(
        self, target: str | PathLike, *, min_free: int = MIN_FREE_BYTES, option: str | None = "--out", inputs=()
    ):
        self.shown = os.fspath(target)
        self.final = _absolute(target)
        self.min_free = int(min_free or 0)
        self.option = option
        self.inputs = [os.fspath(p) for p in inputs if p is not None]
        self.tmp: Path | None = None
        self._lock: OutputLock | None = None
        self._open = False

    # -- errors name the path the user gave, and the option
    def _error(self, message: str, path=None) -> InputError:
        return InputError(self.shown if path is None else path, message, self.option)

    def _check_place(self) -> None:
        final = self.final
        if not final.name:
            raise self._error("is the root of the file system")
        for p in self.inputs:
            try:
                same = os.path.samefile(p, final)
            except OSError:
                same = _absolute(p) == final
            if same:
                raise self._error("is one of this run's inputs: writing there would destroy it")
        if final.exists():
            if self.is_dir and not final.is_dir():
                raise self._error("exists and is not a folder")
            if not self.is_dir and final.is_dir():
                raise self._error("is a folder; give a file name")
        anc = final.parent
        while not anc.exists():
            anc = anc.parent
        if not anc.is_dir():
            raise self._error("is a file, not a folder, so nothing can be written under it", anc)
        self._existing_parent = anc

    def _check_writable(self) -> None:
        anc = self._existing_parent
        if not os.access(anc, os.W_OK | os.X_OK):
            raise self._error("is not writable (permission denied)", anc)
        if self.min_free > 0:
            try:
                free = shutil.disk_usage(anc).free
            except OSError:
                free = None  # unknown: ENOSPC during the writes is still caught
            if free is not None and free < self.min_free:
                raise self._error(
                    f"only {free / 2**20:.1f} MB free on its disk, at least {self.min_free / 2**20:.0f} MB are needed",
                    anc,
                )

    def _check_replaceable(self) -> None:
        """Subclasses: refuse to touch what is not theirs."""

    def open(self) -> _Output:
        """Check the output location, take its lock, repair leftovers, create the temporary.

        Raises InputError (one line, naming the path) before any work is done.
        """
        if self._open:
            return self
        self._check_place()
        self._check_replaceable()
        self._check_writable()
        parent = self.final.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise self._error(f"cannot create the folder: {_why(e)}", e.filename or parent) from None
        lock = OutputLock(self.final, self.shown)
        try:
            first = lock.acquire()
        except OSError as e:
            raise self._error(f"cannot write there: {_why(e)}", parent) from None
        self._lock = lock
        try:
            # Not when nested (this thread held the lock already): the outer open repaired, and owns a temporary.
            if first:
                _repair_leftovers(self.final, self.is_dir)
            self._check_place()  # again: it may have changed while another run held the lock
            self._check_replaceable()
            self.tmp = self._make_temp()
        except BaseException:
            lock.release()
            self._lock = None
            raise
        self._open = True
        return self

    def _make_temp(self) -> Path:
        for _ in range(100):
            tmp = self.final.with_name(f".{self.final.name}.tmp-{secrets.token_hex(4)}")
            try:
                os.mkdir(tmp, 0o777)  # umask decides, as for mkdir(1)
                return tmp
            except FileExistsError:
                continue
            except OSError as e:
                raise self._error(f"cannot write there: {_why(e)}", self.final.parent) from None
        raise self._error("could not create a temporary folder beside it")  # pragma: no cover

    def abort(self) -> None:
        """Remove the temporary (the target is untouched) and release the lock."""
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None
        self.close()

    def close(self) -> None:
        """Release the lock (after :meth:`commit` or :meth:`abort`)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        self._open = False

    def commit(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def __enter__(self):
        return self.open()

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            try:
                self.commit()
            except BaseException:
                self.abort()
                raise
            self.close()
        else:
            self.abort()
        return False


class OutputDir(_Output):
    """An output folder written into a temporary beside it, then moved into place (module docstring).

    Parameters
    ----------
    target : path
        The output folder; its parents are created.
    replace : bool
        True: the new folder replaces the old one as a whole (``fit --out``); only an empty folder or a
        sketchfit output is replaced.  False: the new files are merged into it, one rename each.
    min_free : int
        Bytes that must be free on the disk (0: not checked).
    option : str or None
        The command-line option named in errors (``"--out"``; None in the GUI).
    inputs : paths
        The run's inputs: a folder holding one of them is never replaced.

    Examples
    --------
    >>> with OutputDir("out") as out:                # doctest: +SKIP
    ...     (out.tmp / "report.json").write_text("{}")
    """

    def __init__(self, target, *, replace: bool = True, **kw):
        super().__init__(target, **kw)
        self.replace = bool(replace)

    def _check_replaceable(self) -> None:
        if not self.replace or not self.final.is_dir():
            return
        why = replace_refusal(self.final, self.inputs)
        if why:
            raise self._error(f"{why}; not replacing it (choose another output folder)")

    def commit(self) -> None:
        """Move the finished temporary folder into place (replace or merge) and fsync."""
        from sketchfit.io.atomic import _fsync_dir, _fsync_tree, _merge_into, replace_dir

        if self.tmp is None:
            raise RuntimeError("commit() without open()")
        tmp = self.tmp
        try:
            _fsync_tree(tmp)
            with critical():
                if self.replace:
                    if self.final.exists():
                        self._check_replaceable()  # the user may have put files there meanwhile
                    replace_dir(tmp, self.final)
                elif not self.final.exists():
                    os.rename(tmp, self.final)
                else:
                    _merge_into(tmp, self.final)
                _fsync_dir(self.final.parent)
        except OSError as e:
            raise self._error(f"cannot move the new output into place: {_why(e)}") from None
        shutil.rmtree(tmp, ignore_errors=True)  # the old folder after an exchange; else nothing
        self.tmp = None


class OutputFile(_Output):
    """One output file (``select --out POINTS.ply``): written at :attr:`path`, then renamed onto the target.

    :attr:`path` (same name as the target, inside a temporary folder beside it) is what the writer
    writes; :meth:`commit` renames it onto the target in one step.
    """

    is_dir = False

    @property
    def path(self) -> Path:
        if self.tmp is None:
            raise RuntimeError("open() first")
        return self.tmp / self.final.name

    def commit(self) -> None:
        from sketchfit.io.atomic import _fsync_dir, _fsync_file

        if self.tmp is None:
            raise RuntimeError("commit() without open()")
        src = self.path
        try:
            if not src.is_file():
                raise FileNotFoundError(errno.ENOENT, "nothing was written", str(self.final))
            with contextlib.suppress(OSError):
                os.chmod(src, os.stat(self.final).st_mode & 0o7777)  # an existing file keeps its mode
            _fsync_file(src)
            with critical():
                os.replace(src, self.final)
                _fsync_dir(self.final.parent)
        except OSError as e:
            raise self._error(f"cannot write it: {_why(e)}") from None
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp = None


def replace_refusal(folder: Path, inputs=()) -> str | None:
    """Why the existing ``folder`` must not be replaced as a whole, or None when it may be."""
    folder = _absolute(folder)
    if not folder.name:
        return "is the root of the file system"
    with contextlib.suppress(RuntimeError, KeyError, OSError):
        if folder == Path.home().resolve():
            return "is your home folder"
    with contextlib.suppress(OSError):
        cwd = Path.cwd().resolve()
        if cwd == folder or folder in cwd.parents:
            return "holds the current folder"
    for p in inputs:
        rp = _absolute(p)
        if rp == folder or folder in rp.parents:
            return f"holds the input {p}"
    try:
        if os.stat(folder).st_dev != os.stat(folder.parent).st_dev:
            return "is a mount point"
        empty = not any(os.scandir(folder))
    except OSError as e:
        return f"cannot be read ({_why(e)})"
    if empty:
        return None
    rep = folder / "report.json"
    try:
        d = json.loads(rep.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return "is not empty and has no report.json, so it does not look like a sketchfit output"
    except (OSError, ValueError):
        return "has a report.json that is not a sketchfit report"
    if not isinstance(d, dict) or not (d.get("format") == "sketchfit-report" or isinstance(d.get("primitives"), list)):
        return "has a report.json that is not a sketchfit report"
    return None


def _stale_names(target: Path, is_dir: bool) -> list[str]:
    name = target.name
    pats = [f".{name}.tmp-*", f".{name}.old-*"]
    if not is_dir:
        pats += [f".{target.stem}.tmp-*{target.suffix}", f".{name}.*.tmp"]
    return pats


def _repair_leftovers(target: Path, is_dir: bool) -> list[Path]:
    """Delete a killed run's temporaries beside ``target``; restore a folder lost between two renames.

    Only called with ``target``'s lock held: no live sketchfit run owns any of them.
    Returns what was removed (or restored).
    """
    parent = target.parent
    if not parent.is_dir():
        return []
    found: list[Path] = []
    for pat in _stale_names(target, is_dir):
        found += [p for p in parent.glob(pat) if p not in found]
    done = []
    olds = sorted(
        (p for p in found if p.name.startswith(f".{target.name}.old-") and p.is_dir()), key=lambda p: p.stat().st_mtime
    )
    if olds and not os.path.lexists(target):
        with contextlib.suppress(OSError):
            os.rename(olds[-1], target)  # the previous output, lost between the two renames: back
            done.append(olds[-1])
            found.remove(olds[-1])
    for p in found:
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            done.append(p)
        except OSError:
            pass
    return done


# --------------------------------------------------------------------------------------- signals
class Terminated(KeyboardInterrupt):
    """Raised in the main thread when SIGTERM or SIGINT arrives (see :func:`stop_on_signals`)."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)


_STOP = {"signum": None, "raised": False, "critical": 0}
_WATCHED: weakref.WeakSet = weakref.WeakSet()


def watch(progress) -> None:
    """Cancel ``progress`` (a :class:`sketchfit.progress.Progress`) when a stop signal arrives."""
    if progress is not None:
        _WATCHED.add(progress)
        if _STOP["signum"] is not None:
            progress.cancel()


def stop_requested() -> int | None:
    """The signal number that asked this process to stop, or None."""
    return _STOP["signum"]


@contextlib.contextmanager
def critical():
    """A few steps a stop signal must not split (the final renames): it is acted on right after."""
    _STOP["critical"] += 1
    try:
        yield
    finally:
        _STOP["critical"] -= 1
    if not _STOP["critical"] and _STOP["signum"] is not None and not _STOP["raised"]:
        _STOP["raised"] = True
        raise Terminated(_STOP["signum"])


def _on_signal(signum, frame):
    if _STOP["signum"] is not None:
        return  # already stopping: let the clean-up finish
    _STOP["signum"] = signum
    for p in list(_WATCHED):
        with contextlib.suppress(Exception):
            p.cancel()
    if _STOP["critical"]:
        return
    _STOP["raised"] = True
    raise Terminated(signum)


#: Extension modules that install C-level handlers of their own when imported (pycolmap: glog's
#: failure handler takes SIGTERM, prints a stack trace and dies by the signal).  Python's handlers are
#: put back as soon as one is imported while stop_on_signals is in force.
SIGNAL_GRABBERS = frozenset({"pycolmap"})


class _ReinstallAfterImport:
    """A ``sys.meta_path`` finder that re-installs our handlers once a SIGNAL_GRABBERS module ran."""

    def __init__(self, reinstall):
        self._reinstall = reinstall

    def find_spec(self, name, path=None, target=None):
        if name not in SIGNAL_GRABBERS:
            return None
        spec = None
        for finder in sys.meta_path:
            find = getattr(finder, "find_spec", None)
            if finder is self or find is None:
                continue
            spec = find(name, path, target)
            if spec is not None:
                break
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        real_exec, reinstall = spec.loader.exec_module, self._reinstall

        def exec_module(module):
            try:
                real_exec(module)
            finally:
                reinstall()

        spec.loader.exec_module = exec_module  # this spec's own loader instance
        return spec


def stop_on_signals(signums=(signal.SIGTERM, signal.SIGINT)):
    """Install the stop handlers; returns a function that puts the previous ones back.

    Does nothing (returns a no-op) outside the main thread, where Python cannot handle signals; a
    signal the parent process set to be ignored stays ignored.  Modules that take the signals over
    at import (:data:`SIGNAL_GRABBERS`) get them taken back right after.
    """
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    _STOP.update(signum=None, raised=False, critical=0)
    previous = {}
    for s in signums:
        with contextlib.suppress(OSError, ValueError):
            if signal.getsignal(s) is signal.SIG_IGN:
                continue  # ignored by whoever started us (nohup, a background job): keep it so
            previous[s] = signal.signal(s, _on_signal)

    def reinstall():
        for s in previous:
            with contextlib.suppress(OSError, ValueError):  # ValueError: imported outside the main thread
                signal.signal(s, _on_signal)

    hook = _ReinstallAfterImport(reinstall)
    sys.meta_path.insert(0, hook)

    def restore():
        with contextlib.suppress(ValueError):
            sys.meta_path.remove(hook)
        for s, h in previous.items():
            with contextlib.suppress(OSError, ValueError, TypeError):
                signal.signal(s, h if h is not None else signal.SIG_DFL)
        _STOP.update(signum=None, raised=False, critical=0)
        _WATCHED.clear()

    return restore
