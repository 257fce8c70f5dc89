"""The closure's default settings (measured: ``docs/design/closure.md``)."""

#: the octree depths the solver is run at (MeshLab's octree crashes below 1; 13 runs for hours)
MIN_DEPTH, MAX_DEPTH = 1, 12
DEFAULT_DEPTH = 8
DEFAULT_POINT_WEIGHT = 4.0
DEFAULT_SAMPLES_PER_NODE = 1.5
DEFAULT_EDGE_FACTOR = 8.0
DEFAULT_N_SAMPLES = 200_000
DEFAULT_NEAR_FACTOR = 3.0
DEFAULT_MAX_GAP = 0.05
#: 0.85 (was 0.75): the booth's open front scored 0.778 on its true walls and was filled with a
#: door no photo shows (F 0.777 against 0.992 unfilled); a portico column end at 0.751 likewise
#: (F 0.997 -> 0.999 on the fitted primitives).  The openings that are closed score 0.94-0.97
#: (the post box's bottom and cap, fitted and true).  Measured on the five synthetic scenes, fitted
#: and true primitives, depth 8: no other score changes.
DEFAULT_ENCLOSE = 0.85
