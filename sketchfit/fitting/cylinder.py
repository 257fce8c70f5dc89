"""Cylinder fitting that holds up on partial arcs and outliers.

The paper fits cylinders through the same MAP quadric as ellipsoids.  A
quadric's algebraic residual is a poor proxy for distance on a partial arc,
so the quadric only provides one of several axis guesses here, and the
cylinder itself is fitted geometrically:

1. Centre the points and divide by their RMS radius (all solves below are in
   those units; results are mapped back to the world).
2. Axis candidates: the smallest-eigenvalue direction of ``sum n n^T`` (the
   axis is perpendicular to every surface normal) for the given normals and
   for normals estimated by local PCA, the near-zero-eigenvalue direction of
   ``A`` of the MAP quadric and of the plain least-squares quadric, and the
   three principal directions of the points.
3. For each candidate: an algebraic circle fit of the cross-section (Taubin,
   which is nearly unbiased on short arcs, unlike Kasa; refitted to the points near
   it, :func:`robust_taubin_circle`, so that a few stray points do not move it), then a robust
   refinement of the true orthogonal distances ``| |(q - p) x d| - r |``
   over axis, centre and radius (:func:`_irls_circle`: IRLS Gauss-Newton
   with Levenberg-Marquardt damping and the analytic Jacobian; it replaced
   ``scipy.optimize.least_squares``, whose per-call overhead dominated) with
   a robust loss whose ``f_scale`` is a robust (MAD) noise estimate.
4. Keep the candidate with the lowest robust cost (all candidates scored with
   one common scale), re-score all points, call inliers the points within
   ``inlier_threshold`` noise levels, and refine on the inliers twice (the
   second time with the noise re-estimated from the first fit), then polish
   once with a redescending (Cauchy) loss (see the comment there).
   The elliptic variant still uses ``scipy.optimize.least_squares``.

Large clouds are subsampled for steps 2-3 (``max_points``) and the final
refinement (``refine_points``, 30,000: the refinement's cost is a few vector
operations per point, and a smaller subsample only adds scatter: at noise 16 %
of a 0.18 m radius, 15,353 points on a 165-degree arc, 3000 gave radii -2.5 to
+1.9 % over six subsamples, all of them -0.09 to -0.07 %), then every point is
re-scored.

At noise above about a quarter of the radius on an arc of half a turn or less,
the orthogonal-distance fit itself fails: a thick partial annulus is fitted
better (lower residual variance) by a smaller circle whose centre moves towards
the points, so the radius comes out 10-40 % low whatever the loss or the start
(the true circle is not even a local minimum there).  ``benchmarks/bench_bias.py``
shows it at its 1-2 % noise on thin columns (``docs/design/fitting.md``).
"""

from __future__ import annotations

import numpy as np

from sketchfit.fitting.guards import ADVICE_CYLINDER_FLAT, ADVICE_FEW, ADVICE_LINE, refuse
from sketchfit.fitting.meshing import angular_range, check_points, clean_mesh, reject_unknown, seen_from_inside
from sketchfit.fitting.result import FitResult
from sketchfit.geometry.frames import perpendicular_frame
from sketchfit.geometry.grid import grid_faces
from sketchfit.geometry.normals import local_normals
from sketchfit.geometry.regions import axial_slab
from sketchfit.kinds import KINDS

_KNOWN = KINDS["cylinder"].param_names("fit")
_LOSSES = next(p.choices for p in KINDS["cylinder"].params if p.name == "loss")
_MAD = 1.4826


def _robust_scale(r: np.ndarray) -> float:
    return float(_MAD * np.median(np.abs(r - np.median(r))))


def taubin_circle(xy: np.ndarray) -> tuple[float, float, float] | None:
    """Taubin's algebraic circle fit (Chernov's SVD form), centred for conditioning.

    Parameters
    ----------
    xy : (n, 2) float

    Returns
    -------
    (cx, cy, r) or None
        None when the points are (numerically) on a line.
    """
    c0 = xy.mean(axis=0)
    X, Y = xy[:, 0] - c0[0], xy[:, 1] - c0[1]
    Z = X * X + Y * Y
    zm = Z.mean()
    if zm <= 0:
        return None
    Z0 = (Z - zm) / (2 * np.sqrt(zm))
    G = np.column_stack([Z0, X, Y])
    _, v = np.linalg.eigh(G.T @ G)  # smallest right singular vector of G
    A = v[:, 0].copy()
    A[0] /= 2 * np.sqrt(zm)
    a, b1, b2, c = A[0], A[1], A[2], -zm * A[0]
    if abs(a) < 1e-12 * max(abs(b1), abs(b2), 1e-300):
        return None
    cx, cy = -b1 / (2 * a) + c0[0], -b2 / (2 * a) + c0[1]
    r2 = (b1 * b1 + b2 * b2 - 4 * a * c) / (4 * a * a)
    if not np.isfinite(r2) or r2 <= 0:
        return None
    return float(cx), float(cy), float(np.sqrt(r2))


