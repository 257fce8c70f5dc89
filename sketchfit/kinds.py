"""The primitive kinds: one registry that the session, fitting, the pipeline, selection and the GUI read.

Per kind (:class:`Kind`): its name, how many stroke groups it takes and what
each means, whether it is a whole surface or made from curves, how its groups
are selected, its GUI label, its ``primitives[].params`` schema
(:class:`Param`), how a selection is refined against a fit of it
(:class:`Refinement`) and, referenced by name and imported only when asked for,
its fitter, mesher, distance and region-of-interest functions.  Nothing else lists kinds: the old
names (``WHOLE_SURFACE_KINDS``, ``CURVE_KINDS``, ``KIND_GROUPS``,
``PRIMITIVE_KINDS``, ...) are views of :data:`KINDS`.

Layering: this module imports only the standard library and
:mod:`sketchfit.errors`, so any package (session, fitting, selection,
pipeline, gui) may import it and ``import sketchfit.session`` loads no fitter.
An import-linter contract in pyproject.toml keeps it so.

One rule decides how a group's strokes select points (:func:`selection_mode`):
``"tube"`` when any curve kind uses the group, else ``"region"``, also for a
group no primitive uses yet; one more which kind its selection is refined
against (:func:`refine_kind`, its functions: :func:`refine_args`), from the
kinds of the primitives that use the group (:func:`group_kinds`).
"""

from __future__ import annotations

import importlib
import math
import numbers
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from sketchfit.errors import InputError
from sketchfit.errors import short_value as _short

__all__ = [
    "Param",
    "Refinement",
    "Kind",
    "KINDS",
    "kind",
    "WHOLE_SURFACE_KINDS",
    "CURVE_KINDS",
    "KIND_GROUPS",
    "KIND_LABELS",
    "GROUP_ROLES",
    "group_kinds",
    "selection_mode",
    "refine_kind",
    "refine_args",
    "params_error",
    "validate_params",
]


@dataclass(frozen=True)
class Param:
    """One ``primitives[].params`` key of a kind: its type and range.

    Attributes
    ----------
    name : str
    type : {"bool", "int", "number", "choice", "precision"}
        ``int`` accepts integral numbers (``64`` or ``64.0``); ``number`` any
        finite number; ``choice`` one of ``choices``; ``precision`` a number,
        6 numbers or a 6 x 6 matrix (the ellipsoid prior's precision ``J``).
    low, high : float, optional
        Bounds on the value (for ``precision``: on each diagonal or scalar value).
    low_open, high_open : bool
        Whether ``low`` / ``high`` themselves are excluded.
    choices : tuple of str
    nullable : bool
        ``null`` (the fitter's default) is accepted too.
    stage : {"fit", "pipeline"}
        ``fit``: a keyword of the kind's fitter; ``pipeline``: read by
        :func:`sketchfit.pipeline.fit_primitive` and not passed to the fitter.
    """

    name: str
    type: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] = ()
    nullable: bool = False
    stage: str = "fit"

    def expected(self) -> str:
        """What a valid value is, in words: ``"an integer from 8 to 1024"``."""
        if self.type == "bool":
            text = "true or false"
        elif self.type == "choice":
            text = "one of " + ", ".join(f'"{c}"' for c in self.choices)
        else:
            r = self._range_text()
            text = {
                "int": "an integer" + r,
                "number": "a number" + r,
                "precision": f"a number{r}, a list of 6 numbers{r} or a 6 x 6 list of lists",
            }[self.type]
        return text + (" or null" if self.nullable else "")

    def _range_text(self) -> str:
        lo, hi = self.low, self.high
        if lo is not None and hi is not None:
            if not self.low_open and not self.high_open:
                return f" from {lo:g} to {hi:g}"
            return f" in {'(' if self.low_open else '['}{lo:g}, {hi:g}{')' if self.high_open else ']'}"
        if lo is not None:
            return f" {'>' if self.low_open else '>='} {lo:g}"
        if hi is not None:
            return f" {'<' if self.high_open else '<='} {hi:g}"
        return ""

    def _in_range(self, v) -> bool:
        if self.low is not None and (v < self.low or (self.low_open and v == self.low)):
            return False
        return not (self.high is not None and (v > self.high or (self.high_open and v == self.high)))

    def error(self, value: Any, kind_name: str = "") -> str | None:
        """The message for a bad ``value`` of this key, or None if it is valid."""
        if value is None and self.nullable:
            return None
        if self.type == "bool":
            ok = isinstance(value, bool)
        elif self.type == "choice":
            ok = isinstance(value, str) and value in self.choices
        elif self.type == "int":
            ok = _is_integral(value) and self._in_range(value)
        elif self.type == "number":
            ok = _is_finite_number(value) and self._in_range(value)
        else:  # precision
            ok = _precision_ok(value, self._in_range)
        if ok:
            return None
        for_kind = f" for {'an' if kind_name[:1] in 'aeiou' else 'a'} {kind_name}" if kind_name else ""
        return f"expected {self.expected()}{for_kind}, got {_short(value)}"


