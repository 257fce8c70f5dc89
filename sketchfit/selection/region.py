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
evidence.  The unseen part (the back of a column) is not recovered here:
:func:`refine_to_surface` does it when the primitive's kind is known
(``select_group(..., kind=...)``): it fits the primitive and grows over the
cloud points on it.  For cylinders and ellipsoids the growth may not enter
points a marked view sees outside its strokes' outline dilated by 4 sigma
(cylinder) or 1.5 sigma (ellipsoid) (``select.REFINE_VETO``): a surface
tangent to the primitive (a postbox's cap on its body, a dome on its walls)
is otherwise indistinguishable from it within the noise; planes have no
such veto (the rest of a wall the user did not scribble is meant).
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


# ---------------------------------------------------------------------------------------
# Surface-aware refinement (beyond the paper): fit the group's primitive, then trim and grow.

REFINE_SIGMA = 3.0        # keep / grow within this many robust noise levels of the fitted surface
REFINE_COS = 0.7          # |cos| between a point's normal and the surface normal, to be grown over
REFINE_ITER = 2           # fit / grow rounds
REFINE_FIT_POINTS = 2000  # seeded subsample the fits use (the fitters are robust, the cloud is large)
REFINE_MIN_POINTS = 30    # fewer selected points: no refinement
REFINE_VOXEL = 2.0        # connectivity: voxels of this many cloud spacings, 26-connected
REFINE_MIN_COMPONENT = 0.02  # a grown component must hold this share of the kept selection
REFINE_AXIAL_MARGIN = 0.05   # cylinder: axial extent of the selection +- this fraction of it
REFINE_BOX_MARGIN = 0.10     # ellipsoid: the selection's box along the axes +- this fraction of the radii
_MAD = 1.4826


def surface_distance(kind: str, params: dict, points: np.ndarray):
    """Signed distance to a fitted whole-surface primitive and its unit normal there.

    Parameters
    ----------
    kind : {"plane", "cylinder", "ellipsoid"}
    params : dict
        A :class:`~sketchfit.fitting.result.FitResult`'s ``params`` (world frame).
    points : (m, 3) float

    Returns
    -------
    d : (m,) float64
        Signed orthogonal distance, scene units (plane: along ``normal``;
        cylinder and ellipsoid: positive outside).
    normal : (m, 3) float64 or (3,) float64
        The surface's unit normal at (the foot of) each point; one vector for a plane.
    coord : (m, 3) float64
        Plane: (u, v, 0) in-plane coordinates; cylinder: (t along the axis, 0, 0);
        ellipsoid: the point in the principal frame (centre at the origin).
    """
    P = np.asarray(points, dtype=np.float64)
    if kind == "plane":
        p0, nrm = np.asarray(params["point"], float), np.asarray(params["normal"], float)
        D = P - p0
        ax = np.asarray(params["axes"], float)
        return D @ nrm, nrm, np.column_stack([D @ ax[0], D @ ax[1], np.zeros(len(P))])
    if kind == "cylinder":
        p0, a = np.asarray(params["point"], float), np.asarray(params["axis"], float)
        D = P - p0
        t = D @ a
        radial = D - np.outer(t, a)
        rho = np.linalg.norm(radial, axis=1)
        nrm = radial / np.maximum(rho, 1e-300)[:, None]
        if "radius" in params:
            d = rho - float(params["radius"])
        else:
            # Elliptic cross-section: the exact 2-D ellipse distance.
            from sketchfit.fitting.ellipsoid import ellipsoid_distance

            ax = np.asarray(params["axes"], float)
            y = np.column_stack([D @ ax[0], D @ ax[1]])
            rr = np.asarray(params["radii"], float)
            d = ellipsoid_distance(y, rr)
            g = y / rr ** 2
            nrm = g[:, :1] * ax[0] + g[:, 1:] * ax[1]
            nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
        return d, nrm, np.column_stack([t, np.zeros(len(P)), np.zeros(len(P))])
    if kind == "ellipsoid":
        from sketchfit.fitting.ellipsoid import ellipsoid_distance

        c, ax, rr = (np.asarray(params[k], float) for k in ("center", "axes", "radii"))
        y = (P - c) @ ax.T
        d = ellipsoid_distance(y, rr)
        nrm = (y / rr ** 2) @ ax
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
        return d, nrm, y
    raise ValueError(f"not a whole-surface kind: {kind!r}")


def _robust_sigma(d: np.ndarray) -> float:
    return float(_MAD * np.median(np.abs(d - np.median(d)))) if len(d) else 0.0


def _fit(kind, pts, nrm, rng, max_points):
    from sketchfit.fitting import fit_surface

    if len(pts) > max_points:
        sub = np.sort(rng.choice(len(pts), max_points, replace=False))
        pts, nrm = pts[sub], (None if nrm is None else nrm[sub])
    try:
        # The plane's outline is not used here: the convex one is the cheapest.
        return fit_surface(kind, pts, nrm, **({"outline": "convex"} if kind == "plane" else {}))
    except Exception as err:  # a fitter's InputError or numerical failure: fall back, explained
        from sketchfit.fitting.result import FitResult

        return FitResult.failure(kind, f"{kind}: {err}")


def _roi(ctx, kind, params, coord_seed, sigma_band):
    """Indices of the cloud points inside the primitive's plausible extent (a cheap box first)."""
    pts = ctx.points
    if kind == "plane":
        return np.arange(ctx.n)
    if kind == "cylinder":
        a = np.asarray(params["axis"], float)
        p0 = np.asarray(params["point"], float)
        t0, t1 = float(coord_seed[:, 0].min()), float(coord_seed[:, 0].max())
        m = REFINE_AXIAL_MARGIN * (t1 - t0)
        t0, t1 = t0 - m, t1 + m
        r = float(params.get("radius", np.max(params.get("radii", [0.0])))) + sigma_band
        ends = np.stack([p0 + t0 * a, p0 + t1 * a])
        ext = r * np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0))
        lo, hi = ends.min(axis=0) - ext, ends.max(axis=0) + ext
        box = np.flatnonzero(np.all((pts >= lo) & (pts <= hi), axis=1))
        t = (pts[box] - p0) @ a
        return box[(t >= t0) & (t <= t1)]
    # Ellipsoid: the selection's box in the principal frame, widened.
    c, ax, rr = (np.asarray(params[k], float) for k in ("center", "axes", "radii"))
    blo = coord_seed.min(axis=0) - REFINE_BOX_MARGIN * rr - sigma_band
    bhi = coord_seed.max(axis=0) + REFINE_BOX_MARGIN * rr + sigma_band
    blo, bhi = np.maximum(blo, -rr - sigma_band), np.minimum(bhi, rr + sigma_band)
    corners = np.array([[x, y, z] for x in (blo[0], bhi[0]) for y in (blo[1], bhi[1]) for z in (blo[2], bhi[2])])
    wc = c + corners @ ax
    box = np.flatnonzero(np.all((pts >= wc.min(axis=0)) & (pts <= wc.max(axis=0)), axis=1))
    y = (pts[box] - c) @ ax.T
    return box[np.all((y >= blo) & (y <= bhi), axis=1)]


