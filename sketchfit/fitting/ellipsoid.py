"""Ellipsoid from the MAP quadric (paper, "Fitting a Quadric"), trimmed to the data.

The quadric ``z^T A z + b^T z + c = 0`` is fitted with the sphere prior
(:func:`sketchfit.fitting.quadric.fit_quadric_map`), rewritten as
``(z - mu)^T (A / tau) (z - mu) = 1`` with ``mu = -A^-1 b / 2`` and
``tau = mu^T A mu - c`` (the paper's ``b = -2 A mu``; the paper omits tau, the
right-hand side of its equation, which is needed to turn eigenvalues into
radii), and the eigen-decomposition of ``A / tau`` gives the axes and
``radii = 1 / sqrt(eigenvalue)``.

Trimming, as the paper says: the points are projected (after removing the
centre ``mu``) onto the principal axes and the surface is cut at the minimum
and maximum projection along each axis.  We cut faces exactly at those
planes instead of dropping whole faces, so the mesh's extents match the data's.
"""

from __future__ import annotations

import numpy as np

from sketchfit.fitting.guards import ADVICE_FEW, ADVICE_FLAT, ADVICE_LINE, ADVICE_MORE_STROKES, SESSION_HINT, refuse
from sketchfit.fitting.meshing import (
    check_points,
    clean_mesh,
    reject_unknown,
    seen_from_inside,
    slice_by_slab,
    sphere_cap_grid,
)
from sketchfit.fitting.quadric import DEFAULT_SIGMA, fit_quadric_map
from sketchfit.fitting.result import FitResult
from sketchfit.geometry.regions import oriented_box
from sketchfit.kinds import KINDS
from sketchfit.parallel import one_blas_thread

_KNOWN = KINDS["ellipsoid"].param_names("fit")


