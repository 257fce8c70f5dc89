"""Region mode: the surface under the scribbles, not only the tube along them.

Per marked view, the strokes' *filled outline* (:func:`fill_mask`: the strokes rasterised,
closed, holes filled) and a tolerance band around it.  The region is the tube's points plus
every point a marked view sees inside its filled outline, minus the points some marked view
sees outside its band (:func:`region_veto`: the user looked at them and did not mark them;
:func:`symmetric_veto` is the refinement's form of it, decided across a fitted surface).
Optional geometric growth into the points no marked view sees (``GROW``) is off by default.
Design notes: ``docs/design/selection.md``.
"""

from __future__ import annotations

import numpy as np

from sketchfit.geometry.normals import pca_normals
from sketchfit.geometry.visibility import SEEN

FILL_CLOSE = 6.0  # closing disc diameter, in sigmas
FILL_DILATE = 1.5  # tolerance band around the filled outline, in sigmas
EDGE_SPACING = 2.5  # max edge length, in local spacings
EDGE_ANGLE_DEG = 12.0
MIN_COMPONENT = 0.05  # fraction of the base's points a kept component must hold
GROW = False  # geometric growth into unseen points: off by default (leaks at creases of noisy clouds, measured)
PCA_K = 48  # neighbours of the growth's PCA normals (noisy MVS clouds need more than 16)


def fill_mask(view, strokes, cell: float | None = None, dilate: float = FILL_DILATE):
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
    m: np.ndarray = np.zeros((h, w), np.uint8)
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
    rd = max(1, int(round(dilate * sig / cell)))
    kd = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rd + 1, 2 * rd + 1))
    return m, cv2.dilate(m, kd), float(cell)


def _lookup(mask, cell, pixels):
    h, w = mask.shape
    j = np.clip((pixels[:, 0] / cell).astype(np.int64), 0, w - 1)
    i = np.clip((pixels[:, 1] / cell).astype(np.int64), 0, h - 1)
    return mask[i, j] > 0


def region_veto(ctx, strokes_by_img: dict, visibility: bool = True, dilate: float = FILL_DILATE) -> np.ndarray:
    """(n,) bool: the points some marked view sees outside its strokes' filled outline dilated by ``dilate`` sigma.

    The user looked at those points in that view and did not mark them.
    """
    n = ctx.n
    veto = np.zeros(n, bool)
    for name, sts in strokes_by_img.items():
        view = ctx.scene.view(name)
        fill, dil, cell = fill_mask(view, sts, dilate=dilate)
        vd = ctx.view_data(name, visibility)
        veto[vd.seen_idx[~_lookup(dil, cell, vd.seen_pix)]] = True
    return veto


def symmetric_veto(ctx, strokes_by_img: dict, visibility: bool = True, dilate: float = FILL_DILATE):
    """:func:`region_veto` made symmetric in the noise across a fitted surface.

    Returns ``vetoed(idx, feet) -> (len(idx),) bool``: point ``idx[i]`` is vetoed when a marked
    view sees its foot ``feet[i]`` on the fitted surface (in the image, not behind the view's
    depth buffer) and the point *or its mirror image through the foot* (``2 feet[i] - point``)
    projects outside that view's strokes' filled outline dilated by ``dilate`` sigma (or
    outside the image).

    Why (``docs/design/fitting.md``, "Which side of the noise survives"): an outline is a cut
    in the image, and on a convex surface noise along the normal moves a point's projection
    away from the middle of the surface in every view (a column's point at angle phi from the
    line of sight projects at ``rho sin(phi)`` from the axis).  A cut on the noisy points keeps
    the inner side of the noise along the cut, and by a silhouette the depth test does the same
    (noise inwards hides a point behind the surface's nearer points): refined selections of
    caps and boulders sat 0.07-0.09 sigma inside their true surfaces, and the fits to them came
    out 3 % (1 % noise) to 11 % (2 %) too small (``benchmarks/bench_bias.py``).  A point
    and its mirror image have the same foot and opposite noise, so the rule treats both sides
    of the surface alike; it vetoes everything the plain veto does (a cut at the foot alone
    would not: spill from a neighbouring surface, a post under its cap, lies off the fit, and
    its foot moves onto it).
    """
    from sketchfit.geometry.projection import project_points

    views = []
    for name, sts in strokes_by_img.items():
        view = ctx.scene.view(name)
        _, dil, cell = fill_mask(view, sts, dilate=dilate)
        views.append((view, ctx.view_data(name, visibility), dil, cell))

    def outside(view, dil, cell, pts: np.ndarray) -> np.ndarray:
        pix, _, in_image = project_points(view, pts)
        inside = np.zeros(len(pts), bool)
        inside[in_image] = _lookup(dil, cell, pix[in_image])
        return ~inside

    def vetoed(idx: np.ndarray, feet: np.ndarray) -> np.ndarray:
        feet = np.asarray(feet, np.float64)
        pts = np.asarray(ctx.points[np.asarray(idx)], np.float64)
        mirror = 2.0 * feet - pts
        out = np.zeros(len(pts), bool)
        for view, vd, dil, cell in views:
            # Whether the view sees the foot: the point's own depth test is not symmetric either
            # (by a silhouette, noise outwards leaves the point in front of the buffer, noise
            # inwards puts it behind the surface's nearer points).
            pix, depth, in_image = project_points(view, feet)
            seen = in_image if vd.buffer is None else vd.buffer.visible(pix, depth, in_image)
            k = np.flatnonzero(seen)
            if len(k) == 0:
                continue
            out[k[outside(view, dil, cell, pts[k]) | outside(view, dil, cell, mirror[k])]] = True
        return out

    return vetoed


