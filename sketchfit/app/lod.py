"""Which points of a cloud the 3D view draws, at rest and at the level of detail.

The workspace previews the live selection on exactly the level-of-detail points (the ones the
3D view shows at the pen lift), so the choice is made once, here, and both use it.
"""

from __future__ import annotations

import numpy as np

#: Most points drawn while the camera moves (and selected for the pen-lift preview).  40k, not
#: 60k: on llvmpipe the LOD render took 24 ms against 41, and the preview 91 ms against 111 ms
#: from the pen lift (benchmarks/bench_gui.py, 1M points).
LOD_POINTS = 40_000
#: Most points drawn at rest (bigger clouds are subsampled once, evenly).
MAX_POINTS = 2_000_000


def display_subsets(
    n: int, rng_seed: int = 0, max_points: int = MAX_POINTS, lod_points: int = LOD_POINTS
) -> tuple[np.ndarray, np.ndarray | None]:
    """The points drawn at rest and at the level of detail, for a cloud of ``n`` points.

    Returns
    -------
    full : (k,) int64
        Sorted indices into the cloud, k = min(n, max_points).
    lod : (m,) int64 or None
        Sorted indices, m = lod_points; None when the cloud is no bigger than that.
    """
    rng = np.random.default_rng(rng_seed)
    full = np.sort(rng.choice(n, max_points, replace=False)) if n > max_points else np.arange(n)
    lod = np.sort(rng.choice(n, lod_points, replace=False)) if n > lod_points else None
    return full, lod