@dataclass(frozen=True)
class Refinement:
    """How a group's selection is refined against a fit of a whole-surface kind.

    Read by :func:`sketchfit.selection.select.select_group`, which passes them to
    :func:`sketchfit.selection.refine.refine_to_surface` (selection then knows no kind's
    parameters).

    Attributes
    ----------
    roi_ref : str or None
        ``"module:function"`` (:attr:`Kind.roi`): ``roi(points, params, coord, band) ->
        indices`` of the cloud ``points`` inside the fitted primitive's plausible extent,
        given the fit's ``params``, the distance function's ``coord`` of the points the
        extent is taken from and the noise band.  None: the whole cloud.
    fit_options : tuple of (str, value)
        Fitter keywords for the refinement's fits.
    refit : bool
        Fit again to the points near the first fit (a least-squares fitter, pulled by spill).
    veto : float or None
        The growth may not enter points a marked view sees outside its strokes' outline
        dilated by this many sigmas (a tangent surface is indistinguishable within the
        noise); None: no such veto.
    veto_below : bool
        The veto holds only below the region selection (the feet lower along the cameras' up
        than its 5th percentile): what it keeps out of a cap's or a dome's selection is the body
        or the walls it sits on, and everywhere else it cut the growth over the top and round
        the back that the strokes did not reach (random scenes' caps and boulders: recall
        0.21-0.82 -> 0.67-0.99 at the same purity; ``docs/design/selection.md``).  Everywhere
        when the cameras agree on no up.
    bridge : float
        The growth also keeps on-surface candidates joined to the kept ones on a connectivity
        grid this many times coarser (``refine_to_surface``'s ``bridge``); 1: no second grid.
    """

    roi_ref: str | None = None
    fit_options: tuple[tuple[str, Any], ...] = ()
    refit: bool = False
    veto: float | None = None
    veto_below: bool = False
    bridge: float = 1.0


