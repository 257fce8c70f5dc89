"""Sphere fitting: an algebraic start that stray points do not move, then robust orthogonal distances.

1. Centre the points and divide by their RMS radius (every solve is in those units).
2. Starts: the algebraic (Kasa) sphere ``|q|^2 = 2 c.q + k`` of all the points (one linear least
   squares), and the least-median-of-squares sphere through seeded random point quadruples; each
   refitted to the points near it, the one with the smaller median residual kept (as the
   cylinder's cross-section circle, :func:`sketchfit.fitting.cylinder.robust_taubin_circle`).
3. :func:`refine_robust` (the cylinder's loss conventions, shared by the cone, torus and box
   fits): soft-L1 on the orthogonal distances ``|q - c| - r`` with a robust (MAD) noise scale,
   the inliers within ``inlier_threshold`` noise levels, refined twice on them, then one
   redescending (Cauchy) polish.

Refused, with what to do: fewer than 10 points, collinear or coplanar points, and a radius far
above the data's extent (a nearly flat patch: a plane).  The fit's mesh is the paper's trim (the
cap about the data's mean direction, cut at the data's extent); the pipeline trims the closed
sphere by what the cameras saw instead (:func:`evidence_mesh`,
:func:`sketchfit.fitting.evidence.evidence_trim_result`).
"""

from __future__ import annotations

import numpy as np

from sketchfit.fitting.guards import ADVICE_FEW, ADVICE_LINE, refuse
from sketchfit.fitting.meshing import check_points, reject_unknown, seen_from_inside
from sketchfit.fitting.result import FitResult
from sketchfit.kinds import KINDS, validate_params

_KNOWN = KINDS["sphere"].param_names("fit")
_MAD = 1.4826
#: :func:`robust_sphere_start`: random quadruples tried, points scored per quadruple, trimming rounds
#: and the band kept (robust noise levels).
LMEDS_TRIALS, LMEDS_SCORE_POINTS, TRIM_ROUNDS, TRIM_K = 200, 2000, 3, 3.0
ADVICE_SPHERE_FLAT = "Try the plane kind, or draw strokes over more of the ball and mark it on another photo."


def robust_scale(r: np.ndarray) -> float:
    """1.4826 x the median absolute deviation of ``r`` about its median (a noise sigma)."""
    return float(_MAD * np.median(np.abs(r - np.median(r))))


def refine_robust(
    fun,
    x0: np.ndarray,
    Q: np.ndarray,
    *,
    jac="2-point",
    loss: str = "soft_l1",
    f_scale: float | None = None,
    inlier_threshold: float = 3.0,
    refine_points: int = 30000,
    seed: int = 0,
    max_nfev: int = 100,
):
    """Robust geometric refinement of a primitive's parameters (the cylinder fit's conventions).

    Minimises ``sum rho((r_i / f)^2)`` (``scipy.optimize.least_squares``) over ``x``: first on a
    seeded subsample of all points with ``loss`` and ``f`` the residuals' robust scale; then on
    the inliers (within ``inlier_threshold`` noise levels) twice, the noise re-estimated each
    time; then, unless ``loss`` is ``"linear"``, once with the redescending Cauchy loss from
    there (soft-L1 still gives the outliers inside the band a linear pull; the cylinder measured
    the polish, ``sketchfit.fitting.cylinder``).

    Parameters
    ----------
    fun : callable
        ``fun(x, Q) -> (m,)`` signed orthogonal distances of the points ``Q`` (centred, scaled).
    x0 : (k,) float
        The start.
    Q : (n, 3) float
        The points, in the units of the solve.
    jac : callable or str
        ``jac(x, Q) -> (m, k)``, or a finite-difference scheme.
    loss : str
        scipy's robust loss names.
    f_scale : float, optional
        The loss's soft threshold (units of ``Q``); default the robust (MAD) scale of the residuals.
    inlier_threshold : float
    refine_points : int
        Subsample size of the refinements (seeded by ``seed``); every point is re-scored.
    max_nfev : int
        Residual evaluations per solve.

    Returns
    -------
    x : (k,) float
    r : (n,) float
        Every point's residual at ``x``.
    noise : float
        Robust scale of the inliers' residuals.
    inliers : (n,) bool
    nfev : int
    """
    from scipy.optimize import least_squares

    rng = np.random.default_rng(seed)
    n = len(Q)
    sub = rng.choice(n, size=refine_points, replace=False) if n > refine_points else np.arange(n)
    nfev = 0

    def solve(x, idx, lo, fs):
        nonlocal nfev
        sol = least_squares(
            fun, x, jac=jac, args=(Q[idx],), loss=lo, f_scale=fs, method="trf", x_scale="jac", max_nfev=max_nfev
        )
        nfev += int(sol.nfev)
        return sol.x

    def scale(r):
        return float(f_scale) if f_scale else max(robust_scale(r), 1e-9)

    x = solve(np.asarray(x0, float), sub, loss, scale(fun(x0, Q[sub])))
    r = fun(x, Q)
    noise = scale(r[sub])
    inl = np.flatnonzero(np.abs(r - np.median(r[sub])) <= inlier_threshold * noise)
    if len(inl) < 10:
        inl = np.arange(n)
    sel = rng.choice(inl, size=refine_points, replace=False) if len(inl) > refine_points else inl
    for _ in range(2):
        x = solve(x, sel, loss, noise)
        noise = scale(fun(x, Q[sel]))
    if loss != "linear":
        x = solve(x, sel, "cauchy", noise)
    r = fun(x, Q)
    noise = scale(r[sel])
    inliers = np.abs(r) <= inlier_threshold * noise
    if np.count_nonzero(inliers) < 10:
        inliers = np.ones(n, dtype=bool)
    return x, r, noise, inliers, nfev


