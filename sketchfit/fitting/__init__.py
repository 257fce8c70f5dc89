"""Fitting primitives to selected points (paper sections 5 and 6).

Whole-surface kinds take one group's points: :func:`fit_surface`
(``ellipsoid``, ``cylinder``, ``plane``).  Curve kinds take two groups' points:
:func:`fit_curves` (``interpolate``, ``extrude``).  Both return a
:class:`~sketchfit.fitting.result.FitResult` and never raise on degenerate
input: a failed fit is a falsy result with a reason.
"""

from __future__ import annotations

import inspect

import numpy as np

from sketchfit.fitting.result import FitResult

#: kind -> number of stroke groups it takes (FORMATS.md section 2)
WHOLE_SURFACE_KINDS = ("ellipsoid", "cylinder", "plane")
CURVE_KINDS = ("interpolate", "extrude")
KIND_GROUPS = {**{k: 1 for k in WHOLE_SURFACE_KINDS}, **{k: 2 for k in CURVE_KINDS}}


def _fitter(kind: str):
    if kind == "ellipsoid":
        from sketchfit.fitting.ellipsoid import fit_ellipsoid as f
    elif kind == "cylinder":
        from sketchfit.fitting.cylinder import fit_cylinder as f
    elif kind == "plane":
        from sketchfit.fitting.plane import fit_plane as f
    elif kind in CURVE_KINDS:
        from sketchfit.fitting.surfaces import fit_curve_surface as f
    else:
        raise ValueError(f"unknown primitive kind {kind!r} (known: {', '.join(KIND_GROUPS)})")
    return f


def parameter_names(kind: str) -> list[str]:
    """The ``params`` override keys a kind accepts (its fitter's keyword arguments)."""
    sig = inspect.signature(_fitter(kind))
    return [n for n, p in sig.parameters.items() if p.kind == p.KEYWORD_ONLY]


def _check_params(kind: str, params: dict) -> str | None:
    f = _fitter(kind)
    sig = inspect.signature(f)
    if any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values()):
        return None
    unknown = sorted(set(params) - set(parameter_names(kind)))
    if unknown:
        return (f"unknown parameter{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} for {kind} "
                f"(accepted: {', '.join(parameter_names(kind))})")
    return None


def fit_surface(kind: str, points: np.ndarray, normals: np.ndarray | None = None, **params) -> FitResult:
    """Fit a whole-surface primitive to one group's points.

    Parameters
    ----------
    kind : {"ellipsoid", "cylinder", "plane"}
    points : (n, 3) float
        Selected points, world frame.
    normals : (n, 3) float, optional
        Unit normals oriented towards the cameras (outward for objects seen from outside).
    **params
        The session's ``primitives[].params`` overrides; see each fitter's docstring.
    """
    from sketchfit.fitting.guards import ADVICE_PARAMS, refuse

    if kind not in WHOLE_SURFACE_KINDS:
        return refuse(kind, f"{kind!r} is not a whole-surface kind ({', '.join(WHOLE_SURFACE_KINDS)})",
                      "Pick ellipsoid, cylinder or plane in the kind box for one pen.")
    bad = _check_params(kind, params)
    if bad:
        return refuse(kind, bad, ADVICE_PARAMS, len(points))
    return _fitter(kind)(np.asarray(points, dtype=np.float64), normals, **params)


def fit_curves(kind: str, points_a: np.ndarray, points_b: np.ndarray, normals_a=None, normals_b=None,
               **params) -> FitResult:
    """Fit a surface from two groups' curves (``interpolate`` or ``extrude``).

    For ``extrude`` the first group is the profile and the second the path (FORMATS.md).
    """
    from sketchfit.fitting.guards import ADVICE_PARAMS, refuse

    if kind not in CURVE_KINDS:
        return refuse(kind, f"{kind!r} is not a curve kind ({', '.join(CURVE_KINDS)})",
                      "Pick interpolate or extrude in the kind box for two pens.")
    bad = _check_params(kind, params)
    if bad:
        return refuse(kind, bad, ADVICE_PARAMS, len(points_a) + len(points_b))
    return _fitter(kind)(kind, np.asarray(points_a, dtype=np.float64), np.asarray(points_b, dtype=np.float64),
                         normals_a, normals_b, **params)


__all__ = ["FitResult", "KIND_GROUPS", "WHOLE_SURFACE_KINDS", "CURVE_KINDS", "fit_surface", "fit_curves",
           "parameter_names"]