@dataclass(frozen=True)
class Kind:
    """One primitive kind (FORMATS.md section 2).

    Attributes
    ----------
    name : str
        The session's ``primitives[].kind``.
    family : {"surface", "curve"}
        ``surface``: a whole-surface kind fitted to one group's points;
        ``curve``: a surface built from one curve per group.
    roles : tuple of str
        What each group means, in the order of ``primitives[].groups``; its
        length is the number of groups.
    label : str
        The GUI's name for it (the kind box).
    fitter_ref, mesher_ref, distance_ref : str or None
        ``"module:function"``, imported on first use (:attr:`fitter`, ...).
        Surface fitters are called ``f(points, normals, **params)``, curve
        fitters ``f(kind, points_a, points_b, normals_a, normals_b, **params)``.
    params : tuple of Param
        The ``primitives[].params`` keys it knows.
    refinement : Refinement or None
        How a selection is refined against a fit of it (None: it is not; the curve kinds).
    evidence_ref : str or None
        ``"module:function"`` (:attr:`evidence_mesh`): ``f(result, tol) -> (mesh, within,
        resolution)``, the fit's closed surface (faces of about ``tol``), the faces (bool, or
        None) inside the data's extent and the mesh's segments per turn, which :func:`sketchfit.fitting.evidence.evidence_trim_result` trims by what
        the cameras saw.  None: the fit's own mesh is final (cylinders, planes, boxes).
    size_ref : str or None
        ``"module:function"`` (:attr:`size`): ``f(params) -> float``, the primitive's size that
        :func:`sketchfit.fitting.guards.primitive_size` compares; None: the guards' own rule.
    """

    name: str
    family: str
    roles: tuple[str, ...]
    label: str
    fitter_ref: str
    mesher_ref: str | None
    distance_ref: str | None
    params: tuple[Param, ...]
    refinement: Refinement | None = None
    evidence_ref: str | None = None
    size_ref: str | None = None

    @property
    def n_groups(self) -> int:
        return len(self.roles)

    @property
    def whole_surface(self) -> bool:
        return self.family == "surface"

    @property
    def curve(self) -> bool:
        return self.family == "curve"

    @property
    def selection_mode(self) -> str:
        """How this kind's groups are selected: ``"region"`` (surface) or ``"tube"`` (curves)."""
        return "region" if self.whole_surface else "tube"

    @property
    def fitter(self) -> Callable:
        return _resolve(self.fitter_ref)

    @property
    def mesher(self) -> Callable | None:
        """The function that meshes the fitted params (signature per kind; None: built inside the fitter)."""
        return None if self.mesher_ref is None else _resolve(self.mesher_ref)

    @property
    def distance(self) -> Callable | None:
        """The kind's distance function, or None while its fitter module does not define it yet."""
        return None if self.distance_ref is None else _resolve(self.distance_ref, missing_ok=True)

    @property
    def roi(self) -> Callable | None:
        """The function giving a fit's region of interest for the refinement (:class:`Refinement`), or None."""
        ref = self.refinement.roi_ref if self.refinement is not None else None
        return None if ref is None else _resolve(ref)

    @property
    def evidence_mesh(self) -> Callable | None:
        """The closed surface for the evidence trim (:attr:`evidence_ref`), or None."""
        return None if self.evidence_ref is None else _resolve(self.evidence_ref)

    @property
    def size(self) -> Callable | None:
        """The primitive's size from its params (:attr:`size_ref`), or None."""
        return None if self.size_ref is None else _resolve(self.size_ref)

    def param(self, key: str) -> Param | None:
        return next((p for p in self.params if p.name == key), None)

    def param_names(self, stage: str | None = None) -> tuple[str, ...]:
        """The known ``params`` keys (``stage="fit"``: only the fitter's keywords)."""
        return tuple(p.name for p in self.params if stage is None or p.stage == stage)


def _resolve(ref: str, missing_ok: bool = False):
    module, _, attr = ref.partition(":")
    mod = importlib.import_module(module)
    if missing_ok:
        return getattr(mod, attr, None)
    return getattr(mod, attr)


# -- the schemas: each fitter's keyword arguments (its docstring documents them) ----------

_POSITIVE: dict[str, Any] = {"type": "number", "low": 0.0, "low_open": True}
_SEED = Param("seed", "int", low=0)
#: Mesh resolutions are capped: a cylinder's mesh has up to 4 x resolution^2 vertices.
_MAX_RESOLUTION = 1024

