"""Shared geometry below selection, fitting and closure: projection, visibility, normals, grids.

Pure numpy / scipy / OpenCV; imports nothing from selection, fitting, closure, the pipeline or
the GUI (an import-linter contract in pyproject.toml keeps it so).

- :mod:`~sketchfit.geometry.projection`: ``project_points`` (whole clouds into a view), ``look_at``;
- :mod:`~sketchfit.geometry.visibility`: ``DepthBuffer``, ``depth_buffer``, ``visible_mask``,
  ``view_states`` (OUTSIDE / HIDDEN / SEEN per point), ``cloud_spacing``;
- :mod:`~sketchfit.geometry.normals`: ``pca_normals``, ``estimate_normals``, ``orient_normals_to_cameras``;
- :mod:`~sketchfit.geometry.grid`: ``grid_faces``.
"""

from sketchfit.geometry.grid import grid_faces
from sketchfit.geometry.normals import estimate_normals, orient_normals_to_cameras, pca_normals
from sketchfit.geometry.projection import look_at, project_points
from sketchfit.geometry.visibility import (
    HIDDEN,
    OUTSIDE,
    SEEN,
    DepthBuffer,
    cloud_spacing,
    depth_buffer,
    view_states,
    visible_mask,
)

__all__ = [
    "project_points",
    "look_at",
    "OUTSIDE",
    "HIDDEN",
    "SEEN",
    "DepthBuffer",
    "depth_buffer",
    "visible_mask",
    "view_states",
    "cloud_spacing",
    "pca_normals",
    "estimate_normals",
    "orient_normals_to_cameras",
    "grid_faces",
]
