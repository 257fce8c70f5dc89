"""Finalising the surface: the primitives closed into one mesh, coloured from the photos; the baseline.

- :func:`close_primitives`: samples of all primitive meshes -> screened Poisson
  -> long-edge trimming (the paper's "Finalising the surface").
- :func:`colour_mesh`: per-vertex colours from the photos that see each vertex.
- :func:`run_baseline`: the autonomous pipeline the paper compares against.

pymeshlab is imported only inside the functions that run Poisson.
"""

import os

# Spinning OpenMP workers (the default wait policy) took a second core from the rest of the
# process on this 2-core box: set the passive policy before pymeshlab's runtime can load.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from sketchfit.closure.baseline import estimate_oriented_normals, run_baseline, run_baseline_cli
from sketchfit.closure.colour import colour_mesh
from sketchfit.closure.poisson import (
    DEFAULT_DEPTH,
    DEFAULT_EDGE_FACTOR,
    DEFAULT_N_SAMPLES,
    DEFAULT_POINT_WEIGHT,
    DEFAULT_SAMPLES_PER_NODE,
    ClosureResult,
    PoissonOutput,
    close_primitives,
    drop_interior_components,
    fill_enclosed_holes,
    poisson_reconstruct,
    sample_primitives,
    trim_by_density,
    trim_long_edges,
    trim_unsupported,
    winding_number,
)
from sketchfit.geometry.projection import bilinear

__all__ = [
    "close_primitives",
    "poisson_reconstruct",
    "trim_long_edges",
    "trim_by_density",
    "sample_primitives",
    "trim_unsupported",
    "fill_enclosed_holes",
    "drop_interior_components",
    "winding_number",
    "colour_mesh",
    "bilinear",
    "run_baseline",
    "run_baseline_cli",
    "estimate_oriented_normals",
    "ClosureResult",
    "PoissonOutput",
    "DEFAULT_DEPTH",
    "DEFAULT_POINT_WEIGHT",
    "DEFAULT_SAMPLES_PER_NODE",
    "DEFAULT_EDGE_FACTOR",
    "DEFAULT_N_SAMPLES",
]