_ELLIPSOID = (
    Param("sigma", nullable=True, **_POSITIVE),
    Param("prior_precision", "precision", low=0.0, nullable=True),
    Param("resolution", "int", low=8, high=_MAX_RESOLUTION),
    Param("trim", "bool"),
    Param("refine", "bool"),
)
# The robust geometric fits' common keys (cylinder, sphere, cone): scipy.optimize.least_squares'
# robust losses, the loss's scale, the inlier band, the subsamples, the mesh resolution.
_LOSS = Param("loss", "choice", choices=("soft_l1", "huber", "cauchy", "arctan", "linear"))
_F_SCALE = Param("f_scale", nullable=True, **_POSITIVE)
_INLIERS = Param("inlier_threshold", **_POSITIVE)
_MAX_POINTS, _REFINE_POINTS = Param("max_points", "int", low=1), Param("refine_points", "int", low=1)
_TURN_RESOLUTION = Param("resolution", "int", low=8, high=_MAX_RESOLUTION)
_RADIUS_RATIO = Param("max_radius_ratio", **_POSITIVE)
_CYLINDER = (
    Param("elliptic", "bool"),
    Param("angular_trim", "bool"),
    _LOSS,
    _TURN_RESOLUTION,
    _F_SCALE,
    _INLIERS,
    _MAX_POINTS,
    _REFINE_POINTS,
    _RADIUS_RATIO,
    _SEED,
)
_PLANE = (
    Param("outline", "choice", choices=("concave", "convex")),
    Param("alpha", nullable=True, **_POSITIVE),
    Param("alpha_factor", **_POSITIVE),
    Param("resolution", "int", low=1, high=_MAX_RESOLUTION),
    Param("inlier_threshold", **_POSITIVE),
    Param("max_outline_points", "int", low=1),
    _SEED,
)
_SPHERE = (_LOSS, _TURN_RESOLUTION, Param("trim", "bool"), _F_SCALE, _INLIERS, _REFINE_POINTS, _RADIUS_RATIO, _SEED)
_HALF_ANGLE: dict[str, Any] = {"type": "number", "low": 0.0, "high": 90.0, "low_open": True, "high_open": True}
_CONE = (
    Param("angular_trim", "bool"),
    _LOSS,
    _TURN_RESOLUTION,
    _F_SCALE,
    _INLIERS,
    _MAX_POINTS,
    _REFINE_POINTS,
    Param("min_half_angle", **_HALF_ANGLE),
    Param("max_half_angle", **_HALF_ANGLE),
    _SEED,
)
_TORUS = (
    _LOSS,
    _TURN_RESOLUTION,
    Param("trim", "bool"),
    _F_SCALE,
    _INLIERS,
    _MAX_POINTS,
    _REFINE_POINTS,
    _RADIUS_RATIO,
    _SEED,
)
_BOX = (
    _LOSS,
    Param("resolution", "int", low=1, high=_MAX_RESOLUTION),
    _F_SCALE,
    _INLIERS,
    _REFINE_POINTS,
    _SEED,
    Param("unseen_margin", "number", low=0.0),
)
#: Both curve kinds: sketchfit.fitting.gtm.fit_gtm's keys (applied to both curves; degree < n_latent
#: is checked by the fit), n_across (interpolate's grid columns) and the pipeline's stroke tracing.
_CURVES = (
    Param("n_latent", "int", low=2),
    Param("degree", "int", low=1),
    Param("ridge", "number", low=0.0),
    Param("max_iter", "int", low=0),
    Param("tol", "number", low=0.0),
    Param("trim_threshold", "number", low=0.0),
    Param("n_samples", "int", low=2),
    Param("outlier_fraction", "number", low=0.0, high=1.0, high_open=True),
    Param("init", "choice", choices=("auto", "pca", "graph")),
    Param("rng", "int", low=0, nullable=True),
    Param("n_across", "int", low=2, nullable=True),
    Param("trace", "bool", stage="pipeline"),
)

