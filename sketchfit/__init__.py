"""sketchfit: user-guided primitive modelling on photogrammetry point clouds.

Sketch loosely on calibrated photos; get trimmed primitive meshes (ellipsoids,
cylinders, planes, curve-swept surfaces) that fill the holes of the cloud, and
one closed mesh.  Implements Beale, "User-Guided Free-Form Asset Modelling".

Heavy parts (pycolmap, pymeshlab, Qt, VTK) are imported where they are used,
so ``import sketchfit`` stays fast and headless.
"""

__version__ = "0.1.0"
