"""Surface-aware refinement: trim a selection to its fitted primitive and grow it over that surface.

The selection does not fit anything itself, nor know any kind's parameters: the caller passes
the kind's ``fit``, ``distance`` and ``roi`` functions (e.g. :func:`sketchfit.kinds.refine_args`)
and its :class:`~sketchfit.kinds.Refinement` settings, so selection imports no fitter.  Each
round fits a seeded subsample of the selection, keeps the cloud points within a few robust noise
levels of the surface whose normals agree with it, inside the primitive's plausible extent, and
keeps the voxel-connected components that hold the selection.  Design notes:
``docs/design/selection.md``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

REFINE_SIGMA = 3.0  # keep / grow within this many robust noise levels of the fitted surface
REFINE_COS = 0.7  # |cos| between a point's normal and the surface normal, to be grown over
REFINE_ITER = 2  # fit / grow rounds
REFINE_FIT_POINTS = 2000  # seeded subsample the fits use (the fitters are robust, the cloud is large)
REFINE_MIN_POINTS = 30  # fewer selected points: no refinement
REFINE_VOXEL = 2.0  # connectivity: voxels of this many cloud spacings, 26-connected
REFINE_MIN_COMPONENT = 0.02  # a grown component must hold this share of the kept selection
_MAD = 1.4826


def surface_distance(distance, params: dict, points: np.ndarray):
    """Signed distance to a fitted primitive and its unit normal there, by the kind's ``distance``.

    Parameters
    ----------
    distance : callable
        ``distance(params, points) -> (d, normal, coord)``, the kind's distance function
        (``distance`` in :mod:`sketchfit.fitting.plane`, ``.cylinder``, ``.ellipsoid``).
    params : dict
        The fit's ``params`` (world frame).
    points : (m, 3) float

    Returns
    -------
    d : (m,) float64
        Signed orthogonal distance, scene units (plane: along ``normal``;
        cylinder and ellipsoid: positive outside).
    normal : (m, 3) float64 or (3,) float64
        The surface's unit normal at (the foot of) each point; one vector for a plane.
    coord : (m, 3) float64
        The point in the primitive's own frame: plane (u, v, 0); cylinder (t along the
        axis, 0, 0); ellipsoid the principal frame (centre at the origin).
    """
    return distance(params, np.asarray(points, dtype=np.float64))


def _robust_sigma(d: np.ndarray) -> float:
    return float(_MAD * np.median(np.abs(d - np.median(d)))) if len(d) else 0.0


def _fit(fit, kind, pts, nrm, rng, max_points, options):
    """``fit`` on a seeded subsample; an exception becomes a failed fit (the selection falls back)."""
    if len(pts) > max_points:
        sub = np.sort(rng.choice(len(pts), max_points, replace=False))
        pts, nrm = pts[sub], (None if nrm is None else nrm[sub])
    try:
        result = fit(pts, nrm, **options)
    except Exception as err:  # a fitter's InputError or numerical failure: fall back, explained
        return None, f"{kind}: {err}"
    return (result, "") if result else (None, getattr(result, "reason", ""))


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


def refine_to_surface(
    ctx,
    mask: np.ndarray,
    kind: str,
    fit,
    distance,
    *,
    roi=None,
    fit_options=None,
    refit: bool = False,
    blocked: np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    iterations: int = REFINE_ITER,
    n_sigma: float = REFINE_SIGMA,
    bridge: float = 1.0,
    cos_min: float = REFINE_COS,
    seed: int = 0,
):
    """Trim a whole-surface selection to its fitted primitive and grow it over the rest of that surface.

    The region selection holds spill (points of a neighbouring surface or an
    occluder under the scribbles) and misses what the marked views do not see
    (the back of a column), although the cloud has those points from other
    views.  Each round:

    1. ``fit`` a seeded subsample of the current selection (the cloud's
       normals passed along; with ``refit``, fitted again to the points near
       the first fit: the ellipsoid's quadric fit is least squares);
    2. the noise level ``sigma`` = 1.4826 MAD of the selection's signed
       distances to the fitted surface (robust to the spill);
    3. candidates: cloud points within ``n_sigma`` sigma of the surface, whose
       normal agrees with the surface's (``|cos| >= cos_min``: not the ground
       at a wall's foot) and inside the primitive's plausible extent (``roi``,
       from the first round's on-surface selection: cylinder: its axial extent
       +- 5 %; ellipsoid: its box along the principal axes +- 10 % of the
       radii; plane, no ``roi``: anywhere);
    4. connectivity over the candidates: voxels of 2 cloud spacings,
       26-connected (:func:`voxel_components`; a hash, no k-d tree, so it
       stays fast on big clouds); the new selection is the candidates in the
       connected components that hold at least 2 % of the selection's
       points that passed step 3 (so: the selection minus its spill, plus
       the surface's points connected to it), and the candidates joined to
       those on a grid ``bridge`` times coarser (where the surface thins
       out at grazing views; the kind's :attr:`~sketchfit.kinds.Refinement.bridge`).

    Parameters
    ----------
    ctx : SelectionContext
    mask : (n,) bool
        The region selection.
    kind : str
        The kind's name, for the messages (``"plane"``, ``"cylinder"``, ``"ellipsoid"``).
    fit : callable
        ``fit(points (m, 3) float64, normals (m, 3) float64 or None, **fit_options)``
        -> a result, truthy on success, with ``params`` (else ``reason``), e.g.
        :attr:`sketchfit.kinds.Kind.fitter`.  An exception is a failed fit.
    distance : callable
        ``distance(params, points) -> (d, normal, coord)`` of the kind (:func:`surface_distance`).
    roi : callable, optional
        ``roi(points, params, coord, band) -> indices`` (ascending) of the cloud ``points``
        inside the fitted primitive's plausible extent, given the fit's ``params``, the
        ``coord`` of the points the extent is taken from and the noise ``band`` (scene units),
        e.g. :attr:`sketchfit.kinds.Kind.roi`.  None: the whole cloud.
    fit_options : dict, optional
        Keywords for every ``fit`` call (:attr:`sketchfit.kinds.Refinement.fit_options`).
    refit : bool
        Fit again to the points near the first fit, each round
        (:attr:`sketchfit.kinds.Refinement.refit`).
    blocked : (n,) bool or callable, optional
        Points the growth may not enter; or ``blocked(idx, feet) -> (len(idx),) bool``, asked
        each round about the candidates ``idx`` with their feet on the round's fit (the point
        minus its signed distance along the surface normal), which may drop points of the
        selection too (:func:`sketchfit.selection.region.symmetric_veto`: the veto of a cut in
        the image, made symmetric in the noise across the fitted surface).
    iterations, n_sigma, cos_min, seed
        See the constants ``REFINE_*``; ``seed`` seeds the fits' subsamples.
    bridge : float
        Second connectivity grid, this many times coarser (1: none).

    Returns
    -------
    mask : (n,) bool
        The refined selection, or the input when the refinement fails.
    info : dict
        ``ok``, ``reason`` (why it fell back), ``sigma``, ``params`` (the last
        fit's), ``n_dropped``, ``n_grown`` (relative to the input), ``rounds``.
    """
    info = {
        "ok": False,
        "reason": "",
        "kind": kind,
        "sigma": None,
        "params": None,
        "n_dropped": 0,
        "n_grown": 0,
        "rounds": 0,
    }
    base = np.asarray(mask, bool)
    sel = np.flatnonzero(base)
    if len(sel) < REFINE_MIN_POINTS:
        info["reason"] = f"{len(sel)} selected points: too few to fit a {kind} (at least {REFINE_MIN_POINTS})"
        return base, info
    rng = np.random.default_rng(seed)
    options = dict(fit_options or {})
    pts_all = ctx.points
    cur = sel
    out = None
    for rnd in range(max(1, int(iterations))):
        P = pts_all[cur].astype(np.float64)
        N = ctx.normals_of(cur)
        result, why = _fit(fit, kind, P, N, rng, REFINE_FIT_POINTS, options)
        if result is None:
            info["reason"] = f"the {kind} fit failed: {why}"
            break
        d_sel, _, coord_sel = surface_distance(distance, result.params, P)
        sigma = _robust_sigma(d_sel)
        if refit:
            # A least-squares fit (the ellipsoid's quadric): refit on the points near it (spill out).
            near = np.abs(d_sel) <= n_sigma * max(sigma, 1e-12)
            if near.sum() >= REFINE_MIN_POINTS:
                result2, _ = _fit(fit, kind, P[near], None if N is None else N[near], rng, REFINE_FIT_POINTS, options)
                if result2 is not None:
                    result = result2
                    d_sel, _, coord_sel = surface_distance(distance, result.params, P)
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
        _, _, coord_ext = surface_distance(distance, result.params, extent_seed)
        inside = np.arange(ctx.n) if roi is None else roi(pts_all, result.params, coord_ext, band)
        d, snrm, _ = surface_distance(distance, result.params, pts_all[inside])
        on = np.abs(d) <= band
        cand = inside[on]
        sn = snrm if snrm.ndim == 1 else snrm[on]
        if blocked is not None:
            if callable(blocked):
                # The feet on the fit (the point minus its normal offset): see region.symmetric_veto.
                feet = pts_all[cand].astype(np.float64) - d[on][:, None] * sn
                free = ~blocked(cand, feet)
            else:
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
        kept = keep_c[lab]
        if bridge > 1 and not kept.all():
            # The surface thins out where the cameras see it at a grazing angle (random scene 19: a
            # wall's far half at 2-5 points per 0.1 m square against 20-28 near the strokes): at the
            # cloud's typical spacing its points fall apart into crumbs the growth cannot reach.  A
            # coarser grid over the same on-surface candidates joins them to the kept components.
            lab2, ncomp2 = voxel_components(pts_all[cand], bridge * REFINE_VOXEL * ctx.spacing)
            joined = np.zeros(ncomp2, bool)
            joined[lab2[kept]] = True
            kept = joined[lab2]
        nxt = cand[kept]
        if len(nxt) < REFINE_MIN_POINTS:
            info["reason"] = f"the grown {kind} selection is empty"
            break
        out = nxt
        cur = nxt
        info.update(ok=True, reason="", sigma=float(sigma), params=result.params, rounds=rnd + 1)
    if out is None:
        return base, info
    new = np.zeros(ctx.n, bool)
    new[out] = True
    info["n_dropped"] = int((base & ~new).sum())
    info["n_grown"] = int((new & ~base).sum())
    return new, info