_F = "sketchfit.fitting."
#: The kinds sketchfit implements, in the GUI's order (the first is the kind box's default).
KINDS: Mapping[str, Kind] = MappingProxyType(
    {
        k.name: k
        for k in (
            Kind(
                "ellipsoid",
                "surface",
                ("surface",),
                "Ellipsoid",
                _F + "ellipsoid:fit_ellipsoid",
                _F + "ellipsoid:ellipsoid_mesh",
                _F + "ellipsoid:distance",
                _ELLIPSOID,
                # The quadric fit is least squares: refitted without the spill.  The veto: a dome on
                # its walls.
                Refinement(_F + "ellipsoid:region_of_interest", refit=True, veto=1.5, veto_below=True),
                evidence_ref=_F + "evidence:ellipsoid_evidence_mesh",
            ),
            Kind(
                "cylinder",
                "surface",
                ("surface",),
                "Cylinder",
                _F + "cylinder:fit_cylinder",
                _F + "cylinder:cylinder_mesh",
                _F + "cylinder:distance",
                _CYLINDER,
                Refinement(_F + "cylinder:region_of_interest", veto=4.0),  # (the veto: a postbox's cap on its body)
            ),
            # The plane's mesh is triangulated from its inliers' outline inside fit_plane.
            Kind(
                "plane",
                "surface",
                ("surface",),
                "Plane",
                _F + "plane:fit_plane",
                None,
                _F + "plane:distance",
                _PLANE,
                # Anywhere, no veto (the rest of a wall the user did not scribble is meant); the outline
                # is not used, and the convex one is the cheapest.  The bridge: a wall's far part seen
                # at a grazing angle (random scene 19: F 0.832 -> 0.976).  Not for the curved kinds: on
                # random scenes 3, 8 and 17 it joined the spill at a boulder's or a cap's foot (F 0.811
                # -> 0.623, 0.606 -> 0.536, 0.985 -> 0.972).
                Refinement(fit_options=(("outline", "convex"),), bridge=3.0),
            ),
            Kind(
                "sphere",
                "surface",
                ("surface",),
                "Sphere",
                _F + "sphere:fit_sphere",
                _F + "sphere:sphere_mesh",
                _F + "sphere:distance",
                _SPHERE,
                # A robust geometric fit (no refit); the veto as the ellipsoid's: a ball on its plinth.
                Refinement(_F + "sphere:region_of_interest", veto=1.5, veto_below=True),
                evidence_ref=_F + "sphere:evidence_mesh",
                size_ref=_F + "sphere:size",
            ),
            Kind(
                "cone",
                "surface",
                ("surface",),
                "Cone",
                _F + "cone:fit_cone",
                _F + "cone:cone_mesh",
                _F + "cone:distance",
                _CONE,
                Refinement(_F + "cone:region_of_interest", veto=4.0),  # as the cylinder's
                size_ref=_F + "cone:size",
            ),
            Kind(
                "torus",
                "surface",
                ("surface",),
                "Torus",
                _F + "torus:fit_torus",
                _F + "torus:torus_mesh",
                _F + "torus:distance",
                _TORUS,
                Refinement(_F + "torus:region_of_interest", veto=4.0),  # as the cylinder's: a tube
                evidence_ref=_F + "torus:evidence_mesh",
                size_ref=_F + "torus:size",
            ),
            Kind(
                "box",
                "surface",
                ("surface",),
                "Box",
                _F + "box:fit_box",
                _F + "box:box_mesh",
                _F + "box:distance",
                _BOX,
                # Fitted with its unseen sides moved out (box.fit_box's unseen_margin), so that the growth
                # runs on along each seen face to its real edge.  The veto as the cylinder's (a box is a
                # solid: what touches it is another object).
                Refinement(_F + "box:region_of_interest", fit_options=(("unseen_margin", 0.5),), veto=4.0),
                size_ref=_F + "box:size",
            ),
            Kind(
                "interpolate",
                "curve",
                ("first edge curve", "second edge curve"),
                "Interpolate (2 curves)",
                _F + "surfaces:fit_curve_surface",
                _F + "surfaces:grid_mesh",
                _F + "surfaces:distance",
                _CURVES,
            ),
            Kind(
                "extrude",
                "curve",
                ("profile curve", "path curve"),
                "Extrude (profile, path)",
                _F + "surfaces:fit_curve_surface",
                _F + "surfaces:grid_mesh",
                _F + "surfaces:distance",
                _CURVES,
            ),
        )
    }
)

# Views of KINDS under the names the rest of sketchfit has always used.
WHOLE_SURFACE_KINDS: tuple[str, ...] = tuple(n for n, k in KINDS.items() if k.whole_surface)
CURVE_KINDS: tuple[str, ...] = tuple(n for n, k in KINDS.items() if k.curve)
#: kind -> number of stroke groups it takes
KIND_GROUPS: Mapping[str, int] = MappingProxyType({n: k.n_groups for n, k in KINDS.items()})
KIND_LABELS: Mapping[str, str] = MappingProxyType({n: k.label for n, k in KINDS.items()})
GROUP_ROLES: Mapping[str, tuple[str, ...]] = MappingProxyType({n: k.roles for n, k in KINDS.items()})


