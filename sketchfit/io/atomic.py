"""Atomic file and folder writes: a crash or an error never leaves a file half-written.

Everything sketchfit writes for the user (sessions, autosaves, ``sketchfit fit
--out DIR``) goes through these helpers.  The pattern is the usual one: write
into a temporary file *in the same folder* (so the final step is a rename on
one file system), ``fsync`` it, then :func:`os.replace` it onto the target.
Readers see either the old file or the new one, never a mixture; on any
exception (including ``KeyboardInterrupt`` and :class:`sketchfit.errors.Cancelled`)
the temporary is removed and the old file is untouched.

Temporary names start with a dot and keep the target's extension
(``.mesh.tmp-1a2b3c4d.ply``), so writers that pick a format from the extension
(trimesh, pymeshlab) work on them.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from os import PathLike
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "atomic_dir"]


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


def atomic_write_bytes(path: str | PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def atomic_write_text(path: str | PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically, encoded, newlines untranslated."""
    atomic_write_bytes(path, text.encode(encoding))


@contextlib.contextmanager
def atomic_dir(final_dir: str | PathLike) -> Iterator[Path]:
    """Yield a temporary folder beside ``final_dir``; on success its contents land in ``final_dir``.

    The heavy work (fitting, meshing, writing) happens inside the temporary
    folder; only when the block returns normally are its files fsynced and
    moved into ``final_dir``:

    - if ``final_dir`` does not exist, the temporary folder is renamed onto it
      in one step (atomic as a whole);
    - otherwise each file is moved with :func:`os.replace` (atomic per file;
      existing files of the same name are replaced, other existing files are
      left alone), sub-folders are created as needed.

    When the block raises, the temporary folder and everything in it are
    removed and ``final_dir`` is untouched.  This is what ``sketchfit fit --out
    DIR`` relies on for "nothing in DIR is left half-written".

    Parameters
    ----------
    final_dir : str or PathLike
        The output folder; its parent folders are created if needed.

    Yields
    ------
    tmp_dir : Path
        The temporary folder to write into (same layout as ``final_dir``).
    """
    final = Path(final_dir)
    final.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        tmp = final.with_name(f".{final.name}.tmp-{secrets.token_hex(4)}")
        try:
            os.mkdir(tmp, 0o777)  # umask decides, as for mkdir(1); mkdtemp's 0o700 would stick
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover
        raise FileExistsError(f"could not create a temporary folder beside {final}")
    try:
        yield tmp
        for root, _dirs, files in os.walk(tmp):
            for name in files:
                _fsync_file(Path(root) / name)
        if not final.exists():
            os.replace(tmp, final)
        else:
            _merge_into(tmp, final)
        _fsync_dir(final.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(tmp, ignore_errors=True)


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
