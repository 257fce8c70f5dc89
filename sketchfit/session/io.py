"""Reading and writing the session JSON (FORMATS.md section 2); autosaves are in :mod:`sketchfit.session.autosave`.

The file is kept exactly as FORMATS.md describes it; this module adds only
optional keys, which older readers ignore (FORMATS.md: "Unknown keys are
kept"):

- top level ``"groups"``: ``[{"id": 0, "name": "lid", "color": "#e69f00"}, ...]``,
  the pen groups' names and colours, plus ``"visible": false`` for a hidden
  group.  Groups used by strokes or primitives but not listed get a name
  ``"group N"`` and the next palette colour.
- per primitive ``"name"`` (a label; omitted when empty) and ``"visible": false``
  (omitted when visible).
- Fit results are not saved in a session file (they are recomputed; an autosave keeps them beside it);
  ``sketchfit fit`` writes them to ``report.json``.

Every other unknown key, at the top level, in a stroke, a primitive or a group
entry, is kept and written back unchanged.  Floats are written with Python's
``repr`` (the shortest text that reads back to the same double), so a save/load
round trip is exact to the bit.  Strict JSON only: ``NaN`` and ``Infinity``
(which Python's json reader accepts) are rejected wherever they appear.

Errors are :class:`~sketchfit.errors.InputError` naming the file and the field,
e.g. ``session.json: strokes[3].points[7]: expected [x, y] or [x, y, pressure]
numbers, got "abc"``.
"""

from __future__ import annotations

import difflib
import json
import math
from collections.abc import Iterable, Mapping
from os import PathLike
from pathlib import Path
from typing import IO, Any

import numpy as np

from sketchfit import kinds
from sketchfit.errors import InputError
from sketchfit.io.atomic import atomic_path
from sketchfit.session.model import (
    _COLOR_RE,
    DEFAULT_PALETTE,
    MAX_STROKE_WIDTH,
    MIN_STROKE_WIDTH,
    Group,
    Primitive,
    Session,
    Stroke,
    _is_int,
    _short,
    groups_error,
    kind_error,
)

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "load_session",
    "save_session",
    "session_to_dict",
    "session_from_dict",
    "validate_against_images",
]

FORMAT_NAME = "sketchfit-session"
FORMAT_VERSION = 1

_TOP_KEYS = ("format", "version", "strokes", "primitives", "groups")
#: |x| or |y| of a stroke point beyond this (pixels) is refused on reading: a gigapixel panorama is
#: 1e5 px wide, and a stroke resampled along 1e12 px would ask for terabytes.  The photo's own size
#: is checked later (:func:`validate_against_images` with ``sizes``).
MAX_PIXEL_COORDINATE = 1e7
#: FORMATS.md section 2's relation kinds (fitted by a later version; checked and kept now)
RELATION_KINDS = ("parallel", "orthogonal", "coaxial", "coplanar", "equal_radius", "same_shape")
_STROKE_KEYS = ("image", "group", "width", "points")
_PRIMITIVE_KEYS = ("kind", "groups", "params", "name", "visible")
_GROUP_KEYS = ("id", "name", "color", "visible")
_MISSING = object()


# --------------------------------------------------------------------------- reading


def _what(value: Any) -> str:
    """A JSON type name for messages."""
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, bool):
        return "a boolean"
    if value is None:
        return "null"
    return "a number"


def _is_number(v: Any) -> bool:
    t = type(v)
    if t is float or t is int:  # the fast path: what json.loads produces
        return True
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _finite(v: Any) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer beyond the float range
        return False


