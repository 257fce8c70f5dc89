"""Free-form point selection from strokes on calibrated photos (paper section 4, plus visibility and regions).

Pure numpy / scipy / OpenCV; no Qt.  Public API::

    select_group(scene, strokes, mode="tube"|"region", visibility=True, method="fast"|"direct",
                 kind=None, refine=None, agree=None, hidden=None, ...)
    select_groups(scene, {group: strokes}, modes=..., kind=...)
    refine_to_surface(ctx, mask, kind), surface_distance(kind, params, points)
    SelectionResult, SelectionContext
    resample_stroke, stroke_gaussians
    log_mixture_direct, log_mixture_fast, log_mixture_near
    depth_buffer, visible_mask, project_points
    estimate_normals, orient_normals_to_cameras
"""

from sketchfit.selection.mixture import (grid_density, log_mixture_direct, log_mixture_fast,
                                         log_mixture_near)
from sketchfit.selection.normals import estimate_normals, orient_normals_to_cameras
from sketchfit.selection.region import refine_to_surface, surface_distance
from sketchfit.selection.select import SelectionContext, SelectionResult, select_group, select_groups
from sketchfit.selection.strokes import resample_stroke, stroke_gaussians
from sketchfit.selection.visibility import (DepthBuffer, cloud_spacing, depth_buffer, project_points,
                                            visible_mask)

__all__ = [
    "SelectionResult", "SelectionContext", "select_group", "select_groups", "refine_to_surface", "surface_distance",
    "resample_stroke", "stroke_gaussians",
    "log_mixture_direct", "log_mixture_fast", "log_mixture_near", "grid_density",
    "DepthBuffer", "depth_buffer", "visible_mask", "project_points", "cloud_spacing",
    "estimate_normals", "orient_normals_to_cameras",
]