#: :func:`robust_taubin_circle`: trimming rounds, the band kept (robust noise levels), and the
#: least-median-of-squares search: random point triples tried, points scored per triple.
TAUBIN_TRIM_ROUNDS, TAUBIN_TRIM_K = 3, 3.0
LMEDS_TRIALS, LMEDS_SCORE_POINTS = 200, 2000


def _circumcircles(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(m, 3) circles (cx, cy, r) through point triples (m, 2) each; NaN rows for collinear triples."""
    d = 2.0 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]) + c[:, 0] * (a[:, 1] - b[:, 1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        sa, sb, sc = (np.sum(v * v, axis=1) for v in (a, b, c))
        ux = (sa * (b[:, 1] - c[:, 1]) + sb * (c[:, 1] - a[:, 1]) + sc * (a[:, 1] - b[:, 1])) / d
        uy = (sa * (c[:, 0] - b[:, 0]) + sb * (a[:, 0] - c[:, 0]) + sc * (b[:, 0] - a[:, 0])) / d
    r = np.hypot(a[:, 0] - ux, a[:, 1] - uy)
    out = np.column_stack([ux, uy, r])
    out[~np.isfinite(out).all(axis=1)] = np.nan
    return out


def _trimmed_taubin(xy: np.ndarray, c) -> tuple[float, float, float] | None:
    for _ in range(TAUBIN_TRIM_ROUNDS):
        if c is None:
            return None
        r = np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1]) - c[2]
        dev = np.abs(r - np.median(r))
        keep = dev <= TAUBIN_TRIM_K * max(_MAD * float(np.median(dev)), 1e-12)
        if keep.all() or keep.sum() < 10:
            break
        c = taubin_circle(xy[keep])
    return c


def robust_taubin_circle(xy: np.ndarray) -> tuple[float, float, float] | None:
    """A circle through the cross-section that a few stray points do not move.

    An algebraic fit has no robust loss: on random scene 6, 53 stray points (0.45 %: outliers and an
    occluder's points, 1.5-2 m from a 0.39 m column) turned the cross-section's Taubin circle into
    one of radius 1.32 m, the refinement ran from there to a 134 m "line", and the fit was refused as
    coplanar although the points held a clean 150-degree arc.  Two starts: :func:`taubin_circle` of
    all the points, and the least-median-of-squares circle through ``LMEDS_TRIALS`` seeded random
    point triples (scored on ``LMEDS_SCORE_POINTS`` of the points); each is refitted
    (``TAUBIN_TRIM_ROUNDS`` times) to the points within ``TAUBIN_TRIM_K`` x 1.4826 MAD of its
    residuals' median, and the one with the smaller median absolute residual is returned.
    Trimming alone did not do: from a bad start with 0.8 % strays it drifted to a 7 m circle.
    """
    xy = np.asarray(xy, dtype=float)
    n = len(xy)
    starts = [taubin_circle(xy)]
    if n >= 3:
        gen = np.random.default_rng(0)
        t = gen.integers(0, n, (LMEDS_TRIALS, 3))
        circles = _circumcircles(xy[t[:, 0]], xy[t[:, 1]], xy[t[:, 2]])
        circles = circles[np.isfinite(circles).all(axis=1)]
        if len(circles):
            S = xy[gen.choice(n, LMEDS_SCORE_POINTS, replace=False)] if n > LMEDS_SCORE_POINTS else xy
            res = np.abs(np.hypot(S[:, 0] - circles[:, :1], S[:, 1] - circles[:, 1:2]) - circles[:, 2:])
            best = circles[int(np.argmin(np.median(res, axis=1)))]
            starts.append((float(best[0]), float(best[1]), float(best[2])))
    best_c, best_score = None, np.inf
    for c in starts:
        c = _trimmed_taubin(xy, c)
        if c is None:
            continue
        score = float(np.median(np.abs(np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1]) - c[2])))
        if score < best_score:
            best_c, best_score = c, score
    return best_c


def _axis_from_normals(N: np.ndarray) -> np.ndarray | None:
    N = N[np.linalg.norm(N, axis=1) > 0.5]
    if len(N) < 5:
        return None
    w, v = np.linalg.eigh(N.T @ N)
    # The axis is perpendicular to all normals: a clear smallest eigenvalue.
    return v[:, 0] if w[0] < 0.5 * w[1] else None


def _quadric_axis(Q: np.ndarray, prior: bool) -> np.ndarray:
    from sketchfit.fitting.quadric import fit_quadric_lstsq, fit_quadric_map

    q = fit_quadric_map(Q) if prior else fit_quadric_lstsq(Q)
    w, axes = q.principal_axes()
    # A cylinder's A has one zero eigenvalue, the other two of the same sign.
    return axes[int(np.argmin(np.abs(w)))]


def _axis_candidates(Q: np.ndarray, N: np.ndarray | None) -> list[np.ndarray]:
    cands = []
    if N is not None:
        a = _axis_from_normals(N)
        if a is not None:
            cands.append(a)
    a = _axis_from_normals(local_normals(Q))
    if a is not None:
        cands.append(a)
    for prior in (True, False):
        cands.append(_quadric_axis(Q, prior))
    C = Q - Q.mean(axis=0)
    _, v = np.linalg.eigh(C.T @ C)
    cands.extend(v.T[::-1])
    out: list[np.ndarray] = []
    for c in cands:
        c = c / np.linalg.norm(c)
        if all(abs(c @ o) < np.cos(np.radians(3.0)) for o in out):
            out.append(c)
    return out


def _axis_from_theta(theta, d0, u0, v0):
    d = d0 + theta[0] * u0 + theta[1] * v0
    return d / np.linalg.norm(d)


def _frame_coords(Q, d0, u0, v0):
    """Coordinates (3, n) of the points in the fixed frame (u0, v0, d0), one row per axis."""
    # Column sums, not a BLAS product: (n, 3) @ (3, 3) through OpenBLAS took
    # 1.3-26 ms on 100,000 points on a busy 2-core machine (thread
    # contention), these 1.4 ms (measured).
    x, y, z = Q[:, 0], Q[:, 1], Q[:, 2]
    return np.stack([x * e[0] + y * e[1] + z * e[2] for e in (u0, v0, d0)])


def _circle_rj(theta, L, jac: bool = True):
    """Residuals (n,) of :func:`_circle_residuals` and, optionally, their Jacobian (n, 5).

    ``L`` (3, n) are the points' coordinates in the start frame (:func:`_frame_coords`):
    the axis direction is ``(theta0, theta1, 1) / |.|`` and the axis passes
    through ``(theta2, theta3, 0)`` in that frame, so every evaluation is a few
    vector operations on three precomputed columns (no (n, 3) temporaries).
    """
    p = L[0] - theta[2]
    q = L[1] - theta[3]
    w = L[2]
    nd = float(np.sqrt(1.0 + theta[0] * theta[0] + theta[1] * theta[1]))
    a0, a1 = theta[0] / nd, theta[1] / nd
    t = p * a0 + q * a1 + w / nd  # along the axis
    dist = np.sqrt(np.maximum(p * p + q * q + w * w - t * t, 0.0))
    r = dist - theta[4]
    if not jac:
        return r
    inv = 1.0 / np.maximum(dist, 1e-300)
    hu = (p - t * a0) * inv
    hv = (q - t * a1) * inv
    J = np.empty((len(r), 5))
    J[:, 0] = -t * hu / nd
    J[:, 1] = -t * hv / nd
    J[:, 2] = -hu
    J[:, 3] = -hv
    J[:, 4] = -1.0
    return r, J


def _circle_residuals(theta, Q, d0, u0, v0):
    """Signed distances (n,) of the points to the cylinder ``theta`` (start frame d0, u0, v0)."""
    return _circle_rj(theta, _frame_coords(Q, d0, u0, v0), jac=False)


def _ellipse_frame(theta, d0, u0, v0):
    d = _axis_from_theta(theta, d0, u0, v0)
    u = u0 - (u0 @ d) * d
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    c, s = np.cos(theta[4]), np.sin(theta[4])
    return d, c * u + s * v, -s * u + c * v


def _ellipse_residuals(theta, Q, d0, u0, v0):
    from sketchfit.fitting.ellipsoid import ellipsoid_distance

    _, e1, e2 = _ellipse_frame(theta, d0, u0, v0)
    W = Q - (theta[2] * u0 + theta[3] * v0)
    return ellipsoid_distance(np.column_stack([W @ e1, W @ e2]), np.abs(theta[5:7]), iterations=45)


def _robust_cost(r: np.ndarray, f: float, loss: str) -> float:
    z = (r / f) ** 2
    if loss == "soft_l1":
        rho = 2 * (np.sqrt(1 + z) - 1)
    elif loss == "huber":
        rho = np.where(z <= 1, z, 2 * np.sqrt(z) - 1)
    elif loss == "cauchy":
        rho = np.log1p(z)
    elif loss == "arctan":
        rho = np.arctan(z)
    else:
        rho = z
    return float(np.sum(rho))


def _loss_weights(r: np.ndarray, f: float, loss: str) -> np.ndarray:
    """IRLS weights ``rho'(z)``, ``z = (r / f)^2``, of the losses of :func:`_robust_cost`."""
    z = (r / f) ** 2
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z)
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))
    if loss == "cauchy":
        return 1.0 / (1.0 + z)
    if loss == "arctan":
        return 1.0 / (1.0 + z * z)
    return np.ones_like(r)


