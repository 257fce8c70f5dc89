"""Torus fitting that holds up on a partial ring and a partial tube: two closed-form starts, robust distances.

1. Centre the points and divide by their RMS radius (all solves in those units).
2. Starts:
   - **normal lines**: every normal line of a surface of revolution meets its axis.  With the
     normals' lines in Plücker coordinates ``(n, p x n)``, the axis ``(d, m)`` minimises
     ``sum (d . (p x n) + m . n)^2`` with ``|d| = 1``, one 3 x 3 eigenproblem after eliminating
     ``m`` (the given normals, and local PCA normals: a line needs no orientation).  In the
     half-plane of the axis, ``(rho, h)``, the points then lie on the tube's circle: a robust
     Taubin circle (:func:`sketchfit.fitting.cylinder.robust_taubin_circle`) gives the major
     radius, the centre's height and the minor radius.  Works on a partial ring and on the outer
     half of a tube alike, as long as the normals turn.
   - **plane + circle**: the axis along the points' smallest principal direction (a ring seen
     whole), the circle of their projection on that plane (centre, major radius), the minor
     radius the median distance to that circle.
3. Each start gets a short robust refinement; the best (robust cost at a common scale) is
   refined by :func:`sketchfit.fitting.sphere.refine_robust` on the orthogonal distances
   ``sqrt((rho - R)^2 + h^2) - r``.

Refused, with what to do: fewer than 10 points, collinear or coplanar points, a major radius at or
under the minor one (the hole closed: a sphere or a spindle), a major radius over
``max_radius_ratio`` times the points' extent (a straight tube: a cylinder), a minor radius as
large (nearly flat points).  The fit's mesh is the whole tube over the angles the inliers cover
about the axis; the pipeline trims the closed torus by what the cameras saw
(:func:`evidence_mesh`).
"""

from __future__ import annotations

import numpy as np

from sketchfit.fitting.guards import ADVICE_FEW, refuse
from sketchfit.fitting.meshing import angular_range, clean_mesh, reject_unknown
from sketchfit.fitting.result import FitResult
from sketchfit.fitting.sphere import best_start, centred_points, inliers_seen_from_inside, refine_robust
from sketchfit.geometry.frames import perpendicular_frame
from sketchfit.geometry.grid import grid_faces
from sketchfit.geometry.normals import local_normals
from sketchfit.kinds import KINDS, validate_params

_KNOWN = KINDS["torus"].param_names("fit")
ADVICE_TORUS_MORE = "Draw strokes around more of the ring and across its tube, and mark it on another photo."
ADVICE_TORUS_SPHERE = "Try the sphere or ellipsoid kind: the ring has no hole."
ADVICE_TORUS_CYLINDER = "Try the cylinder kind: the tube does not bend."
ADVICE_TORUS_FLAT = "Try the plane kind, or draw strokes across the ring's tube and mark it on another photo."


