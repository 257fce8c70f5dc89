"""Robust plane bounded by the points' outline.

1. Centre the points and divide by their RMS radius.
2. Initial normal: the best (lowest median absolute residual) of the PCA
   normal, the mean of the given normals and a few seeded 3-point samples
   (least median of squares), so that 10-30 % outliers cannot tilt the start.
3. IRLS: weighted PCA with Tukey biweights on the residuals, scale from the
   MAD, until the normal stops moving.  Inliers are within
   ``inlier_threshold`` noise levels.
4. Outline in the plane (convex hull, or a concave outline: the union of the
   Delaunay triangles of the inliers whose longest edge is at most
   ``alpha``, holes filled), triangulated at the chosen resolution.
"""

from __future__ import annotations

import numpy as np

from sketchfit.fitting.guards import ADVICE_FEW, ADVICE_LINE, refuse
from sketchfit.fitting.meshing import check_points, clean_mesh, outline_polygon, reject_unknown, triangulate_polygon
from sketchfit.fitting.result import FitResult
from sketchfit.kinds import KINDS

_KNOWN = KINDS["plane"].param_names("fit")
_MAD = 1.4826


def _weighted_plane(Q, w):
    c = (w[:, None] * Q).sum(axis=0) / w.sum()
    C = (Q - c) * np.sqrt(w)[:, None]
    _, v = np.linalg.eigh(C.T @ C)
    return c, v[:, 0]