def _irls_circle(x0, Q, d0, u0, v0, loss, f_scale, max_nfev=100):
    """Robust circular-cylinder refinement: IRLS with Levenberg-Marquardt damping.

    Minimises ``sum_i rho((r_i / f_scale)^2)`` over the 5 parameters of
    :func:`_circle_residuals` (axis tilt, centre offset in the frame, radius)
    with the analytic Jacobian.  Each iteration solves the weighted normal
    equations ``(J^T W J + mu diag(J^T W J)) dx = -J^T W r`` with the IRLS
    weights ``W = rho'(z)`` (at a stationary point ``sum rho'(z) r J = 0``, the
    same stationary points as scipy's robust ``least_squares``), and accepts a
    step only if the robust cost decreases, so the cost never increases.
    It replaced ``scipy.optimize.least_squares`` (issue 4): the same minimum
    (measured on the benchmark's 100,000-point 90-degree arc: radius
    1.998434 against scipy's 1.998437) without scipy's per-call overhead,
    which dominated on subsamples of 1000-3000 points.

    Returns
    -------
    x : (5,) float
    nfev : int
        Residual evaluations.
    """
    x = np.asarray(x0, float).copy()
    L = _frame_coords(Q, d0, u0, v0)
    r, J = _circle_rj(x, L)
    cost = _robust_cost(r, f_scale, loss)
    nfev, mu = 1, 1e-4
    while nfev < max_nfev:
        w = _loss_weights(r, f_scale, loss)
        Jw = J * w[:, None]
        A = Jw.T @ J
        g = Jw.T @ r
        diag = np.maximum(np.diag(A), 1e-12 * max(float(np.max(np.diag(A))), 1e-300))
        accepted = None
        while nfev < max_nfev and mu <= 1e12:
            try:
                dx = np.linalg.solve(A + mu * np.diag(diag), -g)
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            xn = x + dx
            rn, Jn = _circle_rj(xn, L)
            nfev += 1
            cn = _robust_cost(rn, f_scale, loss)
            if np.isfinite(cn) and cn <= cost:
                accepted = (xn, rn, Jn, cn)
                break
            mu *= 10.0
        if accepted is None:
            break
        # scipy's default tolerances (ftol = xtol = 1e-8).
        small = np.linalg.norm(dx) <= 1e-8 * (1e-8 + np.linalg.norm(x))
        flat = cost - accepted[3] <= 1e-8 * cost
        x, r, J, cost = accepted
        mu = max(mu / 10.0, 1e-9)
        if small or flat:
            break
    return x, nfev


