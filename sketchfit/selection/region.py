"""Region mode: the surface under the scribbles, not only the tube along them.

Beyond the paper.  A user who scribbles over a surface means that surface;
the paper's tube keeps only the points near the pen's path.  Region mode:

1. Per marked view, the scribbles' *filled outline*: the strokes rasterised
   with a line of width sigma, closed with a disc of diameter 6 sigma
   (bridges the gaps of a zig-zag), holes filled (outer contours drawn
   filled).  ``D_v`` is that mask dilated by 1.5 sigma (the tube's own reach).
2. *Veto*: a point that a marked view sees outside ``D_v`` is not part of the
   region (the user looked at it and did not mark it).  Points a view does
   not see (hidden, or out of frame) get no veto from it.
3. *Growth* (optional, ``GROW``; off by default because on the synthetic
   scenes' noisy clouds it leaked across 90 degree creases between walls and
   gained little recall): over the allowed points near the tube's points, a k-nearest
   neighbour graph whose edges join points closer than 2.5 x the local
   spacing (stops at depth jumps and gaps) with normals within 20 degrees
   (stops at creases), between points of low surface variation (PCA
   lambda_min / sum, stops at corners and noise).  The connected components
   that hold at least 5% of the tube's points are the region; tube points in
   smaller components (spill across a silhouette) are dropped.

Default (no growth): the region is the tube's points plus every point that a
marked view sees inside its filled outline and no marked view sees outside
its tolerance band; the visible part of the surface comes from the image
evidence.  The unseen part (the back of a column) is not recovered.
"""

from __future__ import annotations

import numpy as np

from sketchfit.selection.select import SEEN

FILL_CLOSE = 6.0      # closing disc diameter, in sigmas
FILL_DILATE = 1.5     # tolerance band around the filled outline, in sigmas
EDGE_SPACING = 2.5    # max edge length, in local spacings
EDGE_ANGLE_DEG = 12.0
MIN_COMPONENT = 0.05  # fraction of the base's points a kept component must hold
GROW = False         # geometric growth into unseen points: off by default (leaks at creases of noisy clouds, measured)
PCA_K = 48           # neighbours of the growth's PCA normals (noisy MVS clouds need more than 16)


