"""Points under an edge's strokes that lie off the edge's depth: an occluder in front, the background behind.

A user traces an edge across whatever stands in front of it (the paper's premise: sketch
over occlusions).  Where a pillar crosses the strokes in every marked view, its points
there lie under every view's tube and are seen by every view: the tube selection keeps
them, and a curve fitted through them bends towards the pillar (random scene 14: 137 of the
654 points of a raised panel's top edge on the pillar in front of it).  Past an edge the
tube also holds what the views see beyond it (random scene 13: 119 points of a pillar
behind a ramp's edge).  What tells them apart is depth: along a stroke the traced edge's
depth varies smoothly, and those points are a stretch nearer the camera or farther.

:func:`off_edge_depth`, per marked view and stroke: the selected points whose nearest
stroke sample is on that stroke (within 3 sigma of it), their arc length ``s`` along it
(pixels) and inverse depth ``w = 1 / z``.  Along the image of a straight 3D line ``w`` is
affine in ``s`` (a projective map), and along a curved edge it is smooth: a polynomial of
degree :data:`DEPTH_DEGREE` in the centred, scaled arc length, fitted by trimmed least
squares (the :data:`TRIM_KEEP` share of the points nearest the fit, three times), is the
edge's inverse depth.  A point is off it when ``|w - w_edge|`` exceeds :data:`OFF_SIGMAS`
robust deviations (1.4826 x the median absolute residual of all the stroke's points: the
kept ones alone are truncated and would give a fraction of the noise) and
:data:`OFF_MIN_GAP` of ``w_edge``.  A point is dropped when :data:`OFF_VIEWS` views say so
(one view cannot tell an occluder from noise along its rays).  Measured in
``docs/design/selection.md``, "Points off the edge's depth".
"""

from __future__ import annotations

import numpy as np

from sketchfit.geometry.polyline import arc_lengths

DEPTH_DEGREE = 3  # the inverse depth along a stroke: a cubic in its arc length
TRIM_KEEP = 0.6  # the trimmed fit keeps this share of the points nearest it
OFF_SIGMAS = 3.0  # off the edge: by this many robust deviations of the inverse depths about the fit
OFF_MIN_GAP = 0.03  # ... and by at least this share of the edge's inverse depth
OFF_VIEWS = 2  # views that must see a point off the edge
MIN_STROKE_POINTS = 12
_MAD = 1.4826


def _trimmed_poly(s: np.ndarray, w: np.ndarray, degree: int) -> tuple[np.ndarray, float] | None:
    """A polynomial fit of ``w(s)`` by trimmed least squares; (coefficients, robust deviation)."""
    deg = int(min(degree, max(1, len(s) // 6)))
    # Centred and scaled arc length: a well-conditioned Vandermonde matrix.
    s0, s1 = float(s.min()), float(s.max())
    if s1 - s0 <= 0:
        return None
    t = (s - 0.5 * (s0 + s1)) / (0.5 * (s1 - s0))
    V = np.vander(t, deg + 1)
    keep = np.ones(len(s), bool)
    coef = None
    for _ in range(3):
        coef, *_ = np.linalg.lstsq(V[keep], w[keep], rcond=None)
        r = np.abs(w - V @ coef)
        keep = r <= np.quantile(r, TRIM_KEEP)
    assert coef is not None
    # The deviation of all the points about the fit (the kept ones alone are truncated at the
    # TRIM_KEEP quantile, and their MAD would be a fraction of the noise's): robust while the
    # occluder holds fewer than half of the stroke's points.
    dev = float(_MAD * np.median(np.abs(w - V @ coef)))
    return np.concatenate([[s0, s1], coef]), dev


def _eval(model: np.ndarray, s: np.ndarray) -> np.ndarray:
    s0, s1, coef = model[0], model[1], model[2:]
    return np.polyval(coef, (s - 0.5 * (s0 + s1)) / (0.5 * (s1 - s0)))


def off_edge_depth(points, strokes_by_img: dict, view_of, *, min_views: int = OFF_VIEWS) -> tuple[np.ndarray, dict]:
    """Which of an edge group's selected points lie off the traced edge's depth (module notes).

    Parameters
    ----------
    points : (m, 3) float
        The group's selected points, world frame.
    strokes_by_img : dict image name -> list of strokes
        The group's strokes (:func:`sketchfit.selection.strokes.strokes_by_image`).
    view_of : callable image name -> View
        E.g. ``scene.view``.
    min_views : int
        Views that must see a point off their stroke's edge.

    Returns
    -------
    off : (m,) bool
    info : dict
        ``views`` (the views that judged), ``votes`` ((m,) int, the views that saw each point off
        the edge), ``judged`` ((m,) int, the views that judged each point).
    """
    from scipy.spatial import cKDTree

    from sketchfit.selection.strokes import stroke_gaussians

    P = np.asarray(points, np.float64)
    m = len(P)
    votes = np.zeros(m, np.int32)
    judged = np.zeros(m, np.int32)
    used = []
    for name, strokes in strokes_by_img.items():
        view = view_of(name)
        z = view.cam_from_world(P)[:, 2]
        pr = view.project(P)
        ok = pr.in_image & (z > 0)
        if ok.sum() < MIN_STROKE_POINTS:
            continue
        mus, sids, arcs, sigs = [], [], [], []
        for i, st in enumerate(strokes):
            mu, sg = stroke_gaussians([st])
            if len(mu) == 0:
                continue
            a = arc_lengths(mu)
            mus.append(mu)
            sigs.append(sg)
            sids.append(np.full(len(mu), i))
            arcs.append(a)
        if not mus:
            continue
        mu, sid, arc, sig = (np.concatenate(x) for x in (mus, sids, arcs, sigs))
        dist, j = cKDTree(mu).query(pr.pixels[ok])
        near = dist <= 3.0 * sig[j]
        idx = np.flatnonzero(ok)[near]
        j = j[near]
        any_judged = False
        for k in np.unique(sid[j]):
            on = sid[j] == k
            if on.sum() < MIN_STROKE_POINTS:
                continue
            ii = idx[on]
            s = arc[j[on]]
            w = 1.0 / z[ii]
            fit = _trimmed_poly(s, w, DEPTH_DEGREE)
            if fit is None:
                continue
            model, dev = fit
            w_edge = _eval(model, s)
            off = np.abs(w - w_edge) > OFF_SIGMAS * max(dev, 1e-12)
            gap = np.abs(w - w_edge) > OFF_MIN_GAP * np.abs(w_edge)
            front = off & gap
            votes[ii[front]] += 1
            judged[ii] += 1
            any_judged = True
        if any_judged:
            used.append(name)
    front = votes >= int(min_views)
    return front, {"views": used, "votes": votes, "judged": judged}