def inliers_seen_from_inside(normals, Q: np.ndarray, inliers: np.ndarray, outward_of) -> bool:
    """:func:`~sketchfit.fitting.meshing.seen_from_inside` on every k-th inlier (at most about 5000):
    ``outward_of(points) -> (m, 3)`` gives the fitted surface's outward normals there.  False
    without normals."""
    if normals is None:
        return False
    idx = np.flatnonzero(inliers)
    idx = idx[:: max(1, len(idx) // 5000)]
    return seen_from_inside(normals[idx], outward_of(Q[idx]))


def centred_points(kind: str, points, normals, advice_flat: str):
    """The fit's input checked, centred on its mean and divided by its RMS radius.

    Returns
    -------
    (P, N, mean, scale, Q) or FitResult
        ``P`` (n, 3) world points, ``N`` unit normals or None, ``Q = (P - mean) / scale``; or the
        refusal (with ``advice_flat`` for coplanar points) of fewer than 10 points, identical,
        collinear or coplanar ones.
    """
    P, N, reason = check_points(kind, points, normals, min_points=10)
    if reason:
        return refuse(kind, reason, ADVICE_FEW, 0 if P is None else len(P))
    n = len(P)
    m = P.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((P - m) ** 2, axis=1))))
    Q = (P - m) / s
    sv = np.linalg.svd(Q[:: max(1, n // 20000)], compute_uv=False)
    if sv[1] <= 1e-6 * sv[0]:
        return refuse(kind, f"{kind}: the points are collinear", ADVICE_LINE, n)
    if sv[2] <= 1e-9 * sv[0]:
        return refuse(kind, f"{kind}: the points are coplanar: a plane is not a {kind}", advice_flat, n)
    return P, N, m, s, Q


def best_start(fun, starts, Q: np.ndarray, *, jac="2-point", loss: str, f_scale: float | None, max_nfev: int = 25):
    """The start with the lowest robust cost after a short refinement of each (the cylinder's ranking).

    Parameters
    ----------
    fun : callable
        ``fun(x, Q, *args) -> (m,)`` orthogonal distances.
    starts : iterable of (x0, args)
        Non-finite starts are skipped.
    Q : (m, 3) float
        The (subsampled) points the starts are ranked on.
    jac : callable or str
        ``jac(x, Q, *args) -> (m, k)``, or a finite-difference scheme.
    loss, f_scale
        As :func:`refine_robust`'s; each start is refined with its own robust scale, then all are
        scored (Cauchy) at the smallest of those scales.

    Returns
    -------
    (x, args, nfev, n_starts) or None
        None when no start was finite.
    """
    from scipy.optimize import least_squares

    done, nfev = [], 0
    for x0, args in starts:
        if x0 is None or not np.all(np.isfinite(x0)):
            continue
        scale = f_scale or max(robust_scale(fun(x0, Q, *args)), 1e-6)
        sol = least_squares(
            fun, x0, jac=jac, args=(Q, *args), loss=loss, f_scale=scale, x_scale="jac", max_nfev=max_nfev
        )
        nfev += int(sol.nfev)
        done.append((sol.x, args, fun(sol.x, Q, *args)))
    if not done:
        return None
    common = f_scale or max(min(robust_scale(r) for _, _, r in done), 1e-6)
    k = int(np.argmin([np.sum(np.log1p((r / common) ** 2)) for _, _, r in done]))
    return done[k][0], done[k][1], nfev, len(done)


def kasa_sphere(Q: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The algebraic sphere ``|q|^2 = 2 c.q + k`` of centred, scaled points: ``(c, r)``, or None.

    None when it is not finite (coplanar points within rounding).
    """
    A = np.column_stack([2.0 * Q, np.ones(len(Q))])
    sol, *_ = np.linalg.lstsq(A, np.einsum("ij,ij->i", Q, Q), rcond=None)
    c = sol[:3]
    r2 = float(sol[3] + c @ c)
    if not (np.isfinite(r2) and r2 > 0 and np.all(np.isfinite(c))):
        return None
    return c, float(np.sqrt(r2))


def _circumspheres(q: np.ndarray) -> np.ndarray:
    """(m, 4) spheres (cx, cy, cz, r) through point quadruples ``q`` (m, 4, 3); NaN rows when flat."""
    A = 2.0 * (q[:, 1:] - q[:, :1])
    b = np.einsum("mij,mij->mi", q[:, 1:], q[:, 1:]) - np.einsum("mj,mj->m", q[:, 0], q[:, 0])[:, None]
    out = np.full((len(q), 4), np.nan)
    ok = np.abs(np.linalg.det(A)) > 1e-9
    if ok.any():
        c = np.linalg.solve(A[ok], b[ok][:, :, None])[:, :, 0]
        out[ok, :3] = c
        out[ok, 3] = np.linalg.norm(q[ok, 0] - c, axis=1)
    return out


def _sphere_residuals(x, Q):
    return np.linalg.norm(Q - x[:3], axis=1) - x[3]


def _sphere_jac(x, Q):
    D = Q - x[:3]
    rho = np.maximum(np.linalg.norm(D, axis=1), 1e-300)
    return np.column_stack([-D / rho[:, None], -np.ones(len(Q))])


def robust_sphere_start(Q: np.ndarray) -> tuple[np.ndarray, float] | None:
    """A sphere that a few stray points do not move: Kasa's of all points, or the LMedS one.

    Each start is refitted (``TRIM_ROUNDS`` times, Kasa) to the points within ``TRIM_K`` x 1.4826
    MAD of its residuals' median; the one with the smaller median absolute residual is returned.
    """
    n = len(Q)
    starts = [kasa_sphere(Q)]
    gen = np.random.default_rng(0)
    spheres = _circumspheres(Q[gen.integers(0, n, (LMEDS_TRIALS, 4))])
    spheres = spheres[np.isfinite(spheres).all(axis=1)]
    if len(spheres):
        S = Q[gen.choice(n, LMEDS_SCORE_POINTS, replace=False)] if n > LMEDS_SCORE_POINTS else Q
        res = np.abs(np.linalg.norm(S[None] - spheres[:, None, :3], axis=2) - spheres[:, 3:])
        best = spheres[int(np.argmin(np.median(res, axis=1)))]
        starts.append((best[:3], float(best[3])))
    best_s, best_score = None, np.inf
    for s in starts:
        for _ in range(TRIM_ROUNDS):
            if s is None:
                break
            r = np.linalg.norm(Q - s[0], axis=1) - s[1]
            dev = np.abs(r - np.median(r))
            keep = dev <= TRIM_K * max(_MAD * float(np.median(dev)), 1e-12)
            if keep.all() or keep.sum() < 10:
                break
            s = kasa_sphere(Q[keep])
        if s is None:
            continue
        score = float(np.median(np.abs(np.linalg.norm(Q - s[0], axis=1) - s[1])))
        if score < best_score:
            best_s, best_score = s, score
    return best_s


def fit_sphere(
    points,
    normals=None,
    *,
    loss: str = "soft_l1",
    resolution: int = 48,
    trim: bool = True,
    f_scale: float | None = None,
    inlier_threshold: float = 3.0,
    refine_points: int = 30000,
    max_radius_ratio: float = 20.0,
    seed: int = 0,
    **unknown,
) -> FitResult:
    """Fit a sphere robustly (module docstring) and return its trimmed mesh.

    Parameters
    ----------
    points : (n, 3) float
        World coordinates (scene units), n >= 10; may be a small cap and hold outliers.
    normals : (n, 3) float, optional
        Unit normals oriented towards the cameras: only which side the mesh faces (outward
        unless most point to the centre: a bowl seen from inside).
    loss : str
        Session key ``loss``: the robust loss (``scipy.optimize.least_squares``' names); except
        ``"linear"``, the fit ends with a Cauchy polish.
    resolution : int
        Session key ``resolution``: mesh segments per full turn (default 48).
    trim : bool
        Session key ``trim``: the mesh is the cap the data covers (default True); False gives
        the closed sphere.  ``sketchfit fit`` trims by what the cameras saw when True.
    f_scale : float, optional
        Session key ``f_scale``: the loss's soft threshold in scene units (default: 1.4826 MAD).
    inlier_threshold : float
        Session key ``inlier_threshold``: inliers are within this many noise levels (default 3).
    refine_points : int
        Session key ``refine_points``: subsample of the refinement (30,000); all points re-scored.
    max_radius_ratio : float
        Session key ``max_radius_ratio``: refuse a radius over this many times the points'
        extent (default 20): the points are then nearly flat, and a plane is the right kind.
    seed : int
        Session key ``seed``: seed of the subsampling.

    Returns
    -------
    FitResult
        ``kind="sphere"``; ``params``: ``center`` (3,), ``radius``.  ``rms``: RMS orthogonal
        distance of the inliers.  ``extra``: ``inliers`` (n,) bool, ``distances`` (n,) signed,
        ``noise`` (robust residual scale, scene units), ``n_inliers``, ``iterations``, ``start``
        (the algebraic start's ``center``, ``radius``), ``trim_box`` (3, 2) along the world axes
        relative to the centre, ``seen_from_inside``, ``resolution``.  A falsy result with a
        reason for fewer than 10 points, identical, collinear or coplanar points, or a radius
        over ``max_radius_ratio`` times the points' extent.

    Raises
    ------
    sketchfit.errors.InputError
        For an unknown or invalid session parameter.
    """
    reject_unknown("sphere", unknown, _KNOWN)
    given = locals()  # the keyword arguments: validated against the registry's schema
    validate_params("sphere", {k: given[k] for k in _KNOWN}, "primitives[].params")
    prep = centred_points("sphere", points, normals, ADVICE_SPHERE_FLAT)
    if isinstance(prep, FitResult):
        return prep
    P, N, m, s, Q = prep
    n = len(P)
    start = robust_sphere_start(Q)
    if start is None:
        return refuse("sphere", "sphere: the points do not determine a sphere", ADVICE_SPHERE_FLAT, n)
    x0 = np.array([*start[0], start[1]])
    fs = None if f_scale is None else float(f_scale) / s
    x, r, noise, inliers, nfev = refine_robust(
        _sphere_residuals,
        x0,
        Q,
        jac=_sphere_jac,
        loss=loss,
        f_scale=fs,
        inlier_threshold=inlier_threshold,
        refine_points=refine_points,
        seed=seed,
    )
    radius = abs(float(x[3]))
    span = float(np.linalg.norm(np.ptp(Q[inliers], axis=0)))
    if not np.isfinite(radius) or radius > max_radius_ratio * max(span, 1e-12):
        return refuse(
            "sphere",
            f"sphere: the best sphere's radius ({radius * s:.3g}) is over {max_radius_ratio:g} times its "
            f"points' extent ({span * s:.3g}): the points are (nearly) flat, and a plane is not a sphere",
            ADVICE_SPHERE_FLAT,
            n,
            "params.max_radius_ratio",
        )
    center = m + s * x[:3]
    R = s * radius
    d = np.linalg.norm(P - center, axis=1) - R
    Pi = P[inliers]
    inward = seen_from_inside(None if N is None else N[inliers], Pi - center)
    mesh, box = sphere_mesh(center, R, Pi if trim else None, resolution=resolution, inward=inward)
    if mesh is None:
        return refuse("sphere", "sphere: the trimmed mesh is empty", ADVICE_FEW, n)
    return FitResult(
        kind="sphere",
        ok=True,
        params={"center": center, "radius": R},
        n_points=n,
        rms=float(np.sqrt(np.mean(d[inliers] ** 2))),
        mesh=mesh,
        extra={
            "inliers": inliers,
            "distances": d,
            "noise": s * noise,
            "n_inliers": int(np.count_nonzero(inliers)),
            "iterations": nfev,
            "start": {"center": m + s * x0[:3], "radius": s * x0[3]},
            "trim_box": box,
            "seen_from_inside": inward,
            "resolution": int(resolution),
        },
    )


def sphere_mesh(center, radius: float, points=None, resolution: int = 48, inward: bool = False):
    """Mesh of a sphere: closed, or (given ``points``) the cap they cover cut at their extent.

    The ellipsoid's mesher with equal radii (:func:`sketchfit.fitting.ellipsoid.ellipsoid_mesh`):
    the grid's pole at the points' mean direction, cut at the points' extent along the world axes.

    Returns
    -------
    mesh : trimesh.Trimesh or None
    trim_box : (3, 2) float or None
        ``[lo, hi]`` along the world axes relative to ``center``.
    """
    from sketchfit.fitting.ellipsoid import ellipsoid_mesh

    return ellipsoid_mesh(
        center,
        np.eye(3),
        np.full(3, float(radius)),
        points,
        resolution=resolution,
        trim=points is not None,
        inward=inward,
    )


def evidence_mesh(result: FitResult, tol: float):
    """The closed sphere of a fit for the evidence trim (:attr:`sketchfit.kinds.Kind.evidence_mesh`).

    Faces of about ``tol``; ``within``: the faces inside the fit's trim box (the data's extent).
    """
    from sketchfit.fitting.evidence import closed_ellipsoid

    r = float(result.params["radius"])
    return closed_ellipsoid(
        result.params["center"],
        np.eye(3),
        np.full(3, r),
        tol,
        resolution=int(result.extra.get("resolution", 48)),
        box=result.extra.get("trim_box"),
        inward=bool(result.extra.get("seen_from_inside", False)),
    )


def distance(params: dict, points: np.ndarray):
    """Signed distance of points to a fitted sphere, its outward normal there, the centred point.

    Parameters
    ----------
    params : dict
        :func:`fit_sphere`'s ``params``: ``center`` (3,), ``radius``, world frame.
    points : (m, 3) float

    Returns
    -------
    d : (m,) float64
        Signed orthogonal distance, positive outside, scene units.
    normal : (m, 3) float64
        Unit outward normal at each point's foot.
    coord : (m, 3) float64
        The point relative to the centre (world axes).
    """
    P = np.asarray(points, dtype=np.float64)
    D = P - np.asarray(params["center"], float)
    rho = np.linalg.norm(D, axis=1)
    return rho - float(params["radius"]), D / np.maximum(rho, 1e-300)[:, None], D


def region_of_interest(points: np.ndarray, params: dict, coord: np.ndarray, band: float) -> np.ndarray:
    """Indices of the cloud ``points`` inside a fitted sphere's plausible extent (the refinement's).

    The ellipsoid's (:func:`sketchfit.fitting.ellipsoid.region_of_interest`) with equal radii and
    the world axes, which are :func:`distance`'s ``coord`` frame.
    """
    from sketchfit.fitting.ellipsoid import region_of_interest as ellipsoid_roi

    r = float(params["radius"])
    return ellipsoid_roi(points, {"center": params["center"], "axes": np.eye(3), "radii": np.full(3, r)}, coord, band)


def size(params: dict) -> float:
    """The sphere's diameter (what :func:`sketchfit.fitting.guards.primitive_size` compares)."""
    return 2.0 * float(params["radius"])