class _Reader:
    """Validation with the file name and the field path in every error."""

    def __init__(self, path: str | PathLike | None):
        self.path = path

    def error(self, field: str | None, message: str) -> InputError:
        return InputError(self.path, message, field)

    def strict_json(self, value: Any, where: str) -> None:
        """Reject NaN / Infinity anywhere in a kept value (they are not JSON)."""
        if isinstance(value, float):
            if not math.isfinite(value):
                raise self.error(where, f"NaN and Infinity are not JSON numbers, got {_short(value)}")
        elif isinstance(value, dict):
            for k, v in value.items():
                self.strict_json(v, f"{where}.{k}")
        elif isinstance(value, (list, tuple)):
            for k, v in enumerate(value):
                self.strict_json(v, f"{where}[{k}]")

    def extras(self, obj: Mapping, known: Iterable[str], where: str) -> dict:
        out = {k: v for k, v in obj.items() if k not in known}
        for k, v in out.items():
            self.strict_json(v, f"{where}.{k}" if where else k)
        return out

    def points(self, pts: Any, where: str) -> tuple[np.ndarray, np.ndarray | None]:
        if not isinstance(pts, (list, tuple)):
            raise self.error(where, f"expected a list of [x, y] points, got {_short(pts)}")
        if len(pts) == 0:
            raise self.error(where, "a stroke needs at least one point, got []")
        arr = self._points_fast(pts)
        ncol = None if arr is None else arr.shape[1]
        for j, p in enumerate(pts if arr is None else ()):
            if not (
                isinstance(p, (list, tuple))
                and 2 <= len(p) <= 3
                and _is_number(p[0])
                and _is_number(p[1])
                and (len(p) == 2 or _is_number(p[2]))
            ):
                raise self.error(f"{where}[{j}]", f"expected [x, y] or [x, y, pressure] numbers, got {_short(p)}")
            if ncol is None:
                ncol = len(p)
            elif len(p) != ncol:
                want = "[x, y, pressure]" if ncol == 3 else "[x, y]"
                raise self.error(
                    f"{where}[{j}]",
                    f"expected {want} like the stroke's first point (pen pressure on "
                    f"every point or on none), got {_short(p)}",
                )
        try:
            if arr is None:
                arr = np.array(pts, dtype=np.float64)
            bad = ~np.isfinite(arr).all(axis=1)
        except OverflowError:
            bad = np.array([not all(_finite(v) for v in p) for p in pts])
        if bad.any():
            j = int(np.argmax(bad))
            raise self.error(f"{where}[{j}]", f"coordinates must be finite numbers, got {_short(pts[j])}")
        assert arr is not None  # (numpy overflows only on an integer beyond the float range: not finite)
        far = np.abs(arr[:, :2]).max(axis=1) > MAX_PIXEL_COORDINATE
        if far.any():
            j = int(np.argmax(far))
            raise self.error(
                f"{where}[{j}]",
                f"a pixel coordinate beyond {MAX_PIXEL_COORDINATE:g} (no photo is that large), got {_short(pts[j])}",
            )
        if ncol == 2:
            return arr, None
        pr = arr[:, 2]
        out = (pr < 0) | (pr > 1)
        if out.any():
            j = int(np.argmax(out))
            raise self.error(f"{where}[{j}][2]", f"pen pressure must be in [0, 1], got {_short(pts[j][2])}")
        return arr[:, :2], pr

    @staticmethod
    def _points_fast(pts: list | tuple) -> np.ndarray | None:
        """The (n, 2) or (n, 3) array when every point is a list of 2 or 3 plain
        numbers all of one length (the common case, checked without a Python
        loop per point); None otherwise, and the caller's loop finds the error."""
        try:
            if all(type(p) is list for p in pts) and {type(v) for p in pts for v in p} <= {int, float}:
                arr = np.array(pts, dtype=np.float64)  # ValueError if ragged
                if arr.ndim == 2 and arr.shape[1] in (2, 3):
                    return arr
        except (ValueError, OverflowError):
            pass
        return None

    def stroke(self, s: Any, i: int) -> Stroke:
        where = f"strokes[{i}]"
        if not isinstance(s, dict):
            raise self.error(
                where,
                f'expected a stroke object {{"image": ..., "group": ..., '
                f'"width": ..., "points": ...}}, got {_short(s)}',
            )
        image = s.get("image", _MISSING)
        if image is _MISSING:
            raise self.error(f"{where}.image", "missing: the name of the photo the stroke is drawn on")
        if not isinstance(image, str) or not image:
            raise self.error(f"{where}.image", f"expected an image name (a non-empty string), got {_short(image)}")
        group = s.get("group", _MISSING)
        if group is _MISSING:
            raise self.error(f"{where}.group", "missing: the stroke's group number")
        if not _is_int(group):
            raise self.error(f"{where}.group", f"expected a group number (an integer), got {_short(group)}")
        width = s.get("width", _MISSING)
        if width is _MISSING:
            raise self.error(f"{where}.width", "missing: the brush width (Gaussian sigma) in pixels")
        if not _is_number(width) or not _finite(width) or not width > 0:
            raise self.error(
                f"{where}.width", f"expected a positive number (the brush sigma in pixels), got {_short(width)}"
            )
        if not MIN_STROKE_WIDTH <= width <= MAX_STROKE_WIDTH:
            raise self.error(
                f"{where}.width",
                f"the brush sigma must be {MIN_STROKE_WIDTH:g} to {MAX_STROKE_WIDTH:g} pixels, got {_short(width)}",
            )
        if "points" not in s:
            raise self.error(f"{where}.points", "missing: the stroke's [x, y] pixel points")
        xy, pressure = self.points(s["points"], f"{where}.points")
        return Stroke(
            image=image,
            group=int(group),
            width=float(width),
            points=xy,
            pressure=pressure,
            extra=self.extras(s, _STROKE_KEYS, where),
        )

    def primitive(self, p: Any, i: int) -> Primitive:
        where = f"primitives[{i}]"
        if not isinstance(p, dict):
            raise self.error(where, f'expected a primitive object {{"kind": ..., "groups": [...]}}, got {_short(p)}')
        kind = p.get("kind", _MISSING)
        if kind is _MISSING:
            raise self.error(f"{where}.kind", f"missing; expected one of {', '.join(sorted(kinds.KINDS))}")
        msg = kind_error(kind)
        if msg:
            raise self.error(f"{where}.kind", msg)
        groups = p.get("groups", _MISSING)
        if groups is _MISSING:
            raise self.error(f"{where}.groups", "missing: the primitive's stroke groups")
        bad = groups_error(kind, groups)
        if bad:
            k, msg = bad
            raise self.error(f"{where}.groups" if k is None else f"{where}.groups[{k}]", msg)
        params = p.get("params", {})
        if not isinstance(params, dict):
            raise self.error(f"{where}.params", f'expected an object {{"key": value, ...}}, got {_short(params)}')
        self.strict_json(params, f"{where}.params")
        bad_param = kinds.params_error(kind, params)
        if bad_param:
            raise self.error(f"{where}.params.{bad_param[0]}", bad_param[1])
        name = p.get("name", "")
        if not isinstance(name, str):
            raise self.error(f"{where}.name", f"expected a string, got {_short(name)}")
        visible = p.get("visible", True)
        if not isinstance(visible, bool):
            raise self.error(f"{where}.visible", f"expected true or false, got {_short(visible)}")
        return Primitive(
            kind=kind,
            groups=tuple(groups),
            params=params,
            name=name,
            visible=visible,
            extra=self.extras(p, _PRIMITIVE_KEYS, where),
        )

    def relations(self, items: Any, n_primitives: int) -> None:
        """Check FORMATS.md's ``relations`` (kept as they are; this version does not fit them yet)."""
        if not isinstance(items, list):
            raise self.error(
                "relations", f'expected a list of {{"kind": ..., "primitives": [i, j, ...]}}, got {_short(items)}'
            )
        for k, rel in enumerate(items):
            where = f"relations[{k}]"
            if not isinstance(rel, dict):
                raise self.error(where, f'expected {{"kind": ..., "primitives": [i, j, ...]}}, got {_short(rel)}')
            kind = rel.get("kind", _MISSING)
            if kind not in RELATION_KINDS:
                raise self.error(
                    f"{where}.kind",
                    f"expected one of {', '.join(RELATION_KINDS)}, "
                    f"got {'nothing' if kind is _MISSING else _short(kind)}",
                )
            idx = rel.get("primitives", _MISSING)
            if not isinstance(idx, list) or len(idx) < 2 or not all(_is_int(i) for i in idx):
                raise self.error(
                    f"{where}.primitives",
                    "expected a list of two or more primitive indices, "
                    f"got {'nothing' if idx is _MISSING else _short(idx)}",
                )
            for j, i in enumerate(idx):
                if not 0 <= i < n_primitives:
                    raise self.error(
                        f"{where}.primitives[{j}]",
                        f"no primitive {i}: the session has {n_primitives} (0..{n_primitives - 1})",
                    )
            if len(set(idx)) != len(idx):
                raise self.error(f"{where}.primitives", f"a primitive is listed twice in {_short(idx)}")

    def groups(self, items: Any) -> list[Group]:
        if not isinstance(items, list):
            raise self.error(
                "groups", f'expected a list of {{"id": ..., "name": ..., "color": ...}} objects, got {_short(items)}'
            )
        seen: dict[int, int] = {}
        parsed = []
        for k, g in enumerate(items):
            where = f"groups[{k}]"
            if not isinstance(g, dict):
                raise self.error(where, f'expected an object {{"id": ..., "name": ..., "color": ...}}, got {_short(g)}')
            gid = g.get("id", _MISSING)
            if gid is _MISSING:
                raise self.error(f"{where}.id", "missing: the group number")
            if not _is_int(gid):
                raise self.error(f"{where}.id", f"expected a group number (an integer), got {_short(gid)}")
            if gid in seen:
                raise self.error(f"{where}.id", f"group {gid} is listed twice (also groups[{seen[gid]}])")
            seen[gid] = k
            name = g.get("name", f"group {gid}")
            if not isinstance(name, str):
                raise self.error(f"{where}.name", f"expected a string, got {_short(name)}")
            color = g.get("color")
            if color is not None and not (isinstance(color, str) and _COLOR_RE.match(color)):
                raise self.error(f"{where}.color", f'expected a colour "#rrggbb", got {_short(color)}')
            visible = g.get("visible", True)
            if not isinstance(visible, bool):
                raise self.error(f"{where}.visible", f"expected true or false, got {_short(visible)}")
            parsed.append((gid, name, color, visible, self.extras(g, _GROUP_KEYS, where)))
        # Entries without a colour get the palette colours the others leave free.
        used = {c.lower() for _, _, c, _, _ in parsed if c}
        out: list[Group] = []
        for gid, name, color, visible, extra in parsed:
            if color is None:
                color = next(
                    (c for c in DEFAULT_PALETTE if c not in used), DEFAULT_PALETTE[len(out) % len(DEFAULT_PALETTE)]
                )
                used.add(color)
            out.append(Group(id=gid, name=name, color=color, visible=visible, extra=extra))
        return out