def grow_region(
    ctx,
    tube_mask: np.ndarray,
    gauss: dict,
    states: dict,
    strokes_by_img: dict,
    visibility: bool = True,
    k: int = 10,
    grow: bool = GROW,
) -> np.ndarray:
    """Region mode's selection from the tube selection (see the module docstring).

    Parameters
    ----------
    ctx : SelectionContext
    tube_mask : (n,) bool
        The tube (paper) selection with visibility.
    gauss, states, strokes_by_img
        Per marked view: Gaussians, point states, strokes.
    k : int
        Neighbours of the growth's graph.
    grow : bool
        Also grow, over a k-nearest-neighbour graph of smooth, similarly oriented
        points, into the points no marked view sees (:func:`_grow_unseen`).

    Returns
    -------
    (n,) bool
    """
    n = ctx.n
    if not grow:
        return _region_base(ctx, tube_mask, strokes_by_img, visibility)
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


def _mask_box(mask, cell):
    """Pixel box (lo, hi) of a cell mask's nonzero cells, or None when it is empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return (cols[0] * cell, rows[0] * cell), ((cols[-1] + 1) * cell, (rows[-1] + 1) * cell)


def _seen_in(vd, mask, cell):
    """Point indices a view sees inside a cell mask, touching only the tiles of the mask's box."""
    box = _mask_box(mask, cell)
    if box is None:
        return np.zeros(0, np.int64)
    idx, pix, seen = vd.in_box(*box)
    idx, pix = idx[seen], pix[seen]
    return idx[_lookup(mask, cell, pix)]


def _region_base(ctx, tube_mask, strokes_by_img, visibility):
    """The default region (no growth): (tube | in some filled outline) minus the vetoed points.

    Equal to ``(tube_mask & ~veto) | (in_fill & ~veto)`` of :func:`grow_region`'s
    growth path, but the veto is only decided for the points that could be
    selected, so the cost is O(points near the strokes), not O(cloud).
    """
    n = ctx.n
    in_fill = np.zeros(n, bool)
    dil_of = {}
    for name, sts in strokes_by_img.items():
        fill, dil, cell = fill_mask(ctx.scene.view(name), sts)
        vd = ctx.view_data(name, visibility)
        in_fill[_seen_in(vd, fill, cell)] = True
        dil_of[name] = (vd, dil, cell)
    in_fill |= tube_mask
    P = np.flatnonzero(in_fill)
    del in_fill
    veto = np.zeros(len(P), bool)
    mark = np.zeros(n, bool)
    for vd, dil, cell in dil_of.values():
        ok = _seen_in(vd, dil, cell)
        mark[ok] = True
        veto |= (vd.state[P] == SEEN) & ~mark[P]
        mark[ok] = False
    out = np.zeros(n, bool)
    out[P[~veto]] = True
    return out


def _grow_unseen(ctx, base, blocked, seeds, k=10):
    """Keep the parts of ``base`` joined to ``seeds`` over a smooth surface, and add the
    points ``blocked`` leaves free (no marked view sees them) on those parts."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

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
    ok = d <= EDGE_SPACING * np.maximum(local[a], local[b])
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


#: :func:`veto_below`: the region selection's height percentile below which the veto holds.
VETO_BELOW_PERCENTILE = 5.0


def veto_below(vetoed, ctx, mask: np.ndarray):
    """A veto (:func:`symmetric_veto`'s ``vetoed(idx, feet)``) that holds only below a selection.

    A foot is vetoed when ``vetoed`` says so and it lies lower, along the cameras' up
    (:func:`sketchfit.geometry.frames.world_up`), than the :data:`VETO_BELOW_PERCENTILE`
    percentile of the ``mask`` points' heights: the spill a dome's or a cap's selection must
    not take is the walls or the body it sits on, below it, while over its top and round its
    back (where the loose strokes did not reach) the growth is the point (:class:`sketchfit.kinds.Refinement`,
    ``veto_below``).  The plain ``vetoed`` when the cameras agree on no up.
    """
    from sketchfit.geometry.frames import world_up

    up = world_up([v.R for v in ctx.scene.views])
    if up is None:
        return vetoed
    heights = np.asarray(ctx.points[np.flatnonzero(mask)], np.float64) @ up
    if len(heights) == 0:
        return vetoed
    h_lo = float(np.percentile(heights, VETO_BELOW_PERCENTILE))

    def below(idx: np.ndarray, feet: np.ndarray) -> np.ndarray:
        return vetoed(idx, feet) & (np.asarray(feet, np.float64) @ up < h_lo)

    return below
