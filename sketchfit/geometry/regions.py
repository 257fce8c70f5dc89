"""Cheap regions of a cloud: the points near a cylinder's stretch of axis, inside an oriented box.

Each first keeps the points in the world-axis-aligned box around the region (one pass of
comparisons over the cloud), then tests only those exactly.  The fitters name their kind's region
of interest with these (``region_of_interest`` in :mod:`sketchfit.fitting.cylinder` and
:mod:`sketchfit.fitting.ellipsoid`), for the selection's refinement.
"""

from __future__ import annotations

import numpy as np


def axial_slab(points: np.ndarray, point, axis, t0: float, t1: float, radius: float) -> np.ndarray:
    """Indices (ascending) of the ``points`` whose position along the unit ``axis`` from ``point`` is in
    [t0, t1], among those in the axis-aligned box of the cylinder of ``radius`` over that stretch."""
    a = np.asarray(axis, float)
    p0 = np.asarray(point, float)
    ends = np.stack([p0 + t0 * a, p0 + t1 * a])
    ext = radius * np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0))
    lo, hi = ends.min(axis=0) - ext, ends.max(axis=0) + ext
    box = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
    t = (points[box] - p0) @ a
    return box[(t >= t0) & (t <= t1)]


def oriented_box(points: np.ndarray, center, axes, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Indices (ascending) of the ``points`` whose coordinates ``(p - center) @ axes.T`` lie in [lo, hi].

    ``axes`` (3, 3): orthonormal rows; ``lo``, ``hi`` (3,): the box along them.
    """
    c, ax = np.asarray(center, float), np.asarray(axes, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    wc = c + corners @ ax
    box = np.flatnonzero(np.all((points >= wc.min(axis=0)) & (points <= wc.max(axis=0)), axis=1))
    y = (points[box] - c) @ ax.T
    return box[np.all((y >= lo) & (y <= hi), axis=1)]