def session_from_dict(data: Any, path: str | PathLike | None = None) -> Session:
    """Validate a parsed session JSON document and build a :class:`Session`.

    Parameters
    ----------
    data : Any
        The result of ``json.load`` on a session file.
    path : str or PathLike, optional
        The file the data came from: named in errors and stored as ``session.path``.

    Returns
    -------
    Session
        Clean (``dirty`` False), with an empty history.

    Raises
    ------
    InputError
        Naming ``path`` and the field, for anything FORMATS.md section 2 does not allow.
    """
    r = _Reader(path)
    if not isinstance(data, dict):
        raise r.error(None, f"expected a JSON object (a sketchfit session) at the top level, got {_what(data)}")
    fmt = data.get("format", _MISSING)
    if fmt is _MISSING:
        raise r.error("format", f'missing; a session file has "format": "{FORMAT_NAME}"')
    if fmt != FORMAT_NAME:
        raise r.error("format", f'expected "{FORMAT_NAME}", got {_short(fmt)}')
    version = data.get("version", _MISSING)
    if version is _MISSING:
        raise r.error("version", f"missing; expected {FORMAT_VERSION}")
    if not _is_int(version):
        raise r.error("version", f"expected an integer version number, got {_short(version)}")
    if version > FORMAT_VERSION:
        raise r.error(
            "version",
            f"version {version} is newer than this sketchfit can read "
            f"(up to version {FORMAT_VERSION}); upgrade sketchfit",
        )
    if version < 1:
        raise r.error("version", f"unsupported version {version}; expected {FORMAT_VERSION}")

    strokes_data = data.get("strokes", [])
    if not isinstance(strokes_data, list):
        raise r.error("strokes", f"expected a list of strokes, got {_short(strokes_data)}")
    strokes = [r.stroke(s, i) for i, s in enumerate(strokes_data)]
    prims_data = data.get("primitives", [])
    if not isinstance(prims_data, list):
        raise r.error("primitives", f"expected a list of primitives, got {_short(prims_data)}")
    primitives = [r.primitive(p, i) for i, p in enumerate(prims_data)]
    groups = r.groups(data.get("groups", []))
    if "relations" in data:
        r.relations(data["relations"], len(primitives))
    extra = r.extras(data, _TOP_KEYS, "")
    return Session(strokes, primitives, groups, path=path, extra=extra)


