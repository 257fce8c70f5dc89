"""Free-form point selection from strokes on calibrated photos (paper section 4, plus visibility and regions).

Pure numpy / scipy / OpenCV; imports no fitter and no Qt.  Public API::

    select_group(scene, strokes, mode="tube"|"region", visibility=True, method="fast"|"direct",
                 kind=None, fit=None, distance=None, roi=None, refine=None, agree=None, hidden=None, ...)
    select_groups(scene, {group: strokes}, modes=..., kind=...)
    refine_to_surface(ctx, mask, kind, fit, distance, roi=None, fit_options=None, refit=False, ...)
    surface_distance(distance, params, points)
    SelectionResult, SelectionContext
    resample_stroke, stroke_gaussians
    log_mixture_direct, log_mixture_fast, log_mixture_near, grid_density

Modules: :mod:`~sketchfit.selection.select` (the API), :mod:`~sketchfit.selection.scoring`
(the paper's formula and the fast path), :mod:`~sketchfit.selection.context` (the per-scene
cache), :mod:`~sketchfit.selection.storage` (each view's points in tile order),
:mod:`~sketchfit.selection.mixture` (stroke mixtures), :mod:`~sketchfit.selection.strokes`,
:mod:`~sketchfit.selection.region` (region mode), :mod:`~sketchfit.selection.refine`
(refinement against a fitted primitive), :mod:`~sketchfit.selection.trace` (edge curves
along their strokes).  Projection, visibility and normals are in :mod:`sketchfit.geometry`.
"""

from sketchfit.selection.context import SelectionContext
from sketchfit.selection.mixture import grid_density, log_mixture_direct, log_mixture_fast, log_mixture_near
from sketchfit.selection.refine import refine_to_surface, surface_distance
from sketchfit.selection.select import SelectionResult, select_group, select_groups
from sketchfit.selection.strokes import resample_stroke, stroke_gaussians

__all__ = [
    "SelectionResult",
    "SelectionContext",
    "select_group",
    "select_groups",
    "refine_to_surface",
    "surface_distance",
    "resample_stroke",
    "stroke_gaussians",
    "log_mixture_direct",
    "log_mixture_fast",
    "log_mixture_near",
    "grid_density",
]
