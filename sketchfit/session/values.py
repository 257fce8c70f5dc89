"""The session's values: strokes, pen groups and primitives (immutable), and their checks.

:class:`Stroke`, :class:`Group` and :class:`Primitive` are frozen dataclasses (a stroke's
arrays are read-only).  A change replaces a value by a new one (``dataclasses.replace``),
so the undo history (:mod:`sketchfit.session.model`) keeps references to old values
without copying, and a view holding a value never sees it change under its feet.  Their
``extra`` / ``params`` dicts are copied on construction and are read-only too.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sketchfit import kinds as _kinds
from sketchfit.errors import InputError
from sketchfit.errors import short_value as _short

__all__ = [
    "Stroke",
    "Group",
    "Primitive",
    "PRIMITIVE_KINDS",
    "GROUP_ROLES",
    "DEFAULT_PALETTE",
    "MIN_STROKE_WIDTH",
    "MAX_STROKE_WIDTH",
    "kind_error",
    "groups_error",
]

#: Primitive kinds and how many stroke groups each takes: a view of :data:`sketchfit.kinds.KINDS`.
PRIMITIVE_KINDS: Mapping[str, int] = _kinds.KIND_GROUPS

#: What each group of a kind means, for error messages and the GUI (from :mod:`sketchfit.kinds`).
GROUP_ROLES: Mapping[str, tuple[str, ...]] = _kinds.GROUP_ROLES

#: Pen colours, in the order new groups get them: Okabe & Ito's colour-blind-safe
#: palette (without black, which vanishes on dark photos) followed by five of
#: Paul Tol's "muted" colours, chosen to stay apart from the first seven.
DEFAULT_PALETTE: tuple[str, ...] = (
    "#e69f00",  # orange
    "#56b4e9",  # sky blue
    "#009e73",  # bluish green
    "#f0e442",  # yellow
    "#0072b2",  # blue
    "#d55e00",  # vermillion
    "#cc79a7",  # reddish purple
    "#882255",  # wine
    "#332288",  # indigo
    "#999933",  # olive
    "#aa4499",  # purple
    "#ddcc77",  # sand
)

_COLOR_RE = re.compile(r"^#[0-9a-fA-F]{6}$")


def _is_int(value: Any) -> bool:
    # bool is an int in Python but never a group number.
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def kind_error(kind: Any) -> str | None:
    """The message for a bad primitive kind, or None if ``kind`` is known."""
    if isinstance(kind, str) and kind in _kinds.KINDS:
        return None
    shown = f'"{kind}"' if isinstance(kind, str) else repr(kind)
    return f"unknown primitive kind {shown}; expected one of {', '.join(sorted(_kinds.KINDS))}"


def groups_error(kind: str, groups: Any) -> tuple[int | None, str] | None:
    """``(element index or None, message)`` for bad ``groups`` of a known ``kind``, or None."""
    n, roles = _kinds.KINDS[kind].n_groups, _kinds.KINDS[kind].roles
    want = f"a list of {n} group number{'s' if n > 1 else ''} for {kind}" + (f" ({', '.join(roles)})" if roles else "")
    if not isinstance(groups, (list, tuple)):
        return None, f"expected {want}, got {_short(groups)}"
    for k, g in enumerate(groups):
        if not _is_int(g):
            return k, f"expected a group number (an integer), got {_short(g)}"
    if len(groups) != n:
        return None, f"expected {want}, got {len(groups)}: {_short(list(groups))}"
    return None


def _plain(value: Any) -> Any:
    """A deep copy with numpy values made plain (lists, int, float, bool), so
    params compare with ``==`` and save/load round trips are exact."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return copy.deepcopy(value)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


# --------------------------------------------------------------------------- values

#: The brush sigma's range in pixels.  Below a quarter pixel a stroke's Gaussians are narrower than
#: the pixels they are drawn on (and sampling it at a fraction of sigma runs away: 1e-300 px asked
#: for 1e300 samples); above 10,000 px one stroke covers any photo taken today many times over.
MIN_STROKE_WIDTH = 0.25
MAX_STROKE_WIDTH = 10_000.0


