"""Photos to a scene on the CPU: structure from motion (pycolmap) and a dense multi-view stereo.

- :func:`reconstruct_scene` (``sketchfit reconstruct PHOTOS_DIR --out SCENE``):
  SIFT, matching and incremental mapping with pycolmap, written as a
  FORMATS.md scene (``images/``, ``sparse/0/`` text model).
- :func:`densify_scene` (``sketchfit densify SCENE``): rectified-pair SGBM
  bounded by the sparse points, geometric consistency across neighbours,
  fusion into ``SCENE/dense/fused.ply`` with normals and colours.

Both take ``progress: Progress | None`` and stop at the next checkpoint when
it is cancelled, leaving nothing half-written.  pycolmap and OpenCV are
imported inside the functions.
"""

from sketchfit.mvs.densify import DensifyResult, densify_scene
from sketchfit.mvs.reconstruct import ReconstructResult, reconstruct_scene

__all__ = ["densify_scene", "reconstruct_scene", "DensifyResult", "ReconstructResult"]