def voxel_components(points: np.ndarray, cell: float) -> tuple[np.ndarray, int]:
    """Connected components of points through 26-connected occupied voxels.

    Parameters
    ----------
    points : (m, 3) float
    cell : float
        Voxel edge, scene units (points up to about 2 cells apart can be joined).

    Returns
    -------
    labels : (m,) int
        Component of each point.
    n_components : int
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    P = np.asarray(points, dtype=np.float64)
    if len(P) == 0:
        return np.zeros(0, np.int64), 0
    v = np.floor((P - P.min(axis=0)) / max(cell, 1e-12)).astype(np.int64) + 1
    dims = v.max(axis=0) + 2
    key = (v[:, 0] * dims[1] + v[:, 1]) * dims[2] + v[:, 2]
    uk, inv = np.unique(key, return_inverse=True)
    m = len(uk)
    vox = np.stack([uk // (dims[1] * dims[2]), (uk // dims[2]) % dims[1], uk % dims[2]], axis=1)
    rows, cols = [np.arange(m)], [np.arange(m)]
    # Half of the 26 neighbour offsets (the graph is undirected).
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                if (dx, dy, dz) <= (0, 0, 0):
                    continue
                nk = ((vox[:, 0] + dx) * dims[1] + vox[:, 1] + dy) * dims[2] + vox[:, 2] + dz
                pos = np.minimum(np.searchsorted(uk, nk), m - 1)
                hit = uk[pos] == nk
                rows.append(np.flatnonzero(hit))
                cols.append(pos[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    g = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(m, m))
    ncomp, lab = connected_components(g, directed=False)
    return lab[inv.ravel()], int(ncomp)


def refine_to_surface(ctx, mask: np.ndarray, kind: str, *, blocked: np.ndarray | None = None,
                      iterations: int = REFINE_ITER, n_sigma: float = REFINE_SIGMA, cos_min: float = REFINE_COS,
                      seed: int = 0):
    """Trim a whole-surface selection to its fitted primitive and grow it over the rest of that surface.

    Beyond the paper.  The region selection holds spill (points of a
    neighbouring surface or an occluder under the scribbles) and misses what
    the marked views do not see (the back of a column, the wall behind
    columns), although the cloud has those points from other views.  Each round:

    1. fit ``kind`` (:func:`sketchfit.fitting.fit_surface`, robust) to a
       seeded subsample of the current selection (the cloud's normals passed along);
    2. the noise level ``sigma`` = 1.4826 MAD of the selection's signed
       distances to the fitted surface (robust to the spill);
    3. candidates: cloud points within ``n_sigma`` sigma of the surface, whose
       normal agrees with the surface's (``|cos| >= cos_min``: not the ground
       at a wall's foot) and inside the primitive's plausible extent (plane:
       anywhere; cylinder: the selection's axial extent +- 5 %; ellipsoid:
       the selection's box along the principal axes +- 10 % of the radii);
    4. connectivity over the candidates: voxels of 2 cloud spacings,
       26-connected (:func:`voxel_components`; a hash, no k-d tree, so it
       stays fast on big clouds); the new selection is the candidates in the
       connected components that hold at least 2 % of the selection's
       points that passed step 3 (so: the selection minus its spill, plus
       the surface's points connected to it).

    Parameters
    ----------
    ctx : SelectionContext
    mask : (n,) bool
        The region selection.
    kind : {"plane", "cylinder", "ellipsoid"}
    iterations, n_sigma, cos_min, seed
        See the constants ``REFINE_*``; ``seed`` seeds the fits' subsamples.

    Returns
    -------
    mask : (n,) bool
        The refined selection, or the input when the refinement fails.
    info : dict
        ``ok``, ``reason`` (why it fell back), ``sigma``, ``params`` (the last
        fit's), ``n_dropped``, ``n_grown`` (relative to the input), ``rounds``.
    """
    info = {"ok": False, "reason": "", "kind": kind, "sigma": None, "params": None,
            "n_dropped": 0, "n_grown": 0, "rounds": 0}
    base = np.asarray(mask, bool)
    sel = np.flatnonzero(base)
    if len(sel) < REFINE_MIN_POINTS:
        info["reason"] = f"{len(sel)} selected points: too few to fit a {kind} (at least {REFINE_MIN_POINTS})"
        return base, info
    rng = np.random.default_rng(seed)
    pts_all = ctx.points
    cur = sel
    out = None
    for rnd in range(max(1, int(iterations))):
        P = pts_all[cur].astype(np.float64)
        N = ctx.normals_of(cur)
        fit = _fit(kind, P, N, rng, REFINE_FIT_POINTS)
        if not fit:
            info["reason"] = f"the {kind} fit failed: {fit.reason}"
            break
        d_sel, _, coord_sel = surface_distance(kind, fit.params, P)
        sigma = _robust_sigma(d_sel)
        if kind == "ellipsoid":
            # The quadric fit is least squares: refit on the points near it (spill out).
            near = np.abs(d_sel) <= n_sigma * max(sigma, 1e-12)
            if near.sum() >= REFINE_MIN_POINTS:
                fit2 = _fit(kind, P[near], None if N is None else N[near], rng, REFINE_FIT_POINTS)
                if fit2:
                    fit = fit2
                    d_sel, _, coord_sel = surface_distance(kind, fit.params, P)
                    sigma = _robust_sigma(d_sel[near])
        band = n_sigma * max(sigma, 1e-3 * ctx.spacing)
        keep_sel = np.abs(d_sel) <= band
        if keep_sel.sum() < REFINE_MIN_POINTS:
            info["reason"] = f"fewer than {REFINE_MIN_POINTS} selected points lie on the fitted {kind}"
            break
        if rnd == 0:
            extent_seed = pts_all[cur[keep_sel]]
        # The plausible extent comes from the first round's on-surface selection, so it does
        # not creep outwards with every round.
        _, _, coord_ext = surface_distance(kind, fit.params, extent_seed)
        roi = _roi(ctx, kind, fit.params, coord_ext, band)
        d, snrm, _ = surface_distance(kind, fit.params, pts_all[roi])
        on = np.abs(d) <= band
        cand = roi[on]
        sn = snrm if snrm.ndim == 1 else snrm[on]
        if blocked is not None:
            free = ~blocked[cand]
            cand = cand[free]
            sn = sn if sn.ndim == 1 else sn[free]
        cn = ctx.normals_of(cand)
        if cn is not None:
            cosv = np.abs(cn @ sn) if sn.ndim == 1 else np.abs(np.einsum("ij,ij->i", cn, sn))
            cand = cand[cosv >= cos_min]
        if len(cand) < REFINE_MIN_POINTS:
            info["reason"] = f"fewer than {REFINE_MIN_POINTS} cloud points lie on the fitted {kind}"
            break
        lab, ncomp = voxel_components(pts_all[cand], REFINE_VOXEL * ctx.spacing)
        is_seed = np.isin(cand, cur[keep_sel], assume_unique=True)
        counts = np.bincount(lab[is_seed], minlength=ncomp)
        keep_c = counts >= max(10, REFINE_MIN_COMPONENT * int(is_seed.sum()))
        nxt = cand[keep_c[lab]]
        if len(nxt) < REFINE_MIN_POINTS:
            info["reason"] = f"the grown {kind} selection is empty"
            break
        out = nxt
        cur = nxt
        info.update(ok=True, reason="", sigma=float(sigma), params=fit.params, rounds=rnd + 1)
    if out is None:
        return base, info
    new = np.zeros(ctx.n, bool)
    new[out] = True
    info["n_dropped"] = int((base & ~new).sum())
    info["n_grown"] = int((new & ~base).sum())
    return new, info