@dataclass(frozen=True, eq=False)
class Stroke:
    """One pen stroke drawn on one photo.

    Attributes
    ----------
    image : str
        The photo's name exactly as the scene's model names it.
    group : int
        The pen group: strokes of one group mark the same surface or curve.
    width : float
        Brush width in pixels: the sigma of the stroke's Gaussians.
    points : (n, 2) float64, read-only
        The polyline in pixel coordinates (COLMAP: x right, y down, the
        top-left corner of the image at (0, 0)), in drawing order; n >= 1.
    pressure : (n,) float64 in [0, 1], read-only, or None
        Pen pressure per point, when the device gave one.
    extra : dict
        Keys of the stroke's JSON object that sketchfit does not know; written back.

    Equality compares the arrays bit for bit.
    """

    image: str
    group: int
    width: float
    points: np.ndarray
    pressure: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.image, str) or not self.image:
            raise InputError(None, f"expected an image name, got {_short(self.image)}", "image")
        if not _is_int(self.group):
            raise InputError(None, f"expected an integer, got {_short(self.group)}", "group")
        set_(self, "group", int(self.group))
        try:
            width = float(self.width)
        except (TypeError, ValueError):
            width = float("nan")
        if isinstance(self.width, bool) or not (np.isfinite(width) and width > 0):
            raise InputError(None, f"expected a positive number of pixels, got {_short(self.width)}", "width")
        if not MIN_STROKE_WIDTH <= width <= MAX_STROKE_WIDTH:
            raise InputError(
                None,
                f"the brush sigma must be {MIN_STROKE_WIDTH:g} to {MAX_STROKE_WIDTH:g} pixels, "
                f"got {_short(self.width)}",
                "width",
            )
        set_(self, "width", width)
        pts = np.array(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
            raise InputError(None, f"expected an (n, 2) array with n >= 1, got shape {pts.shape}", "points")
        if not np.isfinite(pts).all():
            raise InputError(None, "coordinates must be finite", "points")
        set_(self, "points", _readonly(pts))
        if self.pressure is not None:
            pr = np.array(self.pressure, dtype=np.float64)
            if pr.shape != (len(pts),):
                raise InputError(None, f"expected shape ({len(pts)},), got {pr.shape}", "pressure")
            if not (np.isfinite(pr).all() and (pr >= 0).all() and (pr <= 1).all()):
                raise InputError(None, "pen pressure must be in [0, 1]", "pressure")
            set_(self, "pressure", _readonly(pr))
        set_(self, "extra", _plain(self.extra))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Stroke):
            return NotImplemented
        return (
            self.image == other.image
            and self.group == other.group
            and np.float64(self.width).tobytes() == np.float64(other.width).tobytes()
            and _same_array(self.points, other.points)
            and _same_array(self.pressure, other.pressure)
            and self.extra == other.extra
        )

    def __hash__(self) -> int:
        # A value hash consistent with __eq__ (extra, a dict, is left out: equal
        # strokes still hash equal).  Cached: the arrays are read-only.
        h = self.__dict__.get("_hash")
        if h is None:
            h = hash(
                (
                    self.image,
                    self.group,
                    np.float64(self.width).tobytes(),
                    self.points.tobytes(),
                    None if self.pressure is None else self.pressure.tobytes(),
                )
            )
            object.__setattr__(self, "_hash", h)
        return h

    def __len__(self) -> int:
        return len(self.points)

    def replace(self, **changes: Any) -> Stroke:
        """A copy with some fields changed (the stroke itself is immutable)."""
        return dataclasses.replace(self, **changes)


def _same_array(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@dataclass(frozen=True)
class Group:
    """A pen group: its number, name, colour and visibility.

    Attributes
    ----------
    id : int
        The number strokes and primitives refer to.
    name : str
    color : str
        ``"#rrggbb"``.
    visible : bool
        Whether views draw the group's strokes.
    extra : dict
        Unknown keys of the group's JSON object; written back.
    """

    id: int
    name: str
    color: str
    visible: bool = True
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not _is_int(self.id):
            raise InputError(None, f"expected an integer, got {_short(self.id)}", "id")
        object.__setattr__(self, "id", int(self.id))
        if not isinstance(self.name, str):
            raise InputError(None, f"expected a string, got {_short(self.name)}", "name")
        if not isinstance(self.color, str) or not _COLOR_RE.match(self.color):
            raise InputError(None, f'expected a colour "#rrggbb", got {_short(self.color)}', "color")
        if not isinstance(self.visible, (bool, np.bool_)):
            raise InputError(None, f"expected true or false, got {_short(self.visible)}", "visible")
        object.__setattr__(self, "visible", bool(self.visible))
        object.__setattr__(self, "extra", _plain(self.extra))


@dataclass(frozen=True)
class Primitive:
    """A primitive to fit from one or two stroke groups.

    Attributes
    ----------
    kind : str
        A key of :data:`sketchfit.kinds.KINDS`: ``ellipsoid``, ``cylinder``,
        ``plane`` (one group) or ``interpolate``, ``extrude`` (two groups:
        edge curves; profile then path).
    groups : tuple of int
        The stroke groups, in the kind's order.
    params : dict
        Overrides for the fit (documented by each fitting function); JSON-like
        values (numpy arrays and scalars are converted to lists and numbers).
        Known keys are checked against the kind's schema
        (:mod:`sketchfit.kinds`); unknown keys are kept (the fit refuses them).
    name : str
        Label shown in the GUI; empty means "use the kind".
    visible : bool
    result : FitResult or None
        The last fit; not saved to the file and not part of equality.
    extra : dict
        Unknown keys of the primitive's JSON object; written back.
    """

    kind: str
    groups: tuple[int, ...]
    params: dict = field(default_factory=dict)
    name: str = ""
    visible: bool = True
    result: Any = field(default=None, compare=False)
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        msg = kind_error(self.kind)
        if msg:
            raise InputError(None, msg, "kind")
        groups = self.groups.tolist() if isinstance(self.groups, np.ndarray) else self.groups
        bad = groups_error(self.kind, groups)
        if bad:
            k, msg = bad
            raise InputError(None, msg, "groups" if k is None else f"groups[{k}]")
        object.__setattr__(self, "groups", tuple(int(g) for g in groups))
        if not isinstance(self.params, Mapping):
            raise InputError(None, f"expected an object, got {_short(self.params)}", "params")
        object.__setattr__(self, "params", _plain(self.params))
        _kinds.validate_params(self.kind, self.params)
        if not isinstance(self.name, str):
            raise InputError(None, f"expected a string, got {_short(self.name)}", "name")
        if not isinstance(self.visible, (bool, np.bool_)):
            raise InputError(None, f"expected true or false, got {_short(self.visible)}", "visible")
        object.__setattr__(self, "visible", bool(self.visible))
        object.__setattr__(self, "extra", _plain(self.extra))

    @property
    def label(self) -> str:
        """``name``, or the kind and groups when unnamed."""
        return self.name or f"{self.kind} {list(self.groups)}"
