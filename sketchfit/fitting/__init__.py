"""Fitting primitives to selected points (paper sections 5 and 6).

Whole-surface kinds take one group's points: :func:`fit_surface`
(``ellipsoid``, ``cylinder``, ``plane``).  Curve kinds take two groups' points:
:func:`fit_curves` (``interpolate``, ``extrude``).  Both return a
:class:`~sketchfit.fitting.result.FitResult` and never raise on degenerate
input: a failed fit is a falsy result with a reason.  The kinds, their fitters
and their ``params`` keys are registered in :mod:`sketchfit.kinds`.
"""

from __future__ import annotations

import numpy as np

from sketchfit.fitting.result import FitResult
from sketchfit.kinds import CURVE_KINDS, KIND_GROUPS, KINDS, WHOLE_SURFACE_KINDS


def parameter_names(kind: str) -> list[str]:
    """The ``params`` override keys a kind's fitter accepts (:mod:`sketchfit.kinds`)."""
    return list(KINDS[kind].param_names("fit"))


def _one_of(names) -> str:
    names = list(names)
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def fit_surface(kind: str, points: np.ndarray, normals: np.ndarray | None = None, **params) -> FitResult:
    """Fit a whole-surface primitive to one group's points.

    Parameters
    ----------
    kind : str
        One of :data:`~sketchfit.kinds.WHOLE_SURFACE_KINDS` (``ellipsoid``, ``cylinder``, ``plane``).
    points : (n, 3) float
        Selected points, world frame.
    normals : (n, 3) float, optional
        Unit normals oriented towards the cameras (outward for objects seen from outside).
    **params
        The session's ``primitives[].params`` overrides; see each fitter's docstring.
        An unknown or invalid key raises :class:`~sketchfit.errors.InputError` (the fitter's check).
    """
    from sketchfit.fitting.guards import refuse

    if kind not in WHOLE_SURFACE_KINDS:
        return refuse(
            kind,
            f"{kind!r} is not a whole-surface kind ({', '.join(WHOLE_SURFACE_KINDS)})",
            f"Pick {_one_of(WHOLE_SURFACE_KINDS)} in the kind box for one pen.",
        )
    return KINDS[kind].fitter(np.asarray(points, dtype=np.float64), normals, **params)


def fit_curves(
    kind: str, points_a: np.ndarray, points_b: np.ndarray, normals_a=None, normals_b=None, **params
) -> FitResult:
    """Fit a surface from two groups' curves (``interpolate`` or ``extrude``).

    For ``extrude`` the first group is the profile and the second the path (FORMATS.md).
    """
    from sketchfit.fitting.guards import refuse

    if kind not in CURVE_KINDS:
        return refuse(
            kind,
            f"{kind!r} is not a curve kind ({', '.join(CURVE_KINDS)})",
            f"Pick {_one_of(CURVE_KINDS)} in the kind box for two pens.",
        )
    return KINDS[kind].fitter(
        kind,
        np.asarray(points_a, dtype=np.float64),
        np.asarray(points_b, dtype=np.float64),
        normals_a,
        normals_b,
        **params,
    )


__all__ = [
    "FitResult",
    "KIND_GROUPS",
    "WHOLE_SURFACE_KINDS",
    "CURVE_KINDS",
    "fit_surface",
    "fit_curves",
    "parameter_names",
]
