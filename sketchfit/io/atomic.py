"""Atomic file and folder writes: a crash or an error never leaves a file half-written.

Everything sketchfit writes for the user (sessions, autosaves, PLY files, ``sketchfit
fit --out DIR``) goes through these helpers.  The pattern is the usual one: write
into a temporary file *in the same folder* (so the final step is a rename on
one file system), ``fsync`` it, then :func:`os.replace` it onto the target.
Readers see either the old file or the new one, never a mixture; on any
exception (including ``KeyboardInterrupt`` and :class:`sketchfit.errors.Cancelled`)
the temporary is removed and the old file is untouched.

Temporary names start with a dot and keep the target's extension
(``.mesh.tmp-1a2b3c4d.ply``), so writers that pick a format from the extension
(trimesh, pymeshlab) work on them.

Folders (:func:`atomic_dir`) are written into ``.NAME.tmp-XXXX`` beside the
target and then either swapped in whole (:func:`replace_dir`: one
``renameat2(RENAME_EXCHANGE)`` on Linux, else two renames) or merged file by
file; the checks made before any work, the lock that makes one run own an
output, and the repair of what a killed run left are in
:mod:`sketchfit.io.outdir`.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import shutil
from collections.abc import Iterator
from os import PathLike
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "atomic_dir", "replace_dir"]


def _fsync_file(path: Path) -> None:
    # O_RDWR rather than O_RDONLY: fsync on a read-only descriptor is refused on
    # some platforms (Windows); on Linux either flushes the inode's dirty pages.
    fd = os.open(path, os.O_RDWR)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    # Makes the rename itself durable.  Not possible on Windows (and not needed
    # there); some network file systems refuse it too, which is harmless.
    if os.name != "posix":
        return
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _temp_name(target: Path) -> Path:
    return target.with_name(f".{target.stem}.tmp-{secrets.token_hex(4)}{target.suffix}")


@contextlib.contextmanager
def atomic_path(path: str | PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``.

    The temporary file already exists (empty) when the block starts, which
    reserves its name; the block overwrites it with any writer.  When the block
    returns normally the temporary is fsynced and :func:`os.replace`\\ d onto
    ``path`` (an existing file keeps its permission bits).  When the block
    raises, the temporary is removed and ``path`` is left as it was.

    Parameters
    ----------
    path : str or PathLike
        The final file.  Its folder must exist.

    Yields
    ------
    tmp : Path
        The temporary file to write.

    Examples
    --------
    >>> with atomic_path("out/mesh.ply") as tmp:          # doctest: +SKIP
    ...     mesh.export(tmp)
    """
    target = Path(path)
    # O_EXCL: never clobber another writer's temporary; mode 0o666 lets the
    # umask decide the permissions, as for a file opened normally (mkstemp's
    # 0o600 would make every saved session private).
    for _ in range(100):
        tmp = _temp_name(target)
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 collisions of 32 random bits
        raise FileExistsError(f"could not create a temporary file beside {target}")
    os.close(fd)
    try:
        yield tmp
        with contextlib.suppress(OSError):
            os.chmod(tmp, os.stat(target).st_mode & 0o7777)
        _fsync_file(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(target.parent)


def atomic_write_bytes(path: str | PathLike, data: bytes, *, parents: bool = False) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`).

    The one whole-file writer of the package (PLY clouds and meshes, NVM files, JSON):
    ``parents=True`` creates the missing folders first, as writers of a scene's
    ``dense/fused.ply`` need.
    """
    if parents:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def atomic_write_text(path: str | PathLike, text: str, encoding: str = "utf-8", *, parents: bool = False) -> None:
    """Write ``text`` to ``path`` atomically, encoded, newlines untranslated."""
    atomic_write_bytes(path, text.encode(encoding), parents=parents)


@contextlib.contextmanager
def atomic_dir(final_dir: str | PathLike, *, replace: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``final_dir``; on success it lands in ``final_dir``.

    The heavy work (fitting, meshing, writing) happens inside the temporary
    folder; only when the block returns normally are its files fsynced and
    moved into ``final_dir``:

    - if ``final_dir`` does not exist, the temporary folder is renamed onto it
      in one step (atomic as a whole);
    - ``replace=True`` (what ``sketchfit fit --out DIR`` uses): the new folder
      replaces the old one as a whole (:func:`replace_dir`), so no file of an
      earlier run survives; only an empty folder or a sketchfit output is
      replaced (anything else raises :class:`~sketchfit.errors.InputError`
      before the block runs);
    - ``replace=False``: each file is moved with :func:`os.replace` (atomic per
      file; existing files of the same name are replaced, other existing files
      are left alone), sub-folders are created as needed.

    The folder's lock (``.NAME.lock`` beside it) is held meanwhile, and the
    leftovers of a killed run into the same folder are cleaned first
    (:mod:`sketchfit.io.outdir`).  When the block raises, the temporary folder
    and everything in it are removed and ``final_dir`` is untouched.  This is
    what ``sketchfit fit --out DIR`` relies on for "nothing in DIR is left
    half-written".

    Parameters
    ----------
    final_dir : str or PathLike
        The output folder; its parent folders are created if needed.
    replace : bool
        Replace the folder as a whole (True) or merge into it (False, the default).

    Yields
    ------
    tmp_dir : Path
        The temporary folder to write into (same layout as ``final_dir``).
    """
    from sketchfit.io.outdir import OutputDir

    with OutputDir(final_dir, replace=replace, min_free=0, option=None) as out:
        yield out.tmp


def _fsync_tree(root: Path) -> None:
    for r, _dirs, files in os.walk(root):
        for name in files:
            _fsync_file(Path(r) / name)


def _renameat2_exchange():
    """``renameat2(..., RENAME_EXCHANGE)`` through libc, or None where there is none."""
    if not os.uname().sysname == "Linux":  # pragma: no cover
        return None
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):  # pragma: no cover - glibc < 2.28, musl without it
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int

    def exchange(a: Path, b: Path) -> None:
        if fn(-100, os.fsencode(a), -100, os.fsencode(b), 2) != 0:  # AT_FDCWD, RENAME_EXCHANGE
            e = ctypes.get_errno()
            raise OSError(e, os.strerror(e), str(b))

    return exchange


_EXCHANGE = _renameat2_exchange()


def replace_dir(new: str | PathLike, final: str | PathLike) -> None:
    """Put the folder ``new`` where ``final`` is, replacing the old ``final`` folder as a whole.

    ``final`` missing: one rename.  Otherwise, on Linux, one
    ``renameat2(RENAME_EXCHANGE)`` swaps the two (atomic: ``final`` is always
    the old folder or the new one) and the old one, now at ``new``'s name, is
    left for the caller to delete.  Without the exchange (other systems, file
    systems without it): ``final`` is renamed aside to ``.NAME.old-XXXX``,
    ``new`` renamed onto ``final``, the old folder deleted.  Each rename is
    atomic; a crash between the two leaves no ``final`` and the complete old
    folder at ``.NAME.old-XXXX``, which :mod:`sketchfit.io.outdir` renames back
    at the start of the next run into ``final``.
    """
    new, final = Path(new), Path(final)
    if not os.path.lexists(final):
        os.rename(new, final)
        return
    if _EXCHANGE is not None:
        try:
            _EXCHANGE(new, final)
            return
        except OSError as e:
            if e.errno not in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
                raise
    aside = final.with_name(f".{final.name}.old-{secrets.token_hex(4)}")
    os.rename(final, aside)
    try:
        os.rename(new, final)
    except BaseException:
        with contextlib.suppress(OSError):
            os.rename(aside, final)  # put the old one back
        raise
    shutil.rmtree(aside, ignore_errors=True)


def _merge_into(src: Path, dst: Path) -> None:
    """Move every file of ``src`` into the same relative place under ``dst``."""
    if not dst.is_dir():
        raise NotADirectoryError(f"{dst} exists and is not a folder")
    for root, dirs, files in os.walk(src):
        rel = Path(root).relative_to(src)
        out = dst / rel
        for d in dirs:
            (out / d).mkdir(exist_ok=True)
        for name in files:
            os.replace(Path(root) / name, out / name)
        _fsync_dir(out)