def ellipsoid_closest_point(y: np.ndarray, radii: np.ndarray, iterations: int = 80) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on an axis-aligned ellipse/ellipsoid, and the signed distance to it.

    The closest point ``x_i = r_i^2 y_i / (t + r_i^2)`` is found by bisection
    on the Lagrange parameter ``t`` (Eberly, "Distance from a point to an
    ellipse, an ellipsoid, or a hyperellipsoid"), which is monotone and so
    safe for any point.  Exact to rounding except on the measure-zero set of
    inside points on the shortest axis's medial plane, where it is a close
    upper bound.

    Parameters
    ----------
    y : (n, k) float
        Points in the ellipsoid's principal frame (centre at the origin), k = 2 or 3.
    radii : (k,) float
        Positive semi-axes.
    iterations : int
        Bisection steps (80 reach double precision).

    Returns
    -------
    x : (n, k) float
        Closest points on the surface, principal frame.
    d : (n,) float
        Signed distance ``|y - x|``, negative inside.
    """
    y = np.asarray(y, dtype=float)
    r = np.asarray(radii, dtype=float)
    scale = float(r.max())
    ya, r = np.abs(y) / scale, r / scale
    r2 = r * r
    lo = np.max(-r2 + r * ya, axis=1)
    hi = np.maximum(np.linalg.norm(ya, axis=1) * r.max(), lo)
    tiny = 1e-300
    ry = [r[i] * ya[:, i] for i in range(len(r))]  # per-axis 1-D arrays: much faster than 2-D reductions
    for _ in range(iterations):
        t = 0.5 * (lo + hi)
        F = -1.0
        for i in range(len(r)):
            F = F + (ry[i] / np.maximum(t + r2[i], tiny)) ** 2
        pos = F > 0
        lo = np.where(pos, t, lo)
        hi = np.where(pos, hi, t)
    t = 0.5 * (lo + hi)
    x = r2 * ya / np.maximum(t[:, None] + r2, tiny)
    d = np.linalg.norm(ya - x, axis=1)
    inside = np.sum((ya / r) ** 2, axis=1) < 1.0
    return np.copysign(x, y) * scale, np.where(inside, -d, d) * scale


def ellipsoid_distance(y: np.ndarray, radii: np.ndarray, iterations: int = 80) -> np.ndarray:
    """Signed orthogonal distance of points to an axis-aligned ellipse/ellipsoid.

    See :func:`ellipsoid_closest_point` (this returns its ``d`` only).

    Parameters
    ----------
    y : (n, k) float
        Points in the ellipsoid's principal frame (centre at the origin), k = 2 or 3.
    radii : (k,) float
        Positive semi-axes.
    iterations : int
        Bisection steps (80 reach double precision).

    Returns
    -------
    d : (n,) float
        Distance, negative inside.
    """
    return ellipsoid_closest_point(y, radii, iterations)[1]


#: Default number of points the geometric refinement uses (a seeded random subsample).
#: Not fewer: the size of a cap or a half-buried boulder is set by its curvature, which noisy
#: points determine poorly, and the fit's error is then skewed towards larger ellipsoids, so a
#: small subsample biases it, not only scatters it.  A boulder (radii 0.7, 0.5, 0.45 m, 2 % noise
#: of the diagonal, sigma 7 % of the smallest radius), mean signed radius error over 5
#: subsamples: 1000 points +17 %, 3000 +1.8 % (-1.8 to +14.5), 6000 +1.2 %, all 12,079 +1.1 %;
#: on all true points of ``benchmarks/bench_bias.py``'s ellipsoids at 2 % noise, median
#: +5.7 % at 3000, +0.8 % at 10,000 (the cost is linear: ~1 s at 10,000 points).
REFINE_MAX_POINTS = 10000

#: Width (standard deviation, in log radius) of the refinement's weak sphere prior:
#: a spread of the log radii of this much costs as much as one point at one noise
#: scale.  See :func:`refine_ellipsoid` for the experiment behind it.
REFINE_PRIOR_WIDTH = 0.1


def _rotation(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrix of a rotation vector and its left Jacobian ``J_l``.

    ``exp([w + dw]x) = exp([J_l dw]x) exp([w]x)`` to first order.
    """
    th = float(np.linalg.norm(w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + W, np.eye(3) + 0.5 * W
    a, b = np.sin(th) / th, (1 - np.cos(th)) / th**2
    R = np.eye(3) + a * W + b * (W @ W)
    J = np.eye(3) + b * W + ((th - np.sin(th)) / th**3) * (W @ W)
    return R, J


def refine_ellipsoid(
    points,
    center,
    axes,
    radii,
    *,
    max_points: int = REFINE_MAX_POINTS,
    prior_width: float = REFINE_PRIOR_WIDTH,
    rng=0,
    max_nfev: int = 60,
):
    """Refine an ellipsoid by minimising robust true orthogonal distances.

    The MAP quadric minimises an *algebraic* residual plus a sphere prior; both
    bias the shape (the algebraic residual weighs points by the local gradient,
    the prior pulls towards a sphere), badly so for a cap seen over a small
    part of the surface (14 % radius error on the booth scene's dome).  This
    starts from that fit and minimises, over the centre, a rotation vector of
    the axes and the log radii ``l_k``,

        sum_i f^2 rho(d_i^2 / f^2) + f^2 sum_k ((l_k - mean(l)) / w)^2

    where ``d_i`` is the exact signed orthogonal distance
    (:func:`ellipsoid_closest_point`, analytic Jacobian), ``rho`` the soft-L1
    loss, ``f`` its scale (1.4826 x the MAD of the distances) and ``w`` =
    ``prior_width``.  Two rounds: the second re-estimates ``f`` from the
    first's residuals (the start's bias inflates the first estimate).

    How the sphere prior's role is kept:

    - log radii keep the surface an ellipsoid (never a hyperboloid or an open
      quadric) whatever the data;
    - the second term is a weak Bayesian sphere prior on the radii's ratios
      (the geometric analogue of the paper's prior ``A ~ I``): three extra
      residuals, each worth one point at the noise scale per ``w`` of log
      spread.  With thousands of points it does not move a well-covered fit,
      but it fixes the directions the data do not determine (on a small, nearly
      flat cap a family of ellipsoids with the same curvature fits equally well).

    Decision (measured, 5 seeds each; max radius error): a prior towards the
    *MAP* radii (the brief's suggestion) was worse, because on caps the MAP
    radii are the biased thing being corrected: a dome band (elevation 0-50
    degrees, 1 % noise, 5 % outliers) 2.2-2.7 %, a 45 degree sphere cap
    5-11 % at w = 0.1; the sphere prior gives 1.9-2.5 % and 1.2-3.8 %.  A prior
    scaled with the number of points (a fixed fraction of the data cost) biased
    quarter surfaces of 3:1:1 ellipsoids by 5 % at w = 1; this one keeps them
    within 1.3 %.  Caps of ~10 degrees remain ill-posed (the radius is not
    determined by the data at 0.5 % noise); the refinement then stays near
    the MAP start and only lowers the distances.

    Parameters
    ----------
    points : (n, 3) float
        World coordinates.
    center : (3,) float
    axes : (3, 3) float
        Unit principal axes as rows (right-handed).
    radii : (3,) float
        The start (the MAP ellipsoid).
    max_points : int
        A seeded random subsample of at most this many points is used (speed:
        about 0.1 ms a point on this machine's class of CPU; see :data:`REFINE_MAX_POINTS`
        for why not fewer).
    prior_width : float
        ``w`` above; ``np.inf`` switches the prior off.
    rng : int or numpy.random.Generator
        Seed of the subsample.
    max_nfev : int
        Function evaluations per round.

    Returns
    -------
    (center (3,), axes (3, 3), radii (3,), info dict) or str
        Axes sorted by decreasing radius, right-handed.  ``info``:
        ``f_scale`` (scene units), ``n_used``, ``nfev``, ``status``,
        ``rms_start`` / ``rms`` over the subsample (a robust fit may raise the
        plain RMS a little when there are outliers), ``prior_width``.  A str
        says why the refinement failed (diverged, not finite).
    """
    from scipy.optimize import least_squares

    P = np.asarray(points, dtype=float)
    gen = np.random.default_rng(rng)
    if len(P) > max_points:
        P = P[np.sort(gen.choice(len(P), max_points, replace=False))]
    n = len(P)
    # Normalise: origin at the data's mean, unit RMS radius.
    m = P.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((P - m) ** 2, axis=1)))) or 1.0
    Z = (P - m) / s
    M0 = np.asarray(axes, dtype=float).T  # columns: axes (world from local)
    l0 = np.log(np.asarray(radii, dtype=float) / s)
    x0 = np.concatenate([(np.asarray(center, dtype=float) - m) / s, np.zeros(3), l0])
    w_prior = 0.0 if not np.isfinite(prior_width) else 1.0 / float(prior_width)

    def geometry(theta):
        R, J = _rotation(theta[3:6])
        M = R @ M0
        r = np.exp(theta[6:9])
        y = (Z - theta[:3]) @ M
        # 48 bisection steps: 2^-48 of the radius, far below any noise, at 60 % of the cost of 80.
        x, d = ellipsoid_closest_point(y, r, iterations=48)
        return M, J, r, x, d

    def distances(theta):
        return geometry(theta)[4]

    def run(x_start, f_scale):
        k = f_scale * w_prior  # the prior's residuals, in the units of a distance

        def fun(theta):
            ell = theta[6:9]
            return np.concatenate([distances(theta), k * (ell - ell.mean())])

        def jac(theta):
            M, J, r, x, d = geometry(theta)
            nl = x / (r * r)
            nl /= np.maximum(np.linalg.norm(nl, axis=1, keepdims=True), 1e-300)
            nw, xw = nl @ M.T, x @ M.T
            out = np.zeros((n + 3, 9))
            out[:n, :3] = -nw
            out[:n, 3:6] = -np.cross(xw, nw) @ J
            out[:n, 6:9] = -nl * x
            out[n:, 6:9] = k * (np.eye(3) - 1.0 / 3.0)
            return out

        def loss(z):
            # soft-L1 on the distances, plain squares on the prior's three residuals
            rho = np.empty((3, len(z)))
            t = 1.0 + z[:n]
            rho[0, :n], rho[1, :n], rho[2, :n] = 2.0 * (np.sqrt(t) - 1.0), t**-0.5, -0.5 * t**-1.5
            rho[0, n:], rho[1, n:], rho[2, n:] = z[n:], 1.0, 0.0
            return rho

        return least_squares(
            fun,
            x_start,
            jac=jac,
            loss=loss,
            f_scale=f_scale,
            method="trf",
            x_scale="jac",
            max_nfev=max_nfev,
            ftol=1e-6,
            xtol=1e-6,
        )

    def mad_scale(d):
        return max(1.4826 * float(np.median(np.abs(d - np.median(d)))), 1e-6)

    d_start = distances(x0)
    if not np.all(np.isfinite(d_start)):
        return "the start ellipsoid gives non-finite distances"
    theta, nfev, status = x0, 0, 0
    f_scale = mad_scale(d_start)
    try:
        for _ in range(2):
            # One BLAS thread: least_squares takes the SVD of the (n, 9) Jacobian every iteration, and
            # OpenBLAS's threads made that thin product ~60x slower (0.1 s against 1.5 ms for 3000 x 9).
            # errstate: a diverging trial step may overflow exp(log r); the result is checked below.
            with one_blas_thread(), np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                sol = run(theta, f_scale)
            theta, nfev, status = sol.x, nfev + sol.nfev, sol.status
            if not np.all(np.isfinite(theta)):
                return "the geometric refinement diverged (non-finite parameters)"
            f_scale = mad_scale(distances(theta))
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as err:
        return f"the geometric refinement failed: {err}"
    M, _, r, _, d = geometry(theta)
    c = theta[:3]
    # Divergence: a radius or a centre far beyond anything the data (in unit RMS radius) support.
    r_start = np.exp(l0)
    if r.max() > 1e3 or r.max() > 50.0 * r_start.max() or np.linalg.norm(c) > 1e3 or r.min() < 1e-6:
        return (
            f"the geometric refinement diverged (radii {np.array2string(r * s, precision=3)} from "
            f"{np.array2string(r_start * s, precision=3)})"
        )
    order = np.argsort(-r)
    axes_out = M.T[order]
    if np.linalg.det(axes_out) < 0:
        axes_out[2] = -axes_out[2]
    info = {
        "f_scale": f_scale * s,
        "n_used": n,
        "nfev": int(nfev),
        "status": int(status),
        "rms_start": float(np.sqrt(np.mean(d_start**2))) * s,
        "rms": float(np.sqrt(np.mean(d**2))) * s,
        "prior_width": float(prior_width),
    }
    return m + s * c, axes_out, r[order] * s, info


