"""Autosaves of a session: written a few seconds after each change, offered back after a crash.

An autosave is the session file's JSON (:mod:`sketchfit.session.io`) beside the session
(``<stem>.autosave.json``), or in the user's cache folder for a session never saved, plus
the primitives' fits in a ``.fits.npz`` beside it (:mod:`sketchfit.session.fits`), so that
a recovery shows exactly what was on screen.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from os import PathLike
from pathlib import Path
from typing import Any

from sketchfit.session.io import _write_atomic, load_session, session_to_dict
from sketchfit.session.model import Session

__all__ = ["AUTOSAVE_KEY", "autosave_path", "save_autosave", "find_autosave", "discard_autosave", "load_autosave"]


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sketchfit" / "autosave"


def _cache_file(key: str | PathLike) -> Path:
    try:
        key = str(Path(key).resolve())
    except OSError:
        key = str(key)
    digest = hashlib.sha256(key.encode("utf-8", "surrogatepass")).hexdigest()[:16]
    return _cache_dir() / f"{digest}.json"


def _candidates(target: Any, scene: Any) -> tuple[Path | None, list[Path]]:
    """(the session file or None, the places its autosave may be, preferred first)."""
    if isinstance(target, Session):
        target = target.path
    if target is not None and Path(target).suffix.lower() == ".json":
        p = Path(target)
        stem = p.name[: -len(p.suffix)]
        # Beside the file when its folder is writable, else in the cache.
        return p, [p.with_name(f"{stem}.autosave.json"), _cache_file(p)]
    key = target if target is not None else scene
    return None, [_cache_file(key if key is not None else "untitled")]


def autosave_path(session_path_or_scene: Any = None, *, scene: str | PathLike | None = None) -> Path:
    """Where the autosave of a session goes.

    Parameters
    ----------
    session_path_or_scene : Session, str or PathLike, optional
        A session file (``*.json``; or a :class:`Session` with a ``path``):
        the autosave is ``<stem>.autosave.json`` beside it.  Otherwise a scene
        (folder or ``.nvm``) whose unsaved session it is.
    scene : str or PathLike, optional
        The scene, for a session that was never saved.

    Returns
    -------
    Path
        Beside the session file, or ``$XDG_CACHE_HOME/sketchfit/autosave/<hash>.json``
        (``~/.cache/...``), the hash being of the scene's absolute path.
    """
    return _candidates(session_path_or_scene, scene)[1][0]


#: the autosave's own top-level key: the token of its results file (never written to a session file)
AUTOSAVE_KEY = "sketchfit_autosave"
_fits_written: dict[Path, tuple[tuple, str]] = {}


def save_autosave(
    session: Session, *, scene: str | PathLike | None = None, fits: bool = True, stale: Iterable[int] = ()
) -> Path:
    """Write ``session`` to its autosave file atomically (the GUI calls this on a timer).

    Does not mark the session saved.  Falls back to the user cache folder when
    the session's folder cannot be written.  With ``fits`` (the default) the
    primitives' fit results (meshes, parameters, residuals) are written beside
    it (:mod:`sketchfit.session.fits`), so that a recovery shows exactly what
    was on screen instead of re-fitting; ``stale`` lists the primitives whose
    strokes changed since their fit.  The results file is rewritten only when a
    result changed (its meshes may be megabytes; strokes change every second).

    Returns
    -------
    Path
        The autosave written.
    """
    import secrets

    from sketchfit.session.fits import fits_path, write_fits

    d = session_to_dict(session)
    _, places = _candidates(session, scene)
    results = [p.result for p in session.primitives]
    stale = tuple(sorted(int(i) for i in stale))
    error: OSError | None = None
    for place in places:
        try:
            if place.parent == _cache_dir():
                place.parent.mkdir(parents=True, exist_ok=True)
            if fits and any(r is not None for r in results):
                key = (tuple(id(r) for r in results), stale)
                done = _fits_written.get(place)
                fp = fits_path(place)
                if done is not None and done[0] == key and fp.is_file():
                    token = done[1]
                else:
                    # The results first, then the autosave naming their token: a crash between the
                    # two leaves a results file that matches no autosave, which is then ignored.
                    token = secrets.token_hex(8)
                    write_fits(fp, results, token, stale)
                    _fits_written[place] = (key, token)
                d[AUTOSAVE_KEY] = {"fits": fp.name, "token": token}
            else:
                d.pop(AUTOSAVE_KEY, None)
            _write_atomic(place, d)
            return place
        except OSError as e:
            error = e
    assert error is not None
    raise error


def find_autosave(session_path_or_scene: Any = None, *, scene: str | PathLike | None = None) -> Path | None:
    """An autosave newer than the session file (a crash left it), or None.

    For a session that was never saved (a scene only), any autosave found is
    returned.  The caller offers to recover it (:func:`load_autosave`) or
    discards it (:func:`discard_autosave`).
    """
    session_file, places = _candidates(session_path_or_scene, scene)
    try:
        saved_at = session_file.stat().st_mtime_ns if session_file is not None else None
    except OSError:
        saved_at = None  # the session file vanished: any autosave is worth offering
    best: tuple[int, Path] | None = None
    for place in places:
        try:
            t = place.stat().st_mtime_ns
        except OSError:
            continue
        if (saved_at is None or t > saved_at) and (best is None or t > best[0]):
            best = (t, place)
    return None if best is None else best[1]


def discard_autosave(session_path_or_scene: Any = None, *, scene: str | PathLike | None = None) -> None:
    """Remove the autosave(s) of a session (after a save, or when the user declines recovery)."""
    from sketchfit.session.fits import fits_path

    for place in _candidates(session_path_or_scene, scene)[1]:
        _fits_written.pop(place, None)
        for f in (place, fits_path(place)):
            try:
                f.unlink()
            except FileNotFoundError:
                pass


def load_autosave(autosave: str | PathLike, session_path: str | PathLike | None = None) -> Session:
    """Load an autosave as the session of ``session_path`` (None: unsaved), marked dirty.

    The primitives come back with the fit results the autosave kept (when its
    results file is there and matches): ``primitive.result`` is set, and
    ``result.extra["stale_at_autosave"]`` is True for a fit whose strokes had
    changed since.  Primitives without a kept result have ``result`` None (the
    caller fits them).
    """
    import dataclasses

    from sketchfit.session.fits import read_fits

    session = load_session(autosave)
    info = session.extra.pop(AUTOSAVE_KEY, None)
    if (
        isinstance(info, dict)
        and isinstance(info.get("fits"), str)
        and "/" not in info["fits"]
        and "\\" not in info["fits"]
    ):
        kept = read_fits(Path(autosave).with_name(info["fits"]), info.get("token"), len(session.primitives))
        if kept is not None:
            prims = []
            for p, (r, stale) in zip(session.primitives, kept):
                if r is not None and r.kind == p.kind:
                    r.extra["stale_at_autosave"] = stale
                    p = dataclasses.replace(p, result=r)
                prims.append(p)
            session = Session(session.strokes, prims, session.groups.values(), path=None, extra=session.extra)
    session.path = None if session_path is None else Path(session_path)
    session.mark_modified()
    return session