def fill_mask(view, strokes, cell: float | None = None):
    """The filled outline of one view's strokes.

    Returns
    -------
    fill, dilated : (h, w) uint8 masks at cell size ``cell`` (pixels per cell)
    cell : float
    """
    import cv2

    sig = float(np.median([float(s.width) for s in strokes]))
    if cell is None:
        cell = max(1.0, sig / 2.0)
    W, H = view.camera.width, view.camera.height
    w, h = int(np.ceil(W / cell)), int(np.ceil(H / cell))
    m = np.zeros((h, w), np.uint8)
    th = max(1, int(round(sig / cell)))
    for s in strokes:
        p = np.round(np.asarray(s.points, float) / cell * 16).astype(np.int32).reshape(-1, 1, 2)
        if len(p) == 1:
            cv2.circle(m, tuple(int(v) for v in p[0, 0]), max(1, th // 2) * 16, 255, -1, cv2.LINE_8, 4)
        else:
            cv2.polylines(m, [p], False, 255, th, cv2.LINE_8, 4)
    r = max(1, int(round(FILL_CLOSE * sig / cell / 2)))
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    # Pad so the closing does not stick to the border.
    pad = r + 1
    mp = cv2.copyMakeBorder(m, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    mp = cv2.morphologyEx(mp, cv2.MORPH_CLOSE, ker)
    m = mp[pad:-pad, pad:-pad].copy()
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(m, contours, -1, 255, -1)
    rd = max(1, int(round(FILL_DILATE * sig / cell)))
    kd = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rd + 1, 2 * rd + 1))
    return m, cv2.dilate(m, kd), float(cell)


def _lookup(mask, cell, pixels):
    h, w = mask.shape
    j = np.clip((pixels[:, 0] / cell).astype(np.int64), 0, w - 1)
    i = np.clip((pixels[:, 1] / cell).astype(np.int64), 0, h - 1)
    return mask[i, j] > 0


def grow_region(ctx, tube_mask: np.ndarray, gauss: dict, states: dict, strokes_by_img: dict,
                visibility: bool = True, k: int = 10, grow: bool = GROW) -> np.ndarray:
    """Region mode's selection from the tube selection (see the module docstring).

    Parameters
    ----------
    ctx : SelectionContext
    tube_mask : (n,) bool
        The tube (paper) selection with visibility.
    gauss, states, strokes_by_img
        Per marked view: Gaussians, point states, strokes.

    Returns
    -------
    (n,) bool
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    from sketchfit.selection.normals import pca_normals

    n = ctx.n
    pts = ctx.points
    veto = np.zeros(n, bool)
    in_fill = np.zeros(n, bool)
    seen_any = np.zeros(n, bool)
    for name, sts in strokes_by_img.items():
        view = ctx.scene.view(name)
        fill, dil, cell = fill_mask(view, sts)
        vd = ctx.view_data(name, visibility)
        seen, pix = vd.seen_idx, vd.seen_pix
        veto[seen[~_lookup(dil, cell, pix)]] = True
        seen_any[seen] = True
        in_fill[seen[_lookup(fill, cell, pix)]] = True
    cand = in_fill & ~veto
    base = (tube_mask & ~veto) | cand
    if not grow or not base.any():
        return base
    return _grow_unseen(ctx, base, veto | seen_any, tube_mask & ~veto, k=k)


def _grow_unseen(ctx, base, blocked, seeds, k=10):
    """Keep the parts of ``base`` joined to ``seeds`` over a smooth surface, and add the
    points ``blocked`` leaves free (no marked view sees them) on those parts."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    from sketchfit.selection.normals import pca_normals

    n = ctx.n
    pts = ctx.points
    sp = pts[base]
    lo, hi = sp.min(axis=0), sp.max(axis=0)
    ext = 0.25 * (hi - lo) + 5 * ctx.spacing
    box = np.all((pts >= lo - ext) & (pts <= hi + ext), axis=1)
    work = np.flatnonzero(box & (base | ~blocked))
    if len(work) < 4:
        return base
    wp = pts[work].astype(np.float64)
    wp -= wp.mean(axis=0)
    nr, var = pca_normals(wp, k=PCA_K)
    kk = min(k + 1, len(work))
    dist, nb = cKDTree(wp).query(wp, k=kk, workers=-1)
    local = np.median(dist[:, 1:], axis=1)
    base_w = base[work]
    vmax = 2.0 * float(np.median(var[base_w]))
    smooth = var <= vmax
    a = np.repeat(np.arange(len(work)), kk - 1)
    b = nb[:, 1:].ravel()
    d = dist[:, 1:].ravel()
    ok = (d <= EDGE_SPACING * np.maximum(local[a], local[b]))
    ok &= np.abs(np.einsum("ij,ij->i", nr[a], nr[b])) >= np.cos(np.radians(EDGE_ANGLE_DEG))
    ok &= smooth[a] & smooth[b]
    g = coo_matrix((np.ones(int(ok.sum()), np.int8), (a[ok], b[ok])), shape=(len(work), len(work)))
    ncomp, lab = connected_components(g, directed=False)
    seed_w = seeds[work]
    counts = np.bincount(lab[seed_w], minlength=ncomp)
    keep = counts >= max(1, MIN_COMPONENT * seed_w.sum())
    region_w = keep[lab]
    # Rough points of the base (corners, noise: no edges) stay if a neighbour is in the region.
    region_w |= base_w & ~smooth & region_w[nb[:, 1:]].any(axis=1)
    out = np.zeros(n, bool)
    out[work[region_w]] = True
    return out