#: Deepest nesting accepted in a session file.  The format needs 4 levels (strokes[i].points[j]) plus
#: what ``params`` and extension keys hold; Python's recursion limit (about 1,000) must never be reached.
MAX_JSON_DEPTH = 64


def _too_deep(data: Any) -> str | None:
    """The path of the first value nested deeper than MAX_JSON_DEPTH, or None (iterative: no recursion)."""
    stack: list[tuple[Any, int, str]] = [(data, 0, "")]
    while stack:
        v, depth, where = stack.pop()
        if isinstance(v, (dict, list)):
            if depth >= MAX_JSON_DEPTH:
                return (where if len(where) <= 48 else where[:40] + "...") or "(top level)"
            if isinstance(v, dict):
                # Only containers are walked: a stroke's thousands of [x, y] pairs cost one check each.
                stack.extend(
                    (x, depth + 1, f"{where}.{k}" if where else str(k))
                    for k, x in v.items()
                    if isinstance(x, (dict, list))
                )
            else:
                stack.extend((x, depth + 1, f"{where}[{k}]") for k, x in enumerate(v) if isinstance(x, (dict, list)))
    return None


def load_session(path: str | PathLike) -> Session:
    """Read a session file (FORMATS.md section 2).

    Returns
    -------
    Session
        With ``path`` set, clean, empty history.

    Raises
    ------
    InputError
        Unreadable file, not UTF-8, not JSON (with line and column), or any
        invalid field (see :func:`session_from_dict`).
    """
    p = Path(path)
    shown = path if isinstance(path, (str, PathLike)) else p
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError(shown, "no such file") from None
    except IsADirectoryError:
        raise InputError(shown, "is a folder; expected a session .json file") from None
    except OSError as e:
        raise InputError(shown, f"cannot read: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8-sig")  # tolerate a BOM written by some Windows editors
    except UnicodeDecodeError as e:
        raise InputError(shown, f"not UTF-8 text (bad byte at offset {e.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(shown, f"not valid JSON: {e.msg}", f"line {e.lineno} column {e.colno}") from None
    except RecursionError:
        raise InputError(shown, f"nested deeper than {MAX_JSON_DEPTH} levels") from None
    except ValueError as e:  # an integer of thousands of digits (Python's int_max_str_digits)
        raise InputError(shown, f"not a usable JSON number ({str(e).split(';')[0]})") from None
    where = _too_deep(data)
    if where is not None:
        raise InputError(shown, f"nested deeper than {MAX_JSON_DEPTH} levels (a session is a few levels deep)", where)
    session = session_from_dict(data, path=shown)
    session.path = p
    return session


# --------------------------------------------------------------------------- writing


def _to_json(value: Any) -> Any:
    """numpy values and tuples to plain JSON types (params may hold arrays)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _to_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_json(v) for v in value]
    return value


def _stroke_to_dict(s: Stroke) -> dict:
    if s.pressure is None:
        pts = s.points.tolist()  # Python floats: json writes them with repr, exactly
    else:
        pts = np.column_stack([s.points, s.pressure]).tolist()
    d = {"image": s.image, "group": s.group, "width": float(s.width), "points": pts}
    d.update({k: _to_json(v) for k, v in s.extra.items() if k not in d})
    return d


def _primitive_to_dict(p: Primitive) -> dict:
    d: dict[str, Any] = {"kind": p.kind, "groups": list(p.groups)}
    if p.params:
        d["params"] = _to_json(p.params)
    if p.name:
        d["name"] = p.name
    if not p.visible:
        d["visible"] = False
    d.update({k: _to_json(v) for k, v in p.extra.items() if k not in _PRIMITIVE_KEYS})
    return d


def _group_to_dict(g: Group) -> dict:
    d: dict[str, Any] = {"id": g.id, "name": g.name, "color": g.color}
    if not g.visible:
        d["visible"] = False
    d.update({k: _to_json(v) for k, v in g.extra.items() if k not in _GROUP_KEYS})
    return d


def session_to_dict(session: Session) -> dict:
    """The session as the JSON document FORMATS.md section 2 describes (plus the extension keys)."""
    d: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "strokes": [_stroke_to_dict(s) for s in session.strokes],
        "primitives": [_primitive_to_dict(p) for p in session.primitives],
        "groups": [_group_to_dict(g) for g in sorted(session.groups.values(), key=lambda g: g.id)],
    }
    d.update({k: _to_json(v) for k, v in session.extra.items() if k not in d})
    return d


def _write_document(f: IO[str], d: Mapping) -> None:
    """One stroke / primitive / group per line: readable, diff-friendly, and far
    smaller than ``indent=2`` (which puts every coordinate on its own line)."""

    def dumps(v: Any) -> str:
        return json.dumps(v, ensure_ascii=False, allow_nan=False)

    f.write("{\n")
    items = list(d.items())
    for n, (key, value) in enumerate(items):
        comma = "," if n < len(items) - 1 else ""
        if isinstance(value, list) and value and key in ("strokes", "primitives", "groups"):
            f.write(f"  {dumps(key)}: [\n")
            for m, item in enumerate(value):
                f.write(f"    {dumps(item)}{',' if m < len(value) - 1 else ''}\n")
            f.write(f"  ]{comma}\n")
        else:
            f.write(f"  {dumps(key)}: {dumps(value)}{comma}\n")
    f.write("}\n")


def _write_atomic(path: Path, d: Mapping) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as f:
            _write_document(f, d)


def save_session(session: Session, path: str | PathLike | None = None) -> Path:
    """Write ``session`` to ``path`` (default ``session.path``) atomically, then mark it saved.

    On any failure the previous file is left intact, no temporary file
    remains, and the session stays dirty.

    Returns
    -------
    Path
        The file written (now ``session.path``).
    """
    target = Path(path) if path is not None else session.path
    if target is None:
        raise ValueError("the session has no file yet: pass a path")
    _write_atomic(target, session_to_dict(session))
    session.mark_saved(target)
    return target


def validate_against_images(
    session: Session,
    image_names: Iterable[str],
    path: str | PathLike | None = None,
    sizes: Mapping[str, tuple[int, int]] | None = None,
) -> None:
    """Check that every stroke is drawn on an image of the scene (and on the photo, given its size).

    Parameters
    ----------
    session : Session
    image_names : iterable of str
        The scene's image names (as its model names them).
    path : str or PathLike, optional
        The session file named in the error (default ``session.path``).
    sizes : mapping of str to (width, height), optional
        The photos' sizes in pixels.  A stroke may run off the photo's edge a
        little, but one whose points lie more than a photo's width or height
        beyond it was drawn for another photo (or in other units): refused.

    Raises
    ------
    InputError
        ``session.json: strokes[4].image: unknown image "0009.jpg" ...``, for
        the first stroke on an image the scene does not have.
    """
    names = set(image_names)
    where = path if path is not None else session.path
    for i, s in enumerate(session.strokes):
        if s.image not in names:
            close = _closest_name(s.image, names)
            hint = f'; did you mean "{close}"?' if close else f" (the scene has {len(names)} images)"
            raise InputError(
                where, f'unknown image "{s.image}": the scene has no such image{hint}', f"strokes[{i}].image"
            )
        if sizes is not None and s.image in sizes:
            w, h = sizes[s.image]
            p = s.points
            off = (p[:, 0] < -w) | (p[:, 0] > 2 * w) | (p[:, 1] < -h) | (p[:, 1] > 2 * h)
            if off.any():
                j = int(np.argmax(off))
                raise InputError(
                    where,
                    f"point ({p[j, 0]:.6g}, {p[j, 1]:.6g}) lies far outside the "
                    f"{w}x{h} photo {s.image} (pixels: x right, y down, from the "
                    f"top-left corner)",
                    f"strokes[{i}].points[{j}]",
                )


def _closest_name(name: str, names: set[str]) -> str | None:
    """The scene image the user most likely meant: same name ignoring case, the
    same file in another sub-folder, else the closest spelling."""
    folded = [n for n in sorted(names) if n.casefold() == name.casefold()]
    if folded:
        return folded[0]
    base = name.replace("\\", "/").rsplit("/", 1)[-1]
    same_file = [n for n in sorted(names) if n.replace("\\", "/").rsplit("/", 1)[-1] == base]
    if same_file:
        return same_file[0]
    close = difflib.get_close_matches(name, sorted(names), n=1, cutoff=0.8)
    return close[0] if close else None