def fit_plane(
    points,
    normals=None,
    *,
    outline: str = "concave",
    alpha: float | None = None,
    alpha_factor: float = 6.0,
    resolution: int = 32,
    inlier_threshold: float = 3.0,
    max_outline_points: int = 20000,
    seed: int = 0,
    **unknown,
) -> FitResult:
    """Fit a plane robustly and mesh the region its inliers cover.

    Parameters
    ----------
    points : (n, 3) float
        World coordinates (scene units), n >= 3, not collinear.
    normals : (n, 3) float, optional
        Unit normals oriented towards the cameras: the plane's normal is
        oriented to agree with most of them, and their mean is one more
        initial guess.  Without normals the normal's largest component is
        made positive.
    outline : {"concave", "convex"}
        Session key ``outline``: the boundary of the mesh (default concave).
    alpha : float, optional
        Session key ``alpha``: longest Delaunay edge (scene units) kept in
        the concave outline; default ``alpha_factor`` times the median
        nearest-neighbour spacing of the inliers.
    alpha_factor : float
        Session key ``alpha_factor`` (default 6).
    resolution : int
        Session key ``resolution``: triangles along the outline's longer
        side (default 32).
    inlier_threshold : float
        Session key ``inlier_threshold``: inliers are within this many noise
        levels (1.4826 MAD) of the plane (default 3).
    max_outline_points : int
        Session key ``max_outline_points``: inliers used for the outline
        (seeded subsample beyond it; default 20000).
    seed : int
        Session key ``seed``: seed of the sampling.

    Returns
    -------
    FitResult
        ``kind="plane"``; ``params``: ``point`` (3,) the inliers' centroid
        projected on the plane, ``normal`` (3,) unit, ``axes`` (2, 3) in-plane
        unit vectors u, v (u along the inliers' largest spread, ``u x v =
        normal``), ``extent`` [[u0, u1], [v0, v1]] relative to ``point``: the
        bounds of the meshed outline, which hold every inlier for the convex
        outline and every inlier but isolated stragglers for the concave one.  ``rms``: RMS orthogonal distance of the inliers.
        ``extra``: ``inliers`` (n,) bool, ``distances`` (n,) signed,
        ``noise``, ``n_inliers``, ``outline`` (the shapely polygon in (u, v)),
        ``outline_area``, ``iterations``.  A falsy result with ``reason`` for
        fewer than 3 points, identical or collinear points.

    Raises
    ------
    sketchfit.errors.InputError
        For an unknown or invalid session parameter.
    """
    from sketchfit.errors import InputError

    reject_unknown("plane", unknown, _KNOWN)
    if outline not in ("concave", "convex"):
        raise InputError(
            None, f"outline must be 'concave' or 'convex', not {outline!r}", field="primitives[].params.outline"
        )
    for key, value in (
        ("alpha_factor", alpha_factor),
        ("resolution", resolution),
        ("inlier_threshold", inlier_threshold),
        ("max_outline_points", max_outline_points),
    ) + ((("alpha", alpha),) if alpha is not None else ()):
        if not (
            isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, bool)
            and np.isfinite(value)
            and value > 0
        ):
            raise InputError(
                None, f"{key} must be a positive number, not {value!r}", field=f"primitives[].params.{key}"
            )
    P, N, reason = check_points("plane", points, normals, min_points=3)
    if reason:
        return refuse("plane", reason, ADVICE_FEW, 0 if P is None else len(P))
    n = len(P)
    m = P.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((P - m) ** 2, axis=1))))
    Q = (P - m) / s
    w_all, v_all = np.linalg.eigh(Q.T @ Q)
    if w_all[1] <= 1e-12 * w_all[2]:
        return refuse("plane", "plane: the points are collinear: they do not define a plane", ADVICE_LINE, n)

    rng = np.random.default_rng(seed)
    cands = [v_all[:, 0]]
    if N is not None and np.linalg.norm(N.sum(axis=0)) > 0:
        cands.append(N.sum(axis=0) / np.linalg.norm(N.sum(axis=0)))
    for _ in range(30 if n >= 10 else 0):
        a, b, c = Q[rng.choice(n, 3, replace=False)]
        nrm = np.cross(b - a, c - a)
        if np.linalg.norm(nrm) > 1e-9:
            cands.append(nrm / np.linalg.norm(nrm))
    sub = Q[rng.choice(n, 5000, replace=False)] if n > 5000 else Q
    # LMedS: score each normal through its best offset (the median projection).
    scores = []
    for c in cands:
        proj = sub @ c
        scores.append(np.median(np.abs(proj - np.median(proj))))
    nrm = cands[int(np.argmin(scores))]
    centre = np.median(Q @ nrm) * nrm

    iterations = 0
    for iterations in range(1, 51):  # noqa: B007 - reported after the loop
        r = (Q - centre) @ nrm
        scale = max(_MAD * np.median(np.abs(r)), 1e-12)
        z = r / (4.685 * scale)
        w = np.where(np.abs(z) < 1, (1 - z * z) ** 2, 0.0)
        if np.count_nonzero(w) < 3:
            break
        centre, new = _weighted_plane(Q, w)
        if new @ nrm < 0:
            new = -new
        moved = np.linalg.norm(new - nrm)
        nrm = new
        if moved < 1e-10:
            break
    r = (Q - centre) @ nrm
    noise = max(_MAD * np.median(np.abs(r - np.median(r))), 1e-12)
    inliers = np.abs(r) <= inlier_threshold * noise
    if np.count_nonzero(inliers) < 3:
        inliers = np.ones(n, dtype=bool)

    # Orientation: agree with most given normals; otherwise largest component positive.
    if N is not None:
        dots = N[inliers] @ nrm
        dots = dots[dots != 0]
        if len(dots) and np.count_nonzero(dots < 0) > 0.5 * len(dots):
            nrm = -nrm
            r = -r
    elif nrm[int(np.argmax(np.abs(nrm)))] < 0:
        nrm = -nrm
        r = -r

    Qi = Q[inliers]
    on_plane = centre
    centre = Qi.mean(axis=0)
    centre = centre - ((centre - on_plane) @ nrm) * nrm  # the inliers' centroid, on the plane
    D = Qi - centre
    D = D - np.outer(D @ nrm, nrm)
    _, v2 = np.linalg.eigh(D.T @ D)
    u = v2[:, 2]
    v = np.cross(nrm, u)
    uv = np.column_stack([D @ u, D @ v])
    extent = np.array([[uv[:, 0].min(), uv[:, 0].max()], [uv[:, 1].min(), uv[:, 1].max()]])
    if min(extent[0, 1] - extent[0, 0], extent[1, 1] - extent[1, 0]) <= 1e-9:
        return refuse("plane", "plane: the inliers are collinear: they do not span an area", ADVICE_LINE, n)

    uvo = uv[rng.choice(len(uv), max_outline_points, replace=False)] if len(uv) > max_outline_points else uv
    max_edge = None
    if outline == "concave":
        if alpha is not None:
            max_edge = float(alpha) / s
        else:
            from scipy.spatial import cKDTree

            dist, _ = cKDTree(uvo).query(uvo, k=2)
            spacing = float(np.median(dist[:, 1]))
            max_edge = alpha_factor * spacing if spacing > 0 else np.inf
    poly = outline_polygon(uvo, outline, max_edge=max_edge)
    if poly is None:
        return refuse(
            "plane",
            "plane: the outline of the inliers is empty (alpha too small?)",
            ADVICE_FEW,
            n,
            "a larger params.alpha or params.alpha_factor",
        )
    # The extent is the meshed outline's: a concave outline leaves out stray
    # in-plane outliers that the distance test alone cannot reject.
    x0, y0, x1, y1 = poly.bounds
    extent = np.array([[x0, x1], [y0, y1]])
    size = float(max(extent[0, 1] - extent[0, 0], extent[1, 1] - extent[1, 0]))
    uvm, faces = triangulate_polygon(poly, size / max(int(resolution), 1))
    if len(faces) == 0:
        return refuse("plane", "plane: the outline could not be triangulated", ADVICE_FEW, n)
    point = m + s * centre
    vertices = point + s * (np.outer(uvm[:, 0], u) + np.outer(uvm[:, 1], v))
    mesh = clean_mesh(vertices, faces, np.broadcast_to(nrm, vertices.shape))
    if mesh is None:
        return refuse("plane", "plane: the mesh is empty", ADVICE_FEW, n)
    dist_w = s * ((Q - centre) @ nrm)
    import shapely.affinity

    return FitResult(
        kind="plane",
        ok=True,
        params={"point": point, "normal": nrm, "axes": np.vstack([u, v]), "extent": s * extent},
        n_points=n,
        rms=float(np.sqrt(np.mean(dist_w[inliers] ** 2))),
        mesh=mesh,
        extra={
            "inliers": inliers,
            "distances": dist_w,
            "noise": s * noise,
            "n_inliers": int(np.count_nonzero(inliers)),
            "outline": shapely.affinity.scale(poly, s, s, origin=(0, 0)),
            "outline_area": float(poly.area) * s * s,
            "iterations": iterations,
        },
    )


def distance(params: dict, points: np.ndarray):
    """Signed distance of points to a fitted plane, its normal and the points' plane coordinates.

    Parameters
    ----------
    params : dict
        :func:`fit_plane`'s ``params``: ``point`` (3,), ``normal`` (3,), ``axes`` (2, 3), world frame.
    points : (m, 3) float
        World frame.

    Returns
    -------
    d : (m,) float64
        Signed distance along ``normal``, scene units.
    normal : (3,) float64
        The plane's unit normal (the same at every point).
    coord : (m, 3) float64
        ``(u, v, 0)``: coordinates along ``axes`` from ``point``.
    """
    P = np.asarray(points, dtype=np.float64)
    p0, nrm = np.asarray(params["point"], float), np.asarray(params["normal"], float)
    D = P - p0
    ax = np.asarray(params["axes"], float)
    return D @ nrm, nrm, np.column_stack([D @ ax[0], D @ ax[1], np.zeros(len(P))])