def axis_from_normal_lines(Q: np.ndarray, N: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The line ``(point, unit direction)`` that the normal lines ``q + s n`` meet best (least squares).

    Parameters
    ----------
    Q : (n, 3) float
    N : (n, 3) float
        Unit normals (their sign does not matter); zero rows are ignored.

    Returns
    -------
    (point, direction) or None
        ``point`` the line's point nearest the origin; None for fewer than 6 normals or a
        singular system (all normals parallel).
    """
    ok = np.linalg.norm(N, axis=1) > 0.5
    Q, N = Q[ok], N[ok]
    if len(Q) < 6:
        return None
    M = np.cross(Q, N)
    A, B, C = M.T @ M, M.T @ N, N.T @ N
    try:
        Ci = np.linalg.inv(C)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(Ci)) or np.linalg.cond(C) > 1e10:
        return None
    d = np.linalg.eigh(A - B @ Ci @ B.T)[1][:, 0]
    m = -Ci @ B.T @ d
    m = m - (m @ d) * d
    return np.cross(d, m), d


def _torus_coords(c, d, Q):
    D = Q - c
    h = D @ d
    rho = np.sqrt(np.maximum(np.einsum("ij,ij->i", D, D) - h * h, 0.0))
    return rho, h


def _start_from_axis(Q, p0, d) -> np.ndarray | None:
    """(center (3,), axis (3,), R, r) from an axis line: the tube's circle in the (rho, h) half-plane."""
    from sketchfit.fitting.cylinder import robust_taubin_circle

    rho, h = _torus_coords(p0, d, Q)
    circ = robust_taubin_circle(np.column_stack([rho, h]))
    if circ is None:
        return None
    R, h0, r = circ
    return np.concatenate([p0 + h0 * d, d, [R, r]])


def _start_from_plane(Q) -> np.ndarray | None:
    from sketchfit.fitting.cylinder import robust_taubin_circle

    C = Q - Q.mean(axis=0)
    d = np.linalg.eigh(C.T @ C)[1][:, 0]
    u, v = perpendicular_frame(d)
    circ = robust_taubin_circle(np.column_stack([C @ u, C @ v]))
    if circ is None:
        return None
    c = Q.mean(axis=0) + circ[0] * u + circ[1] * v
    rho, h = _torus_coords(c, d, Q)
    r = float(np.median(np.hypot(rho - circ[2], h)))
    return np.concatenate([c, d, [circ[2], r]])


def _theta_residuals(theta, Q, c0, d0, u0, v0):
    """Orthogonal distances (n,) to the torus ``theta`` = (axis tilt 2, centre offset 3, R, r)."""
    d = d0 + theta[0] * u0 + theta[1] * v0
    d = d / np.linalg.norm(d)
    rho, h = _torus_coords(c0 + theta[2] * u0 + theta[3] * v0 + theta[4] * d0, d, Q)
    return np.hypot(rho - theta[5], h) - theta[6]


def _theta_jac(theta, Q, c0, d0, u0, v0):
    """The Jacobian (n, 7) of :func:`_theta_residuals` (analytic: 8 residual evaluations less per step)."""
    g = d0 + theta[0] * u0 + theta[1] * v0
    gn = float(np.linalg.norm(g))
    d = g / gn
    D = Q - (c0 + theta[2] * u0 + theta[3] * v0 + theta[4] * d0)
    h = D @ d
    radial = D - np.outer(h, d)
    rho = np.maximum(np.linalg.norm(radial, axis=1), 1e-300)
    e = radial / rho[:, None]
    dr = rho - theta[5]
    w = np.maximum(np.hypot(dr, h), 1e-300)
    n = (dr / w)[:, None] * e + (h / w)[:, None] * d  # the outward normal; the residual's -gradient in c
    J = np.empty((len(Q), 7))
    tilt = h * theta[5] / (rho * w)  # d residual / d h along a change of the axis
    for j, b in enumerate((u0, v0)):
        J[:, j] = tilt * (D @ ((b - (b @ d) * d) / gn))
    J[:, 2], J[:, 3], J[:, 4] = -(n @ u0), -(n @ v0), -(n @ d0)
    J[:, 5] = -dr / w
    J[:, 6] = -1.0
    return J


def _from_theta(theta, c0, d0, u0, v0):
    d = d0 + theta[0] * u0 + theta[1] * v0
    return c0 + theta[2] * u0 + theta[3] * v0 + theta[4] * d0, d / np.linalg.norm(d), float(theta[5]), float(theta[6])


def _is_cylinder(P, noise: float) -> bool:
    """Whether a cylinder fits the points about as well as the (runaway) torus did."""
    from sketchfit.fitting.cylinder import fit_cylinder

    cyl = fit_cylinder(P, max_points=500, refine_points=5000)
    return bool(cyl) and float(cyl.extra["noise"]) <= 1.5 * noise


def fit_torus(
    points,
    normals=None,
    *,
    loss: str = "soft_l1",
    resolution: int = 64,
    trim: bool = True,
    f_scale: float | None = None,
    inlier_threshold: float = 3.0,
    max_points: int = 1000,
    refine_points: int = 30000,
    max_radius_ratio: float = 20.0,
    seed: int = 0,
    **unknown,
) -> FitResult:
    """Fit a torus robustly (module docstring) and return its mesh.

    Parameters
    ----------
    points : (n, 3) float
        World coordinates (scene units), n >= 10; may be part of the ring, the seen side of the
        tube only, and hold outliers.
    normals : (n, 3) float, optional
        Unit normals towards the cameras: one more axis start, and the side the mesh faces.
    loss : str
        Session key ``loss``: the robust loss (``scipy.optimize.least_squares``' names).
    resolution : int
        Session key ``resolution``: mesh segments per full turn about the axis (default 64; about
        the tube, in proportion, at least 12).
    trim : bool
        Session key ``trim``: the mesh covers the angles about the axis the inliers cover
        (default True); False gives the closed torus.  ``sketchfit fit`` trims by what the
        cameras saw when True.
    f_scale : float, optional
        Session key ``f_scale``: the loss's soft threshold in scene units (default 1.4826 MAD).
    inlier_threshold : float
        Session key ``inlier_threshold``: inliers within this many noise levels (default 3).
    max_points, refine_points : int
        Session keys: subsamples of the start search (1000) and of the refinement (30,000).
    max_radius_ratio : float
        Session key ``max_radius_ratio``: refuse a radius over this many times the points'
        extent (default 20).
    seed : int
        Session key ``seed``: seed of the subsampling.

    Returns
    -------
    FitResult
        ``kind="torus"``; ``params``: ``center`` (3,), ``axis`` (3,) unit normal of its plane
        (largest component positive), ``major_radius``, ``minor_radius``.  ``rms``: RMS
        orthogonal distance of the inliers.  ``extra``: ``inliers``, ``distances`` (n,) signed,
        ``noise``, ``n_inliers``, ``iterations``, ``candidates``, ``angular_range`` (about the
        axis from ``frame[0]`` towards ``frame[1]``, or None: all round), ``tube_range`` (the
        inliers' angles about the tube, from outward towards ``axis``, or None), ``frame``
        (2, 3), ``seen_from_inside``, ``resolution``.  A falsy result with a reason for fewer
        than 10 points, identical, collinear or coplanar points, or radii that are not a ring's.

    Raises
    ------
    sketchfit.errors.InputError
        For an unknown or invalid session parameter.
    """
    reject_unknown("torus", unknown, _KNOWN)
    given = locals()  # the keyword arguments: validated against the registry's schema
    validate_params("torus", {k: given[k] for k in _KNOWN}, "primitives[].params")
    prep = centred_points("torus", points, normals, ADVICE_TORUS_FLAT)
    if isinstance(prep, FitResult):
        return prep
    P, N, m, s, Q = prep
    n = len(P)
    rng = np.random.default_rng(seed)
    sub = rng.choice(n, size=max_points, replace=False) if n > max_points else np.arange(n)
    Qs = Q[sub]
    cands = [_start_from_plane(Qs)]
    for normals_s in ([] if N is None else [N[sub]]) + [local_normals(Qs)]:
        line = axis_from_normal_lines(Qs, normals_s)
        if line is not None:
            cands.append(_start_from_axis(Qs, *line))
    fs = None if f_scale is None else float(f_scale) / s
    starts = (
        (np.array([0.0, 0.0, 0.0, 0.0, 0.0, c[6], c[7]]), (c[:3], c[3:6], *perpendicular_frame(c[3:6])))
        for c in cands
        if c is not None and np.all(np.isfinite(c))
    )
    best = best_start(_theta_residuals, starts, Qs, jac=_theta_jac, loss=loss, f_scale=fs, max_nfev=40)
    if best is None:
        return refuse("torus", "torus: no start determines a ring through the points", ADVICE_TORUS_MORE, n)
    x, frame, nfev, n_starts = best
    x, r_all, noise, inliers, k = refine_robust(
        lambda th, q: _theta_residuals(th, q, *frame),
        x,
        Q,
        jac=lambda th, q: _theta_jac(th, q, *frame),
        loss=loss,
        f_scale=fs,
        inlier_threshold=inlier_threshold,
        refine_points=refine_points,
        seed=seed,
    )
    nfev += k
    c, d, R, r = _from_theta(x, *frame)
    r = abs(r)
    span = float(np.linalg.norm(np.ptp(Q[inliers], axis=0)))
    if not (np.isfinite(R) and np.isfinite(r)) or max(R, r) > max_radius_ratio * max(span, 1e-12):
        # Past the ring's scale the fit runs off along a degenerate valley; say which limit it is.
        flat = not _is_cylinder(P, s * noise) if r >= R else False
        return refuse(
            "torus",
            f"torus: the best torus' radii ({abs(R) * s:.3g}, {r * s:.3g}) run over {max_radius_ratio:g} times "
            f"its points' extent ({span * s:.3g}): "
            + ("the points are (nearly) flat" if flat else "the tube does not bend, a cylinder is not a torus"),
            ADVICE_TORUS_FLAT if flat else ADVICE_TORUS_CYLINDER,
            n,
            "params.max_radius_ratio",
        )
    if R <= r:
        return refuse(
            "torus",
            f"torus: its major radius ({R * s:.3g}) is not over its minor radius ({r * s:.3g}): the ring has "
            "no hole (a sphere, or a spindle)",
            ADVICE_TORUS_SPHERE,
            n,
        )
    if d[int(np.argmax(np.abs(d)))] < 0:
        d = -d
    fu, fv = perpendicular_frame(d)
    Wi = Q[inliers] - c
    phi = np.arctan2(Wi @ fv, Wi @ fu)
    rho, h = _torus_coords(c, d, Q[inliers])
    psi = np.arctan2(h, rho - R)
    gap = max(4 * np.pi / resolution, np.radians(10.0))
    ang_range, tube_range = angular_range(phi, gap), angular_range(psi, gap)
    ring = {"center": c, "axis": d, "major_radius": R, "minor_radius": r}
    inward = inliers_seen_from_inside(N, Q, inliers, lambda q: distance(ring, q)[1])
    center = m + s * c
    mesh = torus_mesh(
        center, d, s * R, s * r, resolution, frame=(fu, fv), angle_range=ang_range if trim else None, inward=inward
    )
    if mesh is None:
        return refuse("torus", "torus: the mesh is empty", ADVICE_FEW, n)
    r_world = s * r_all
    return FitResult(
        kind="torus",
        ok=True,
        params={"center": center, "axis": d, "major_radius": s * R, "minor_radius": s * r},
        n_points=n,
        rms=float(np.sqrt(np.mean(r_world[inliers] ** 2))),
        mesh=mesh,
        extra={
            "inliers": inliers,
            "distances": r_world,
            "noise": s * noise,
            "n_inliers": int(np.count_nonzero(inliers)),
            "iterations": nfev,
            "candidates": n_starts,
            "angular_range": ang_range,
            "tube_range": tube_range,
            "frame": np.vstack([fu, fv]),
            "seen_from_inside": inward,
            "resolution": int(resolution),
        },
    )


def torus_mesh(
    center,
    axis,
    major_radius: float,
    minor_radius: float,
    resolution: int = 64,
    frame=None,
    angle_range=None,
    inward: bool = False,
):
    """Mesh of a torus: closed, or the whole tube over ``angle_range`` about the axis.

    Parameters
    ----------
    center : (3,) float
    axis : (3,) float
        Unit normal of the torus' plane.
    major_radius, minor_radius : float
    resolution : int
        Segments per turn about the axis; about the tube in proportion to the radii (>= 12).
    frame : (u, v), optional
        Unit vectors perpendicular to ``axis``, (u, v, axis) right-handed; angles from u to v.
    angle_range : (a0, a1), optional
        Radians about the axis; None: all round (closed).
    inward : bool
        Normals towards the tube's centre line.

    Returns
    -------
    trimesh.Trimesh or None
    """
    c, a = np.asarray(center, float), np.asarray(axis, float)
    u, v = perpendicular_frame(a) if frame is None else (np.asarray(frame[0], float), np.asarray(frame[1], float))
    R, r = float(major_radius), float(minor_radius)
    n_tube = max(int(np.ceil(resolution * r / R)), 12)
    if angle_range is None:
        n_rows, wrap_rows = int(resolution), True
        phi = np.linspace(0.0, 2 * np.pi, n_rows, endpoint=False)
    else:
        a0, a1 = angle_range
        n_rows, wrap_rows = max(int(np.ceil(resolution * (a1 - a0) / (2 * np.pi))) + 1, 2), False
        phi = np.linspace(a0, a1, n_rows)
    psi = np.linspace(0.0, 2 * np.pi, n_tube, endpoint=False)
    e = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v  # (rows, 3): outward in the plane
    normal = np.cos(psi)[None, :, None] * e[:, None, :] + np.sin(psi)[None, :, None] * a  # (rows, cols, 3)
    vertices = (c + R * e[:, None, :] + r * normal).reshape(-1, 3)
    faces = grid_faces(n_rows + 1 if wrap_rows else n_rows, n_tube, wrap=True)
    if wrap_rows:  # the last row of cells joins the first row of vertices
        faces = np.where(faces >= n_rows * n_tube, faces - n_rows * n_tube, faces)
    normals = normal.reshape(-1, 3)
    return clean_mesh(vertices, faces, -normals if inward else normals)


def evidence_mesh(result: FitResult, tol: float):
    """The closed torus of a fit for the evidence trim (:attr:`sketchfit.kinds.Kind.evidence_mesh`).

    Faces of about ``tol``; ``within``: the faces inside both the angles about the axis and the
    angles about the tube that the fit's inliers cover (surface between the data).
    """
    p = result.params
    c, a = np.asarray(p["center"], float), np.asarray(p["axis"], float)
    R, r = float(p["major_radius"]), float(p["minor_radius"])
    res = int(np.clip(np.ceil(2 * np.pi * R / tol), int(result.extra.get("resolution", 64)), 256))
    fu, fv = result.extra.get("frame", perpendicular_frame(a))
    mesh = torus_mesh(c, a, R, r, res, frame=(fu, fv), inward=bool(result.extra.get("seen_from_inside", False)))
    W = np.asarray(mesh.triangles_center) - c
    h = W @ a
    phi = np.arctan2(W @ fv, W @ fu)
    psi = np.arctan2(h, np.linalg.norm(W - np.outer(h, a), axis=1) - R)
    within = np.ones(len(W), dtype=bool)
    for ang, rng in ((phi, result.extra.get("angular_range")), (psi, result.extra.get("tube_range"))):
        if rng is not None:
            within &= np.mod(ang - rng[0], 2 * np.pi) <= rng[1] - rng[0]
    return mesh, within, res


def distance(params: dict, points: np.ndarray):
    """Signed distance of points to a fitted torus, its outward normal there, their frame coordinates.

    Parameters
    ----------
    params : dict
        :func:`fit_torus`'s ``params``: ``center`` (3,), unit ``axis`` (3,), ``major_radius``,
        ``minor_radius``.
    points : (m, 3) float

    Returns
    -------
    d : (m,) float64
        Signed orthogonal distance, positive outside the tube, scene units.
    normal : (m, 3) float64
        Unit outward normal of the tube at each point's foot.
    coord : (m, 3) float64
        ``(rho, h, 0)``: distance from the axis and height along it from the centre.
    """
    P = np.asarray(points, dtype=np.float64)
    c, a = np.asarray(params["center"], float), np.asarray(params["axis"], float)
    R, r = float(params["major_radius"]), float(params["minor_radius"])
    D = P - c
    h = D @ a
    radial = D - np.outer(h, a)
    rho = np.linalg.norm(radial, axis=1)
    e = radial / np.maximum(rho, 1e-300)[:, None]
    w = (rho - R)[:, None] * e + h[:, None] * a  # from the tube's centre line
    dist = np.linalg.norm(w, axis=1)
    return dist - r, w / np.maximum(dist, 1e-300)[:, None], np.column_stack([rho, h, np.zeros(len(P))])


def region_of_interest(points: np.ndarray, params: dict, coord: np.ndarray, band: float) -> np.ndarray:
    """Indices of the cloud ``points`` inside a fitted torus' bounds + ``band`` (the refinement's).

    The whole ring: the refinement may grow over the parts of it the marked views do not show.
    """
    from sketchfit.geometry.regions import axial_slab

    R, r = float(params["major_radius"]), float(params["minor_radius"])
    idx = axial_slab(points, params["center"], params["axis"], -r - band, r + band, R + r + band)
    _, _, cc = distance(params, points[idx])
    return idx[cc[:, 0] >= R - r - band]


def size(params: dict) -> float:
    """The torus' outer diameter."""
    return 2.0 * (float(params["major_radius"]) + float(params["minor_radius"]))