def _refine(fun, x0, Q, args, loss, f_scale, max_nfev=100):
    if fun is _circle_residuals:
        return _irls_circle(x0, Q, *args, loss, f_scale, max_nfev=max_nfev)
    from scipy.optimize import least_squares

    sol = least_squares(
        fun,
        x0,
        jac="2-point",
        args=(Q, *args),
        loss=loss,
        f_scale=f_scale,
        method="trf",
        x_scale="jac",
        max_nfev=max_nfev,
    )
    return sol.x, int(sol.nfev)


def fit_cylinder(
    points,
    normals=None,
    *,
    elliptic: bool = False,
    angular_trim: bool = False,
    loss: str = "soft_l1",
    resolution: int = 64,
    f_scale: float | None = None,
    inlier_threshold: float = 3.0,
    max_points: int = 1000,
    refine_points: int = 30000,
    max_radius_ratio: float = 20.0,
    seed: int = 0,
    **unknown,
) -> FitResult:
    """Fit a (circular or elliptic) cylinder robustly and return its trimmed mesh.

    Parameters
    ----------
    points : (n, 3) float
        World coordinates (scene units), n >= 10; may be a partial arc and
        contain outliers.
    normals : (n, 3) float, optional
        Unit normals oriented towards the cameras: one more axis guess
        (the axis is perpendicular to every normal) and the side the mesh
        faces (outward unless most normals point to the axis: a pipe seen
        from inside).
    elliptic : bool
        Session key ``elliptic``: fit an elliptic cross-section (``radii``
        and cross-section ``axes`` in ``params``) instead of a circle.
    angular_trim : bool
        Session key ``angular_trim``: also trim the mesh to the angular range
        the inliers cover around the axis (default False: a full tube).
    loss : str
        Session key ``loss``: robust loss (scipy.optimize.least_squares'
        names and definitions), one of ``"soft_l1"`` (default), ``"huber"``,
        ``"cauchy"``, ``"arctan"``, ``"linear"``.  Except for ``"linear"``
        the circular fit ends with one Cauchy polish on the inliers.
    resolution : int
        Session key ``resolution``: mesh segments per full turn (default 64);
        rows along the axis are spaced alike.
    f_scale : float, optional
        Session key ``f_scale``: the loss's soft threshold in scene units;
        default: estimated from the residuals (1.4826 MAD).
    inlier_threshold : float
        Session key ``inlier_threshold``: inliers are within this many noise
        levels of the surface (default 3).
    max_points, refine_points : int
        Session keys: subsample sizes for the multi-start search (1000) and
        the final refinement (30,000); every point is re-scored at the end.
    max_radius_ratio : float
        Session key ``max_radius_ratio``: fail when the radius exceeds this
        many times the cross-section's extent (default 20): the points are
        then (nearly) flat and a plane is the right primitive.
    seed : int
        Session key ``seed``: seed of the subsampling.

    Returns
    -------
    FitResult
        ``kind="cylinder"``; ``params``: ``point`` (3,) on the axis at the
        middle of the inliers, ``axis`` (3,) unit (largest component
        positive), ``radius`` (or, elliptic, ``radii`` (2,) and ``axes``
        (2, 3), the cross-section's unit directions), ``extent`` [t0, t1]
        along ``axis`` from ``point``.  ``rms``: RMS true orthogonal distance
        of the inliers.  ``extra``: ``inliers`` (n,) bool, ``distances`` (n,)
        signed, ``noise`` (robust residual scale), ``n_inliers``,
        ``iterations`` (function evaluations), ``candidates`` (axis guesses
        tried), ``angular_range`` (radians about ``frame[0]`` towards
        ``frame[1]``, or None), ``frame`` (2, 3), ``seen_from_inside``.
        A falsy result with ``reason`` for fewer than 10 points, identical,
        collinear or (nearly) coplanar points.

    Raises
    ------
    sketchfit.errors.InputError
        For an unknown or invalid session parameter.
    """
    from sketchfit.errors import InputError

    reject_unknown("cylinder", unknown, _KNOWN)
    if loss not in _LOSSES:
        raise InputError(
            None, f"loss must be one of {', '.join(_LOSSES)}, not {loss!r}", field="primitives[].params.loss"
        )
    for key, v in (
        ("resolution", resolution),
        ("inlier_threshold", inlier_threshold),
        ("max_points", max_points),
        ("refine_points", refine_points),
        ("max_radius_ratio", max_radius_ratio),
    ) + ((("f_scale", f_scale),) if f_scale is not None else ()):
        if not (
            isinstance(v, (int, float, np.integer, np.floating))
            and not isinstance(v, bool)
            and np.isfinite(v)
            and v > 0
        ):
            raise InputError(None, f"{key} must be a positive number, not {v!r}", field=f"primitives[].params.{key}")
    if int(resolution) < 8:
        raise InputError(None, f"resolution must be >= 8, not {resolution!r}", field="primitives[].params.resolution")
    P, N, reason = check_points("cylinder", points, normals, min_points=10)
    if reason:
        return refuse("cylinder", reason, ADVICE_FEW, 0 if P is None else len(P))
    n = len(P)
    m = P.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((P - m) ** 2, axis=1))))
    Q = (P - m) / s
    sv = np.linalg.svd(Q[:: max(1, n // 20000)], compute_uv=False)
    if sv[1] <= 1e-6 * sv[0]:
        return refuse("cylinder", "cylinder: the points are collinear", ADVICE_LINE, n)
    if sv[2] <= 1e-9 * sv[0]:
        return refuse(
            "cylinder", "cylinder: the points are coplanar: a plane is not a cylinder", ADVICE_CYLINDER_FLAT, n
        )

    rng = np.random.default_rng(seed)
    sub = rng.choice(n, size=max_points, replace=False) if n > max_points else np.arange(n)
    Qs, Ns = Q[sub], (None if N is None else N[sub])

    fs_user = None if f_scale is None else float(f_scale) / s
    starts, nfev = [], 0
    start_nfev = 25
    for d0 in _axis_candidates(Qs, Ns):
        u0, v0 = perpendicular_frame(d0)
        circ = robust_taubin_circle(np.column_stack([Qs @ u0, Qs @ v0]))
        if circ is None or circ[2] > 1e6:
            continue
        x = np.array([0.0, 0.0, circ[0], circ[1], circ[2]])
        # A short refinement per start is enough to rank them; the winner is
        # refined to convergence below.
        fs = fs_user or max(_robust_scale(_circle_residuals(x, Qs, d0, u0, v0)), 1e-6)
        x, k = _refine(_circle_residuals, x, Qs, (d0, u0, v0), loss, fs, max_nfev=start_nfev)
        nfev += k
        starts.append((x, d0, u0, v0, _circle_residuals(x, Qs, d0, u0, v0)))
    if not starts:
        return refuse(
            "cylinder",
            "cylinder: no circle fits the cross-section for any axis guess (the points are nearly flat or collinear)",
            ADVICE_CYLINDER_FLAT,
            n,
        )
    f_common = fs_user or max(min(_robust_scale(st[4]) for st in starts), 1e-6)
    costs = [_robust_cost(st[4], f_common, loss) for st in starts]
    x, d0, u0, v0, _ = starts[int(np.argmin(costs))]

    # Re-score everything, refine on the inliers (the loss keeps the remaining outliers harmless).
    r_all = _circle_residuals(x, Q, d0, u0, v0)
    probe = r_all[sub]  # robust statistics from the subsample: medians of 1e5 values are slow
    noise = fs_user or max(_robust_scale(probe), 1e-9)
    inl = np.flatnonzero(np.abs(r_all - np.median(probe)) <= inlier_threshold * noise)
    if len(inl) < 10:
        inl = np.arange(n)
    sel = rng.choice(inl, size=refine_points, replace=False) if len(inl) > refine_points else inl
    for _ in range(2):
        x, k = _refine(_circle_residuals, x, Q[sel], (d0, u0, v0), loss, noise)
        nfev += k
        noise = fs_user or max(_robust_scale(_circle_residuals(x, Q[sel], d0, u0, v0)), 1e-9)
    if loss != "linear" and not elliptic:
        # A redescending polish: Cauchy weights 1 / (1 + (r / noise)^2) from the
        # robust solution.  soft_l1 still gives the outliers inside the inlier
        # band (and the box's asymmetric spread of them around the arc) a
        # linear pull.  Median radius error over 20 seeds of
        # benchmarks/bench_fitting.py's generator (10 % outliers), without ->
        # with: 5 % noise, 45 deg 8.9 -> 6.5 %, 90 deg 1.9 -> 1.2 %, 120 deg
        # 1.8 -> 0.9 %; 2 % noise, 120 deg 0.29 -> 0.21 %; but 60 deg 2.9 ->
        # 3.5 % (5 %) and 0.96 -> 1.10 % (2 %).  Started at the soft_l1
        # minimum, the non-convex loss stays in its basin.
        x, k = _refine(_circle_residuals, x, Q[sel], (d0, u0, v0), "cauchy", noise)
        nfev += k
    fun, args = _circle_residuals, (d0, u0, v0)
    if elliptic:
        # The orthogonal distance to an ellipse costs a bisection per point and
        # the Jacobian is by finite differences: rank three orientations on a
        # small subsample, then refine the best on a larger one.
        few = sel[:1000]
        best = None
        for phi in (0.0, np.pi / 3, 2 * np.pi / 3):
            xe = np.array([x[0], x[1], x[2], x[3], phi, 1.02 * x[4], 0.98 * x[4]])
            xe, k = _refine(_ellipse_residuals, xe, Q[few], (d0, u0, v0), loss, noise, max_nfev=40)
            nfev += k
            c = _robust_cost(_ellipse_residuals(xe, Q[few], d0, u0, v0), noise, loss)
            if best is None or c < best[0]:
                best = (c, xe)
        assert best is not None  # (three orientations tried)
        x, k = _refine(_ellipse_residuals, best[1], Q[sel[:3000]], (d0, u0, v0), loss, noise)
        nfev += k
        fun = _ellipse_residuals
    r_all = fun(x, Q, *args)
    noise = fs_user or max(_robust_scale(r_all[sel]), 1e-12)
    inliers = np.abs(r_all) <= inlier_threshold * noise

    d = _axis_from_theta(x, d0, u0, v0)
    c = x[2] * u0 + x[3] * v0
    if elliptic:
        _, e1, e2 = _ellipse_frame(x, d0, u0, v0)
        radii = np.abs(x[5:7])
        if radii[1] > radii[0]:
            radii, e1, e2 = radii[::-1], e2, -e1
        r_big = float(radii[0])
    else:
        r_big = float(x[4])
    if np.count_nonzero(inliers) < 10:
        inliers = np.ones(n, dtype=bool)
    t = (Q[inliers] - c) @ d
    # The cross-section's extent, and angles, from the inliers of the subsample.
    Ws = Q[sel[inliers[sel]]] - c if inliers[sel].any() else Q[sel] - c
    cross = Ws - np.outer(Ws @ d, d)
    span = float(np.max(np.ptp(cross @ np.column_stack(perpendicular_frame(d)), axis=0)))
    if not np.isfinite(r_big) or r_big > max_radius_ratio * max(span, 1e-12):
        return refuse(
            "cylinder",
            f"cylinder: the best circle's radius ({r_big * s:.3g}) is over "
            f"{max_radius_ratio:g} times the cross-section's extent ({span * s:.3g}): the points are "
            "(nearly) coplanar, and a plane is not a cylinder",
            ADVICE_CYLINDER_FLAT,
            n,
            "params.max_radius_ratio",
        )

    # World frame; canonical axis sign; point at the middle of the inliers.
    if d[int(np.argmax(np.abs(d)))] < 0:
        d = -d
        t = -t
    t0, t1 = float(t.min()), float(t.max())
    tm = 0.5 * (t0 + t1)
    point = m + s * (c + tm * d)
    extent = [s * (t0 - tm), s * (t1 - tm)]
    if elliptic:
        fu, fv = e1, np.cross(d, e1)
    else:
        fu, fv = perpendicular_frame(d)
    ang_range = None
    if angular_trim:
        Wa = Q[inliers] - c
        ang = np.arctan2(Wa @ fv, Wa @ fu)  # the component along d does not change the angle
        ang_range = angular_range(ang, min_gap=max(2 * 2 * np.pi / resolution, np.radians(10.0)))

    inward = False
    if N is not None:
        idx = np.flatnonzero(inliers)
        idx = idx[:: max(1, len(idx) // 5000)]
        Wi = Q[idx] - c
        outward = Wi - np.outer(Wi @ d, d)
        if elliptic:
            outward = np.outer((Wi @ e1) / radii[0] ** 2, e1) + np.outer((Wi @ e2) / radii[1] ** 2, e2)
        inward = seen_from_inside(N[idx], outward)
    mesh = cylinder_mesh(
        point,
        d,
        (s * radii) if elliptic else s * r_big,
        extent,
        resolution,
        frame=(fu, fv),
        angle_range=ang_range,
        inward=inward,
    )
    if mesh is None:
        return refuse("cylinder", "cylinder: the mesh is empty", ADVICE_FEW, n)
    params = {"point": point, "axis": d, "extent": extent}
    if elliptic:
        params.update(radii=s * radii, axes=np.vstack([e1, np.cross(d, e1)]))
    else:
        params["radius"] = s * r_big
    r_world = s * r_all
    return FitResult(
        kind="cylinder",
        ok=True,
        params=params,
        n_points=n,
        rms=float(np.sqrt(np.mean(r_world[inliers] ** 2))) if inliers.any() else float(np.sqrt(np.mean(r_world**2))),
        mesh=mesh,
        extra={
            "inliers": inliers,
            "distances": r_world,
            "noise": s * noise,
            "n_inliers": int(np.count_nonzero(inliers)),
            "iterations": nfev,
            "candidates": len(starts),
            "angular_range": ang_range,
            "frame": np.vstack([fu, fv]),
            "seen_from_inside": inward,
        },
    )


def cylinder_mesh(
    point, axis, radius, extent, resolution: int = 64, frame=None, angle_range=None, inward: bool = False
):
    """Open tube mesh of a circular or elliptic cylinder.

    Parameters
    ----------
    point : (3,) float
        On the axis.
    axis : (3,) float
        Unit.
    radius : float or (2,) float
        Radius, or the semi-axes along ``frame[0]`` and ``frame[1]``.
    extent : (2,) float
        [t0, t1] along ``axis`` from ``point``.
    resolution : int
        Segments per full turn; rows along the axis are spaced alike (at
        least 2, at most ``4 * resolution``).
    frame : (u, v), optional
        Unit vectors perpendicular to ``axis`` with (u, v, axis) right-handed;
        angles are measured from u towards v.
    angle_range : (a0, a1), optional
        Radians; None for the full turn.
    inward : bool
        Normals towards the axis.

    Returns
    -------
    trimesh.Trimesh or None
    """
    point, axis = np.asarray(point, dtype=float), np.asarray(axis, dtype=float)
    u, v = perpendicular_frame(axis) if frame is None else (np.asarray(frame[0], float), np.asarray(frame[1], float))
    radii = np.broadcast_to(np.asarray(radius, dtype=float), (2,))
    t0, t1 = float(extent[0]), float(extent[1])
    circumference = 2 * np.pi * float(np.mean(radii))
    if angle_range is None:
        n_cols, wrap = int(resolution), True
        phi = np.linspace(0.0, 2 * np.pi, n_cols, endpoint=False)
    else:
        a0, a1 = angle_range
        n_cols, wrap = max(int(np.ceil(resolution * (a1 - a0) / (2 * np.pi))) + 1, 2), False
        phi = np.linspace(a0, a1, n_cols)
    n_rows = int(np.clip(np.ceil(resolution * (t1 - t0) / circumference) + 1, 2, 4 * resolution))
    t = np.linspace(t0, t1, n_rows)
    cu, cv = radii[0] * np.cos(phi), radii[1] * np.sin(phi)
    ring = np.outer(cu, u) + np.outer(cv, v)  # (n_cols, 3)
    vertices = (point + t[:, None, None] * axis + ring[None]).reshape(-1, 3)
    ring_n = np.outer(np.cos(phi) / radii[0], u) + np.outer(np.sin(phi) / radii[1], v)
    normals = np.broadcast_to(ring_n[None], (n_rows, n_cols, 3)).reshape(-1, 3)
    if inward:
        normals = -normals
    return clean_mesh(vertices, grid_faces(n_rows, n_cols, wrap), normals)


def distance(params: dict, points: np.ndarray):
    """Signed distance of points to a fitted cylinder, its normal there and the points' axial coordinate.

    Parameters
    ----------
    params : dict
        :func:`fit_cylinder`'s ``params``, world frame: ``point`` (3,) and unit ``axis`` (3,),
        then ``radius``, or for an elliptic cross-section ``axes`` (2, 3) and ``radii`` (2,).
    points : (m, 3) float
        World frame.

    Returns
    -------
    d : (m,) float64
        Signed orthogonal distance to the (infinite) surface, positive outside, scene units
        (elliptic: the exact distance to the cross-section's ellipse).
    normal : (m, 3) float64
        The surface's unit outward normal at the foot of each point.
    coord : (m, 3) float64
        ``(t, 0, 0)``: ``t`` the position along ``axis`` from ``point``.
    """
    P = np.asarray(points, dtype=np.float64)
    p0, a = np.asarray(params["point"], float), np.asarray(params["axis"], float)
    D = P - p0
    t = D @ a
    radial = D - np.outer(t, a)
    rho = np.linalg.norm(radial, axis=1)
    nrm = radial / np.maximum(rho, 1e-300)[:, None]
    if "radius" in params:
        d = rho - float(params["radius"])
    else:
        from sketchfit.fitting.ellipsoid import ellipsoid_distance

        ax = np.asarray(params["axes"], float)
        y = np.column_stack([D @ ax[0], D @ ax[1]])
        rr = np.asarray(params["radii"], float)
        d = ellipsoid_distance(y, rr)
        g = y / rr**2
        nrm = g[:, :1] * ax[0] + g[:, 1:] * ax[1]
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    return d, nrm, np.column_stack([t, np.zeros(len(P)), np.zeros(len(P))])


#: :func:`region_of_interest`: the axial extent it gives is the seed's +- this fraction of it.
ROI_AXIAL_MARGIN = 0.05


def region_of_interest(points: np.ndarray, params: dict, coord: np.ndarray, band: float) -> np.ndarray:
    """Indices of the cloud ``points`` inside a fitted cylinder's plausible extent (the refinement's).

    The stretch of axis that ``coord`` (:func:`distance`'s, of the points the extent is taken
    from) covers, +- :data:`ROI_AXIAL_MARGIN` of it, within the radius (the larger semi-axis)
    + ``band`` of the axis (:func:`sketchfit.selection.refine.refine_to_surface`).
    """
    t0, t1 = float(coord[:, 0].min()), float(coord[:, 0].max())
    m = ROI_AXIAL_MARGIN * (t1 - t0)
    r = float(params.get("radius", np.max(params.get("radii", [0.0])))) + band
    return axial_slab(points, params["point"], params["axis"], t0 - m, t1 + m, r)