def ellipsoid_mesh(center, axes, radii, points=None, resolution: int = 48, trim: bool = True, inward: bool = False):
    """Mesh of an ellipsoid, optionally trimmed to the points' extents along its axes.

    Parameters
    ----------
    center : (3,) float
    axes : (3, 3) float
        Unit principal axes as rows (right-handed).
    radii : (3,) float
    points : (n, 3) float, optional
        The data; required for ``trim``.  The grid's pole is put at the data's
        mean direction so that a cap gets the full resolution.
    resolution : int
        Segments around a full turn.
    trim : bool
        Cut at the min/max of the points' projections on each axis.
    inward : bool
        Normals (and winding) facing the centre.

    Returns
    -------
    mesh : trimesh.Trimesh or None
    trim_box : (3, 2) float or None
        ``[lo, hi]`` along each axis, relative to ``center``.
    """
    center, axes, radii = (np.asarray(v, dtype=float) for v in (center, axes, radii))
    pole, theta_max, box = np.array([0.0, 0.0, 1.0]), np.pi, None
    if points is not None and trim:
        local = (np.asarray(points, dtype=float) - center) @ axes.T  # principal frame
        box = np.column_stack([local.min(axis=0), local.max(axis=0)])
        w = local / radii
        w /= np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-300)
        mean = w.mean(axis=0)
        if np.linalg.norm(mean) > 0.2:
            pole = mean / np.linalg.norm(mean)
            ang = np.arccos(np.clip(w @ pole, -1.0, 1.0))
            theta_max = float(min(np.pi, ang.max() + 4 * np.pi / max(resolution, 8)))
    s, faces = sphere_cap_grid(resolution, theta_max)
    # Rotate the grid's +z onto the pole (a right-handed frame keeps winding).
    helper = np.array([1.0, 0.0, 0.0]) if abs(pole[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, pole)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(pole, e1)
    s = s @ np.vstack([e1, e2, pole])  # unit sphere, principal frame
    local = s * radii
    vertices = center + local @ axes
    if box is not None:
        for k in range(3):
            vertices, faces = slice_by_slab(vertices, faces, center, axes[k], box[k, 0], box[k, 1])
            if len(faces) == 0:
                return None, box
    # Analytic normals: the gradient of (z - mu)^T A (z - mu), A = axes^T diag(1/r^2) axes.
    normals = (((vertices - center) @ axes.T) / radii**2) @ axes
    if inward:
        normals = -normals
    return clean_mesh(vertices, faces, normals), box


def fit_ellipsoid(
    points,
    normals=None,
    *,
    sigma=None,
    prior_precision=None,
    resolution: int = 48,
    trim: bool = True,
    refine: bool = True,
    **unknown,
) -> FitResult:
    """Fit an ellipsoid with the paper's MAP quadric, refine it geometrically, return its trimmed mesh.

    The MAP quadric (the paper) is the start; :func:`refine_ellipsoid` then
    minimises robust orthogonal distances (beyond the paper: the MAP fit's
    algebraic and prior bias is 14 % in radius on a dome seen from below).

    Parameters
    ----------
    points : (n, 3) float
        World coordinates (scene units), n >= 10.
    normals : (n, 3) float, optional
        Unit normals oriented towards the cameras.  Only used to decide
        whether the surface is seen from outside (mesh normals outward, the
        default) or from inside (a bowl: normals towards the centre).
    sigma : float, optional
        Session key ``sigma``: the prior parameter of
        :func:`~sketchfit.fitting.quadric.fit_quadric_map` in normalised units
        (default :data:`~sketchfit.fitting.quadric.DEFAULT_SIGMA` = 30).
        Smaller is rounder; use 3-5 for a small, sphere-like cap.
    prior_precision : float or (6,) or (6, 6) float, optional
        Session key ``prior_precision``: ``J``, the prior's precision on the
        six A-terms (default the identity).
    resolution : int
        Session key ``resolution``: mesh segments per full turn (default 48).
    trim : bool
        Session key ``trim``: cut the surface at the data's extents along the
        principal axes (default True); False gives the closed ellipsoid (for
        :func:`sketchfit.fitting.evidence.trim_by_evidence`).
    refine : bool
        Session key ``refine``: the geometric refinement (default True); False
        gives the paper's MAP ellipsoid.

    Returns
    -------
    FitResult
        ``kind="ellipsoid"``; ``params``: ``center`` (3,), ``axes`` (3, 3)
        unit rows, by decreasing radius, ``radii`` (3,).  ``rms``: RMS of the
        true orthogonal distance of the points to the ellipsoid (computed by
        :func:`ellipsoid_distance`, not an algebraic proxy).  ``extra``:
        ``quadric`` (:class:`~sketchfit.fitting.quadric.Quadric`, world, the
        MAP fit), ``map`` (its ``center``, ``axes``, ``radii``), ``refine``
        (:func:`refine_ellipsoid`'s info, or None), ``sigma``, ``distances``
        (n,) signed, ``trim_box`` (3, 2) relative to the centre along
        ``axes``, ``seen_from_inside``.  A falsy result with ``reason`` for
        fewer than 10 points, identical or coplanar points, a quadric that is
        not an ellipsoid, or a refinement that diverged.

    Raises
    ------
    sketchfit.errors.InputError
        For an unknown or invalid session parameter.
    """
    reject_unknown("ellipsoid", unknown, _KNOWN)
    sigma = DEFAULT_SIGMA if sigma is None else sigma
    _check_params(sigma=sigma, resolution=resolution, refine=refine)
    P, N, reason = check_points("ellipsoid", points, normals, min_points=10)
    if reason:
        return refuse("ellipsoid", reason, ADVICE_FEW, 0 if P is None else len(P))
    n = len(P)
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    if sv[1] <= 1e-9 * sv[0]:
        return refuse("ellipsoid", "ellipsoid: the points are collinear", ADVICE_LINE, n)
    if sv[2] <= 1e-9 * sv[0]:
        return refuse(
            "ellipsoid", "ellipsoid: the points are coplanar: an ellipsoid needs points off a plane", ADVICE_FLAT, n
        )
    try:
        q = fit_quadric_map(P, sigma=float(sigma), prior_precision=prior_precision)
    except ValueError as err:
        from sketchfit.errors import InputError

        raise InputError(None, str(err), field="primitives[].params.prior_precision") from None
    ell = q.ellipsoid()
    if isinstance(ell, str):
        return refuse(
            "ellipsoid",
            f"ellipsoid: {ell}",
            "Draw more strokes around the object and mark it on another photo, or try the cylinder or plane kind.",
            n,
            SESSION_HINT["ellipsoid"],
        )
    center, axes, radii = ell
    extent = float(np.linalg.norm(np.ptp(P, axis=0)))
    if radii.max() > 1e6 * extent:
        return refuse(
            "ellipsoid",
            f"ellipsoid: radius {radii.max():.3g} is over 1e6 times the data's size "
            f"{extent:.3g}: the points are (nearly) flat",
            ADVICE_FLAT,
            n,
        )
    map_fit = {"center": center, "axes": axes, "radii": radii}
    info = None
    if refine:
        out = refine_ellipsoid(P, center, axes, radii)
        if isinstance(out, str):
            return refuse(
                "ellipsoid",
                f"ellipsoid: {out}",
                ADVICE_MORE_STROKES["ellipsoid"],
                n,
                "params.refine = false for the paper's MAP ellipsoid, or a smaller params.sigma",
            )
        center, axes, radii, info = out
    d = ellipsoid_distance((P - center) @ axes.T, radii)
    outward = (((P - center) @ axes.T) / radii**2) @ axes
    inward = seen_from_inside(N, outward)
    mesh, box = ellipsoid_mesh(center, axes, radii, P, resolution=resolution, trim=trim, inward=inward)
    if mesh is None:
        return refuse("ellipsoid", "ellipsoid: the trimmed mesh is empty", ADVICE_FEW, n)
    return FitResult(
        kind="ellipsoid",
        ok=True,
        params={"center": center, "axes": axes, "radii": radii},
        n_points=n,
        rms=float(np.sqrt(np.mean(d**2))),
        mesh=mesh,
        extra={
            "quadric": q,
            "map": map_fit,
            "refine": info,
            "sigma": float(sigma),
            "resolution": int(resolution),
            "distances": d,
            "trim_box": box,
            "seen_from_inside": inward,
        },
    )


def _check_params(**values) -> None:
    from sketchfit.errors import InputError

    for key, v in values.items():
        if key == "refine":
            if not isinstance(v, (bool, np.bool_)):
                raise InputError(None, f"refine must be true or false, not {v!r}", field="primitives[].params.refine")
            continue
        ok = (
            isinstance(v, (int, float, np.integer, np.floating))
            and not isinstance(v, bool)
            and np.isfinite(v)
            and v > 0
        )
        if key == "resolution":
            ok = ok and int(v) == v and v >= 8
        if not ok:
            raise InputError(
                None,
                f"{key} must be a positive number{' (integer >= 8)' if key == 'resolution' else ''}, not {v!r}",
                field=f"primitives[].params.{key}",
            )


def distance(params: dict, points: np.ndarray):
    """Signed distance of points to a fitted ellipsoid, its normal there and the points' principal coordinates.

    Parameters
    ----------
    params : dict
        :func:`fit_ellipsoid`'s ``params``, world frame: ``center`` (3,), ``axes`` (3, 3) (rows:
        the principal directions), ``radii`` (3,).
    points : (m, 3) float
        World frame.

    Returns
    -------
    d : (m,) float64
        Signed orthogonal distance, positive outside, scene units (:func:`ellipsoid_distance`).
    normal : (m, 3) float64
        The unit gradient of the ellipsoid's implicit function at each point (on the
        surface: its outward normal).
    coord : (m, 3) float64
        The point in the principal frame (centre at the origin).
    """
    P = np.asarray(points, dtype=np.float64)
    c, ax, rr = (np.asarray(params[k], float) for k in ("center", "axes", "radii"))
    y = (P - c) @ ax.T
    d = ellipsoid_distance(y, rr)
    nrm = (y / rr**2) @ ax
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    return d, nrm, y


#: :func:`region_of_interest`: the seed's box is widened by this fraction of the radii.
ROI_BOX_MARGIN = 0.10


def region_of_interest(points: np.ndarray, params: dict, coord: np.ndarray, band: float) -> np.ndarray:
    """Indices of the cloud ``points`` inside a fitted ellipsoid's plausible extent (the refinement's).

    The box of ``coord`` (:func:`distance`'s principal coordinates of the points the extent is
    taken from) along the principal axes, widened by :data:`ROI_BOX_MARGIN` of the radii and by
    ``band``, and cut to the ellipsoid's own box + ``band``
    (:func:`sketchfit.selection.refine.refine_to_surface`).
    """
    c, ax, rr = (np.asarray(params[k], float) for k in ("center", "axes", "radii"))
    blo = coord.min(axis=0) - ROI_BOX_MARGIN * rr - band
    bhi = coord.max(axis=0) + ROI_BOX_MARGIN * rr + band
    blo, bhi = np.maximum(blo, -rr - band), np.minimum(bhi, rr + band)
    return oriented_box(points, c, ax, blo, bhi)