def kind(name: str) -> Kind:
    """The registered kind ``name`` (KeyError naming the known kinds otherwise)."""
    try:
        return KINDS[name]
    except (KeyError, TypeError):
        raise KeyError(f"unknown primitive kind {name!r} (known: {', '.join(KINDS)})") from None


def group_kinds(primitives: Iterable, group: int) -> list[str]:
    """The kinds of the ``primitives`` (objects with ``kind`` and ``groups``) that use ``group``, in order."""
    return [p.kind for p in primitives if group in p.groups]


def selection_mode(kinds: Iterable[str]) -> str:
    """How a group is selected, from the kinds of the primitives that use it.

    ``"tube"`` (the paper's selection along the strokes) if any of them is a
    curve kind, else ``"region"`` (the surface under the scribbles), also for
    a group no primitive uses yet: the GUI's default kind is a surface.  A
    group shared by a surface and a curve kind gets the tube: a curve fitted
    to a region's points runs through the whole patch, while a surface fitted
    to a tube's points is only fitted to fewer of its own points.
    """
    return "tube" if any(k in KINDS and KINDS[k].curve for k in kinds) else "region"


def refine_kind(kinds: Iterable[str]) -> str | None:
    """The whole-surface kind a group's selection may be refined against, or None.

    The first kind among ``kinds`` with a :class:`Refinement` (the whole-surface kinds), unless
    the group is selected as a tube (:func:`selection_mode`): refining grows the selection over
    the whole surface, which a curve kind sharing the group must not get.
    """
    kinds = list(kinds)
    if selection_mode(kinds) != "region":
        return None
    return next((k for k in kinds if k in KINDS and KINDS[k].refinement is not None), None)


def refine_args(kind_name: str | None) -> dict[str, Any]:
    """:func:`sketchfit.selection.select_group`'s refinement keywords for a kind (:func:`refine_kind`'s).

    ``kind``, ``fit``, ``distance`` and ``roi``: the kind's name and its functions, imported now
    (the selection imports no fitter, it is given them); all None for None.
    """
    if kind_name is None:
        return {"kind": None, "fit": None, "distance": None, "roi": None}
    k = kind(kind_name)
    return {"kind": k.name, "fit": k.fitter, "distance": k.distance, "roi": k.roi}


def params_error(kind_name: str, params: Mapping) -> tuple[str, str] | None:
    """``(key, message)`` for the first known ``params`` key with a bad value, or None.

    Unknown keys are not errors here: a session keeps them (FORMATS.md), and
    the fit refuses them with the keys it knows.
    """
    k = KINDS[kind_name]
    for key, value in params.items():
        p = k.param(key)
        if p is not None:
            msg = p.error(value, kind_name)
            if msg:
                return key, msg
    return None


def validate_params(kind_name: str, params: Mapping, where: str = "params") -> None:
    """Raise :class:`~sketchfit.errors.InputError` (field ``{where}.KEY``) for a bad known key."""
    bad = params_error(kind_name, params)
    if bad:
        raise InputError(None, bad[1], f"{where}.{bad[0]}")


# -- value checks (JSON-like values: numpy scalars are numbers.Real too) --------------------


def _is_finite_number(v: Any) -> bool:
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        return False
    return isinstance(v, numbers.Integral) or math.isfinite(v)


def _is_integral(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, numbers.Integral):
        return True
    return isinstance(v, float) and math.isfinite(v) and v.is_integer()


def _precision_ok(v: Any, in_range: Callable) -> bool:
    if _is_finite_number(v):
        return in_range(v)
    if not isinstance(v, (list, tuple)) or len(v) != 6:
        return False
    if all(_is_finite_number(x) for x in v):
        return all(in_range(x) for x in v)
    return all(isinstance(r, (list, tuple)) and len(r) == 6 and all(_is_finite_number(x) for x in r) for r in v)
