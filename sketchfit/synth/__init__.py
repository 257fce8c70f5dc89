"""Seeded synthetic scenes with ground truth (for tests, benchmarks and the bundled example).

``make_scene(name, out, seed)`` writes a complete scene folder (photos, COLMAP
model, MVS-like cloud, a simulated user's session) plus ``truth/``: the true
primitives and their meshes, per-point labels of the cloud and how the texture
is defined.  ``make_scene("random", out, seed)`` composes the scene itself from
the seed (:mod:`sketchfit.synth.random`: surface families, occluders, noise,
holes, cameras, the user's hand).  See :mod:`sketchfit.synth.scenes` for the layout and the scenes,
:mod:`sketchfit.synth.render` for rendering and texture,
:mod:`sketchfit.synth.cloud` for the cloud, :mod:`sketchfit.synth.user` for
the simulated strokes and :mod:`sketchfit.synth.metrics` for the metrics.
"""

from sketchfit.synth.metrics import Truth, load_truth, sample_surface, surface_metrics
from sketchfit.synth.render import albedo, shaded
from sketchfit.synth.scenes import SCENES, make_scene

__all__ = ["SCENES", "make_scene", "load_truth", "Truth", "albedo", "shaded", "sample_surface", "surface_metrics"]
