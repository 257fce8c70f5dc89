"""A fitted edge curve moved onto the edge of the surface the cloud shows beside it.

A tube selection holds the points within the strokes' tube around an edge, and along a
free edge (a wall's top, a raised panel's bottom) or a concave corner (a wall's foot on
the ground) those points lie on one side of the edge only: the curve fitted through them
runs inside the surface, about half the tube's radius and more at high noise (random scene
8: a barrier's top edge 0.137 m below the true one at the median, 1.3 % noise).  The cloud
says where the surface stops.

:func:`snap_to_boundary`, per curve sample ``c`` with tangent ``t``: the cloud's points
in a slab across the curve (``|(p - c) . t| <= h``) within ``R`` of the curve's line,
those whose normal agrees with the surface the curve runs on (the median normal of the
window's points nearest ``c``, within :data:`NORMAL_COS`; not the ground at a wall's foot),
a plane through them (PCA) and, in it, the coordinate ``b`` across the curve.  The surface
stops on one side when its points' ``b`` ends short of the window there (by
:data:`END_MARGIN` of ``R``) and runs on to the window's edge on the other: the edge is at
the :data:`EDGE_QUANTILE` quantile of ``b`` on the stopping side, and the sample moves
there (across, and onto the plane).  A sample where the surface runs on both sides (a curve
drawn across a surface) or stops on both (a strip narrower than the window) stays.  The
moves are smoothed along the curve by a running median, and samples without a move keep
their place.  Measured in ``docs/design/selection.md``, "Edges: the surface's boundary".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NORMAL_COS = 0.7  # a window point is on the curve's surface when its normal is within ~45 degrees
END_MARGIN = 0.3  # the surface stops on a side when its points end this share of R short of the window
EDGE_QUANTILE = 0.03  # the edge: this quantile of the across coordinate on the stopping side
MIN_WINDOW_POINTS = 20
OUTER_QUANTILE = 0.01  # the window's points' ends, robust to stray points
SMOOTH = 5  # running median over this many samples
LINE_NOISE = 1.5  # a window off its line by more than this many noise levels holds two surfaces
BEND_NOISE = 1.0  # ... and one whose cross-section bends by more than this many is not flat
MAX_B_NORMAL = 0.5  # |cos| between the cross-section's direction and the points' normal, at most
EDGE_MIN_MOVED = 0.5  # the pipeline takes a snap that found the boundary at this share of the samples
WINDOW_TUBES = 6.0  # edge_window: the window's reach in tube radii ...
WINDOW_NOISE = 4.0  # ... and at least this many noise levels of the surface


@dataclass
class EdgeSnap:
    """A curve moved onto the surface's boundary.

    Attributes
    ----------
    curve : (m, 3) float
    moved : (m,) bool
        Samples with a boundary (moved; the others kept).
    shift : (m,) float
        Distance moved, scene units.
    info : dict
    """

    curve: np.ndarray
    moved: np.ndarray
    shift: np.ndarray
    info: dict = field(default_factory=dict)


def _tangents(c: np.ndarray) -> np.ndarray:
    t = np.gradient(c, axis=0)
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def _running_median(x: np.ndarray, k: int) -> np.ndarray:
    h = k // 2
    pad = np.concatenate([np.repeat(x[:1], h, 0), x, np.repeat(x[-1:], h, 0)])
    return np.median(np.stack([pad[i : i + len(x)] for i in range(2 * h + 1)]), axis=0)


def snap_to_boundary(
    curve, points, normals=None, *, radius: float, half_width: float | None = None, noise: float | None = None
) -> EdgeSnap:
    """Move each sample of an edge curve onto the boundary of the surface beside it (module notes).

    Parameters
    ----------
    curve : (m, 3) float
        The fitted edge, ordered, world frame.
    points : (n, 3) float
        The cloud (only the points within ``radius`` of the curve's bounding box are used).
    normals : (n, 3) float, optional
        The cloud's normals; without them every window point counts as the surface's.
    radius : float
        ``R``: the window's reach across the curve (scene units): several times the tube's
        radius and the noise, so that a surface running on reaches the window's edge.
    half_width : float, optional
        The slab's half width along the curve; default half the samples' mean spacing, at
        least ``radius / 4``.
    noise : float, optional
        The surface's noise across itself (:func:`edge_window`'s): a window whose points lie
        farther than :data:`LINE_NOISE` times it off their line (robust deviation) holds more than
        one surface (an awning's lip and the wall behind it, random scene 16) and is skipped.

    Returns
    -------
    EdgeSnap
    """
    from scipy.spatial import cKDTree

    c = np.asarray(curve, np.float64)
    m = len(c)
    R = float(radius)
    same = EdgeSnap(c.copy(), np.zeros(m, bool), np.zeros(m), {"radius": R})
    if m < 3 or not np.isfinite(R) or R <= 0:
        return same
    P = np.asarray(points)
    lo, hi = c.min(axis=0) - R, c.max(axis=0) + R
    crop = np.flatnonzero(np.all((P >= lo) & (P <= hi), axis=1))
    if len(crop) < MIN_WINDOW_POINTS:
        return same
    Q = np.asarray(P[crop], np.float64)
    Nq = None if normals is None else np.asarray(np.asarray(normals)[crop], np.float64)
    tree = cKDTree(Q)
    t = _tangents(c)
    step = float(np.mean(np.linalg.norm(np.diff(c, axis=0), axis=1)))
    h = float(half_width) if half_width else max(0.5 * step, 0.25 * R)
    offsets = np.zeros((m, 3))
    moved = np.zeros(m, bool)
    reach = np.hypot(R, h)
    for i in range(m):
        near = tree.query_ball_point(c[i], reach)
        if len(near) < MIN_WINDOW_POINTS:
            continue
        X = Q[near] - c[i]
        along = X @ t[i]
        across = X - along[:, None] * t[i]
        keep = (np.abs(along) <= h) & (np.linalg.norm(across, axis=1) <= R)
        if keep.sum() < MIN_WINDOW_POINTS:
            continue
        X, across = X[keep], across[keep]
        if Nq is not None:
            Nw = Nq[np.asarray(near)[keep]]
            core = np.linalg.norm(across, axis=1) <= 0.25 * R
            if core.sum() < 5:
                continue
            ref = np.median(Nw[core] * np.sign(Nw[core] @ Nw[core][0])[:, None], axis=0)
            nr = np.linalg.norm(ref)
            if nr == 0:
                continue
            on = np.abs(Nw @ (ref / nr)) >= NORMAL_COS
            if on.sum() < MIN_WINDOW_POINTS:
                continue
            X, across = X[on], across[on]
            ref_n = ref / nr
        else:
            ref_n = None
        # The surface's trace in the cross-section (the plane across the curve): a line, whose
        # direction is b (PCA of the across-curve offsets: the slab is thin along t, so a plane
        # fitted to the window itself would take t for its normal); its normal there n = t x b.
        mu = across.mean(axis=0)
        _, _, vt = np.linalg.svd(across - mu, full_matrices=False)
        b = vt[0] - (vt[0] @ t[i]) * t[i]
        b /= max(float(np.linalg.norm(b)), 1e-12)
        n = np.cross(t[i], b)
        if ref_n is not None and abs(float(b @ ref_n)) > MAX_B_NORMAL:
            # The cross-section's long direction is the points' normal: the noise's spread, not the
            # surface's (a narrow lip seen face on, random scene 16); no boundary to find here.
            continue
        X = across
        beta = X @ b
        if noise:
            # One flat surface across the curve, or skip: a window off its line by more than
            # LINE_NOISE noise levels holds two surfaces, and a cross-section that bends by more
            # than BEND_NOISE noise levels within the window (an awning's lip curling down, random
            # scene 16) blurs its end along b by the noise across the bent part.
            off = (X - mu) @ n
            if 1.4826 * float(np.median(np.abs(off - np.median(off)))) > LINE_NOISE * noise:
                continue
            quad = np.polyfit(beta, off, 2)[0]
            half = 0.5 * float(np.ptp(beta))
            if abs(quad) * half * half > BEND_NOISE * noise:
                continue
        lim = R * (1.0 - END_MARGIN)
        # Robust ends (stray points and outliers in the window): the OUTER_QUANTILE quantiles.
        b_lo, b_hi = np.quantile(beta, [OUTER_QUANTILE, 1.0 - OUTER_QUANTILE])
        stops_pos = b_hi < lim
        stops_neg = b_lo > -lim
        if stops_pos == stops_neg:
            continue
        edge = np.quantile(beta, 1.0 - EDGE_QUANTILE) if stops_pos else np.quantile(beta, EDGE_QUANTILE)
        height = float(np.median(X @ n))  # the surface's offset from c along n
        offsets[i] = edge * b + height * n
        moved[i] = True
    if not moved.any():
        return same
    # Smooth the moves along the curve (a running median over the moved samples' offsets), then
    # apply them where a boundary was found.
    sm = offsets.copy()
    idx = np.flatnonzero(moved)
    sm[idx] = _running_median(offsets[idx], min(SMOOTH, len(idx) | 1))
    out = c.copy()
    out[moved] = c[moved] + sm[moved]
    shift = np.linalg.norm(out - c, axis=1)
    return EdgeSnap(out, moved, shift, {"radius": R, "half_width": h, "n_moved": int(moved.sum())})


def edge_window(
    curve, points, tube_radius: float, *, k_tube: float = WINDOW_TUBES, k_noise: float = WINDOW_NOISE
) -> tuple[float, float | None]:
    """``(R, noise)`` for :func:`snap_to_boundary`: the window's reach ``R``, ``k_tube`` tube radii
    and at least ``k_noise`` times the surface's ``noise`` across itself near the curve (None when
    it could not be measured).

    The noise: at a few samples, the robust deviation (1.4826 MAD) of the cross-section's points
    about their principal line, in a window of ``k_tube`` tube radii; the median over the samples.
    Below ``k_noise`` noise levels the principal line of a window is the noise's, not the surface's
    (random scene 14: 0.14 m of noise, a window of 0.24 m moved the edge the wrong way).
    """
    from scipy.spatial import cKDTree

    c = np.asarray(curve, np.float64)
    R0 = float(k_tube) * float(tube_radius)
    if len(c) < 3 or not np.isfinite(R0) or R0 <= 0:
        return R0, None
    P = np.asarray(points)
    lo, hi = c.min(axis=0) - 4 * R0, c.max(axis=0) + 4 * R0
    Q = np.asarray(P[np.all((P >= lo) & (P <= hi), axis=1)], np.float64)
    if len(Q) < MIN_WINDOW_POINTS:
        return R0, None
    tree = cKDTree(Q)
    t = _tangents(c)
    devs = []
    for i in np.linspace(0, len(c) - 1, 9).astype(int):
        near = tree.query_ball_point(c[i], R0)
        if len(near) < MIN_WINDOW_POINTS:
            continue
        X = Q[near] - c[i]
        across = X - (X @ t[i])[:, None] * t[i]
        across = across[np.abs(X @ t[i]) <= 0.25 * R0]
        if len(across) < MIN_WINDOW_POINTS:
            continue
        mu = across.mean(axis=0)
        _, _, vt = np.linalg.svd(across - mu, full_matrices=False)
        nrm = np.cross(t[i], vt[0])
        off = (across - mu) @ nrm
        devs.append(1.4826 * float(np.median(np.abs(off - np.median(off)))))
    if not devs:
        return R0, None
    noise = float(np.median(devs))
    return max(R0, float(k_noise) * noise), noise
