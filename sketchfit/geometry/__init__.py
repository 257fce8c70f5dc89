"""Shared geometry below selection, fitting and closure: projection, visibility, normals, frames, grids.

Pure numpy / scipy / OpenCV; imports nothing from selection, fitting, closure, the pipeline or
the GUI (an import-linter contract in pyproject.toml keeps it so).

- :mod:`~sketchfit.geometry.projection`: ``project_points`` (whole clouds into a view), ``look_at``;
- :mod:`~sketchfit.geometry.visibility`: ``DepthBuffer``, ``depth_buffer``, ``visible_mask``,
  ``view_states`` (OUTSIDE / HIDDEN / SEEN per point), ``cloud_spacing``;
- :mod:`~sketchfit.geometry.normals`: ``pca_normals``, ``local_normals``, ``estimate_normals``,
  ``orient_normals_to_cameras``;
- :mod:`~sketchfit.geometry.frames`: ``perpendicular_frame``, ``orthonormal_frame``;
- :mod:`~sketchfit.geometry.regions`: ``axial_slab``, ``oriented_box`` (cheap regions of a cloud);
- :mod:`~sketchfit.geometry.depthmaps`: ``reference_rays``, ``depth_normals`` (a camera's pixel rays,
  a depth map's normals);
- :mod:`~sketchfit.geometry.grid`: ``grid_faces``.
"""

from sketchfit.geometry.frames import orthonormal_frame, perpendicular_frame
from sketchfit.geometry.grid import grid_faces
from sketchfit.geometry.normals import estimate_normals, local_normals, orient_normals_to_cameras, pca_normals
from sketchfit.geometry.projection import look_at, project_points
from sketchfit.geometry.regions import axial_slab, oriented_box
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
    "local_normals",
    "estimate_normals",
    "orient_normals_to_cameras",
    "perpendicular_frame",
    "orthonormal_frame",
    "axial_slab",
    "oriented_box",
    "grid_faces",
]
