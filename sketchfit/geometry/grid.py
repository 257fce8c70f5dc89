"""Triangles of a structured vertex grid (the meshes of cylinders, ellipsoids and curve surfaces)."""

from __future__ import annotations

import numpy as np


def grid_faces(n_rows: int, n_cols: int, wrap: bool = False, reverse: bool = False) -> np.ndarray:
    """Two triangles per cell of an ``n_rows x n_cols`` vertex grid, all wound the same way.

    Vertex ``(i, j)`` has index ``i * n_cols + j``.  Cell ``a = (i, j), b = (i, j+1),
    c = (i+1, j+1), d = (i+1, j)`` becomes ``(a, b, c)`` and ``(a, c, d)``: normal
    ``d(col) x d(row)``, outward for columns counter-clockwise about an axis and rows along
    it.  All first triangles come first, then all second ones.

    Parameters
    ----------
    n_rows, n_cols : int
        Grid size (``n_rows >= 2``, ``n_cols >= 2``).
    wrap : bool
        Connect the last column back to the first (a closed tube).
    reverse : bool
        Wind the other way round the same diagonal: ``(a, d, c)`` and ``(a, c, b)``,
        normal ``d(row) x d(col)``.

    Returns
    -------
    faces : (2 * (n_rows - 1) * n_quads_per_row, 3) int64
    """
    cols = n_cols if wrap else n_cols - 1
    rows, columns = np.meshgrid(np.arange(n_rows - 1), np.arange(cols), indexing="ij")
    i, j = rows.ravel(), columns.ravel()
    jn = (j + 1) % n_cols
    a = i * n_cols + j
    b = i * n_cols + jn
    c = (i + 1) * n_cols + jn
    d = (i + 1) * n_cols + j
    if reverse:
        b, d = d, b
    return np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.int64)
