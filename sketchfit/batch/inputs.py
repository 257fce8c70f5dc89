"""A run's inputs on the worker that runs it: URLs fetched, content hashed.

- :func:`localise`: a local path as given; a URL through fsspec: ``file://`` is the path itself
  (a shared file system), any other protocol (``s3://``, ``gs://``, ``http://``...) is copied
  into this host's cache (:func:`cache_root`), one folder per URL and per content of the
  remote listing (sizes, ETags or modification times), so the runs of one scene on one host
  fetch it once, and a scene changed at its source is fetched again.
- :func:`input_digests`: SHA-256 of every file a run reads (the scene's folder, the session, the
  cloud).  A file whose size and modification time match the previous record (``known``) keeps
  its recorded digest without being read again (git's index does the same): re-running a
  manifest over large captures costs one ``stat`` per file, not a read of every photo.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
import tempfile
import threading
from pathlib import Path

from sketchfit.errors import InputError

#: digests computed in this process: (path, size, mtime_ns, inode) -> hex, shared by the runs of one worker
_DIGESTS: dict[tuple, str] = {}
_FETCH_LOCK = threading.Lock()


def cache_root() -> Path:
    """Where fetched inputs are kept on this host: ``$SKETCHFIT_BATCH_CACHE``, else the temporary folder."""
    env = os.environ.get("SKETCHFIT_BATCH_CACHE")
    if env:
        return Path(env)
    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"sketchfit-batch-{uid}" / "inputs"


def localise(location: str, storage_options: dict | None = None, *, field: str = "scene") -> str:
    """A local path for ``location`` (a path, or a URL fsspec opens), fetched into the cache if needed.

    Raises InputError naming the URL when it cannot be listed or read.
    """
    from sketchfit.batch.manifest import is_url

    if not is_url(location):
        return location
    import fsspec  # type: ignore[import-untyped]

    protocol = location.split("://", 1)[0]
    opts = dict((storage_options or {}).get(protocol, {}))
    try:
        fs, path = fsspec.core.url_to_fs(location, **opts)
    except (ImportError, ValueError) as e:
        raise InputError(location, f"cannot open this URL ({e})", field) from None
    if "file" in _protocols(fs):
        return path  # a shared file system: read in place
    try:
        single = bool(fs.isfile(path))
        listing = {path: fs.info(path)} if single else fs.find(path, detail=True)
        if not listing:
            raise FileNotFoundError(path)
    except FileNotFoundError:
        raise InputError(location, "no such object or prefix", field) from None
    except Exception as e:  # botocore, aiohttp, ...: their errors share no base class but Exception
        raise InputError(location, f"cannot be listed: {type(e).__name__}: {e}", field) from None
    root = path.rstrip("/")
    entries = sorted(
        (Path(p).name if single else os.path.relpath(p, root), int(info.get("size") or 0), _version(info))
        for p, info in listing.items()
        if info.get("type", "file") != "directory"
    )
    fingerprint = hashlib.sha256(json.dumps(entries).encode()).hexdigest()[:16]
    target = cache_root() / hashlib.sha256(location.encode()).hexdigest()[:16] / fingerprint
    with _FETCH_LOCK:  # one fetch per URL and content in this process; other processes race by rename
        if not target.exists():
            tmp = target.with_name(f".{fingerprint}.tmp-{secrets.token_hex(4)}")
            tmp.mkdir(parents=True)
            try:
                for rel, _size, _v in entries:
                    local = tmp / rel
                    local.parent.mkdir(parents=True, exist_ok=True)
                    fs.get_file(path if single else f"{root}/{rel}", str(local))
                try:
                    os.rename(tmp, target)
                except OSError:
                    if not target.exists():
                        raise
            except Exception as e:
                if isinstance(e, OSError) and not isinstance(e, FileNotFoundError):
                    raise  # a local problem (a full disk): main's one-line OSError report names the path
                raise InputError(location, f"cannot be fetched: {type(e).__name__}: {e}", field) from None
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
    return str(target / entries[0][0]) if single else str(target)


def _protocols(fs) -> tuple:
    p = fs.protocol
    return tuple(p) if isinstance(p, (tuple, list)) else (p,)


def _version(info: dict) -> str:
    """What changes when the remote object does (S3 ETag, else a modification time)."""
    for k in ("ETag", "etag", "md5", "mtime", "LastModified", "last_modified", "updated", "created"):
        if info.get(k) is not None:
            return f"{k}={info[k]}"
    return ""


def scene_files(scene: str, exclude=()) -> list[Path]:
    """The files of a scene: its folder (a ``.nvm`` file's folder), hidden names and ``exclude`` left out.

    Everything a scene may read lives there (photos, model, clouds); files it does not read (a
    ``truth/`` folder) only make the content key conservative.
    """
    root = Path(scene)
    if root.is_file():
        root = root.parent
    skip = {os.path.abspath(p) for p in exclude}
    found: list[Path] = []
    for r, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and os.path.abspath(os.path.join(r, d)) not in skip)
        found += [Path(r) / f for f in sorted(files) if not f.startswith(".")]
    return found


def file_digest(path: Path, known: dict | None = None) -> tuple[list, bool]:
    """``([size, mtime_ns, sha256], read)`` of a file; ``known`` (path -> that triple) spares the read."""
    st = os.stat(path)
    mem = (str(path), st.st_size, st.st_mtime_ns, st.st_ino)
    old = (known or {}).get(str(path))
    if old is not None and list(old[:2]) == [st.st_size, st.st_mtime_ns]:
        return [st.st_size, st.st_mtime_ns, old[2]], False
    if mem not in _DIGESTS:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        _DIGESTS[mem] = h.hexdigest()
    return [st.st_size, st.st_mtime_ns, _DIGESTS[mem]], True


def input_digests(files, known: dict | None = None) -> tuple[dict, int]:
    """``({path: [size, mtime_ns, sha256]}, files read)`` over ``files`` (paths)."""
    table, read = {}, 0
    for p in files:
        table[str(p)], r = file_digest(Path(p), known)
        read += int(r)
    return table, read


def content_key(inputs: dict, settings: dict, version: str) -> str:
    """The run's content hash over its inputs, settings and sketchfit's version.

    Parameters
    ----------
    inputs : dict
        role (``"scene"``, ``"session"``, ``"cloud"``) -> ``(location, root, table)``: the location
        as the manifest gives it (a moved scene is another run: the report names it), the local
        folder or file the table's paths are taken relative to (so that a fetched copy of a scene
        hashes as the scene), and :func:`input_digests`' table.
    """
    doc: dict = {"settings": settings, "sketchfit": version}
    for role, (location, root, table) in sorted(inputs.items()):
        base = Path(root) if Path(root).is_dir() else Path(root).parent
        files = sorted((os.path.relpath(p, base).replace(os.sep, "/"), sha) for p, (_s, _m, sha) in table.items())
        doc[role] = {"location": location, "files": files}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()
