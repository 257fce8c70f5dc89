"""The fitted results of a session's primitives, kept beside its autosave.

A session file holds strokes and primitives, not their fits (``sketchfit fit``
re-fits them).  After a crash, though, the user must get back exactly what was
on screen: the same meshes and the same numbers, not a silent re-fit whose
figures may differ.  So the autosave writes the results too, in one ``.npz``
beside it (no pickles: plain arrays plus one JSON string), and
:func:`read_fits` turns them back into :class:`~sketchfit.fitting.result.FitResult`
objects with their meshes.

The ``.npz`` and the autosave carry the same random ``token``; a results file
that does not match its autosave (an older one, left by a crash between the
two writes) is ignored rather than attached to the wrong primitives.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sketchfit.io.atomic import atomic_path

__all__ = ["fits_path", "write_fits", "read_fits"]

FITS_FORMAT = "sketchfit-fits"
FITS_VERSION = 1

#: keys of ``FitResult.extra`` that are kept (small, JSON-able, shown by the GUI)
_EXTRA_KEYS = ("advice", "input_error", "trace", "curves_info", "warnings")


def fits_path(autosave: str | os.PathLike) -> Path:
    """``x.autosave.json`` -> ``x.autosave.fits.npz`` (beside it)."""
    p = Path(autosave)
    return p.with_name(p.name[: -len(p.suffix)] + ".fits.npz" if p.suffix else p.name + ".fits.npz")


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def write_fits(path: str | os.PathLike, results: Sequence[Any], token: str, stale: Sequence[int] = ()) -> Path:
    """Write the fit results (one per primitive, None for unfitted) atomically to ``path``.

    Parameters
    ----------
    results : sequence of FitResult or None
        In the order of the session's primitives.
    token : str
        Written into the autosave too; :func:`read_fits` checks it.
    stale : sequence of int
        Primitives whose strokes changed after their fit (the GUI marks them).
    """
    arrays: dict[str, np.ndarray] = {}
    meta: list[dict | None] = []
    stale_set = {int(i) for i in stale}
    for i, r in enumerate(results):
        if r is None:
            meta.append(None)
            continue
        rms = float(getattr(r, "rms", float("nan")))
        extra = getattr(r, "extra", {}) or {}
        m = {
            "kind": r.kind,
            "ok": bool(r.ok),
            "reason": r.reason or "",
            "params": _jsonable(r.params),
            "n_points": int(r.n_points),
            "rms": rms if np.isfinite(rms) else None,
            "extra": {k: _jsonable(extra[k]) for k in _EXTRA_KEYS if k in extra},
            "stale": i in stale_set,
            "mesh": False,
            "selections": 0,
        }
        mesh = getattr(r, "mesh", None)
        if mesh is not None and len(getattr(mesh, "faces", ())):
            arrays[f"v{i}"] = np.asarray(mesh.vertices, np.float64)
            arrays[f"f{i}"] = np.asarray(mesh.faces, np.int64)
            vc = getattr(getattr(mesh, "visual", None), "vertex_colors", None)
            if vc is not None and len(vc) == len(mesh.vertices) and getattr(mesh.visual, "kind", "") == "vertex":
                arrays[f"c{i}"] = np.asarray(vc, np.uint8)
            m["mesh"] = True
        sels = extra.get("selections")
        if sels is not None:
            for k, s in enumerate(sels):
                arrays[f"s{i}_{k}"] = np.asarray(s, np.int64)
            m["selections"] = len(sels)
        meta.append(m)
    head = {"format": FITS_FORMAT, "version": FITS_VERSION, "token": token, "primitives": meta}
    arrays["meta"] = np.frombuffer(json.dumps(head).encode("utf-8"), np.uint8)
    target = Path(path)
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]  # (numpy's stub: a key might be allow_pickle)
    return target


def _array_or_list(v: Any) -> Any:
    """A rectangular numeric list as an array (as the fitters give them), anything else as it is."""
    if isinstance(v, list):
        try:
            a = np.asarray(v, dtype=np.float64)
        except (ValueError, TypeError):
            return v
        return a
    return v


def read_fits(path: str | os.PathLike, token: str | None, n_primitives: int) -> list | None:
    """The results written by :func:`write_fits`, or None when absent, unreadable or not matching.

    Returns
    -------
    list of (FitResult or None, stale: bool), one per primitive, or None.
    """
    import trimesh

    from sketchfit.fitting.result import FitResult

    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            head = json.loads(bytes(z["meta"]).decode("utf-8"))
            if head.get("format") != FITS_FORMAT or head.get("token") != token or token is None:
                return None
            meta = head["primitives"]
            if len(meta) != n_primitives:
                return None
            out: list[tuple[FitResult | None, bool]] = []
            for i, m in enumerate(meta):
                if m is None:
                    out.append((None, False))
                    continue
                mesh = None
                if m.get("mesh"):
                    kw = {}
                    if f"c{i}" in z.files:
                        kw["vertex_colors"] = z[f"c{i}"]
                    mesh = trimesh.Trimesh(z[f"v{i}"], z[f"f{i}"], process=False, **kw)
                extra = dict(m.get("extra") or {})
                if m.get("selections"):
                    extra["selections"] = [z[f"s{i}_{k}"] for k in range(int(m["selections"]))]
                rms = m.get("rms")
                r = FitResult(
                    kind=m["kind"],
                    ok=bool(m["ok"]),
                    reason=m.get("reason", ""),
                    params={k: _array_or_list(v) for k, v in (m.get("params") or {}).items()},
                    n_points=int(m.get("n_points", 0)),
                    rms=float("nan") if rms is None else float(rms),
                    mesh=mesh,
                    extra=extra,
                )
                out.append((r, bool(m.get("stale"))))
            return out
    except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError):
        return None
